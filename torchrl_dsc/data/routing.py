"""Routing transitions to options (intra-option learning, appendix A.2) and SMDP data for the policy over options."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_dsc.modules.option import Option
from torchrl_dsc.modules.option_set import OptionSet

__all__ = ["relabel_for_option", "route_to_options", "smdp_for_policy"]


def _labelled(option: Option, fields: tuple[torch.Tensor, ...], observation_key: str,
              beta: torch.Tensor | None = None) -> TensorDict:
    """The transitions ``fields`` = ``(s, a, s', env reward, env terminated, env done)`` (``[n, ...]`` tensors) with
    ``option``'s reward and termination (``beta``: its termination at ``s'`` when already known), as
    :func:`relabel_for_option` returns them."""
    obs, action, next_obs, env_reward, env_term, env_done = fields
    if option.is_global:
        reward, beta = env_reward, env_term
    else:
        reward, beta = option.reward(next_obs, beta)
    terminated = beta | env_term
    nxt = {observation_key: next_obs, "reward": reward.unsqueeze(-1).to(torch.float32),
           "terminated": terminated.unsqueeze(-1), "done": (terminated | env_done).unsqueeze(-1)}
    return TensorDict({observation_key: obs, option.action_key: action, "next": nxt}, batch_size=obs.shape[:1],
                      device=obs.device)


def _fields(transitions: TensorDictBase, action_key, observation_key: str) -> tuple[torch.Tensor, ...]:
    n = transitions.batch_size.numel()
    nxt = transitions.get("next")
    return (
        transitions.get(observation_key).reshape(n, -1),
        transitions.get(action_key).reshape(n, -1),
        nxt.get(observation_key).reshape(n, -1),
        nxt.get("reward").reshape(n),
        nxt.get("terminated").reshape(n),
        nxt.get("done").reshape(n),
    )


def relabel_for_option(transitions: TensorDictBase, option: Option, observation_key: str = "observation") -> TensorDict:
    """Primitive transitions labelled with ``option``'s own reward and termination (section 3.1, appendix A.6).

    Returns a new TensorDict (flat: batch size ``[transitions.batch_size.numel()]``) with ``observation``,
    ``action`` and ``next`` = {``observation``, ``reward``, ``terminated``, ``done``}: ``terminated`` is beta_o(s')
    or the env's own termination (the episode ended, so nothing follows to bootstrap from); ``done`` adds the env's
    truncation. The global option keeps the env's reward.
    """
    return _labelled(option, _fields(transitions, option.action_key, observation_key), observation_key)


def route_to_options(
    primitive: TensorDictBase, option_set: OptionSet, observation_key: str = "observation"
) -> dict[int, TensorDict]:
    """Send each primitive transition to every option whose initiation set holds its state (appendix A.2).

    ``primitive`` must carry the ``initiation`` mask at ``s`` (the :class:`OptionCollector` writes it). Where it
    also carries the mask at ``s'`` (``("next", "initiation")``, as the collector writes it), an option whose
    termination is its parent's initiation set reads that from the parent's column: the decision the collector
    ended the execution on, without evaluating the classifier again. Returns ``{option index: relabelled
    transitions}`` (:func:`relabel_for_option`'s flat batches) for every option with at least one transition; options
    without a policy yet are skipped.
    """
    n = primitive.batch_size.numel()
    init = primitive.get("initiation").reshape(n, -1)
    fields = _fields(primitive, option_set.global_option.action_key, observation_key)
    out: dict[int, TensorDict] = {}
    learned = option_set.learned_options
    counts = init.sum(0).tolist() if learned else []  # states of the batch in each option's set, in one call
    next_init = primitive.get("next").get("initiation", None)
    if next_init is not None:
        next_init = next_init.reshape(n, -1)
    for option in option_set:
        k = option.index
        if option.actor is None or k >= init.shape[-1]:
            continue
        if option.is_global:
            out[k] = _labelled(option, fields, observation_key)
            continue
        if not counts[k]:
            continue
        rows = None if counts[k] == n else init[:, k]
        parent = option.parent
        beta = None
        if parent is not None and next_init is not None and parent.index < next_init.shape[-1]:
            beta = next_init[:, parent.index] if rows is None else next_init[rows, parent.index]
        selected = fields if rows is None else tuple(f[rows] for f in fields)
        out[k] = _labelled(option, selected, observation_key, beta=beta)
    return out


def smdp_for_policy(smdp: TensorDictBase, observation_key: str = "observation") -> TensorDict:
    """The SMDP rows the policy over options learns from: each executed decision and, for intra-option learning,
    every later state of the execution that lies inside the option's initiation set (appendix A.2)."""
    if smdp.batch_size.numel() == 0:
        return TensorDict({}, [0])
    keep = (smdp.get("segment_offset") == 0) | smdp.get("in_initiation")
    rows = smdp[keep]
    return TensorDict(
        {
            observation_key: rows.get(observation_key),
            "option": rows.get("option"),
            "steps_to_next_obs": rows.get("steps_to_next_obs"),
            "next": rows.get("next").select(observation_key, "reward", "terminated", "done"),
        },
        rows.batch_size,
    )
