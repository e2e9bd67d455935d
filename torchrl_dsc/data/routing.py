"""Routing transitions to options (intra-option learning, appendix A.2) and SMDP data for the policy over options."""

from __future__ import annotations

import functools

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_dsc.modules.option import Option
from torchrl_dsc.modules.option_set import OptionSet

__all__ = ["relabel_for_option", "route_rows", "route_to_options", "row_keys", "smdp_for_policy"]


def _label(option: Option, obs, action, next_obs, env_reward, env_term, env_done,
           beta: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
    """The transitions ``(s, a, s')`` ([n, ...] plain tensors) with ``option``'s reward and termination (``beta``:
    its termination at ``s'`` when already known): ``(obs, action, next_obs, reward [n, 1] float32, terminated
    [n, 1], done [n, 1])``, the leaves of :func:`_labelled`'s tensordict in its order."""
    if option.is_global:
        reward, beta = env_reward, env_term
    else:
        reward, beta = option.reward(next_obs, beta)
    terminated = beta | env_term
    return (obs, action, next_obs, reward.unsqueeze(-1).to(torch.float32), terminated.unsqueeze(-1),
            (terminated | env_done).unsqueeze(-1))


def _as_tensordict(rows: tuple[torch.Tensor, ...], action_key, observation_key: str) -> TensorDict:
    """:func:`_label`'s tensors as the relabelled transitions' tensordict ``[n]``."""
    obs, action, next_obs, reward, terminated, done = rows
    batch = torch.Size([obs.shape[0]])
    # Every entry is built here with batch ``[n]``: the unchecked constructor (TensorDict's own checks cost more
    # than the routing itself at one transition per step).
    nxt = TensorDict._new_unsafe(
        {observation_key: next_obs, "reward": reward, "terminated": terminated, "done": done},
        batch_size=batch, device=obs.device,
    )
    return TensorDict._new_unsafe({observation_key: obs, action_key: action, "next": nxt}, batch_size=batch,
                                  device=obs.device)


@functools.lru_cache(maxsize=64)
def row_keys(action_key, observation_key) -> tuple:
    """The names of :func:`_label`'s tensors in a relabelled tensordict, as ``TensorDict.items(True, True)``
    gives them (a string at the root, a tuple for a nested entry)."""
    def leaf(*key):
        flat = tuple(part for k in key for part in ((k,) if isinstance(k, str) else tuple(k)))
        return flat[0] if len(flat) == 1 else flat
    return (leaf(observation_key), leaf(action_key), leaf("next", observation_key), ("next", "reward"),
            ("next", "terminated"), ("next", "done"))


def _labelled(option: Option, obs, action, next_obs, env_reward, env_term, env_done,
              observation_key: str, beta: torch.Tensor | None = None) -> TensorDict:
    """:func:`_label` as a tensordict."""
    return _as_tensordict(_label(option, obs, action, next_obs, env_reward, env_term, env_done, beta),
                          option.action_key, observation_key)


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
    return _labelled(option, *_fields(transitions, option.action_key, observation_key), observation_key)


def route_to_options(
    primitive: TensorDictBase, option_set: OptionSet, observation_key: str = "observation"
) -> dict[int, TensorDict]:
    """Send each primitive transition to every option whose initiation set holds its state (appendix A.2).

    ``primitive`` must carry the ``initiation`` mask at ``s`` (the :class:`OptionCollector` writes it). Where it
    also carries the mask at ``s'`` (``("next", "initiation")``, as the collector writes it), an option whose
    termination is its parent's initiation set reads that from the parent's column: the decision the collector
    ended the execution on, without evaluating the classifier again. Returns ``{option index: relabelled
    transitions}`` (flat batches) for every option with at least one transition; options without a policy yet
    are skipped.
    """
    return {k: _as_tensordict(rows, option_set[k].action_key, observation_key)
            for k, rows in route_rows(primitive, option_set, observation_key).items()}


def route_rows(
    primitive: TensorDictBase, option_set: OptionSet, observation_key: str = "observation"
) -> dict[int, tuple[torch.Tensor, ...]]:
    """:func:`route_to_options` with each option's transitions as plain tensors, ``(obs, action, next_obs, reward
    [n, 1], terminated [n, 1], done [n, 1])`` (the leaves of its tensordict, named by :func:`row_keys`): what
    :meth:`DSCAgent.store <torchrl_dsc.DSCAgent.store>` stages into the replay buffers without a tensordict."""
    n = primitive.batch_size.numel()
    init = primitive.get("initiation").reshape(n, -1)
    fields = _fields(primitive, option_set.global_option.action_key, observation_key)
    out: dict[int, tuple[torch.Tensor, ...]] = {}
    counts = next_init = parents = None  # read at the first learned option (a flat agent has none)
    for option in option_set:
        k = option.index
        if option.actor is None or k >= init.shape[-1]:
            continue
        if option.is_global:
            out[k] = _label(option, *fields)
            continue
        if counts is None:
            counts = init.sum(0).tolist()  # states of the batch in each option's set (one call, not one per option)
            next_init = primitive.get("next").get("initiation", None)
            if next_init is not None:
                next_init = next_init.reshape(n, -1)
            parents = option_set.parent_indices()
        if not counts[k]:
            continue
        rows = None if counts[k] == n else init[:, k]
        parent = parents[k]
        beta = None
        if parent is not None and next_init is not None and parent < next_init.shape[-1]:
            beta = next_init[:, parent] if rows is None else next_init[rows, parent]
        selected = fields if rows is None else tuple(f[rows] for f in fields)
        out[k] = _label(option, *selected, beta=beta)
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
