"""The training loop: collect -> store -> chain -> learn -> evaluate -> log / checkpoint.

One :class:`Trainer` runs DSC (or, with ``options.enabled=false``, the flat DDPG / TD3 baseline) on one task. It
reads top to bottom: :meth:`Trainer.train` is the loop, each step a call into a module.

The task comes from one factory, :func:`torchrl_dsc.tasks.make_task_envs`: one of the paper's five tasks, or a
user's own TorchRL or gymnasium env (``task.env``). The trainer reads only what that factory returns (the two envs
and the :class:`~torchrl_dsc.envs.TaskInfo`), so both run through the same loop, metrics, evaluation, checkpoints,
events and plots. Where the env cannot be given a start state (a user's env:
``TaskInfo.selectable_starts`` False) the test rollouts start from its own reset (``eval_rollouts`` of them),
and ``eval_trajectories.pt`` marks them ``start_index = -1``. The env is named in the config (``task.env``, any
importable ``_target_``), not passed in as an object: the checkpoint's config then describes it, so a resume on
another env is refused like any other change of configuration.

What a run directory guarantees:

- *Nothing mixed.* A directory that holds a run (:func:`~torchrl_dsc.run_dir.run_record`) is refused unless
  ``resume`` continues it or ``overwrite=true`` empties it first. A resume compares the checkpoint's whole config
  with the current one and refuses any difference outside
  :data:`~torchrl_dsc.checkpoint.RESUMABLE_KEYS`, naming each key.
- *Exact resume.* A checkpoint written at an episode end (every ``checkpoint_interval`` episodes, at the first
  episode end ``checkpoint_minutes`` after the last checkpoint, and at the end) holds everything the rest of the run
  depends on, RNGs included: the run resumed from it writes the metrics the uninterrupted run writes, time columns
  aside (``tests/test_resume.py``). The env's random state is stored as it was before the reset that began the next
  episode, and the resumed collector's reset draws that episode's start again. A user's env is resumed exactly
  where it exposes its numpy generator (gymnasium's ``np_random``; see
  :func:`~torchrl_dsc.checkpoint.env_random_source`); the checkpoint's ``env_rng`` says whether it did.
- *Clean stops.* SIGTERM or SIGINT (Ctrl-C) makes the loop write a checkpoint at its next step and raise
  :class:`TrainingInterrupted` (the recipes then exit with 128 + the signal's number: 143, 130); a second signal stops
  at once. Such a checkpoint may fall inside an episode: resumed, that episode starts again from its start state,
  with what was learned from its steps kept (its steps count in ``steps``); so that resume is not bit-exact.
"""

from __future__ import annotations

import csv
import json
import logging
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_dsc.agent import DSCAgent, NonFiniteError
from torchrl_dsc.checkpoint import (
    CheckpointError,
    agent_state,
    describe_load_error,
    env_rng_note,
    env_rng_state,
    load_agent_state,
    load_checkpoint,
    refuse_other_config,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_dsc.collectors.option_collector import OptionCollector
from torchrl_dsc.config import ConfigError, DSCConfig, validate
from torchrl_dsc.evaluation import evaluate
from torchrl_dsc.progress import TrainingProgress, describe_start
from torchrl_dsc.run_dir import (
    RunDirectoryInUse,
    RunDirectoryLocked,
    checkpoint_to_resume,
    lock_run_dir,
    prepare_metrics_file,
    remove_stale_temporaries,
    truncate_csv_logger,
)
from torchrl_dsc.stopping import StopRequests, TrainingInterrupted
from torchrl_dsc.tasks import is_custom, make_task_envs, validate_goal_for

__all__ = [
    "METRICS", "BaseTrainer", "RunDirectoryInUse", "RunDirectoryLocked", "Trainer", "TrainingInterrupted",
    "validate_run",
]

log = logging.getLogger(__name__)

#: The columns of ``metrics.csv``, one row per training episode; every recipe writes the same names. ``loss/*`` and
#: ``q/global_mean`` are means over the episode's updates (NaN before the first); ``q/global_mean`` is the global
#: option's mean Q(s, mu(s)) over its training batches (minus its actor loss); ``q/*_start`` are the values of the
#: task's start states at the episode's end: Q(s0, mu(s0)) of the global option, and the policy over options'
#: largest Q(s0, o) over admissible options (NaN for a flat agent). ``time/steps_per_s`` is the episode's training
#: speed (its evaluation and checkpoint excluded).
METRICS = (
    "episode",
    "steps",
    "train/return",
    "train/success",
    "train/length",
    "eval/return",
    "eval/success",
    "eval/stalled_steps",
    "options/count",
    "options/pending",
    "policy_over_options/epsilon",
    "loss/global_critic",
    "loss/policy_over_options",
    "q/global_mean",
    "q/global_start",
    "q/policy_over_options_start",
    "time/steps_per_s",
    "time/wall",
)


def validate_run(cfg: Any) -> None:
    """The checks across keys that :func:`~torchrl_dsc.config.validate` leaves out; raises
    :class:`~torchrl_dsc.config.ConfigError` naming the key."""
    for group in ("agent", "policy_over_options"):
        g = cfg[group]
        if g.batch_size > g.buffer_size:
            raise ConfigError(f"{group}.batch_size", g.batch_size,
                              f"at most {group}.buffer_size ({g.buffer_size}): a batch is drawn only once the buffer "
                              "holds that many transitions, so the agent would never learn")


class BaseTrainer:
    """What every trainer of this package does the same way with its run directory (DSC and the flat baselines,
    HAC, PPOC): one seed of one method on one task, and the files of :class:`Trainer`'s run directory.

    A subclass sets :attr:`schema` (its config dataclass) and implements :meth:`_configure` (the config, coerced and
    validated), :meth:`_build` (its envs as ``env`` and ``eval_env``, its agent; :meth:`_open_run` first,
    :meth:`_resume` once the agent exists, :meth:`_open_outputs` last), :meth:`_load_agent`, :meth:`state` (which
    extends :meth:`_run_state` with the agent) and :meth:`plot`; its loop calls :meth:`_record_eval`,
    :meth:`_append_metrics`, :meth:`_checkpoint_due`, :meth:`save`, :meth:`_stop` and :meth:`_write_summary`.

    Guarantees, whatever the subclass: the directory is locked while the trainer lives
    (:class:`~torchrl_dsc.run_dir.RunDirectoryLocked` for a second process); a directory that holds a run is refused
    (:class:`~torchrl_dsc.run_dir.RunDirectoryInUse`) unless ``resume`` continues it or ``overwrite=true`` empties it;
    a resume refuses a checkpoint of another task, method or configuration, naming each key
    (:func:`~torchrl_dsc.checkpoint.refuse_other_config`); a resumed run drops the metrics rows and logger scalars
    past its checkpoint; ``metrics.csv`` has the columns :data:`METRICS` and ``summary.json`` the same keys for
    every method.

    Examples:
        >>> from torchrl_dsc.baselines import HACTrainer
        >>> from torchrl_dsc.baselines.ppoc import PPOCTrainer
        >>> all(issubclass(t, BaseTrainer) for t in (Trainer, HACTrainer, PPOCTrainer))
        True
    """

    #: The config dataclass a resumed checkpoint's config is compared against.
    schema: type = object
    #: The training and the test env (:meth:`_build` sets them; checkpoints hold their random states).
    env: Any
    eval_env: Any

    def __init__(self, cfg: Any, run_dir: str | Path) -> None:
        self.cfg = self._configure(cfg)
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._lock = lock_run_dir(self.run_dir)
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _configure(self, cfg: Any) -> Any:
        raise NotImplementedError

    def _build(self) -> None:
        raise NotImplementedError

    def _load_agent(self, state: Any) -> None:
        """Load a checkpoint's ``agent`` entry; raises KeyError, RuntimeError or ValueError where it does not fit."""
        raise NotImplementedError

    def _describe_load_error(self, path: Path, err: Exception, payload: dict[str, Any]) -> str:
        return f"checkpoint {path} does not fit this configuration: {err}"

    def state(self) -> dict[str, Any]:
        """The checkpoint payload, taken between steps: plain tensors, numbers and strings (``weights_only``)."""
        raise NotImplementedError

    def plot(self) -> None:
        raise NotImplementedError

    @property
    def skills(self) -> int:
        """The skills (options) the run has learned: ``options`` in the summary (0 for a method without them)."""
        return 0

    def close(self) -> None:
        """Release the run directory (another trainer may then resume it)."""
        if not self._lock.closed:
            self._lock.close()

    # ------------------------------------------------------------------ opening
    def _open_run(self) -> None:
        """Clear a killed process's temporaries, set threads and seeds, and start the run's counters at zero."""
        cfg = self.cfg
        remove_stale_temporaries(self.run_dir)
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        seed_everything(cfg.seed)
        self.episode = 0
        self.episode_steps = 0  # steps of the current episode (the progress bar reads it)
        self.total_steps = 0
        self.wall_offset = 0.0
        self.best_eval_success = 0.0
        self.first_success_episode: int | None = None
        self.eval_history: list[float] = []
        self.last_eval_success: float | None = None
        self.goal_hits = 0
        self.key_pickups = 0
        self.checkpoint_path = self.run_dir / "checkpoint.pt"
        self.metrics_path = self.run_dir / "metrics.csv"
        self._session_start = self._last_save = time.perf_counter()
        self._saved_at_step: int | None = None

    def _resume(self) -> dict[str, Any] | None:
        """Load the checkpoint that ``resume`` names into the agent and the counters, or None for a fresh start (the
        directory emptied first if ``overwrite`` says so): :func:`~torchrl_dsc.run_dir.checkpoint_to_resume`."""
        cfg = self.cfg
        path = checkpoint_to_resume(self.run_dir, cfg.resume, cfg.overwrite)
        if path is None:
            return None
        payload = load_checkpoint(path, task=cfg.task.name, method=cfg.method)
        refuse_other_config(path, payload.get("config"), cfg, self.schema)
        try:
            self._load_agent(payload["agent"])
        except (KeyError, RuntimeError, ValueError) as err:
            raise CheckpointError(self._describe_load_error(path, err, payload)) from err
        self.episode = int(payload["episode"])
        self.total_steps = int(payload["total_steps"])
        self.wall_offset = float(payload["wall"])
        self.best_eval_success = float(payload["best_eval_success"])
        first = int(payload["first_success_episode"])
        self.first_success_episode = None if first < 0 else first
        self.eval_history = list(payload["eval_history"])
        self.last_eval_success = self.eval_history[-1] if self.eval_history else None
        self.goal_hits = int(payload.get("goal_hits", 0))
        self.key_pickups = int(payload.get("key_pickups", 0))
        set_rng_state(payload["rng"], [self.env, self.eval_env])
        log.info("resumed from %s at episode %d", path, self.episode)
        return payload

    def _open_outputs(self) -> None:
        """The metrics table kept up to the resumed episode, the logger's CSV files likewise, and the logger."""
        prepare_metrics_file(self.metrics_path, METRICS, self.episode)
        if self.cfg.logger.backend == "csv":
            truncate_csv_logger(self.run_dir / "logs", self.episode)
        self.logger = make_logger(self.cfg, self.run_dir)

    # ------------------------------------------------------------------ per episode
    def _record_eval(self, results: list[Any]) -> tuple[float, float, float]:
        """Note one evaluation (best, last, episodes-to-0.8 over ``success_window``), write its rollouts to
        ``eval_trajectories.pt`` (:meth:`_trajectory`), and return their mean return, success and stalled steps.

        ``results``: the test rollouts, each with ``start_index``, ``episode_return``, ``success``, ``observations``
        and ``stalled_steps`` (as :class:`~torchrl_dsc.evaluation.EvalResult`)."""
        window = self.cfg.success_window
        success = float(np.mean([r.success for r in results]))
        self.eval_history.append(success)
        self.last_eval_success = success
        self.best_eval_success = max(self.best_eval_success, success)
        recent = self.eval_history[-window:]
        if self.first_success_episode is None and len(recent) == window and float(np.mean(recent)) >= 0.8:
            self.first_success_episode = self.episode
        torch.save([self._trajectory(r) for r in results], self.run_dir / "eval_trajectories.pt")
        return (float(np.mean([r.episode_return for r in results])), success,
                float(np.mean([r.stalled_steps for r in results])))

    def _trajectory(self, result: Any) -> dict[str, Any]:
        """One test rollout as ``eval_trajectories.pt`` holds it (the keys :mod:`torchrl_dsc.plotting` reads)."""
        return {"start_index": result.start_index, "return": result.episode_return, "success": result.success,
                "observations": torch.from_numpy(result.observations), "options": torch.from_numpy(result.options)}

    def _append_metrics(self, row: dict[str, Any], scalars: dict[str, float] | None = None) -> None:
        """Append ``row`` to ``metrics.csv`` (a column it lacks is NaN) and log its finite values, with
        ``scalars``, at the row's episode."""
        with open(self.metrics_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=METRICS, restval=float("nan")).writerow(row)
            f.flush()
        if self.logger is not None:
            for k, v in {**{k: v for k, v in row.items() if k != "episode"}, **(scalars or {})}.items():
                if np.isfinite(v):
                    self.logger.log_scalar(k, float(v), step=row["episode"])

    def _checkpoint_due(self, ended_at: float) -> bool:
        """Whether the episode that just ended is a checkpoint's: every ``checkpoint_interval`` episodes, or the
        first one ``checkpoint_minutes`` after the last checkpoint."""
        cfg = self.cfg
        by_count = cfg.checkpoint_interval and self.episode % cfg.checkpoint_interval == 0
        by_time = cfg.checkpoint_minutes and ended_at - self._last_save >= 60.0 * cfg.checkpoint_minutes
        return bool(by_count or by_time)

    def _wall(self) -> float:
        return self.wall_offset + (time.perf_counter() - self._session_start)

    # ------------------------------------------------------------------ checkpoints
    def _run_state(self) -> dict[str, Any]:
        """The counters every checkpoint holds; :meth:`state` adds the agent."""
        return {
            "task": self.cfg.task.name,
            "method": self.cfg.method,
            "config": OmegaConf.to_container(self.cfg, resolve=True),
            "episode": self.episode,
            "episode_steps": self.episode_steps,
            "total_steps": self.total_steps,
            "wall": self._wall(),
            "best_eval_success": self.best_eval_success,
            "first_success_episode": -1 if self.first_success_episode is None else self.first_success_episode,
            "eval_history": list(self.eval_history),
            "goal_hits": self.goal_hits,
            "key_pickups": self.key_pickups,
            "rng": rng_state([self.env, self.eval_env]),
        }

    def save(self, path: str | Path | None = None) -> Path:
        """Write :meth:`state` atomically to ``path`` (default ``run_dir/checkpoint.pt``); returns the path."""
        path = save_checkpoint(path or self.checkpoint_path, self.state())
        self._last_save = time.perf_counter()
        self._saved_at_step = self.total_steps
        return path

    def _stop(self, signum: int) -> None:
        """A stop request: checkpoint (unless this step's is written), release the directory, raise
        :class:`TrainingInterrupted`."""
        path = self.checkpoint_path if self._saved_at_step == self.total_steps else self.save()
        self.close()
        raise TrainingInterrupted(signum, path, self.episode, self.episode_steps)

    # ------------------------------------------------------------------ the end
    def _finish(self) -> dict[str, Any]:
        """The end of a loop: the last checkpoint (unless this step's is written), the summary, the directory
        released; returns the summary."""
        if self._saved_at_step != self.total_steps:
            self.save()
        summary = self._write_summary()
        self.close()
        return summary

    def _write_summary(self) -> dict[str, Any]:
        """``summary.json`` (the same keys for every method; ``options`` is :attr:`skills`) and, with ``plots``, the
        run's figures; returns the summary."""
        last = self.eval_history[-20:]
        summary = {
            "task": self.cfg.task.name,
            "method": self.cfg.method,
            "seed": self.cfg.seed,
            "episodes": self.episode,
            "steps": self.total_steps,
            "final_eval_success": float(np.mean(last)) if last else None,
            "best_eval_success": self.best_eval_success,
            "episodes_to_0.8_eval_success": self.first_success_episode,
            "success_window": self.cfg.success_window,
            "options": self.skills,
            "wall_time_s": self._wall(),
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        if self.cfg.plots:
            self.plot()
        return summary


class Trainer(BaseTrainer):
    """Runs one seed of DSC or of a flat baseline on one task and writes everything into ``run_dir``.

    ``run_dir`` receives ``metrics.csv`` (one row per episode, :data:`METRICS`), the TorchRL logger's files,
    ``checkpoint.pt`` (atomic; every ``checkpoint_interval`` episodes, ``checkpoint_minutes`` after the last one, on
    SIGTERM / SIGINT and at the end), ``eval_trajectories.pt`` (the last test rollouts), ``events.json`` (skills
    created, joined, done) and ``summary.json`` at the end. See the module docstring for what a run directory
    guarantees (refusals, exact resume, clean stops).
    """

    schema = DSCConfig

    def _configure(self, cfg: Any) -> Any:
        if not OmegaConf.is_config(cfg):
            cfg = OmegaConf.structured(cfg)
        validate(cfg)
        validate_run(cfg)
        return cfg

    def _build(self) -> None:
        cfg, t = self.cfg, self.cfg.task
        self._open_run()
        envs = make_task_envs(t, cfg.seed)
        self.env, self.eval_env, self.info = envs.env, envs.eval_env, envs.info
        validate_goal_for(cfg, self.info)
        self._observation_key = str(t.observation_key)
        if is_custom(t):
            self._describe_custom_task()
        names = self.info.observation_names
        self._key_index = names.index("has_key") if "has_key" in names else None
        self.agent = DSCAgent(cfg, self.info)
        payload = self._resume()
        # The env's random state before the collector's reset: a checkpoint stores it (see the module docstring).
        self._rng_before_reset = env_rng_state(self.env)
        reset_td = None
        if self.episode < t.uniform_start_episodes:
            reset_td = TensorDict({"uniform_start": torch.tensor(True)}, [])
        self.collector = OptionCollector(
            self.env, self.agent.option_set, self._acting_policy, frames_per_batch=1, gamma=cfg.agent.gamma,
            noise=self.agent.noise, observation_key=self._observation_key, reset_td=reset_td,
        )
        self._rng_in_episode = env_rng_state(self.env)
        if t.uniform_start_episodes:  # the reset that ends the coming episode starts episode + 2
            self.collector.set_reset_options(uniform_start=self.episode + 1 < t.uniform_start_episodes)
        self._episode_start_obs = self.collector.current_observation.clone()
        if payload is not None:
            self._continue_collector(payload)
        self._open_outputs()
        self._starts = torch.as_tensor(self.info.start_observations, dtype=torch.float32, device=self.agent.device)
        self._means = _Means()
        self._ep_return = 0.0
        self._episode_start = time.perf_counter()
        self._progress: TrainingProgress | None = None

    def _describe_custom_task(self) -> None:
        info, rng = self.info, env_rng_note([self.env, self.eval_env])
        base = getattr(self.env, "base_env", self.env)  # (prepare_env's transforms wrap it)
        log.info("task %s: your env %s; test rollouts start from its own reset (a start state cannot be chosen); "
                 "chaining stops once %d start state(s) are covered", info.name, type(base).__name__, info.n_starts)
        if rng != "saved":
            log.warning("checkpoints: the env's random state is %s", rng)

    @property
    def _acting_policy(self):
        """The policy over options, or None for a flat agent (the global option acts: nothing to choose)."""
        return self.agent.policy if self.agent.hierarchical else None

    @property
    def skills(self) -> int:
        """Options that joined the skill tree (the global option aside)."""
        return len(self.agent.option_set) - 1

    def key_in_hand(self) -> bool | None:
        """Whether the agent holds the key now (None for a task without a key)."""
        if self._key_index is None:
            return None
        return bool(self.collector.current_observation[0, self._key_index] > 0.5)

    # ------------------------------------------------------------------ the loop
    def train(self, handle_signals: bool = True) -> dict[str, Any]:
        """Train to ``cfg.episodes`` episodes; returns the summary. ``handle_signals``: SIGTERM and SIGINT stop the
        loop at its next step with a checkpoint (:class:`TrainingInterrupted`) while it runs in the main thread."""
        cfg = self.cfg
        log.info("%s:%s %s", cfg.method, cfg.task.name, describe_start(cfg, self.episode))
        self._session_start = self._episode_start = self._last_save = time.perf_counter()
        progress = self._progress = TrainingProgress(cfg, self)
        means = self._means
        with StopRequests(handle_signals) as stop:
            try:
                while self.episode < cfg.episodes:
                    batch = self.collector.rollout_batch()                      # 1. act with options
                    self.agent.store(batch)                                      # 2. replay, both levels
                    ended = self._chain_or_episode_ends(batch)                   # 3. grow the skill tree
                    losses = self.agent.learn(batch)                             # 4. learn every step
                    if losses:
                        means.add(losses)
                    nxt = batch.get("primitive").get("next")
                    self._ep_return += float(nxt.get("reward").sum())
                    self.episode_steps += 1
                    self.total_steps += 1
                    if ended:                                                    # 5. evaluate, log, save
                        self._end_episode(nxt)
                    if stop.signum is not None:                                  # 6. SIGTERM / SIGINT: save, stop
                        self._stop(stop.signum)
                    progress.tick()
            except NonFiniteError as err:
                if err.state_is_good:
                    path = self.save(self.run_dir / "checkpoint_last_good.pt")
                    raise NonFiniteError(f"{err}; the last good state is saved in {path}", True) from err
                if self.checkpoint_path.exists():
                    raise NonFiniteError(f"{err}; the last good state is the checkpoint {self.checkpoint_path} (the "
                                         "update that produced it already changed the networks)", False) from err
                raise
            finally:
                progress.close()
            return self._finish()

    def _chain_or_episode_ends(self, batch) -> bool:
        chainer = self.agent.chainer
        if chainer is not None:
            seen = len(chainer.events)
            ended = chainer.observe(batch)
            if len(chainer.events) != seen:  # a classifier was fitted or an option joined: masks are stale
                self.collector.invalidate_masks()
            return bool(ended)
        return bool(batch.get("primitive").get(("next", "done")).any())

    # ------------------------------------------------------------------ per episode
    def _end_episode(self, nxt) -> dict:
        cfg = self.cfg
        ended_at = time.perf_counter()
        length = self.episode_steps
        success = bool(nxt.get("terminated").any())
        self.goal_hits += int(success)
        if self._key_index is not None:
            self.key_pickups += int(bool((nxt.get(self._observation_key)[..., self._key_index] > 0.5).any()))
        self.episode += 1
        # The env drew the next episode's start from this state (the collector reset it in the step just taken).
        self._rng_before_reset = self._rng_in_episode
        if cfg.task.uniform_start_episodes:
            self.collector.set_reset_options(uniform_start=self.episode + 1 < cfg.task.uniform_start_episodes)
        eval_return, eval_success, eval_stalled = float("nan"), float("nan"), float("nan")
        if cfg.eval_interval and self.episode % cfg.eval_interval == 0:
            eval_return, eval_success, eval_stalled = self._evaluate()
        row = {
            "episode": self.episode,
            "steps": self.total_steps,
            "train/return": self._ep_return,
            "train/success": float(success),
            "train/length": length,
            "eval/return": eval_return,
            "eval/success": eval_success,
            "eval/stalled_steps": eval_stalled,
            "options/count": self.skills,
            "options/pending": len(self.agent.option_set.pending),
            "policy_over_options/epsilon": self.agent.policy.epsilon,
            **self._value_statistics(),
            "time/steps_per_s": length / max(ended_at - self._episode_start, 1e-9),
            "time/wall": self._wall(),
        }
        self._append_metrics(row)
        if self.agent.chainer is not None:
            (self.run_dir / "events.json").write_text(json.dumps(self.agent.chainer.events, indent=1))
        self._ep_return, self.episode_steps = 0.0, 0
        self._means.clear()
        self._episode_start_obs = self.collector.current_observation.clone()
        if self._checkpoint_due(ended_at):
            self.save()
        if cfg.plots and cfg.plot_interval and self.episode % cfg.plot_interval == 0:
            self.plot()
        self._rng_in_episode = env_rng_state(self.env)
        now = time.perf_counter()
        if self._progress is not None:
            self._progress.episode_ended(length, now - ended_at)
        self._episode_start = now
        return row

    def _evaluate(self) -> tuple[float, float, float]:
        """Test rollouts: mean return, mean success and mean steps in a dead-lock (torchrl_dsc.evaluation)."""
        cfg = self.cfg
        n_starts = self.info.n_starts if self.info.selectable_starts else None  # None: the env's own reset
        results = evaluate(self.eval_env, self.agent.option_set, self._acting_policy, n_starts,
                           cfg.eval_rollouts, gamma=cfg.agent.gamma, stall_steps=cfg.eval_stall_steps,
                           no_repeat=cfg.eval_no_repeat, max_episode_steps=cfg.task.max_episode_steps)
        return self._record_eval(results)

    @torch.no_grad()
    def _value_statistics(self) -> dict[str, float]:
        """The episode's mean losses and Q-values (see :data:`METRICS`)."""
        means = self._means
        g = self.agent.option_set.global_option
        td = TensorDict({g.observation_key: self._starts}, [len(self._starts)], device=self.agent.device)
        assert g.actor is not None and g.critic is not None  # (the global option always has both)
        g.critic(g.actor(td))
        stats = {
            "loss/global_critic": means.mean("global/loss_value"),
            "loss/policy_over_options": means.mean("policy_over_options/loss"),
            "q/global_mean": -means.mean("global/loss_actor"),
            "q/global_start": float(td.get("state_action_value").mean()),
            "q/policy_over_options_start": float("nan"),
        }
        if self.agent.hierarchical:
            q = self.agent.policy.q_values(self._starts)
            admissible = self.agent.option_set.admissible(self._starts)[..., : q.shape[-1]]
            stats["q/policy_over_options_start"] = float(q.masked_fill(~admissible, -torch.inf).amax(-1).mean())
        return stats

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        state = self._run_state()
        state["rng"]["envs"][0] = self._rng_before_reset  # (a resumed collector's reset draws this episode's start)
        state.update(agent=agent_state(self.agent, self.cfg.save_replay_buffers),
                     collector=self.collector.state_dict(), episode_start_observation=self._episode_start_obs,
                     env_rng=env_rng_note([self.env, self.eval_env]))
        return state

    def _load_agent(self, state: Any) -> None:
        load_agent_state(self.agent, state)

    def _describe_load_error(self, path: Path, err: Exception, payload: dict[str, Any]) -> str:
        return describe_load_error(path, err, payload.get("config"))

    def _continue_collector(self, payload: dict[str, Any]) -> None:
        if "collector" in payload:
            self.collector.load_state_dict(payload["collector"])
        expected = payload.get("episode_start_observation")
        if expected is not None and not torch.equal(self._episode_start_obs, expected):
            log.warning("resume: episode %d starts from %s, not from %s as in the checkpointed run; the run goes on, "
                        "but differs from the uninterrupted one", self.episode + 1,
                        self._episode_start_obs[0].tolist(), expected[0].tolist())
        if int(payload.get("episode_steps", 0)):
            log.info("the checkpoint was written %d steps into episode %d (a stop request): that episode starts "
                     "again from its start state", int(payload["episode_steps"]), self.episode + 1)

    def plot(self) -> None:
        """Write the run's figures into ``run_dir/plots``: initiation sets, trajectories, learning curve and skills over
        time (a figure that fails is logged and skipped, so plotting never ends a run)."""
        from torchrl_dsc.plotting import plot_run

        plot_run(self.run_dir, agent=self.agent, info=self.info, svg=self.cfg.svg)


class _Means:
    """Running means of the per-step losses of one episode."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, values: dict[str, float]) -> None:
        sums, counts = self.sums, self.counts
        for key, value in values.items():
            sums[key] = sums.get(key, 0.0) + value
            counts[key] = counts.get(key, 0) + 1

    def mean(self, key: str) -> float:
        n = self.counts.get(key, 0)
        return self.sums[key] / n if n else float("nan")

    def clear(self) -> None:
        self.sums.clear()
        self.counts.clear()


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def make_logger(cfg, run_dir: Path):
    from torchrl.record.loggers import get_logger

    return get_logger(cfg.logger.backend, logger_name=str(run_dir / "logs"), experiment_name=cfg.method,
                      **({"project": cfg.logger.project} if cfg.logger.backend == "wandb" else {}))
