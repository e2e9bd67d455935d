"""Issue 23 items 1, 2, 9 and 10: a used run directory is never wiped or mixed silently; a resume refuses another
configuration, naming each key; rewrites go through a temporary file; Hydra's record keeps the first command line."""

import csv
import errno
import os

import pytest
import yaml
from conftest import TINY_OVERRIDES, run_recipe, tiny_config

from torchrl_dsc.checkpoint import CheckpointError, load_checkpoint
from torchrl_dsc.trainer import RunDirectoryInUse, Trainer


def _episodes(path):
    with open(path, newline="") as f:
        return [int(r["episode"]) for r in csv.DictReader(f)]


def _one_line(proc):
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def test_a_used_run_directory_is_refused_unless_asked_to_overwrite(tmp_path):
    """Item 1: a second run into the directory without resume=auto used to wipe it (rc 0, 10 rows -> 1)."""
    Trainer(tiny_config(episodes=2), tmp_path).train()
    again = run_recipe("dsc", *TINY_OVERRIDES, "episodes=1", f"hydra.run.dir={tmp_path}")
    assert again.returncode == 2
    line = _one_line(again)
    assert "resume=auto" in line and "another directory" in line and str(tmp_path) in line
    assert _episodes(tmp_path / "metrics.csv") == [1, 2]
    assert load_checkpoint(tmp_path / "checkpoint.pt")["episode"] == 2
    with pytest.raises(RunDirectoryInUse, match="already holds a run"):  # the Python API refuses it too
        Trainer(tiny_config(episodes=1), tmp_path)

    (tmp_path / "notes.txt").write_text("mine")
    Trainer(tiny_config(episodes=1, overwrite=True), tmp_path).train()  # asked explicitly: started afresh
    assert _episodes(tmp_path / "metrics.csv") == [1]
    assert load_checkpoint(tmp_path / "checkpoint.pt")["episode"] == 1
    assert (tmp_path / "notes.txt").read_text() == "mine"  # only the run's own files were removed


def test_resume_refuses_another_configuration_naming_each_key(tmp_path):
    """Item 2: another seed, layout and episode length were accepted and mixed into metrics.csv."""
    Trainer(tiny_config(episodes=1), tmp_path).train()
    other = tiny_config(episodes=2, resume="auto", seed=3, **{"task.max_episode_steps": 40,
                                                              "task.layout": "#######|#S...G#|#.....#|#######"})
    with pytest.raises(CheckpointError) as info:
        Trainer(other, tmp_path)
    message = str(info.value)
    assert "seed=0 in the checkpoint, 3 now" in message
    assert "task.max_episode_steps=50 in the checkpoint, 40 now" in message and "task.layout=" in message
    assert "\n" not in message
    assert _episodes(tmp_path / "metrics.csv") == [1]
    # Keys that only say how long to train, how often to save / evaluate and where to log may change.
    safe = tiny_config(episodes=2, resume="auto", checkpoint_interval=5, checkpoint_minutes=3.0, eval_interval=2,
                       progress=False, num_threads=1, **{"logger.backend": "csv"})
    Trainer(safe, tmp_path).train()
    assert _episodes(tmp_path / "metrics.csv") == [1, 2]


def test_resume_auto_without_a_checkpoint_keeps_the_metrics(tmp_path):
    """Item 9: resume=auto in a directory with metrics but no checkpoint used to start afresh and empty them."""
    Trainer(tiny_config(episodes=2), tmp_path).train()
    (tmp_path / "checkpoint.pt").unlink()
    before = (tmp_path / "metrics.csv").read_text()
    with pytest.raises(RunDirectoryInUse, match="no checkpoint.pt to continue from.*overwrite=true"):
        Trainer(tiny_config(episodes=3, resume="auto"), tmp_path)
    assert (tmp_path / "metrics.csv").read_text() == before
    trainer = Trainer(tiny_config(episodes=1, resume="auto", overwrite=True), tmp_path)  # asked: start afresh
    assert trainer.episode == 0 and _episodes(tmp_path / "metrics.csv") == []
    trainer.close()


def test_a_checkpoint_from_elsewhere_is_not_mixed_into_a_used_directory(tmp_path):
    Trainer(tiny_config(episodes=1), tmp_path / "a").train()
    Trainer(tiny_config(episodes=2), tmp_path / "b").train()
    with pytest.raises(RunDirectoryInUse, match="already holds a run"):
        Trainer(tiny_config(episodes=3, resume=str(tmp_path / "a" / "checkpoint.pt")), tmp_path / "b")
    assert _episodes(tmp_path / "b" / "metrics.csv") == [1, 2]
    forked = Trainer(tiny_config(episodes=2, resume=str(tmp_path / "a")), tmp_path / "c")  # a new directory: fine
    assert forked.episode == 1
    forked.close()


def test_rewrites_on_resume_go_through_a_temporary_file(tmp_path, monkeypatch):
    """Item 10: metrics.csv and the logger's CSV files were rewritten in place; a failure in the middle (a full disk)
    lost the rows."""
    trainer = Trainer(tiny_config(episodes=3, checkpoint_interval=1), tmp_path)
    trainer.train()
    payload = load_checkpoint(tmp_path / "checkpoint.pt")
    import torch

    payload["episode"] = 2  # as if killed after episode 3's row but before its checkpoint
    torch.save(payload, tmp_path / "checkpoint.pt")
    logged = tmp_path / "logs" / "dsc" / "scalars" / "train" / "return.csv"
    inode = os.stat(logged).st_ino
    before = (tmp_path / "metrics.csv").read_text()

    def full_disk(self, rows):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(csv.DictWriter, "writerows", full_disk)
    with pytest.raises(OSError):
        Trainer(tiny_config(episodes=3, resume="auto"), tmp_path)
    assert (tmp_path / "metrics.csv").read_text() == before
    monkeypatch.undo()

    resumed = Trainer(tiny_config(episodes=3, resume="auto"), tmp_path)
    assert _episodes(tmp_path / "metrics.csv") == [1, 2]
    assert [line.split(",")[0] for line in logged.read_text().split()] == ["1", "2"]
    assert os.stat(logged).st_ino != inode  # a new file renamed over the old one
    assert not list(tmp_path.rglob(".*.tmp-*"))
    resumed.close()


def test_a_resume_keeps_the_first_command_line(tmp_path):
    """Item 10: .hydra/overrides.yaml was overwritten by the resume's; now the resume's record goes beside it."""
    Trainer(tiny_config(episodes=1), tmp_path).train()
    (tmp_path / ".hydra").mkdir()
    first = ["+task=point_maze", "episodes=1", "seed=0"]
    (tmp_path / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(first))
    run_recipe("dsc", *TINY_OVERRIDES, "episodes=2", "resume=auto", f"hydra.run.dir={tmp_path}", check=True)
    assert yaml.safe_load((tmp_path / ".hydra" / "overrides.yaml").read_text()) == first
    relaunches = sorted((tmp_path / ".hydra").glob("relaunch_*"))
    assert len(relaunches) == 1
    assert {"episodes=2", "resume=auto"} <= set(yaml.safe_load((relaunches[0] / "overrides.yaml").read_text()))
    assert _episodes(tmp_path / "metrics.csv") == [1, 2]
