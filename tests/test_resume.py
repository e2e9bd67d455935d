"""Issue 23 items 3 and 4: a killed-and-resumed run is the uninterrupted run; SIGTERM and SIGINT write a checkpoint
at the next step and exit cleanly; checkpoints also come by wall time."""

import csv
import signal
import subprocess
import sys
import time

import pytest
import torch
from conftest import REPO, TINY_OVERRIDES, tiny_config

from torchrl_dsc.checkpoint import load_checkpoint
from torchrl_dsc.trainer import Trainer, TrainingInterrupted


def _rows(path, drop_time=True):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if not (drop_time and k.startswith("time/"))} for r in csv.DictReader(f)]


class _Killed(Exception):
    pass


def test_a_killed_and_resumed_run_equals_the_straight_run(tmp_path):
    """Killed after episode 7 (its last checkpoint at episode 6), resumed with another checkpoint interval: every
    metrics row equals the straight run's, time columns aside, through options joining before and after the
    checkpoint. (Before: the first episode after a resume started from another state.)"""
    torch.set_num_threads(1)
    episodes = 10
    Trainer(tiny_config(episodes=episodes, seed=1), tmp_path / "straight").train()

    killed = Trainer(tiny_config(episodes=episodes, seed=1, checkpoint_interval=3), tmp_path / "killed")
    append = killed._append_metrics

    def dies_after_episode_7(row):
        append(row)
        if row["episode"] == 7:
            raise _Killed  # as SIGKILL: no further checkpoint
    killed._append_metrics = dies_after_episode_7
    with pytest.raises(_Killed):
        killed.train()
    killed.close()
    assert load_checkpoint(tmp_path / "killed" / "checkpoint.pt")["episode"] == 6
    assert len(_rows(tmp_path / "killed" / "metrics.csv")) == 7

    resumed = Trainer(tiny_config(episodes=episodes, seed=1, checkpoint_interval=4, resume="auto"), tmp_path / "killed")
    assert resumed.episode == 6
    resumed.train()
    straight, again = _rows(tmp_path / "straight" / "metrics.csv"), _rows(tmp_path / "killed" / "metrics.csv")
    assert [int(r["options/count"]) for r in straight][-1] >= 2  # options joined before and after the checkpoint
    assert again == straight


def test_a_resumed_run_can_train_longer_exactly(tmp_path):
    """The checkpoint written at the end is exact too: 4 episodes then 3 more equal 7 straight."""
    torch.set_num_threads(1)
    Trainer(tiny_config(episodes=7, seed=2), tmp_path / "straight").train()
    Trainer(tiny_config(episodes=4, seed=2), tmp_path / "twice").train()
    Trainer(tiny_config(episodes=7, seed=2, resume="auto"), tmp_path / "twice").train()
    assert _rows(tmp_path / "twice" / "metrics.csv") == _rows(tmp_path / "straight" / "metrics.csv")


def _record_saves(trainer, monkeypatch):
    saved = []
    save = trainer.save

    def recording(path=None):
        saved.append((trainer.episode, trainer.episode_steps))
        return save(path)
    monkeypatch.setattr(trainer, "save", recording)
    return saved


def test_checkpoints_come_by_wall_time(tmp_path, monkeypatch):
    """checkpoint_minutes: a checkpoint at the first episode end that long after the last one, whatever
    checkpoint_interval says (0 here)."""
    trainer = Trainer(tiny_config(episodes=3, checkpoint_interval=0, checkpoint_minutes=1e-5), tmp_path / "timed")
    saved = _record_saves(trainer, monkeypatch)
    trainer.train()
    assert saved == [(1, 0), (2, 0), (3, 0)]  # at each episode end (the last one is also the final checkpoint)

    quiet = Trainer(tiny_config(episodes=2, checkpoint_interval=0, checkpoint_minutes=0), tmp_path / "quiet")
    saved = _record_saves(quiet, monkeypatch)
    quiet.train()
    assert saved == [(2, 0)]  # only the final one


def test_a_stop_request_checkpoints_at_the_next_step(tmp_path, monkeypatch):
    """In the loop: the request is served at the next step, mid-episode; the resumed run begins that episode again
    from its start state and finishes with every row once."""
    trainer = Trainer(tiny_config(episodes=4, checkpoint_interval=0, checkpoint_minutes=0), tmp_path)
    start = trainer.collector.current_observation.clone()
    learn = trainer.agent.learn
    calls = {"n": 0}

    def learn_then_signal(batch):
        calls["n"] += 1
        if calls["n"] == 12:
            signal.raise_signal(signal.SIGTERM)
        return learn(batch)
    monkeypatch.setattr(trainer.agent, "learn", learn_then_signal)
    with pytest.raises(TrainingInterrupted) as info:
        trainer.train()
    stop = info.value
    assert stop.signum == signal.SIGTERM and stop.exit_code == 143
    payload = load_checkpoint(tmp_path / "checkpoint.pt")
    assert (payload["episode"], payload["episode_steps"], payload["total_steps"]) == (0, 12, 12)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handlers are put back

    resumed = Trainer(tiny_config(episodes=4, resume="auto"), tmp_path)
    assert torch.equal(resumed.collector.current_observation, start)  # the interrupted episode starts again
    resumed.train()
    assert [int(r["episode"]) for r in _rows(tmp_path / "metrics.csv")] == [1, 2, 3, 4]


@pytest.mark.parametrize("signum,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigterm_and_sigint_save_and_exit_cleanly(signum, code, tmp_path):
    """Issue 23 items 4 and 9: no periodic checkpoint here, yet the signal leaves one; one line, no traceback, exit
    code 128 + the signal; resume=auto then completes the run with every episode once."""
    cmd = [sys.executable, str(REPO / "recipes" / "dsc.py"), *TINY_OVERRIDES, "episodes=200", "checkpoint_interval=0",
           "checkpoint_minutes=0", f"hydra.run.dir={tmp_path}"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    metrics = tmp_path / "metrics.csv"
    deadline = time.time() + 300
    try:
        while time.time() < deadline and not (metrics.exists() and len(_rows(metrics)) >= 2):
            time.sleep(0.2)
        assert metrics.exists(), "the run never started"
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == code, err
    assert len(lines) == 1 and lines[0].startswith(f"stopped by {signal.Signals(signum).name}"), err
    assert "resume=auto" in lines[0]
    payload = load_checkpoint(tmp_path / "checkpoint.pt")
    rows = _rows(metrics)
    assert payload["episode"] == len(rows) and payload["total_steps"] >= int(rows[-1]["steps"])

    done = len(rows) + 1
    Trainer(tiny_config(episodes=done, resume="auto"), tmp_path).train()
    assert [int(r["episode"]) for r in _rows(metrics)] == list(range(1, done + 1))


def test_uniform_starts_cover_exactly_their_episodes_also_after_a_resume(tmp_path):
    """task.uniform_start_episodes=N (Ant-Maze's appendix A.3): episodes 1..N start anywhere, later ones at the start
    cell; the reset options took effect one episode late, so N + 1 episodes started uniformly."""
    def starts(run_dir, episodes, **kw):
        trainer = Trainer(tiny_config(episodes=episodes, seed=4, **{"task.uniform_start_episodes": 2}, **kw), run_dir)
        seen = [trainer.collector.current_observation[0, :2].tolist()]
        end_episode = trainer._end_episode

        def recording(nxt):
            row = end_episode(nxt)
            seen.append(trainer.collector.current_observation[0, :2].tolist())
            return row
        trainer._end_episode = recording
        trainer.train()
        return seen[:-1]  # the start of each episode trained

    straight = starts(tmp_path / "straight", 4)
    at_start = [abs(x) <= 0.1 and abs(y) <= 0.1 for x, y in straight]  # the start cell (0, 0), reset noise 0.1
    assert at_start == [False, False, True, True], straight
    first = starts(tmp_path / "resumed", 1)
    assert first + starts(tmp_path / "resumed", 4, resume="auto") == straight
