"""Issue 23 items 1, 2, 9 and 10: a used run directory is never wiped or mixed silently; a resume refuses another
configuration, naming each key; rewrites go through a temporary file; Hydra's record keeps the first command line."""

import csv
import errno
import os

import pytest
import torch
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


# ---------------------------------------------------------------------------------- every method's trainer
def _dsc(episodes, **kw):
    return Trainer, tiny_config(episodes=episodes, **kw)


def _hac(episodes, **kw):
    from torchrl_dsc.baselines import HACConfig, HACRunConfig, HACTrainer
    from torchrl_dsc.config import TaskConfig

    task = TaskConfig(name="point_maze", layout="######|#S..G#|#....#|######", cell_size=1.0, max_episode_steps=10)
    return HACTrainer, HACRunConfig(task=task, hac=HACConfig(subgoal_horizon=3, batch_size=16, learning_starts=8,
                                                             updates_per_episode=2),
                                    episodes=episodes, progress=False, plots=False, **kw)


def _ppoc(episodes, **kw):
    from torchrl_dsc.baselines.ppoc import PPOCAgentConfig, PPOCConfig, PPOCTrainer
    from torchrl_dsc.config import TaskConfig

    task = TaskConfig(name="point_maze", layout="#######|#S...G#|#######", cell_size=1.0, max_episode_steps=20)
    return PPOCTrainer, PPOCConfig(task=task, agent=PPOCAgentConfig(rollout_steps=16, epochs=1, hidden_sizes=[8]),
                                   episodes=episodes, progress=False, plots=False, **kw)


@pytest.mark.parametrize("method", [_dsc, _hac, _ppoc], ids=["dsc", "hac", "ppoc"])
def test_every_trainer_refuses_a_used_run_directory(method, tmp_path):
    """One run-directory rule for DSC, HAC and PPOC (HAC's trainer used to start afresh in a used directory and
    empty its metrics.csv)."""
    trainer_class, cfg = method(2)
    trainer_class(cfg, tmp_path).train()
    before = (tmp_path / "metrics.csv").read_text()
    with pytest.raises(RunDirectoryInUse, match="already holds a run.*resume=auto"):
        trainer_class(method(1)[1], tmp_path)
    (tmp_path / "checkpoint.pt").rename(tmp_path / "elsewhere.pt")
    with pytest.raises(RunDirectoryInUse, match="no checkpoint.pt to continue from"):
        trainer_class(method(3, resume="auto")[1], tmp_path)
    assert (tmp_path / "metrics.csv").read_text() == before
    trainer_class(method(1, overwrite=True)[1], tmp_path).train()  # asked explicitly: started afresh
    assert _episodes(tmp_path / "metrics.csv") == [1]
    assert (tmp_path / "elsewhere.pt").exists()  # only the run's own files were removed


@pytest.mark.parametrize("method", [_hac, _ppoc], ids=["hac", "ppoc"])
def test_a_stop_request_leaves_a_checkpoint_that_resumes_exactly(method, tmp_path, monkeypatch):
    """SIGTERM in episode 2 stops the baselines' loops at that episode's end with a checkpoint; resume=auto then
    writes the rows the uninterrupted run writes (time columns aside)."""
    import signal

    from torchrl_dsc.trainer import TrainingInterrupted

    torch.set_num_threads(1)
    trainer_class, cfg = method(3, checkpoint_interval=0, seed=2)
    trainer_class(cfg, tmp_path / "straight").train()
    trainer = trainer_class(method(3, checkpoint_interval=0, seed=2)[1], tmp_path / "stopped")
    end_episode = trainer._end_episode

    def signal_in_episode_two(*args):
        if trainer.episode == 1:
            signal.raise_signal(signal.SIGTERM)
        return end_episode(*args)
    monkeypatch.setattr(trainer, "_end_episode", signal_in_episode_two)
    with pytest.raises(TrainingInterrupted) as stop:
        trainer.train()
    assert stop.value.exit_code == 143 and stop.value.episode == 2
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    assert load_checkpoint(tmp_path / "stopped" / "checkpoint.pt")["episode"] == 2
    trainer_class(method(3, checkpoint_interval=0, seed=2, resume="auto")[1], tmp_path / "stopped").train()

    def rows(run):
        with open(tmp_path / run / "metrics.csv", newline="") as f:
            return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in csv.DictReader(f)]
    assert rows("stopped") == rows("straight") and len(rows("straight")) == 3
