"""The progress bar of a training run: episodes, with the steps of the current one, so it moves within seconds even
when one episode is minutes long.

It shows the episode (as a fraction: 3.4 is 40 % into episode 4), the steps of the current episode, the training
speed over the last ``WINDOW_S`` seconds (test rollouts and checkpoints excluded), an ETA from the steps left at that
speed plus the measured cost of the episode ends (evaluation, checkpoint), the goal hits and key pickups of the
training episodes so far, the learned skills, and the last evaluation's success rate (``eval_success``). Before the
first refresh it says what the run is doing. It refreshes at most every ``interval`` seconds (0.5 on a terminal, 30
into a file such as a Slurm log), so the per-step cost is one clock read.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import Any, Protocol

__all__ = ["TrainingProgress", "describe_start"]

#: Seconds of training over which the bar's steps/s is measured.
WINDOW_S = 20.0


class _Source(Protocol):
    """What the bar reads from the trainer at each refresh."""

    episode: int  # episodes completed
    episode_steps: int  # steps of the current episode
    total_steps: int
    goal_hits: int  # training episodes that ended at the goal
    key_pickups: int  # training episodes in which the key was picked up (tasks with a key)
    last_eval_success: float | None

    def key_in_hand(self) -> bool | None: ...  # None: the task has no key

    @property
    def skills(self) -> int: ...


def describe_start(cfg: Any, episode: int) -> str:
    """One line on what a run starting after ``episode`` completed episodes does first."""
    steps = int(cfg.task.max_episode_steps)
    if cfg.eval_interval:
        first = (episode // cfg.eval_interval + 1) * cfg.eval_interval
        evaluation = f"first evaluation after episode {first}"
    else:
        evaluation = "no evaluation (eval_interval=0)"
    saves = []
    if cfg.checkpoint_interval:
        saves.append(f"every {cfg.checkpoint_interval} episodes")
    if cfg.checkpoint_minutes:
        saves.append(f"every {cfg.checkpoint_minutes:g} minutes")
    saving = f"checkpoints {' and '.join(saves)} and at the end" if saves else "a checkpoint at the end"
    return (f"episode {episode + 1} of {cfg.episodes}: collecting, up to {steps:,} steps per episode, {evaluation}, "
            f"{saving}")


class TrainingProgress:
    """A tqdm bar over episodes that counts the current episode's steps (see the module docstring).

    Args:
        cfg: the run's config (``episodes``, ``task.max_episode_steps``, ``progress``, ...).
        source: the trainer (:class:`_Source`'s attributes).
        interval: seconds between refreshes; default 0.5 on a terminal, 30 otherwise.
        file: where the bar is written (default: stderr).
    """

    def __init__(self, cfg: Any, source: _Source, interval: float | None = None, file: Any = None) -> None:
        self.source = source
        self.episodes = int(cfg.episodes)
        self.max_steps = int(cfg.task.max_episode_steps)
        self._bar = None
        self._paused = 0.0  # seconds spent in episode ends (evaluation, checkpoints), off the speed clock
        self._window: deque[tuple[float, int]] = deque()
        self._lengths: deque[int] = deque(maxlen=10)
        self._end_costs: deque[float] = deque(maxlen=10)
        self._next = 0.0
        if not cfg.progress:
            return
        from tqdm.auto import tqdm

        file = sys.stderr if file is None else file
        self.interval = interval if interval is not None else (0.5 if file.isatty() else 30.0)
        self._bar = tqdm(total=self.episodes, initial=source.episode, desc=f"{cfg.method}:{cfg.task.name}",
                         bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total_fmt} ep{postfix}",
                         dynamic_ncols=True, postfix=describe_start(cfg, source.episode), file=file)
        self._next = time.perf_counter() + self.interval

    # ------------------------------------------------------------------ called by the trainer
    def tick(self) -> None:
        """After every training step: refresh when ``interval`` has passed."""
        if self._bar is not None:
            now = time.perf_counter()
            if now >= self._next:
                self.refresh(now)

    def episode_ended(self, length: int, end_seconds: float) -> None:
        """After an episode's end (its evaluation and checkpoint took ``end_seconds``)."""
        self._lengths.append(int(length))
        self._end_costs.append(float(end_seconds))
        self._paused += float(end_seconds)
        if self._bar is not None:
            self.refresh(time.perf_counter())

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    # ------------------------------------------------------------------ figures
    def steps_per_s(self, now: float) -> float | None:
        """Training steps per second over the last :data:`WINDOW_S` seconds (None until a second is measured)."""
        clock = now - self._paused
        window = self._window
        window.append((clock, self.source.total_steps))
        while len(window) > 2 and clock - window[1][0] >= WINDOW_S:
            window.popleft()
        t0, s0 = window[0]
        if clock - t0 < 1.0:
            return None
        return (self.source.total_steps - s0) / (clock - t0)

    def eta_s(self, rate: float | None) -> float | None:
        """Seconds to the last episode: the steps left at ``rate`` (the current episode's to the horizon, the later
        ones at the mean length of the recent episodes), plus the recent episode ends' mean cost per episode."""
        if not rate:
            return None
        src = self.source
        left = self.episodes - src.episode
        if left <= 0:
            return 0.0
        mean_length = sum(self._lengths) / len(self._lengths) if self._lengths else self.max_steps
        steps = max(0, self.max_steps - src.episode_steps) + (left - 1) * mean_length
        end_cost = sum(self._end_costs) / len(self._end_costs) if self._end_costs else 0.0
        return steps / rate + left * end_cost

    def text(self, now: float) -> str:
        src = self.source
        rate = self.steps_per_s(now)
        eta = self.eta_s(rate)
        parts = [f"step {src.episode_steps:,}/{self.max_steps:,} of episode {src.episode + 1}",
                 f"{rate:,.0f} steps/s" if rate is not None else "measuring steps/s",
                 f"ETA {_clock(eta)}" if eta is not None else "ETA -"]
        key = src.key_in_hand()
        train = f"train goals {src.goal_hits}"
        if key is not None:
            train += f" keys {src.key_pickups + int(key)}"
        parts.append(train)
        parts.append(f"skills {src.skills}")
        last = src.last_eval_success
        parts.append(f"eval_success={last:.2f}" if last is not None else "eval_success=-")
        return ", ".join(parts)

    def refresh(self, now: float) -> None:
        bar = self._bar
        if bar is None:
            return
        src = self.source
        bar.n = min(src.episode + src.episode_steps / self.max_steps, float(self.episodes))
        bar.set_postfix_str(self.text(now), refresh=False)
        bar.refresh()
        self._next = now + self.interval


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"
