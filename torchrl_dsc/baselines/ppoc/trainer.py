"""The PPOC training loop: act -> learn from each full on-policy batch -> evaluate, log, save at each episode end.

:class:`PPOCTrainer` writes the run directory the DSC :class:`~torchrl_dsc.trainer.Trainer` writes:
``metrics.csv`` (one row per training episode, the columns :data:`~torchrl_dsc.trainer.METRICS`), the TorchRL
logger's files under ``logs/``, ``checkpoint.pt`` (atomic, pickle-free, every ``checkpoint_interval`` episodes,
at the first episode end ``checkpoint_minutes`` after the last one, on SIGTERM / SIGINT at the end of the episode
in progress, and at the end; ``resume=auto`` continues from it), ``eval_trajectories.pt`` (the last test rollouts),
``summary.json`` (the DSC trainer's keys) and ``plots/``. So ``recipes/compare.py`` and ``recipes/plot.py`` read a
PPOC run like any other. As for DSC, a directory that holds a run is refused unless ``resume`` continues it or
``overwrite=true`` empties it, and a resume refuses a checkpoint of another configuration, naming each key
(:class:`~torchrl_dsc.trainer.BaseTrainer`'s guarantees).

A training episode is the unit of the metrics, as for DSC; an update happens whenever ``rollout_steps`` steps
have been collected, whether or not an episode ended there, and episodes continue across updates. Metric
columns without a PPOC meaning are NaN: ``options/pending`` and ``policy_over_options/epsilon`` (``pi_O`` is a
softmax, sampled); ``options/count`` is the fixed number of options.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from torchrl_dsc.baselines.ppoc.config import PPOCConfig, reward_scale, validate_ppoc
from torchrl_dsc.baselines.ppoc.learning import PPOCLearner
from torchrl_dsc.baselines.ppoc.networks import PPOCNetworks
from torchrl_dsc.baselines.ppoc.rollout import OptionCriticCollector, evaluate_ppoc
from torchrl_dsc.stopping import StopRequests
from torchrl_dsc.tasks import make_task_envs
from torchrl_dsc.trainer import BaseTrainer


def _progress(cfg, initial: int):
    """An episode bar (PPOC's episodes are the env's, so a plain tqdm bar over episodes)."""
    from tqdm.auto import tqdm

    return tqdm(total=cfg.episodes, initial=initial, desc=f"{cfg.method}:{cfg.task.name}", unit="ep",
                disable=not cfg.progress, dynamic_ncols=True)

__all__ = ["PPOCTrainer", "train_ppoc"]

log = logging.getLogger(__name__)


class PPOCTrainer(BaseTrainer):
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

    schema = PPOCConfig

    def _configure(self, cfg: Any) -> Any:
        if not OmegaConf.is_config(cfg):
            cfg = OmegaConf.structured(cfg)
        validate_ppoc(cfg)
        return cfg

    def _build(self) -> None:
        cfg = self.cfg
        self._open_run()
        t, a = cfg.task, cfg.agent
        envs = make_task_envs(t, cfg.seed, device=cfg.device)
        self.env, self.eval_env, self.info = envs.env, envs.eval_env, envs.info
        self.nets = PPOCNetworks(self.info.obs_dim, self.info.action_dim, a.n_options, list(a.hidden_sizes),
                                 a.obs_clip).to(cfg.device)
        self.learner = PPOCLearner(self.nets, a)
        self.collector = OptionCriticCollector(self.env, self.nets, reward_scale(a), a.deliberation_cost)
        self.updates = 0
        self._resume()
        self.collector.set_reset_options(uniform_start=self.episode < t.uniform_start_episodes)
        self._open_outputs()

    @property
    def skills(self) -> int:
        """PPOC's options: a fixed number (``agent.n_options``), all learned from the start."""
        return self.nets.n_options

    # ------------------------------------------------------------------ the loop
    def train(self, handle_signals: bool = True) -> dict[str, Any]:
        """Train until ``cfg.episodes`` training episodes are done; returns the summary (also in summary.json).
        ``handle_signals``: SIGTERM and SIGINT stop the loop at the end of the episode in progress, with a
        checkpoint (:class:`~torchrl_dsc.stopping.TrainingInterrupted`)."""
        cfg = self.cfg
        progress = _progress(cfg, initial=self.episode)
        ep_return = 0.0
        self._session_start = self._last_save = start = time.perf_counter()
        steps_at_start = self.total_steps
        with StopRequests(handle_signals) as stop:
            try:
                while self.episode < cfg.episodes:
                    row = self.collector.step()                                     # 1. act with options
                    nxt = row.get("next")
                    ep_return += float(nxt.get("env_reward").sum())
                    self.episode_steps += 1
                    self.total_steps += 1
                    if len(self.collector) >= cfg.agent.rollout_steps:              # 2. learn from a full batch
                        self._learn()
                    if bool(nxt.get("done").any()):                                 # 3. evaluate, log, save
                        rate = (self.total_steps - steps_at_start) / max(time.perf_counter() - start, 1e-9)
                        metrics = self._end_episode(ep_return, bool(nxt.get("terminated").any()), rate)
                        progress.update(1)
                        progress.set_postfix(success=metrics["eval/success"], steps_per_s=f"{rate:.0f}")
                        ep_return = 0.0
                        if stop.signum is not None:                                 # 4. SIGTERM / SIGINT
                            self._stop(stop.signum)
            finally:
                progress.close()
            return self._finish()

    def _learn(self) -> None:
        stats = self.learner.update(self.collector.take())
        self.updates += 1
        if self.logger is not None:  # at the episode in progress (a resume drops the scalars past its episode)
            for k, v in stats.items():
                self.logger.log_scalar(f"ppoc/{k}", v, step=self.episode + 1)

    # ------------------------------------------------------------------ per episode
    def _end_episode(self, ep_return: float, success: bool, rate: float) -> dict:
        cfg = self.cfg
        ended_at = time.perf_counter()
        length, self.episode_steps = self.episode_steps, 0
        self.episode += 1
        self.goal_hits += int(success)
        self.collector.set_reset_options(uniform_start=self.episode < cfg.task.uniform_start_episodes)
        eval_return, eval_success = float("nan"), float("nan")
        if cfg.eval_interval and self.episode % cfg.eval_interval == 0:
            results = evaluate_ppoc(self.eval_env, self.nets, self.info.n_starts, cfg.eval_rollouts)
            eval_return, eval_success, _ = self._record_eval(results)  # (no dead-lock rule: eval/stalled_steps NaN)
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
            "time/wall": self._wall(),
        }
        self._append_metrics(row)
        if self._checkpoint_due(ended_at):
            self.save()
        return row

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, Any]:
        """The checkpoint payload: tensors, numbers, strings and containers only (``weights_only`` loads it).

        Taken between episodes, so the env needs no state; the steps collected since the last update are in it."""
        return {**self._run_state(),
                "agent": {"networks": self.nets.state_dict(), "learner": self.learner.state_dict(),
                          "collector": self.collector.state_dict(), "updates": self.updates}}

    def _load_agent(self, state: Any) -> None:
        self.nets.load_state_dict(state["networks"])
        self.learner.load_state_dict(state["learner"])
        self.collector.load_state_dict(state["collector"])
        self.updates = int(state["updates"])

    def plot(self) -> None:
        """The run's figures into ``run_dir/plots`` (:func:`torchrl_dsc.plotting.plot_run`)."""
        from torchrl_dsc.plotting import plot_run

        plot_run(self.run_dir, info=self.info, svg=self.cfg.svg)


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
