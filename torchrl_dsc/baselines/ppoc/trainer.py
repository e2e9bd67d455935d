"""The PPOC training loop: act -> learn from each full on-policy batch -> evaluate, log, save at each episode end.

:class:`PPOCTrainer` writes the run directory the DSC :class:`~torchrl_dsc.trainer.Trainer` writes:
``metrics.csv`` (one row per training episode, the columns :data:`~torchrl_dsc.trainer.METRICS`), the TorchRL
logger's files under ``logs/``, ``checkpoint.pt`` (atomic, pickle-free, every ``checkpoint_interval`` episodes
and at the end; ``resume=auto`` continues from it), ``eval_trajectories.pt`` (the last test rollouts),
``summary.json`` (the DSC trainer's keys) and ``plots/``. So ``recipes/compare.py`` and ``recipes/plot.py`` read a
PPOC run like any other. As for DSC, a directory that holds a run is refused unless ``resume`` continues it or
``overwrite=true`` empties it, and a resume refuses a checkpoint of another configuration, naming each key
(:func:`~torchrl_dsc.run_dir.checkpoint_to_resume`, :func:`~torchrl_dsc.checkpoint.refuse_other_config`).

A training episode is the unit of the metrics, as for DSC; an update happens whenever ``rollout_steps`` steps
have been collected, whether or not an episode ended there, and episodes continue across updates. Metric
columns without a PPOC meaning are NaN: ``options/pending`` and ``policy_over_options/epsilon`` (``pi_O`` is a
softmax, sampled); ``options/count`` is the fixed number of options.
"""

from __future__ import annotations

import csv
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from torchrl_dsc.baselines.ppoc.config import PPOCConfig, reward_scale, validate_ppoc
from torchrl_dsc.baselines.ppoc.learning import PPOCLearner
from torchrl_dsc.baselines.ppoc.networks import PPOCNetworks
from torchrl_dsc.baselines.ppoc.rollout import OptionCriticCollector, evaluate_ppoc
from torchrl_dsc.checkpoint import (
    CheckpointError,
    load_checkpoint,
    refuse_other_config,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from torchrl_dsc.run_dir import (
    checkpoint_to_resume,
    lock_run_dir,
    prepare_metrics_file,
    remove_stale_temporaries,
    truncate_csv_logger,
)
from torchrl_dsc.tasks import make_task_envs
from torchrl_dsc.trainer import METRICS, make_logger, seed_everything


def _progress(cfg, initial: int):
    """An episode bar (PPOC's episodes are the env's, so a plain tqdm bar over episodes)."""
    from tqdm.auto import tqdm

    return tqdm(total=cfg.episodes, initial=initial, desc=f"{cfg.method}:{cfg.task.name}", unit="ep",
                disable=not cfg.progress, dynamic_ncols=True)

__all__ = ["PPOCTrainer", "train_ppoc"]

log = logging.getLogger(__name__)


class PPOCTrainer:
    """Runs one seed of PPOC on one task and writes everything into ``run_dir`` (see the module docstring).

    Args:
        cfg: a :class:`~torchrl_dsc.baselines.ppoc.config.PPOCConfig` (dataclass or OmegaConf), validated here.
        run_dir: the run directory (created; locked while the trainer lives).

    Attributes:
        nets: the :class:`~torchrl_dsc.baselines.ppoc.networks.PPOCNetworks`; learner: the
            :class:`~torchrl_dsc.baselines.ppoc.learning.PPOCLearner`; collector: the
            :class:`~torchrl_dsc.baselines.ppoc.rollout.OptionCriticCollector`; env, eval_env: the training and test
            envs; info: the task's :class:`~torchrl_dsc.envs.TaskInfo`.
    """

    def __init__(self, cfg: Any, run_dir: str | Path) -> None:
        if not OmegaConf.is_config(cfg):
            cfg = OmegaConf.structured(cfg)
        validate_ppoc(cfg)
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._lock = lock_run_dir(self.run_dir)
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _build(self) -> None:
        cfg = self.cfg
        remove_stale_temporaries(self.run_dir)
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        seed_everything(cfg.seed)
        t, a = cfg.task, cfg.agent
        envs = make_task_envs(t, cfg.seed, device=cfg.device)
        self.env, self.eval_env, self.info = envs.env, envs.eval_env, envs.info
        self.nets = PPOCNetworks(self.info.obs_dim, self.info.action_dim, a.n_options, list(a.hidden_sizes),
                                 a.obs_clip).to(cfg.device)
        self.learner = PPOCLearner(self.nets, a)
        self.collector = OptionCriticCollector(self.env, self.nets, reward_scale(a), a.deliberation_cost)
        self.episode = 0
        self.total_steps = 0
        self.updates = 0
        self.wall_offset = 0.0
        self.best_eval_success = 0.0
        self.first_success_episode: int | None = None
        self.eval_history: list[float] = []
        self.checkpoint_path = self.run_dir / "checkpoint.pt"
        self._resume_if_asked()
        self.collector.set_reset_options(uniform_start=self.episode < t.uniform_start_episodes)
        self.metrics_path = self.run_dir / "metrics.csv"
        prepare_metrics_file(self.metrics_path, METRICS, self.episode)
        if cfg.logger.backend == "csv":
            truncate_csv_logger(self.run_dir / "logs", self.episode)
        self.logger = make_logger(cfg, self.run_dir)

    # ------------------------------------------------------------------ the loop
    def train(self) -> dict[str, Any]:
        """Train until ``cfg.episodes`` training episodes are done; returns the summary (also in summary.json)."""
        cfg = self.cfg
        progress = _progress(cfg, initial=self.episode)
        ep_return, ep_steps = 0.0, 0
        start, steps_at_start = time.perf_counter(), self.total_steps
        try:
            while self.episode < cfg.episodes:
                row = self.collector.step()                                     # 1. act with options
                nxt = row.get("next")
                ep_return += float(nxt.get("env_reward").sum())
                ep_steps += 1
                self.total_steps += 1
                if len(self.collector) >= cfg.agent.rollout_steps:              # 2. learn from a full batch
                    self._learn()
                if bool(nxt.get("done").any()):                                 # 3. evaluate, log, save
                    elapsed = time.perf_counter() - start
                    rate = (self.total_steps - steps_at_start) / max(elapsed, 1e-9)
                    metrics = self._end_episode(ep_return, bool(nxt.get("terminated").any()), ep_steps, rate,
                                                elapsed)
                    progress.update(1)
                    progress.set_postfix(success=metrics["eval/success"], steps_per_s=f"{rate:.0f}")
                    ep_return, ep_steps = 0.0, 0
        finally:
            progress.close()
        self.wall_offset_at_save = self.wall_offset + time.perf_counter() - start
        self.save()
        summary = self._write_summary(time.perf_counter() - start)
        self.close()
        return summary

    def close(self) -> None:
        """Release the run directory (another trainer may then resume it)."""
        if not self._lock.closed:
            self._lock.close()

    def _learn(self) -> None:
        stats = self.learner.update(self.collector.take())
        self.updates += 1
        if self.logger is not None:  # at the episode in progress (a resume drops the scalars past its episode)
            for k, v in stats.items():
                self.logger.log_scalar(f"ppoc/{k}", v, step=self.episode + 1)

    # ------------------------------------------------------------------ per episode
    def _end_episode(self, ep_return: float, success: bool, length: int, rate: float, elapsed: float) -> dict:
        cfg = self.cfg
        self.episode += 1
        self.collector.set_reset_options(uniform_start=self.episode < cfg.task.uniform_start_episodes)
        eval_return, eval_success = float("nan"), float("nan")
        if cfg.eval_interval and self.episode % cfg.eval_interval == 0:
            results = evaluate_ppoc(self.eval_env, self.nets, self.info.n_starts, cfg.eval_rollouts)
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
                  "observations": torch.from_numpy(r.observations), "options": torch.from_numpy(r.options)}
                 for r in results],
                self.run_dir / "eval_trajectories.pt",
            )
        row = {
            "episode": self.episode,
            "steps": self.total_steps,
            "train/return": ep_return,
            "train/success": float(success),
            "train/length": length,
            "eval/return": eval_return,
            "eval/success": eval_success,
            "options/count": self.nets.n_options,
            "options/pending": float("nan"),
            "policy_over_options/epsilon": float("nan"),
            "time/steps_per_s": rate,
            "time/wall": self.wall_offset + elapsed,
        }
        with open(self.metrics_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=METRICS).writerow(row)
        if self.logger is not None:
            for k, v in row.items():
                if k != "episode" and np.isfinite(v):
                    self.logger.log_scalar(k, float(v), step=self.episode)
        if cfg.checkpoint_interval and self.episode % cfg.checkpoint_interval == 0:
            self.wall_offset_at_save = self.wall_offset + elapsed
            self.save()
        return row

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        """The checkpoint payload: tensors, numbers, strings and containers only (``weights_only`` loads it).

        Taken between episodes, so the env needs no state; the steps collected since the last update are in it."""
        return {
            "task": self.cfg.task.name,
            "method": self.cfg.method,
            "config": OmegaConf.to_container(self.cfg, resolve=True),
            "episode": self.episode,
            "total_steps": self.total_steps,
            "wall": getattr(self, "wall_offset_at_save", self.wall_offset),
            "best_eval_success": self.best_eval_success,
            "first_success_episode": -1 if self.first_success_episode is None else self.first_success_episode,
            "eval_history": list(self.eval_history),
            "agent": {"networks": self.nets.state_dict(), "learner": self.learner.state_dict(),
                      "collector": self.collector.state_dict(), "updates": self.updates},
            "rng": rng_state([self.env, self.eval_env]),
        }

    def save(self, path: str | Path | None = None) -> Path:
        return save_checkpoint(path or self.checkpoint_path, self.state())

    def _resume_if_asked(self) -> None:
        path = checkpoint_to_resume(self.run_dir, self.cfg.resume, self.cfg.overwrite)
        if path is None:
            return
        payload = load_checkpoint(path, task=self.cfg.task.name, method=self.cfg.method)
        refuse_other_config(path, payload.get("config"), self.cfg, PPOCConfig)
        try:
            agent = payload["agent"]
            self.nets.load_state_dict(agent["networks"])
            self.learner.load_state_dict(agent["learner"])
            self.collector.load_state_dict(agent["collector"])
            self.updates = int(agent["updates"])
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
            "options": self.nets.n_options,
            "wall_time_s": self.wall_offset + elapsed,
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        if self.cfg.plots:
            from torchrl_dsc.plotting import plot_run

            plot_run(self.run_dir, info=self.info, svg=self.cfg.svg)
        return summary


def train_ppoc(cfg: PPOCConfig | Any, run_dir: str | Path) -> dict[str, Any]:
    """Train one seed of PPOC and write its run directory; returns the summary.

    Examples:
        >>> import tempfile
        >>> from torchrl_dsc.baselines.ppoc import PPOCAgentConfig, PPOCConfig
        >>> from torchrl_dsc.config import TaskConfig
        >>> cfg = PPOCConfig(task=TaskConfig(name="point_maze", max_episode_steps=20), episodes=2,
        ...                  agent=PPOCAgentConfig(rollout_steps=16, epochs=1), progress=False, plots=False)
        >>> summary = train_ppoc(cfg, tempfile.mkdtemp())
        >>> summary["method"], summary["episodes"], summary["steps"], summary["options"]
        ('ppoc', 2, 40, 2)
    """
    return PPOCTrainer(cfg, run_dir).train()
