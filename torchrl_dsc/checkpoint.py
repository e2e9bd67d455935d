"""Atomic checkpoints of a whole DSC run, loaded with ``torch.load(weights_only=True)``.

A checkpoint holds tensors, numbers, strings and containers of them only (no pickled objects): every option's
state dict (networks, classifier, phase, counters, examples), the tree's shape (each option's parent), the policy
over options, every learner (loss parameters with targets, optimisers), the replay buffers' filled part
(optional), the noise and epsilon schedules, the chainer's state, RNG states (torch, numpy, python, the envs) and the
episode / step / metrics counters. It is written to a temporary file in the same folder, flushed, then renamed over
the old one, so a process killed while writing leaves the previous checkpoint intact; a write that fails (a full
disk) removes its temporary file, and :func:`remove_temporaries` removes those a killed process left.

A checkpoint also holds the run's whole config: :func:`config_differences` compares it with the config of a run that
resumes it, and only the keys in :data:`RESUMABLE_KEYS` may differ.
"""

from __future__ import annotations

import os
import pickle
import random
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from torchrl_dsc import __version__
from torchrl_dsc.data.replay import StagedReplayBuffer
from torchrl_dsc.modules.option import OptionPhase

__all__ = [
    "CheckpointError",
    "FORMAT",
    "FORMAT_VERSION",
    "RESUMABLE_KEYS",
    "agent_state",
    "config_differences",
    "env_random_source",
    "env_rng_note",
    "env_rng_state",
    "load_agent_state",
    "load_checkpoint",
    "refuse_other_config",
    "remove_temporaries",
    "rng_state",
    "save_checkpoint",
    "set_env_rng_state",
    "set_rng_state",
]

FORMAT = "torchrl-dsc-checkpoint"
FORMAT_VERSION = 1


#: Config keys that may differ between a checkpoint and the run that resumes it: how long to train, how often to
#: evaluate, save and plot, where to log, how many threads, and the learners' back ends (``agent.learner``,
#: ``policy_over_options.learner``; 0.1's ``*.implementation``), whose mismatch the loader refuses itself, naming the
#: setting. Any other difference is another experiment: a resume is refused, naming each differing key.
RESUMABLE_KEYS = frozenset({
    "episodes", "eval_interval", "checkpoint_interval", "checkpoint_minutes", "plot_interval", "plots", "svg",
    "progress", "num_threads", "save_replay_buffers", "resume", "overwrite", "logger.backend", "logger.project",
    "agent.learner", "agent.buffer_write_interval", "policy_over_options.learner",
    "agent.implementation", "policy_over_options.implementation",
})

#: How :func:`save_checkpoint` names its temporary files (``.checkpoint.pt.tmp-<pid>``).
TEMPORARY_GLOB = ".*.tmp-*"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used: truncated, from another task or method, another configuration, or an
    incompatible version."""


# ---------------------------------------------------------------------------------------------------- buffers
def buffer_state(rb: TensorDictReplayBuffer) -> dict[str, Any]:
    """The filled part of a replay buffer and its writer's state: ``{"size", "data", "writer"}`` (a
    :class:`~torchrl_dsc.data.StagedReplayBuffer` writes its staged rows first), read through TorchRL's public
    storage and writer methods."""
    if isinstance(rb, StagedReplayBuffer):
        return rb.filled_state()
    n = len(rb.storage)
    if n == 0:
        return {"size": 0}
    # clone(): a slice is a view, and torch.save writes a view's whole underlying storage (the buffer's full
    # capacity, e.g. 1e6 transitions), not just the n filled rows.
    data = rb.storage.get(slice(None)).exclude("index").clone()
    return {"size": n, "data": data.to_dict(), "writer": rb.writer.state_dict()}


def load_buffer_state(rb: TensorDictReplayBuffer, state: dict[str, Any]) -> None:
    """Restore :func:`buffer_state`'s output into ``rb`` (emptied first); also a state written before 0.2, whose
    write cursor is ``"cursor"``."""
    if "cursor" in state:  # 0.1: the round-robin writer's cursor alone
        writer = rb.writer.state_dict()
        state = {**state, "writer": {**writer, "_cursor": int(state["cursor"]),
                                     "_write_count": max(int(writer.get("_write_count", 0)), state["size"])}}
    if isinstance(rb, StagedReplayBuffer):
        rb.load_filled_state(state)
        return
    rb.empty()
    if state["size"] == 0:
        return
    rb.extend(TensorDict(state["data"], batch_size=[state["size"]]))
    rb.writer.load_state_dict(state["writer"])


# ---------------------------------------------------------------------------------------------------- RNG
def rng_state(envs: list) -> dict[str, Any]:
    """The random state a run depends on: torch's, numpy's global, Python's and each env's (:func:`env_rng_state`),
    as tensors, numbers and strings (``torch.load(weights_only=True)`` reads it back)."""
    np_state = np.random.get_state(legacy=True)
    assert isinstance(np_state, tuple)  # (legacy=True: the MT19937 tuple)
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


def env_random_source(env) -> np.random.Generator | np.random.RandomState | None:
    """The numpy generator an env draws its resets from, where it exposes one, else None: a
    :class:`~torchrl_dsc.envs.TaskEnv`'s task (``env.core.np_random``); a gymnasium env's ``np_random``; a dm_control
    task's ``random``. TorchRL's ``TransformedEnv`` and ``GymWrapper`` / ``DMControlEnv`` hand such attribute reads
    to the env they wrap. An env that draws from torch's global generator needs nothing more (:func:`rng_state`
    stores it)."""
    try:
        core = getattr(env, "core", None)
        if core is not None and isinstance(getattr(core, "np_random", None), np.random.Generator):
            return core.np_random
        rng = getattr(env, "np_random", None)
        if rng is None:
            rng = getattr(getattr(env, "task", None), "random", None)
    except AttributeError:  # a wrapper whose attribute forwarding raises for a missing name
        return None
    return rng if isinstance(rng, (np.random.Generator, np.random.RandomState)) else None


def env_rng_state(env) -> dict[str, Any] | None:
    """The random state of one env's resets (:func:`env_random_source`) as :func:`rng_state` stores it, or None where
    the env exposes none.

    Examples:
        >>> from torchrl_dsc.envs import prepare_env
        >>> env = prepare_env("MountainCarContinuous-v0", max_episode_steps=10)
        >>> _ = env.set_seed(0)
        >>> state = env_rng_state(env)
        >>> first = env.reset()["observation"]
        >>> set_env_rng_state(env, state)
        >>> bool((env.reset()["observation"] == first).all())  # the same start again
        True
    """
    return _env_rng(env)


def set_env_rng_state(env, state: dict[str, Any] | None) -> None:
    """Restore what :func:`env_rng_state` returned (None: nothing to restore).

    Raises:
        CheckpointError: a stored state for an env that exposes no random generator now.
    """
    if state is None:
        return
    rng = env_random_source(env)
    if rng is None:
        raise CheckpointError(f"the checkpoint holds a random state for {type(env).__name__}, which exposes no numpy "
                              "random generator now")
    state = _from_tensors(state)
    if isinstance(rng, np.random.RandomState):
        rng.set_state(state)
    else:
        rng.bit_generator.state = state


def env_rng_note(envs: list) -> str:
    """What a checkpoint says about the envs' random states: ``"saved"``, or which env exposes none and what that
    means for a resume."""
    missing = sorted({type(e).__name__ for e in envs if env_random_source(e) is None})
    if not missing:
        return "saved"
    return (f"not saved for {', '.join(missing)}: it exposes no numpy random generator (np_random), so a resumed run "
            "draws other resets than the uninterrupted run would")


def _env_rng(env) -> dict[str, Any] | None:
    rng = env_random_source(env)
    if rng is None:
        return None
    if isinstance(rng, np.random.RandomState):
        return _to_tensors(rng.get_state(legacy=False))
    return _to_tensors(rng.bit_generator.state)


def _to_tensors(obj):
    # PCG64 states are dicts of (large) python ints: keep them as strings to stay weights_only-safe and exact;
    # MT19937 keys (RandomState) are uint32 arrays: int64 tensors.
    if isinstance(obj, dict):
        return {k: _to_tensors(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return {"__array__": torch.from_numpy(obj.astype(np.int64)), "dtype": str(obj.dtype)}
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, bool):
        return {"__int__": str(int(obj))}
    if isinstance(obj, np.floating):
        return float(obj)
    return obj


def _from_tensors(obj):
    if isinstance(obj, dict):
        if set(obj) == {"__int__"}:
            return int(obj["__int__"])
        if set(obj) == {"__array__", "dtype"}:
            return obj["__array__"].numpy().astype(obj["dtype"])
        return {k: _from_tensors(v) for k, v in obj.items()}
    return obj


def set_rng_state(state: dict[str, Any], envs: list) -> None:
    """Restore what :func:`rng_state` returned, the envs' in the same order."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(int(x) for x in p["internal"].tolist()), p["gauss"]))
    for env, s in zip(envs, state["envs"]):
        set_env_rng_state(env, s)


# ---------------------------------------------------------------------------------------------------- agent
def agent_state(agent, save_buffers: bool) -> dict[str, Any]:
    """Everything a :class:`~torchrl_dsc.agent.DSCAgent` has learned, as plain data for :func:`save_checkpoint`:
    the skill tree (each option's parent, phase and state dict), the policy over options, every learner with its
    optimisers and targets, the noise and epsilon schedules, the chainer's state and, with ``save_buffers``, the
    replay buffers' filled part. :func:`load_agent_state` rebuilds an agent from it.

    Examples:
        >>> import tempfile, torch
        >>> from pathlib import Path
        >>> from omegaconf import OmegaConf
        >>> from torchrl_dsc.agent import DSCAgent
        >>> from torchrl_dsc.config import AgentConfig, DSCConfig, TaskConfig
        >>> from torchrl_dsc.envs import task_info
        >>> cfg = OmegaConf.structured(DSCConfig(task=TaskConfig(name="point_maze"),
        ...                                      agent=AgentConfig(hidden_sizes=[16])))
        >>> agent = DSCAgent(cfg, task_info("point_maze"))
        >>> path = save_checkpoint(Path(tempfile.mkdtemp()) / "agent.pt", {"agent": agent_state(agent, True)})
        >>> fresh = DSCAgent(cfg, task_info("point_maze"))
        >>> load_agent_state(fresh, load_checkpoint(path)["agent"])
        >>> a, b = agent.option_set.global_option.actor.module, fresh.option_set.global_option.actor.module
        >>> all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters()))
        True
    """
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
    """Load :func:`agent_state`'s output into a freshly built agent of the same config: rebuild the tree (options
    in their phases, with networks and learners), then load every state dict.

    Raises:
        CheckpointError: ``agent`` is not freshly built.
        ValueError, RuntimeError, KeyError: a state of another configuration (other network sizes, ...).
    """
    os_ = agent.option_set
    if len(os_) != 1 or agent.policy.n_options != 1:
        raise CheckpointError("load_agent_state needs a freshly built agent")
    if agent.stacked is None and state["stacked"] is not None:
        raise ValueError(
            "it was written with agent.learner=stacked (stacked weights); "
            "resume it with agent.learner=stacked"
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
    elif agent.stacked is not None:  # written by the torchrl learner: refused, naming the setting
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
    """Write ``payload`` atomically to ``path`` (temporary file, fsync, rename).

    A write that fails or is interrupted removes its temporary file and leaves the previous checkpoint as it was; an
    ``OSError`` under torch's own error (a full disk: torch reports ``unexpected pos``) is raised as that
    ``OSError``, naming ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = dict(payload)
    payload.update({"format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__})
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        cause = _os_error(err)
        if cause is not None and cause is not err:
            raise OSError(cause.errno, cause.strerror, str(path)) from err
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def _os_error(err: BaseException | None) -> OSError | None:
    """The first ``OSError`` with an errno in ``err``'s chain of causes and contexts."""
    seen = 0
    while err is not None and seen < 8:
        if isinstance(err, OSError) and err.errno is not None:
            return err
        err = err.__cause__ or err.__context__
        seen += 1
    return None


def remove_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporary files that killed :func:`save_checkpoint` calls left in ``folder``; returns them.

    Call it only where no other process can be writing a checkpoint into ``folder`` (the trainer holds the run
    directory's lock when it does)."""
    removed = []
    for tmp in Path(folder).glob(TEMPORARY_GLOB):
        if tmp.is_file():
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def load_checkpoint(path: str | Path, task: str | None = None, method: str | None = None) -> dict[str, Any]:
    """Load and check a checkpoint; raises :class:`CheckpointError` naming the file when it cannot be used."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as err:
        if "weights_only" not in str(err):
            raise CheckpointError(f"checkpoint {path} is unreadable (truncated or not a torchrl-dsc checkpoint: "
                                  f"{_first_line(err)})") from err
        # torch's message advises weights_only=False, which would run whatever the file holds: not for us.
        raise CheckpointError(f"checkpoint {path} holds pickled Python objects, which a torchrl-dsc checkpoint never "
                              "does (it holds tensors, numbers and strings only); it was refused unread, as a file "
                              "from elsewhere or a tampered one") from err
    except Exception as err:  # truncated or not a torch file: say which file, keep the cause
        raise CheckpointError(f"checkpoint {path} is unreadable (truncated or not a torchrl-dsc checkpoint: "
                              f"{_first_line(err)})") from err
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


def _first_line(err: BaseException) -> str:
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return lines[0] if lines else type(err).__name__


# ---------------------------------------------------------------------------------------------------- configs
def _flatten(node: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(node, Mapping):
        for key, value in node.items():
            yield from _flatten(value, f"{prefix}{key}.")
    else:
        yield prefix[:-1], node


def config_differences(stored: Mapping[str, Any], current: Mapping[str, Any],
                       defaults: Mapping[str, Any] | None = None) -> list[str]:
    """The keys outside :data:`RESUMABLE_KEYS` whose values differ between a checkpoint's config and the current one,
    each as ``"key=<stored> in the checkpoint, <current> now"``.

    Args:
        stored, current: resolved configs as nested dicts (``OmegaConf.to_container(cfg, resolve=True)``).
        defaults: the schema's defaults, used for keys a checkpoint written before they existed lacks.

    Examples:
        >>> config_differences({"seed": 0, "episodes": 10, "agent": {"tau": 0.01}},
        ...                    {"seed": 3, "episodes": 20, "agent": {"tau": 0.01}})
        ['seed=0 in the checkpoint, 3 now']
    """
    old, new = dict(_flatten(stored)), dict(_flatten(current))
    fallback = dict(_flatten(defaults)) if defaults is not None else {}
    out = []
    for key, value in new.items():
        if key in RESUMABLE_KEYS:
            continue
        before = old.get(key, fallback.get(key, value))
        if before != value:
            out.append(f"{key}={_show(before)} in the checkpoint, {_show(value)} now")
    return out


def refuse_other_config(path: Path, stored: Mapping[str, Any] | None, cfg: Any, schema: type) -> None:
    """Raise :class:`CheckpointError` if the checkpoint at ``path``, whose config was ``stored``, was written with
    another configuration than ``cfg`` (an OmegaConf config of the dataclass ``schema``) outside
    :data:`RESUMABLE_KEYS`, naming each differing key. A checkpoint without a stored config is not compared."""
    from omegaconf import OmegaConf

    if stored is None:
        return
    current = cast(dict, OmegaConf.to_container(cfg, resolve=True))
    defaults = cast(dict, OmegaConf.to_container(OmegaConf.structured(schema)))
    differences = config_differences(stored, current, defaults)
    if differences:
        free = ", ".join(sorted(RESUMABLE_KEYS - {"resume", "overwrite"}))
        raise CheckpointError(
            f"checkpoint {path} was written with another configuration: {'; '.join(differences)}; resume with "
            f"the checkpoint's values, or train the new configuration in another run directory (on resume only "
            f"these keys may change: {free})")


def _show(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def describe_load_error(path: Path, err: Exception, stored: Mapping[str, Any] | None) -> str:
    """One line for an agent state that does not load into the agent built from the current config."""
    text = _first_line(err) if not isinstance(err, CheckpointError) else str(err)
    if "size mismatch" in str(err) or "shape" in str(err):
        sizes = ""
        if stored is not None:
            agent = stored.get("agent", {}).get("hidden_sizes")
            policy = stored.get("policy_over_options", {}).get("hidden_sizes")
            sizes = (f" (its config says agent.hidden_sizes={agent} and policy_over_options.hidden_sizes={policy}, "
                     "which do not match its tensors)")
        return (f"checkpoint {path} does not fit this configuration: its networks have other shapes; "
                f"agent.hidden_sizes and policy_over_options.hidden_sizes must be the checkpoint's, and the task's "
                f"observation and action sizes too{sizes}")
    return f"checkpoint {path} does not fit this configuration: {text}"


def phase_names(payload: dict[str, Any]) -> list[str]:
    """The phases of the options stored in a checkpoint (for inspection)."""
    return [OptionPhase(o["phase"]).name for o in payload["agent"]["options"]]
