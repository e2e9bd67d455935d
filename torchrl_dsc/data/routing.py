"""Routing transitions to options (intra-option learning, appendix A.2) and SMDP data for the policy over options."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_dsc.modules.option import Option
from torchrl_dsc.modules.option_set import OptionSet

__all__ = ["relabel_for_option", "route_to_options", "smdp_for_policy"]


def relabel_for_option(transitions: TensorDictBase, option: Option, observation_key: str = "observation") -> TensorDict:
    """Primitive transitions labelled with ``option``'s own reward and termination (section 3.1, appendix A.6).

    Returns a new TensorDict with ``observation``, ``action`` and ``next`` = {``observation``, ``reward``,
    ``terminated``, ``done``}: ``terminated`` is beta_o(s') or the env's own termination (the episode ended, so
    nothing follows to bootstrap from); ``done`` adds the env's truncation. The global option keeps the env's reward.
    """
    nxt = transitions.get("next")
    next_obs = nxt.get(observation_key)
    env_term = nxt.get("terminated").reshape(next_obs.shape[:-1])
    env_done = nxt.get("done").reshape(next_obs.shape[:-1])
    if option.is_global:
        reward = nxt.get("reward").reshape(next_obs.shape[:-1])
        beta = env_term
    else:
        reward, beta = option.reward(next_obs)
    terminated = beta | env_term
    return TensorDict(
        {
            observation_key: transitions.get(observation_key),
            option.action_key: transitions.get(option.action_key),
            "next": {
                observation_key: next_obs,
                "reward": reward.unsqueeze(-1).to(torch.float32),
                "terminated": terminated.unsqueeze(-1),
                "done": (terminated | env_done).unsqueeze(-1),
            },
        },
        transitions.batch_size,
    )


def route_to_options(
    primitive: TensorDictBase, option_set: OptionSet, observation_key: str = "observation"
) -> dict[int, TensorDict]:
    """Send each primitive transition to every option whose initiation set holds its state (appendix A.2).

    ``primitive`` must carry the ``initiation`` mask at ``s`` (the :class:`OptionCollector` writes it). Returns
    ``{option index: relabelled transitions}`` for every option with at least one transition; options without a
    policy yet are skipped.
    """
    flat = primitive.reshape(-1)
    init = flat.get("initiation")
    out: dict[int, TensorDict] = {}
    for option in option_set:
        if option.actor is None or option.index >= init.shape[-1]:
            continue
        rows = init[:, option.index]
        if option.is_global:
            out[option.index] = relabel_for_option(flat, option, observation_key)
        elif rows.any():
            out[option.index] = relabel_for_option(flat[rows], option, observation_key)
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
