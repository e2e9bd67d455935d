"""Stop requests: SIGTERM and SIGINT make a training loop write a checkpoint at its next step and stop.

:class:`StopRequests` installs the handlers for the life of a loop (main thread only) and restores the previous ones
after it; the loop reads :attr:`StopRequests.signum` once per step and, when set, saves and raises
:class:`TrainingInterrupted`. A second signal raises ``KeyboardInterrupt`` at once (a checkpoint being written is
then abandoned, its temporary file removed, and the previous checkpoint stays).
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Any

__all__ = ["StopRequests", "TrainingInterrupted"]


class TrainingInterrupted(RuntimeError):
    """A stop request (SIGTERM, SIGINT) ended training after a checkpoint was written.

    Attributes: ``signum``, ``checkpoint`` (the path written), ``episode`` (episodes completed), ``episode_steps``
    (steps of the interrupted episode), ``exit_code`` (128 + ``signum``, as for a process the signal ended).
    """

    def __init__(self, signum: int, checkpoint: Path, episode: int, episode_steps: int) -> None:
        self.signum, self.checkpoint, self.episode, self.episode_steps = signum, checkpoint, episode, episode_steps
        where = (f"after episode {episode}" if episode_steps == 0
                 else f"{episode_steps} steps into episode {episode + 1} (resumed, it starts again)")
        super().__init__(f"stopped by {signal.Signals(signum).name} {where}: checkpoint {checkpoint} written; "
                         f"continue with resume=auto in {checkpoint.parent}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class StopRequests:
    """SIGINT and SIGTERM handlers for the life of a training loop (main thread only): the first signal sets
    ``signum``, which the loop reads at its next step; a second one raises ``KeyboardInterrupt`` at once."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopRequests:
        if self.enabled:
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        self._previous.clear()
