"""The HAC training loop: one seed on one task, written into a run directory exactly as the DSC trainer writes one.

``run_dir`` receives ``metrics.csv`` (one row per training episode, the columns of
:data:`torchrl_dsc.trainer.METRICS`; HAC learns no skills, so ``options/count`` and ``options/pending`` are 0 as
for the flat baselines, and ``policy_over_options/epsilon`` and the DSC trainer's ``loss/*`` and ``q/*`` columns
are NaN), the TorchRL logger's files under ``logs`` (plus each level's mean losses as ``hac/level<i>/loss_*``),
``checkpoint.pt`` (atomic, through :func:`torchrl_dsc.checkpoint.save_checkpoint`, every ``checkpoint_interval``
episodes, at the first episode end ``checkpoint_minutes`` after the last one, on SIGTERM / SIGINT and at the end;
``resume=auto`` continues from it, and a checkpoint of another configuration is refused, naming the keys; a
directory that holds a run is refused unless ``resume`` continues it or ``overwrite=true`` empties it: the
guarantees of :class:`torchrl_dsc.trainer.BaseTrainer`),
``eval_trajectories.pt`` (the last test rollouts, the DSC trainer's format with ``options`` all 0 and the top
level's ``subgoals``), ``summary.json`` (the DSC trainer's keys; ``options`` is 0) and, with ``plots``, the figures
of :func:`torchrl_dsc.plotting.plot_run`. So ``recipes/compare.py`` and ``benchmarks/record_run.py`` read a HAC
run like any other.

Test rollouts follow :mod:`torchrl_dsc.evaluation`: greedy, from every start state, with its dead-lock rule
(``eval_stall_steps``; ``eval/stalled_steps`` is their mean). A checkpoint is written only between episodes, so a
resumed run writes the metrics the uninterrupted run writes, time columns aside; a stop request (SIGTERM, SIGINT)
takes effect at the end of the episode in progress (its test rollouts included).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from torchrl_dsc.baselines.hac import HACAgent, HACEpisode
from torchrl_dsc.baselines.hac_config import HACRunConfig, validate_hac
from torchrl_dsc.progress import TrainingProgress, describe_start
from torchrl_dsc.stopping import StopRequests
from torchrl_dsc.tasks import make_task_envs
from torchrl_dsc.trainer import BaseTrainer

__all__ = ["HACTrainer", "train_hac"]

log = logging.getLogger(__name__)

_NAN = float("nan")


class HACTrainer(BaseTrainer):
    """Trains HAC for one seed on one task and writes everything into ``run_dir`` (see the module docstring).

    Args:
        cfg: a :class:`~torchrl_dsc.baselines.hac_config.HACRunConfig` (or an OmegaConf node of it); validated here.
        run_dir: the run directory (created; locked while the trainer lives).

    Examples:
        >>> import tempfile, torch
        >>> from torchrl_dsc.baselines import HACConfig, HACRunConfig, HACTrainer
        >>> from torchrl_dsc.config import TaskConfig
        >>> task = TaskConfig(name="point_maze", layout="######|#S..G#|#....#|######", cell_size=1.0,
        ...                   max_episode_steps=10)
        >>> cfg = HACRunConfig(task=task, hac=HACConfig(subgoal_horizon=3, batch_size=16, learning_starts=8,
        ...                    updates_per_episode=2), episodes=2, progress=False, plots=False)
        >>> with tempfile.TemporaryDirectory() as d:
        ...     summary = HACTrainer(cfg, d).train()
        >>> summary["method"], summary["episodes"], summary["options"]
        ('hac', 2, 0)
    """

    schema = HACRunConfig

    def _configure(self, cfg: Any) -> Any:
        if not OmegaConf.is_config(cfg):
            cfg = OmegaConf.structured(cfg)
        if OmegaConf.get_type(cfg) is not HACRunConfig:  # a plain DictConfig (e.g. from a yaml): apply the schema
            cfg = OmegaConf.merge(OmegaConf.structured(HACRunConfig), cfg)
        validate_hac(cfg)
        return cfg

    def _build(self) -> None:
        cfg = self.cfg
        self._open_run()
        envs = make_task_envs(cfg.task, cfg.seed)
        self.env, self.eval_env, self.info = envs.env, envs.eval_env, envs.info
        names = self.info.observation_names
        self._key_index = names.index("has_key") if "has_key" in names else None
        self.agent = HACAgent.for_env(cfg.hac, self.env, device=cfg.device)
        self._resume()
        self._open_outputs()
        self._last_obs: torch.Tensor | None = None
        self._key_seen = False
        self._progress: TrainingProgress | None = None

    # ------------------------------------------------------------------ the loop
    def train(self, handle_signals: bool = True) -> dict[str, Any]:
        """Train to ``cfg.episodes`` episodes; returns the summary. ``handle_signals``: SIGTERM and SIGINT stop the
        loop at the end of the episode in progress, with a checkpoint (:class:`TrainingInterrupted`)."""
        cfg = self.cfg
        log.info("%s:%s %s", cfg.method, cfg.task.name, describe_start(cfg, self.episode))
        self._session_start = self._last_save = time.perf_counter()
        progress = self._progress = TrainingProgress(cfg, self)
        with StopRequests(handle_signals) as stop:
            try:
                while self.episode < cfg.episodes:
                    began, steps_before = time.perf_counter(), self.total_steps
                    self._key_seen = False
                    uniform = self.episode < cfg.task.uniform_start_episodes
                    episode = self.agent.run_episode(self.env, explore=True, uniform_start=uniform,
                                                     on_step=self._on_step)              # 1. act, store
                    losses = self.agent.learn()                                          # 2. learn
                    self.total_steps = steps_before + episode.steps
                    rate = episode.steps / max(time.perf_counter() - began, 1e-9)
                    self._end_episode(episode, losses, rate)                             # 3. test, log, save
                    if stop.signum is not None:                                          # 4. SIGTERM / SIGINT
                        self._stop(stop.signum)
            finally:
                progress.close()
            return self._finish()

    def key_in_hand(self) -> bool | None:
        """Whether the agent holds the key now (None for a task without a key)."""
        if self._key_index is None:
            return None
        return bool(self._last_obs is not None and self._last_obs[..., self._key_index] > 0.5)

    def _on_step(self, steps: int, observation: torch.Tensor) -> None:
        self.episode_steps, self._last_obs = steps, observation
        self.total_steps += 1
        if self._key_index is not None and observation[..., self._key_index] > 0.5:
            self._key_seen = True
        if self._progress is not None:
            self._progress.tick()

    def evaluate(self) -> list[HACEpisode]:
        """Greedy test rollouts, ``eval_rollouts`` from every start state (exploration off, nothing stored; the
        dead-lock rule of :mod:`torchrl_dsc.evaluation` with ``eval_stall_steps``)."""
        return [self.agent.run_episode(self.eval_env, explore=False, start_index=i, record=True,
                                       stall_steps=self.cfg.eval_stall_steps)
                for i in range(self.info.n_starts) for _ in range(self.cfg.eval_rollouts)]

    def _end_episode(self, episode: HACEpisode, losses: dict[str, float], rate: float) -> dict:
        cfg = self.cfg
        ended_at = time.perf_counter()
        self.episode += 1
        self.goal_hits += int(episode.success)
        self.key_pickups += int(self._key_seen)
        self.episode_steps, self._last_obs = 0, None
        eval_return, eval_success, eval_stalled = _NAN, _NAN, _NAN
        if cfg.eval_interval and self.episode % cfg.eval_interval == 0:
            eval_return, eval_success, eval_stalled = self._record_eval(self.evaluate())
        row = {
            "episode": self.episode,
            "steps": self.total_steps,
            "train/return": episode.episode_return,
            "train/success": float(episode.success),
            "train/length": episode.steps,
            "eval/return": eval_return,
            "eval/success": eval_success,
            "eval/stalled_steps": eval_stalled,
            "options/count": 0,
            "options/pending": 0,
            "policy_over_options/epsilon": _NAN,
            "time/steps_per_s": rate,
            "time/wall": self._wall(),
        }
        self._append_metrics(row, {f"hac/{k}": v for k, v in losses.items()})
        if self._checkpoint_due(ended_at):
            self.save()
        if self._progress is not None:
            self._progress.episode_ended(episode.steps, time.perf_counter() - ended_at)
        return row

    def _trajectory(self, result: HACEpisode) -> dict[str, Any]:
        """The DSC trainer's entry (``options`` all 0) with the top level's ``subgoals``."""
        return {**super()._trajectory(result), "subgoals": torch.from_numpy(result.subgoals)}

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        """The checkpoint payload, taken between episodes: plain tensors, numbers and strings (``weights_only``)."""
        return {**self._run_state(), "agent": self.agent.state_dict(self.cfg.save_replay_buffers)}

    def _load_agent(self, state: Any) -> None:
        self.agent.load_state_dict(state)

    def plot(self) -> None:
        """The run's figures into ``run_dir/plots`` (:func:`torchrl_dsc.plotting.plot_run`: the learning curve and
        the test trajectories; a figure that fails is logged and skipped)."""
        from torchrl_dsc.plotting import plot_run

        plot_run(self.run_dir, info=self.info, svg=self.cfg.svg)


def train_hac(cfg: Any, run_dir: str | Path) -> dict[str, Any]:
    """Train one seed of HAC (``cfg``: a :class:`~torchrl_dsc.baselines.hac_config.HACRunConfig`) into ``run_dir``;
    returns the summary written to ``summary.json``."""
    return HACTrainer(cfg, run_dir).train()
