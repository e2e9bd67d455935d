"""A run directory: who may write it, whether it already holds a run, and rewriting its files safely.

One training process at a time holds a run directory (:func:`lock_run_dir`). A directory *holds a run* once it has a
checkpoint, a metrics row or a summary (:func:`run_record`); the trainer then refuses to start afresh there unless
told to overwrite (:func:`clear_run`, which removes only the files a run writes). Files that a resume rewrites (the
metrics table, the TorchRL logger's CSV files) are rewritten whole into a temporary file that is renamed over the old
one (:func:`write_atomically`), so a crash or a full disk in the middle leaves the old file.
"""

from __future__ import annotations

import csv
import io
import logging
import os
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO

from torchrl_dsc.checkpoint import TEMPORARY_GLOB, CheckpointError, remove_temporaries

__all__ = [
    "RunDirectoryInUse",
    "RunDirectoryLocked",
    "checkpoint_to_resume",
    "clear_run",
    "lock_run_dir",
    "prepare_metrics_file",
    "remove_stale_temporaries",
    "run_record",
    "truncate_csv_logger",
    "write_atomically",
]

#: What a run writes into its directory (files and folders); :func:`clear_run` removes these and nothing else.
RUN_FILES = ("checkpoint.pt", "checkpoint_last_good.pt", "metrics.csv", "summary.json", "events.json",
             "eval_trajectories.pt")
RUN_FOLDERS = ("logs", "plots")

log = logging.getLogger(__name__)


class RunDirectoryLocked(RuntimeError):
    """Another process is training in this run directory."""


class RunDirectoryInUse(RuntimeError):
    """The run directory already holds a run, and nothing says to continue or replace it."""


def lock_run_dir(run_dir: Path) -> IO[str]:
    """Hold an exclusive lock on ``run_dir`` until the returned handle is closed: two processes writing one run's
    metrics and checkpoints would corrupt both (e.g. a job started twice). Raises :class:`RunDirectoryLocked` if it
    is taken. The lock goes with the process, however it ends."""
    import fcntl

    handle = open(run_dir / ".lock", "w")  # noqa: SIM115 - held open for the trainer's life
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise RunDirectoryLocked(f"run directory {run_dir} is in use by another training process") from None
    handle.write(str(os.getpid()))
    handle.flush()
    return handle


def metrics_rows(path: Path) -> int:
    """Data rows in a metrics table (0 if it is missing or unreadable)."""
    try:
        with open(path, newline="") as f:
            return max(0, sum(1 for _ in csv.reader(f)) - 1)
    except (OSError, csv.Error, UnicodeDecodeError):
        return 0


def run_record(run_dir: Path) -> str | None:
    """What in ``run_dir`` shows that a run was trained there (e.g. ``"checkpoint.pt, metrics.csv with 10
    episodes"``), or None for a new or empty directory. Hydra's own files (``.hydra``, ``*.log``) do not count."""
    found = []
    if (run_dir / "checkpoint.pt").exists():
        found.append("checkpoint.pt")
    rows = metrics_rows(run_dir / "metrics.csv")
    if rows:
        found.append(f"metrics.csv with {rows} episode{'s' if rows != 1 else ''}")
    if (run_dir / "summary.json").exists():
        found.append("summary.json")
    return ", ".join(found) or None


def clear_run(run_dir: Path) -> list[str]:
    """Remove what an earlier run wrote into ``run_dir`` (:data:`RUN_FILES`, :data:`RUN_FOLDERS` and checkpoint
    temporaries); returns the names removed. Anything else in the folder stays."""
    removed = []
    for name in RUN_FILES:
        path = run_dir / name
        if path.is_file():
            path.unlink()
            removed.append(name)
    for name in RUN_FOLDERS:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
            removed.append(name + "/")
    removed += [p.name for p in remove_temporaries(run_dir)]
    return removed


def checkpoint_to_resume(run_dir: Path, resume: str, overwrite: bool) -> Path | None:
    """The checkpoint that ``resume`` (``none``, ``auto``, a checkpoint file or a run directory) names for a run in
    ``run_dir``, or None for a fresh start (the earlier run's files removed first if ``overwrite``).

    Raises :class:`RunDirectoryInUse` where ``run_dir`` holds a run (:func:`run_record`) that ``resume`` does not
    continue, unless ``overwrite``; ``resume=auto`` where it holds a run but no ``checkpoint.pt`` is refused too.
    Raises :class:`~torchrl_dsc.checkpoint.CheckpointError` where ``resume`` names no checkpoint file.
    """
    own = run_dir / "checkpoint.pt"
    record = run_record(run_dir)
    path: Path | None = None
    if resume == "auto":
        if own.exists():
            path = own
        elif record is not None and not overwrite:
            raise RunDirectoryInUse(
                f"resume=auto: run directory {run_dir} holds {record} but no checkpoint.pt to continue from; "
                "add overwrite=true to start it afresh, or choose another directory")
        else:
            log.info("resume=auto: no checkpoint in %s, starting afresh", run_dir)
    elif resume != "none":
        path = Path(resume)
        if path.is_dir():
            path = path / "checkpoint.pt"
    if path is not None and not path.is_file():
        raise CheckpointError(f"resume={resume}: no checkpoint file {path}")
    continues_here = path is not None and own.exists() and path.resolve() == own.resolve()
    if record is not None and not continues_here:
        if not overwrite:
            raise RunDirectoryInUse(
                f"run directory {run_dir} already holds a run ({record}); add resume=auto to continue it, or "
                "choose another directory (hydra.run.dir=...); overwrite=true replaces it")
        log.warning("overwrite=true: removed the earlier run's %s from %s", ", ".join(clear_run(run_dir)), run_dir)
    return path


def remove_stale_temporaries(run_dir: Path) -> list[Path]:
    """Remove the temporary files of checkpoints and rewrites that a killed process left in ``run_dir`` and its
    ``logs`` folder (call it holding the directory's lock)."""
    removed = remove_temporaries(run_dir)
    logs = run_dir / "logs"
    if logs.is_dir():
        for tmp in logs.rglob(TEMPORARY_GLOB):
            if tmp.is_file():
                tmp.unlink(missing_ok=True)
                removed.append(tmp)
    return removed


def write_atomically(path: Path, lines: Iterable[str]) -> None:
    """Replace ``path`` by ``lines`` (each ending in a newline) through a temporary file in the same folder, flushed
    and renamed over it; on any failure the temporary file is removed and ``path`` is unchanged."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w", newline="") as f:
            f.writelines(lines)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def prepare_metrics_file(path: Path, fieldnames: Sequence[str], episode: int) -> None:
    """Start the metrics table ``path`` with its header, keeping the rows up to ``episode`` (a resumed run writes the
    later ones again); rewritten through a temporary file, so a failure leaves the old table."""
    rows = []
    if path.exists():
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(r["episode"]) <= episode]
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(fieldnames), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(path, [text.getvalue()])


def truncate_csv_logger(log_dir: Path, episode: int) -> None:
    """Drop the TorchRL CSV logger's rows past ``episode`` (a resumed run logs them again), each file rewritten
    through a temporary file."""
    if not log_dir.is_dir():
        return
    for path in log_dir.rglob("scalars/**/*.csv"):
        lines = path.read_text().splitlines()
        kept = [line for line in lines if line and int(float(line.split(",", 1)[0])) <= episode]
        if len(kept) != len(lines):
            write_atomically(path, [line + "\n" for line in kept])
