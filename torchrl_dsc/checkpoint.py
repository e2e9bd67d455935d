"""Atomic checkpoints of a whole DSC run, loaded with ``torch.load(weights_only=True)``.

A checkpoint holds tensors, numbers, strings and containers of them only (no pickled objects): every option's
state dict (networks, classifier, phase, counters, examples), the tree's shape (each option's parent), the policy
over options, every learner (loss parameters with targets, optimisers), the replay buffers' filled part
(optional), the noise and epsilon schedules, the chainer's state, RNG states (torch, numpy, python, the envs) and the
episode / step / metrics counters. It is written to a temporary file in the same folder, flushed, then renamed over
the old one, so a process killed while writing leaves the previous checkpoint intact.
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from torchrl_dsc import __version__
from torchrl_dsc.modules.option import OptionPhase

__all__ = ["CheckpointError", "FORMAT", "FORMAT_VERSION", "load_checkpoint", "save_checkpoint"]

FORMAT = "torchrl-dsc-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used: truncated, from another task or method, or an incompatible version."""


# ---------------------------------------------------------------------------------------------------- buffers
def buffer_state(rb: TensorDictReplayBuffer) -> dict[str, Any]:
    """The filled part of a replay buffer and its write cursor."""
    if hasattr(rb, "flush"):  # a StagedReplayBuffer: its staged rows belong in the state
        rb.flush()
    n = len(rb)
    if n == 0:
        return {"size": 0}
    # clone(): a slice is a view, and torch.save writes a view's whole underlying storage (the buffer's full
    # capacity, e.g. 1e6 transitions), not just the n filled rows.
    data = rb.storage._storage[:n].clone()
    return {"size": n, "data": data.to_dict(), "cursor": int(rb.writer._cursor)}


def load_buffer_state(rb: TensorDictReplayBuffer, state: dict[str, Any]) -> None:
    rb.empty()
    if state["size"] == 0:
        return
    data = TensorDict(state["data"], batch_size=[state["size"]])
    rb.extend(data)
    if hasattr(rb, "flush"):  # a StagedReplayBuffer may have staged them: write them before moving the cursor
        rb.flush()
    rb.writer._cursor = int(state["cursor"])


# ---------------------------------------------------------------------------------------------------- RNG
def rng_state(envs: list) -> dict[str, Any]:
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "gauss": float(np_state[4])},
        "python": _python_state(),
        "envs": [_env_rng(e) for e in envs],
    }


def _python_state() -> dict[str, Any]:
    version, internal, gauss = random.getstate()
    return {"version": version, "internal": torch.tensor(internal, dtype=torch.int64), "gauss": gauss}


def _env_rng(env) -> dict[str, Any] | None:
    core = getattr(env, "core", None)
    rng = getattr(core, "np_random", None)
    if rng is None:
        return None
    return _to_tensors(rng.bit_generator.state)


def _to_tensors(obj):
    # PCG64 states are dicts of (large) python ints: keep them as strings to stay weights_only-safe and exact.
    if isinstance(obj, dict):
        return {k: _to_tensors(v) for k, v in obj.items()}
    if isinstance(obj, int) and not isinstance(obj, bool):
        return {"__int__": str(obj)}
    return obj


def _from_tensors(obj):
    if isinstance(obj, dict):
        if set(obj) == {"__int__"}:
            return int(obj["__int__"])
        return {k: _from_tensors(v) for k, v in obj.items()}
    return obj


def set_rng_state(state: dict[str, Any], envs: list) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(int(x) for x in p["internal"].tolist()), p["gauss"]))
    for env, s in zip(envs, state["envs"]):
        core = getattr(env, "core", None)
        if s is not None and core is not None:
            core.np_random.bit_generator.state = _from_tensors(s)


# ---------------------------------------------------------------------------------------------------- agent
def agent_state(agent, save_buffers: bool) -> dict[str, Any]:
    agent.write_buffers()  # transitions staged for the next replay write belong in this checkpoint
    os_ = agent.option_set
    state: dict[str, Any] = {
        "options": [{"parent": o.parent_index, "phase": int(o.phase), "state": o.state_dict()} for o in os_],
        "pending": [{"parent": o.parent_index, "state": o.state_dict()} for o in os_.pending],
        "policy": agent.policy.state_dict(),
        "n_policy_outputs": agent.policy.n_options,
        "q_learner": agent.q_learner.state_dict(),
        "learners": {str(k): v.state_dict() for k, v in agent.learners.items()},
        "stacked": agent.stacked.state_dict() if agent.stacked is not None else None,
        "noise": agent.noise.state_dict(),
        "chainer": agent.chainer.state_dict() if agent.chainer is not None else None,
    }
    if save_buffers:
        state["buffers"] = {str(k): buffer_state(v.buffer) for k, v in agent.learners.items()}
        state["q_buffer"] = buffer_state(agent.q_learner.buffer)
    return state


def load_agent_state(agent, state: dict[str, Any]) -> None:
    """Rebuild the tree (options in their phases, with networks and learners), then load every state dict."""
    os_ = agent.option_set
    if len(os_) != 1 or agent.policy.n_options != 1:
        raise CheckpointError("load_agent_state needs a freshly built agent")
    if agent.stacked is None and state["stacked"] is not None:
        raise ValueError(
            "it was written with agent.implementation=fused (stacked weights); "
            "resume it with agent.implementation=fused"
        )
    os_.global_option.load_state_dict(state["options"][0]["state"])
    os_.discard_pending()
    for entry in state["options"][1:]:
        parent = None if entry["parent"] < 0 else os_[entry["parent"]]
        option = os_.create_child(parent) if os_.can_create_child(parent) else _force_child(os_, parent)
        option.init_networks_from(os_.global_option)
        os_.add(option)
        agent.join(option)
        option.load_state_dict(entry["state"])
    for entry in state["pending"]:
        parent = None if entry["parent"] < 0 else os_[entry["parent"]]
        option = _force_child(os_, parent)
        option.load_state_dict(entry["state"])
    agent.policy.grow_to(state["n_policy_outputs"])
    agent.policy.load_state_dict(state["policy"])
    agent.q_learner._build()
    agent.q_learner.load_state_dict(state["q_learner"])
    for k, s in state["learners"].items():
        agent.learners[int(k)].load_state_dict(s)
    if agent.stacked is not None and state["stacked"] is not None:
        agent.stacked.load_state_dict(state["stacked"])
    elif agent.stacked is not None:  # written by the TorchRL implementation: each learner holds its loss's state
        for k, s in state["learners"].items():
            agent.stacked.load_learner_state(int(k), s)
    agent.noise.load_state_dict(state["noise"])
    if agent.chainer is not None and state["chainer"] is not None:
        agent.chainer.load_state_dict(state["chainer"])
    if "buffers" in state:
        for k, s in state["buffers"].items():
            load_buffer_state(agent.learners[int(k)].buffer, s)
        load_buffer_state(agent.q_learner.buffer, state["q_buffer"])


def _force_child(os_, parent):
    # A checkpoint's tree is trusted over the branching check (it was built under the same rule).
    saved = os_.branching_factor
    os_.branching_factor = 10**9
    try:
        return os_.create_child(parent)
    finally:
        os_.branching_factor = saved


# ---------------------------------------------------------------------------------------------------- files
def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` atomically to ``path`` (temporary file, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = dict(payload)
    payload.update({"format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__})
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def load_checkpoint(path: str | Path, task: str | None = None, method: str | None = None) -> dict[str, Any]:
    """Load and check a checkpoint; raises :class:`CheckpointError` naming the file when it cannot be used."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # truncated or not a torch file: say which file, keep the cause
        raise CheckpointError(f"checkpoint {path} is unreadable (truncated or not a torchrl-dsc checkpoint): {err}") \
            from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a torchrl-dsc checkpoint")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {payload.get('format_version')}; this torchrl-dsc "
            f"({__version__}) reads version {FORMAT_VERSION}"
        )
    if task is not None and payload.get("task") != task:
        raise CheckpointError(f"checkpoint {path} is from task {payload.get('task')!r}, not {task!r}")
    if method is not None and payload.get("method") != method:
        raise CheckpointError(f"checkpoint {path} is from method {payload.get('method')!r}, not {method!r}")
    return payload


def phase_names(payload: dict[str, Any]) -> list[str]:
    """The phases of the options stored in a checkpoint (for inspection)."""
    return [OptionPhase(o["phase"]).name for o in payload["agent"]["options"]]
