"""What every recipe does around Hydra: compose, check, train, report.

Every mistake a user can make ends in one line on stderr, ``error: ...``, naming the key, value or file, and exit
code 2, without a traceback: a wrong type or an unknown key on the command line (however spelled, ``+agent.actorlr``
included, with a did-you-mean), a value out of range, an unknown task, a run directory that holds another run, a
checkpoint that cannot be resumed, a full disk, a read-only directory, NaN in training. A stop request (SIGTERM,
Ctrl-C) writes a checkpoint and exits with 128 + the signal's number (143, 130), with one ``stopped: ...`` line.
``HYDRA_FULL_ERROR=1`` shows the tracebacks instead.

Hydra's record of a launch (``.hydra/config.yaml``, ``overrides.yaml``) goes to ``.hydra`` in a new run directory;
a later launch into it (a resume) writes its record to ``.hydra/relaunch_<date>_<time>`` instead, so ``.hydra`` keeps
the first command line (``conf/dsc.yaml`` sets ``hydra.output_subdir`` to :func:`launch_record`).
"""

from __future__ import annotations

import difflib
import errno
import json
import logging
import os
import shutil
import sys
from datetime import datetime
from pathlib import Path

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

from omegaconf import OmegaConf  # noqa: E402

from torchrl_dsc.agent import NonFiniteError  # noqa: E402
from torchrl_dsc.checkpoint import CheckpointError  # noqa: E402
from torchrl_dsc.config import TASK_NAMES, ConfigError, DSCConfig, validate  # noqa: E402
from torchrl_dsc.run_dir import RunDirectoryInUse, RunDirectoryLocked  # noqa: E402

log = logging.getLogger("torchrl_dsc")

#: Errors whose message is the whole story (they name the key or file): one line, exit code 2.
USER_ERRORS = (ConfigError, CheckpointError, RunDirectoryLocked, RunDirectoryInUse)
#: ``OSError`` numbers that come from the user's machine or choice of directory, not from a bug.
USER_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOTDIR,
                         errno.EISDIR, errno.ENAMETOOLONG, errno.EEXIST})


def fail(message: str, code: int = 2, prefix: str | None = "error") -> None:
    """Print ``message`` as one line on stderr (after ``prefix: ``) and exit with ``code``."""
    line = " ".join(str(message).split())
    print(f"{prefix}: {line}" if prefix else line, file=sys.stderr, flush=True)
    sys.exit(code)


def run(cfg, run_dir: str, trainer_class=None, schema=DSCConfig, check=validate) -> dict:
    """Train ``cfg`` in ``run_dir`` and print the summary; a user's mistake or a stop request exits (see the module
    docstring).

    ``trainer_class`` (default :class:`torchrl_dsc.trainer.Trainer`), ``schema`` (the config dataclass, for unknown
    keys) and ``check`` (the range checks) let another method's recipe (``recipes/hac.py``) share all of this; its
    trainer takes ``(cfg, run_dir)`` and has ``train()`` and ``close()``."""
    from torchrl_dsc.trainer import Trainer, TrainingInterrupted

    trainer = None
    try:
        check_keys(cfg, schema)
        check(cfg)
        trainer = (Trainer if trainer_class is None else trainer_class)(cfg, run_dir)
        summary = trainer.train()
    except TrainingInterrupted as stop:
        fail(str(stop), stop.exit_code, prefix=None)
    except KeyboardInterrupt:
        if trainer is None:
            fail("stopped by Ctrl-C before training began; nothing was written", 130, prefix=None)
        last = Path(run_dir) / "checkpoint.pt"
        saved = f"the last complete checkpoint is {last}" if last.exists() else "no checkpoint was written"
        fail(f"stopped by a second signal before the checkpoint was written; {saved}", 130, prefix=None)
    except USER_ERRORS as err:
        _forget_refused_launch()
        fail(err)
    except NonFiniteError as err:
        rates = ", ".join(k for k in schema_keys(schema) if k.rsplit(".", 1)[-1].endswith("lr"))
        hint = "" if err.state_is_good else f"; a learning rate too large for this task ({rates}) is the usual cause"
        fail(f"training diverged: {err}{hint}")
    except OSError as err:
        if err.errno not in USER_ERRNOS:
            raise
        fail(describe_os_error(err, run_dir))
    finally:
        if trainer is not None:
            trainer.close()
    log.info("run directory: %s", run_dir)
    print(json.dumps(summary, indent=2))
    return summary


def _forget_refused_launch() -> None:
    """A relaunch refused before training did nothing: remove its ``.hydra/relaunch_*`` record."""
    try:
        from hydra.core.hydra_config import HydraConfig

        hydra_cfg = HydraConfig.get()
    except (ImportError, ValueError):  # not under Hydra
        return
    subdir = str(hydra_cfg.output_subdir or "")
    if subdir.startswith(".hydra/relaunch_"):
        shutil.rmtree(Path(hydra_cfg.runtime.output_dir) / subdir, ignore_errors=True)


def describe_os_error(err: OSError, run_dir: str | None = None) -> str:
    where = err.filename or run_dir or "the run directory"
    text = f"cannot write {where}: {err.strerror or err}"
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"{text}; free some space or choose another directory (hydra.run.dir=...); the last complete "
                "checkpoint, if any, is intact")
    if err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"{text}; the run directory must be writable: choose another one with hydra.run.dir=..."
    return f"{text}; choose another directory with hydra.run.dir=..."


# ---------------------------------------------------------------------------------------------------- keys
def schema_keys(schema=DSCConfig) -> list[str]:
    """Every dotted key of the config schema (``agent.actor_lr``, ...)."""
    def walk(node, prefix):
        for key in node:
            child = node._get_node(key)
            if OmegaConf.is_dict(child) and not child._is_none():
                yield from walk(child, f"{prefix}{key}.")
            else:
                yield f"{prefix}{key}"

    return list(walk(OmegaConf.structured(schema), ""))


def did_you_mean(key: str, known: list[str] | None = None) -> str:
    """``"; did you mean agent.actor_lr?"`` for the closest known key, or ``""``."""
    known = schema_keys() if known is None else known
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if not close:  # e.g. "lr" alone: match the last part
        last = key.rsplit(".", 1)[-1]
        close = [k for k in known if k.rsplit(".", 1)[-1] == last][:1]
    return f"; did you mean {close[0]}?" if close else ""


def check_keys(cfg, schema=DSCConfig) -> None:
    """Refuse keys the schema does not know, however they got in (``+agent.actorlr=...`` adds one that Hydra
    accepts), naming the closest known key."""
    known = schema_keys(schema)
    allowed = set(known)

    def walk(node, prefix):
        for key in node:
            dotted = f"{prefix}{key}"
            child = node._get_node(key)
            if OmegaConf.is_dict(child) and not child._is_none() and dotted not in allowed:
                yield from walk(child, f"{dotted}.")
            elif dotted not in allowed:
                yield dotted

    unknown = sorted(set(walk(cfg, "")))
    if unknown:
        raise UnknownKeyError(unknown, known)


class UnknownKeyError(ConfigError):
    """Keys the config schema does not have."""

    def __init__(self, keys: list[str], known: list[str]) -> None:
        more = f" (and {', '.join(keys[1:])})" if keys[1:] else ""
        ValueError.__init__(self, f"no such config key {keys[0]}{did_you_mean(keys[0], known)}{more}")
        self.key, self.value, self.allowed = keys[0], None, "a key of the schema"


# ---------------------------------------------------------------------------------------------------- Hydra
def launch_record(output_dir: str) -> str:
    """Hydra's ``output_subdir`` for a launch into ``output_dir``: ``.hydra`` if it holds no record yet, else a new
    ``.hydra/relaunch_<date>_<time>`` (so the first launch's command line stays in ``.hydra/overrides.yaml``)."""
    if not (Path(output_dir) / ".hydra" / "overrides.yaml").exists():
        return ".hydra"
    stamp = datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    name, n = f".hydra/relaunch_{stamp}", 1
    while (Path(output_dir) / name).exists():
        n += 1
        name = f".hydra/relaunch_{stamp}_{n}"
    return name


if not OmegaConf.has_resolver("dsc_launch_record"):
    OmegaConf.register_new_resolver("dsc_launch_record", launch_record, use_cache=True)


def describe_hydra_error(err: BaseException, schema=DSCConfig) -> str:
    """One line for an error that Hydra or OmegaConf raised while composing the config."""
    from hydra.errors import MissingConfigException, OverrideParseException

    def first(e):
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        return lines[0] if lines else type(e).__name__

    cause = err.__cause__
    full_key = getattr(cause, "full_key", None) or getattr(err, "full_key", None)
    text = str(err)
    if isinstance(err, MissingConfigException):
        group, _, name = (getattr(err, "missing_cfg_file", "") or "").partition("/")
        options = getattr(err, "options", None) or []
        if group == "task":
            close = difflib.get_close_matches(name, TASK_NAMES, n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            return (f"no task {name!r}: choose one with +task=<name>, one of {', '.join(TASK_NAMES)}, or "
                    f"+task=custom for your own env{hint}")
        if options:
            return f"{first(err)}; available: {', '.join(options)}"
        return first(err)
    if isinstance(err, OverrideParseException):
        return f"cannot parse the command line: {first(err)} (see https://hydra.cc/docs/advanced/override_grammar/basic)"
    if full_key and ("not in" in str(cause) or "Could not override" in text or "not in struct" in str(cause)):
        parent = str(full_key).rsplit(".", 1)[0]
        if parent in ("task.env", "task.goal"):  # a node of one's own that is still null (conf/task/custom.yaml)
            return (f"cannot set {full_key}: {parent} is null until given; give it whole, "
                    f"{parent}={{_target_:...,key:value}}, or add each key with a leading +: +{full_key}=...")
        return f"no such config key {full_key}{did_you_mean(str(full_key), schema_keys(schema))}"
    if cause is not None and full_key:
        override = text.split("override", 1)[-1].strip() if "override" in text else full_key
        return f"invalid value {override}: {first(cause)} (key {full_key})"
    if cause is not None:
        return f"{first(err)}: {first(cause)}"
    return first(err)


def launch(main, schema=DSCConfig) -> None:
    """Call a ``@hydra.main`` function so that every error Hydra meets on the command line or in the run directory
    (before our code runs) also ends in one line and exit code 2 (see the module docstring); ``schema``: the
    recipe's config dataclass (for did-you-mean)."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if os.environ.get("HYDRA_FULL_ERROR") == "1":
        main()
        return
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra then raises its errors here instead of printing them
    try:
        main()
    except (HydraException, OmegaConfBaseException) as err:
        fail(describe_hydra_error(err, schema))
    except OSError as err:
        if err.errno not in USER_ERRNOS:
            raise
        fail(describe_os_error(err))
