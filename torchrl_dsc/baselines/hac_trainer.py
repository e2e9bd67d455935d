"""The HAC training loop: one seed on one task, written into a run directory exactly as the DSC trainer writes one.

``run_dir`` receives ``metrics.csv`` (one row per training episode, the columns of
:data:`torchrl_dsc.trainer.METRICS`; ``options/*`` and ``policy_over_options/epsilon`` are NaN: HAC has neither),
the TorchRL logger's files under ``logs`` (plus each level's mean losses as ``hac/level<i>/loss_*``),
``checkpoint.pt`` (atomic, through :func:`torchrl_dsc.checkpoint.save_checkpoint`, every ``checkpoint_interval``
episodes and at the end; ``resume=auto`` continues from it), ``eval_trajectories.pt`` (the last test rollouts, the
DSC trainer's format with ``options`` all 0 and the top level's ``subgoals``), ``summary.json`` (the DSC trainer's
keys; ``options`` is null) and, with ``plots``, ``plots/trajectories.png`` and ``plots/learning_curve.png``. So
``recipes/compare.py`` reads a HAC run like any other.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from torchrl_dsc import envs as dsc_envs
from torchrl_dsc.baselines.hac import HACAgent, HACEpisode
from torchrl_dsc.baselines.hac_config import HACRunConfig, validate_hac
from torchrl_dsc.checkpoint import CheckpointError, load_checkpoint, rng_state, save_checkpoint, set_rng_state
from torchrl_dsc.trainer import (
    METRICS,
    _lock_run_dir,
    _make_logger,
    _progress,
    _seed_everything,
    _truncate_csv_logger,
)

__all__ = ["HACTrainer", "train_hac"]

log = logging.getLogger(__name__)

_NAN = float("nan")


class HACTrainer:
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
        ('hac', 2, None)
    """

    def __init__(self, cfg: Any, run_dir: str | Path) -> None:
        if not OmegaConf.is_config(cfg):
            cfg = OmegaConf.structured(cfg)
        if OmegaConf.get_type(cfg) is not HACRunConfig:  # a plain DictConfig (e.g. from a yaml): apply the schema
            cfg = OmegaConf.merge(OmegaConf.structured(HACRunConfig), cfg)
        validate_hac(cfg)
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._lock = _lock_run_dir(self.run_dir)
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        _seed_everything(cfg.seed)
        t = cfg.task
        env_kwargs = {"dense_reward": t.dense_reward, "max_episode_steps": t.max_episode_steps}
        if t.layout is not None:
            env_kwargs.update(layout=t.layout.replace("|", "\n"), cell_size=t.cell_size)
        self.env = dsc_envs.make_env(t.name, seed=cfg.seed, **env_kwargs)
        self.eval_env = dsc_envs.make_env(t.name, seed=cfg.seed + 100_003, **env_kwargs)
        self.info = self.env.task_info
        self.agent = HACAgent.for_env(cfg.hac, self.env, device=cfg.device)
        self.episode = 0
        self.total_steps = 0
        self.wall_offset = 0.0
        self.best_eval_success = 0.0
        self.first_success_episode: int | None = None
        self.eval_history: list[float] = []
        self.checkpoint_path = self.run_dir / "checkpoint.pt"
        self._resume_if_asked()
        self.metrics_path = self.run_dir / "metrics.csv"
        _prepare_metrics_file(self.metrics_path, self.episode)
        if cfg.logger.backend == "csv":
            _truncate_csv_logger(self.run_dir / "logs", self.episode)
        self.logger = _make_logger(cfg, self.run_dir)

    # ------------------------------------------------------------------ the loop
    def train(self) -> dict[str, Any]:
        cfg = self.cfg
        progress = _progress(cfg, initial=self.episode)
        start, steps_at_start = time.perf_counter(), self.total_steps
        try:
            while self.episode < cfg.episodes:
                uniform = self.episode < cfg.task.uniform_start_episodes
                episode = self.agent.run_episode(self.env, explore=True, uniform_start=uniform)  # 1. act, store
                losses = self.agent.learn()                                                      # 2. learn
                self.total_steps += episode.steps
                elapsed = time.perf_counter() - start
                row = self._end_episode(episode, losses, (self.total_steps - steps_at_start) / max(elapsed, 1e-9),
                                        start)                                                   # 3. test, log, save
                progress.update(1)
                progress.set_postfix(success=row["eval/success"], steps_per_s=f"{row['time/steps_per_s']:.0f}")
        finally:
            progress.close()
        elapsed = time.perf_counter() - start
        self.save(wall=self.wall_offset + elapsed)
        summary = self._write_summary(elapsed)
        self.close()
        return summary

    def close(self) -> None:
        """Release the run directory (another trainer may then resume it)."""
        if not self._lock.closed:
            self._lock.close()

    def evaluate(self) -> list[HACEpisode]:
        """Greedy test rollouts, ``eval_rollouts`` from every start state (exploration off, nothing stored)."""
        return [self.agent.run_episode(self.eval_env, explore=False, start_index=i, record=True)
                for i in range(self.info.n_starts) for _ in range(self.cfg.eval_rollouts)]

    def _end_episode(self, episode: HACEpisode, losses: dict[str, float], rate: float, start: float) -> dict:
        cfg = self.cfg
        self.episode += 1
        eval_return, eval_success = _NAN, _NAN
        if cfg.eval_interval and self.episode % cfg.eval_interval == 0:
            results = self.evaluate()
            eval_return = float(np.mean([r.episode_return for r in results]))
            eval_success = float(np.mean([r.success for r in results]))
            self.eval_history.append(eval_success)
            self.best_eval_success = max(self.best_eval_success, eval_success)
            recent = self.eval_history[-cfg.success_window:]
            if (self.first_success_episode is None and len(recent) == cfg.success_window
                    and float(np.mean(recent)) >= 0.8):
                self.first_success_episode = self.episode
            torch.save(
                [{"start_index": r.start_index, "return": r.episode_return, "success": r.success,
                  "observations": torch.from_numpy(r.observations),
                  "options": torch.zeros(r.steps, dtype=torch.int64), "subgoals": torch.from_numpy(r.subgoals)}
                 for r in results],
                self.run_dir / "eval_trajectories.pt",
            )
        wall = self.wall_offset + time.perf_counter() - start
        row = {
            "episode": self.episode,
            "steps": self.total_steps,
            "train/return": episode.episode_return,
            "train/success": float(episode.success),
            "train/length": episode.steps,
            "eval/return": eval_return,
            "eval/success": eval_success,
            "options/count": _NAN,
            "options/pending": _NAN,
            "policy_over_options/epsilon": _NAN,
            "time/steps_per_s": rate,
            "time/wall": wall,
        }
        with open(self.metrics_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=METRICS).writerow(row)
        if self.logger is not None:
            scalars = {**{k: v for k, v in row.items() if k != "episode"}, **{f"hac/{k}": v for k, v in losses.items()}}
            for k, v in scalars.items():
                if math.isfinite(v):
                    self.logger.log_scalar(k, float(v), step=self.episode)
        if cfg.checkpoint_interval and self.episode % cfg.checkpoint_interval == 0:
            self.save(wall=wall)
        return row

    # ------------------------------------------------------------------ checkpoints
    def state(self, wall: float | None = None) -> dict[str, Any]:
        """Everything a resumed run needs, as plain tensors, numbers and strings."""
        return {
            "task": self.cfg.task.name,
            "method": self.cfg.method,
            "config": OmegaConf.to_container(self.cfg, resolve=True),
            "episode": self.episode,
            "total_steps": self.total_steps,
            "wall": self.wall_offset if wall is None else wall,
            "best_eval_success": self.best_eval_success,
            "first_success_episode": -1 if self.first_success_episode is None else self.first_success_episode,
            "eval_history": list(self.eval_history),
            "agent": self.agent.state_dict(self.cfg.save_replay_buffers),
            "rng": rng_state([self.env, self.eval_env]),
        }

    def save(self, path: str | Path | None = None, wall: float | None = None) -> Path:
        return save_checkpoint(path or self.checkpoint_path, self.state(wall))

    def _resume_if_asked(self) -> None:
        resume = self.cfg.resume
        if resume == "none":
            return
        path = self.checkpoint_path if resume == "auto" else Path(resume)
        if resume == "auto" and not path.exists():
            log.info("resume=auto: no checkpoint in %s, starting afresh", self.run_dir)
            return
        payload = load_checkpoint(path, task=self.cfg.task.name, method=self.cfg.method)
        try:
            self.agent.load_state_dict(payload["agent"])
        except (KeyError, RuntimeError, ValueError) as err:
            raise CheckpointError(f"checkpoint {path} does not fit this configuration: {err}") from err
        self.episode = int(payload["episode"])
        self.total_steps = int(payload["total_steps"])
        self.wall_offset = float(payload["wall"])
        self.best_eval_success = float(payload["best_eval_success"])
        first = int(payload["first_success_episode"])
        self.first_success_episode = None if first < 0 else first
        self.eval_history = list(payload["eval_history"])
        set_rng_state(payload["rng"], [self.env, self.eval_env])
        log.info("resumed from %s at episode %d", path, self.episode)

    # ------------------------------------------------------------------ the end
    def _write_summary(self, elapsed: float) -> dict[str, Any]:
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
            "options": None,
            "wall_time_s": self.wall_offset + elapsed,
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        if self.cfg.plots:
            self.plot()
        return summary

    def plot(self) -> None:
        """``plots/trajectories.png`` (the last test rollouts) and ``plots/learning_curve.png``; a figure that fails
        is logged and skipped."""
        from torchrl_dsc.plotting import load_run, plot_learning_curves, plot_trajectories, save_figure

        out = self.run_dir / "plots"
        path = self.run_dir / "eval_trajectories.pt"
        try:
            trajectories = torch.load(path, weights_only=True) if path.is_file() else []
            save_figure(plot_trajectories(self.info, trajectories), out / "trajectories.png", svg=self.cfg.svg)
            run = load_run(self.run_dir)
            fig = plot_learning_curves({self.cfg.method: [run]}, key=("eval/return", "eval/success", "train/return"),
                                       task=self.info.name)
            save_figure(fig, out / "learning_curve.png", svg=self.cfg.svg)
        except Exception:
            log.warning("plotting: the HAC figures for %s failed", self.run_dir, exc_info=True)


def train_hac(cfg: Any, run_dir: str | Path) -> dict[str, Any]:
    """Train one seed of HAC (``cfg``: a :class:`~torchrl_dsc.baselines.hac_config.HACRunConfig`) into ``run_dir``;
    returns the summary written to ``summary.json``."""
    return HACTrainer(cfg, run_dir).train()


def _prepare_metrics_file(path: Path, episode: int) -> None:
    """Start ``metrics.csv`` with its header, keeping the rows up to ``episode`` (a resumed run writes the rest)."""
    rows = []
    if path.exists():
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(r["episode"]) <= episode]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRICS)
        writer.writeheader()
        writer.writerows(rows)
