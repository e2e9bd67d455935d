"""Reliability: atomic checkpoints, resume after SIGKILL, clear errors for bad checkpoints, NaN guards, determinism."""

import csv
import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import REPO, TINY_OVERRIDES, tiny_config

from torchrl_dsc.agent import NonFiniteError
from torchrl_dsc.checkpoint import FORMAT_VERSION, CheckpointError, load_checkpoint, save_checkpoint
from torchrl_dsc.trainer import Trainer


def _episodes(path):
    with open(path, newline="") as f:
        return [int(r["episode"]) for r in csv.DictReader(f)]


def test_resume_after_sigkill_continues_at_the_checkpoint(tmp_path):
    cmd = [sys.executable, str(REPO / "recipes" / "dsc.py"), *TINY_OVERRIDES, "episodes=40",
           "checkpoint_interval=3", f"hydra.run.dir={tmp_path}"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = tmp_path / "checkpoint.pt"
    deadline = time.time() + 400
    try:
        # Kill it once a checkpoint exists and the run has gone past it.
        while time.time() < deadline:
            if ckpt.exists() and (tmp_path / "metrics.csv").exists():
                saved = load_checkpoint(ckpt)["episode"]
                if saved >= 3 and _episodes(tmp_path / "metrics.csv")[-1:] >= [saved + 1]:
                    break
            time.sleep(0.2)
        else:
            pytest.fail("the run never passed its first checkpoint")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    payload = load_checkpoint(ckpt)
    saved = payload["episode"]
    assert _episodes(tmp_path / "metrics.csv")[-1] > saved  # rows past the checkpoint exist before resuming

    # Resuming rebuilds exactly the saved options and classifiers.
    trainer = Trainer(tiny_config(episodes=saved + 2, resume=str(ckpt)), tmp_path)
    assert trainer.episode == saved
    agent_state = payload["agent"]
    assert len(trainer.agent.option_set) == len(agent_state["options"])
    for option, entry in zip(trainer.agent.option_set, agent_state["options"]):
        assert int(option.phase) == entry["phase"] and option.parent_index == entry["parent"]
        for key, value in option.state_dict().items():
            assert torch.equal(value, entry["state"][key]), key
    # And continues at the checkpoint's episode, with no gap and no duplicate row.
    trainer.train()
    assert _episodes(tmp_path / "metrics.csv") == list(range(1, saved + 3))
    # The TorchRL csv logger's scalars continue without duplicates too.
    logged = (tmp_path / "logs" / "dsc" / "scalars" / "train" / "return.csv").read_text().split()
    assert [int(line.split(",")[0]) for line in logged] == list(range(1, saved + 3))


def test_kill_during_checkpoint_write_keeps_the_previous_one(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"task": "point_maze", "method": "dsc", "episode": 1, "blob": torch.zeros(3)})
    script = (
        "import torch, sys\n"
        "from torchrl_dsc.checkpoint import save_checkpoint\n"
        "payload = {'task': 'point_maze', 'method': 'dsc', 'episode': 2, 'blob': torch.randn(150_000_000)}\n"
        "print('writing', flush=True)\n"
        f"save_checkpoint({str(path)!r}, payload)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    time.sleep(0.6)  # inside torch.save of a 600 MB tensor
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    payload = load_checkpoint(path)
    assert payload["episode"] == 1
    assert payload["blob"].shape == (3,)


def test_bad_checkpoints_are_refused_naming_the_file(tmp_path):
    good = tmp_path / "good.pt"
    save_checkpoint(good, {"task": "point_maze", "method": "dsc", "episode": 1})
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:40])
    with pytest.raises(CheckpointError, match="truncated.pt"):
        load_checkpoint(truncated)
    with pytest.raises(CheckpointError, match="good.pt.*four_rooms_key"):
        load_checkpoint(good, task="four_rooms_key")
    old = tmp_path / "old.pt"
    torch.save({"format": "torchrl-dsc-checkpoint", "format_version": FORMAT_VERSION + 1}, old)
    with pytest.raises(CheckpointError, match="old.pt.*format version"):
        load_checkpoint(old)
    with pytest.raises(CheckpointError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")


def test_resume_from_a_truncated_checkpoint_exits_with_a_message(tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"not a checkpoint")
    proc = subprocess.run([sys.executable, str(REPO / "recipes" / "dsc.py"), *TINY_OVERRIDES, "resume=auto",
                           f"hydra.run.dir={tmp_path}"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "checkpoint.pt" in proc.stderr and "Traceback" not in proc.stderr


def test_nan_observation_stops_after_saving_the_last_good_state(tmp_path):
    trainer = Trainer(tiny_config(episodes=3), tmp_path)
    core = trainer.env.core  # the simulation itself (the collector steps a TaskEnv through it, not env.step)
    original = core._advance
    calls = {"n": 0}

    def poisoned(action):
        obs, reward, terminated = original(action)
        calls["n"] += 1
        if calls["n"] == 20:
            obs[0] = float("nan")
        return obs, reward, terminated

    core._advance = poisoned
    with pytest.raises(NonFiniteError, match="observation"):
        trainer.train()
    payload = load_checkpoint(tmp_path / "checkpoint_last_good.pt")
    for entry in payload["agent"]["options"]:
        for value in entry["state"].values():
            if value.is_floating_point():
                assert torch.isfinite(value).all()


def test_same_seed_same_metrics(tmp_path):
    def run(d):
        Trainer(tiny_config(episodes=4, seed=3), tmp_path / d).train()
        with open(tmp_path / d / "metrics.csv", newline="") as f:
            return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in csv.DictReader(f)]

    assert run("a") == run("b")


def test_checkpoint_holds_no_pickled_objects(tmp_path):
    trainer = Trainer(tiny_config(episodes=1), tmp_path)
    trainer.train()
    # weights_only=True refuses arbitrary objects: loading proves the file holds none.
    payload = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert payload["episode"] == 1 and os.path.getsize(tmp_path / "checkpoint.pt") > 0


def test_a_second_trainer_in_the_same_run_directory_is_refused(tmp_path):
    from torchrl_dsc.trainer import RunDirectoryLocked

    first = Trainer(tiny_config(episodes=1), tmp_path)
    with pytest.raises(RunDirectoryLocked, match=str(tmp_path)):
        Trainer(tiny_config(episodes=1), tmp_path)
    del first


def test_nan_loss_points_to_the_last_checkpoint(tmp_path, monkeypatch):
    trainer = Trainer(tiny_config(episodes=3, checkpoint_interval=1), tmp_path)
    original = trainer.agent.stacked.update
    calls = {"n": 0}

    def diverging(batches):
        out = original(batches)
        calls["n"] += 1
        if trainer.episode >= 1 and calls["n"] > 40:
            out["loss_value"] = out["loss_value"] * float("inf")
        return out

    monkeypatch.setattr(trainer.agent.stacked, "update", diverging)
    with pytest.raises(NonFiniteError, match="checkpoint.pt") as info:
        trainer.train()
    assert not info.value.state_is_good
    assert load_checkpoint(tmp_path / "checkpoint.pt")["episode"] >= 1
    assert not (tmp_path / "checkpoint_last_good.pt").exists()


def test_buffer_state_holds_only_the_filled_rows(tmp_path):
    """A 1e6-capacity buffer with 100 transitions checkpoints as 100 rows (a saved slice would carry the whole
    allocated storage) and reloads to the same data and write cursor."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_dsc.checkpoint import buffer_state, load_buffer_state

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000_000), batch_size=4)
    rb.extend(TensorDict({"observation": torch.randn(100, 6), "next": {"reward": torch.randn(100, 1)}}, [100]))
    path = tmp_path / "buffer.pt"
    torch.save(buffer_state(rb), path)
    assert path.stat().st_size < 100_000  # 100 x 7 floats, not 1e6 x 7 (28 MB)
    fresh = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000_000), batch_size=4)
    load_buffer_state(fresh, torch.load(path, weights_only=True))
    assert len(fresh) == 100 and fresh.writer._cursor == rb.writer._cursor
    torch.testing.assert_close(fresh.storage._storage[:100]["observation"], rb.storage._storage[:100]["observation"])


def test_a_checkpoint_of_one_option_learner_is_refused_by_the_other(tmp_path):
    """A flat TD3 run written by the torchrl learner does not resume on the stacked one: refused naming the setting."""
    def cfg(learner, episodes):
        return tiny_config(episodes=episodes, method="td3", checkpoint_interval=1, resume="auto",
                           **{"agent.algorithm": "td3", "agent.learner": learner, "options.enabled": False})

    first = Trainer(cfg("torchrl", 1), tmp_path)
    assert first.agent.stacked is None
    first.train()
    with pytest.raises(CheckpointError, match="agent.learner=torchrl"):
        Trainer(cfg("stacked", 2), tmp_path)


def _full_disk_save(obj, f):
    """torch.save on a full disk: a partial write, then torch's own error over the OSError (as torch 2.x raises)."""
    f.write(b"partial checkpoint bytes")
    try:
        raise OSError(errno.ENOSPC, "No space left on device")
    except OSError:
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0") from None


def test_a_failed_write_removes_its_temporary_file_and_keeps_the_checkpoint(tmp_path, monkeypatch):
    """Issue 23 items 5 and 6: a full disk leaves no temporary file (they were never removed) and surfaces as the
    OSError naming the checkpoint, not as torch's 'unexpected pos'."""
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"task": "point_maze", "method": "dsc", "episode": 1})
    monkeypatch.setattr("torchrl_dsc.checkpoint.torch.save", _full_disk_save)
    with pytest.raises(OSError) as info:
        save_checkpoint(path, {"task": "point_maze", "method": "dsc", "episode": 2})
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]
    monkeypatch.undo()
    assert load_checkpoint(path)["episode"] == 1


def test_temporaries_of_killed_writes_are_removed_when_a_trainer_starts(tmp_path):
    """Issue 23 item 5: `.checkpoint.pt.tmp-<pid>` files of killed processes (and of killed metric rewrites) go."""
    stale = [tmp_path / ".checkpoint.pt.tmp-4242", tmp_path / ".metrics.csv.tmp-4242",
             tmp_path / "logs" / "dsc" / "scalars" / "train" / ".return.csv.tmp-4242"]
    for path in stale:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"x" * 1000)
    (tmp_path / "notes.txt").write_text("mine")
    trainer = Trainer(tiny_config(episodes=1), tmp_path)
    trainer.close()
    assert not any(p.exists() for p in stale)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_a_hostile_checkpoint_is_refused_in_one_line_without_torch_advice(tmp_path):
    """Issue 23 item 6: torch's error advises weights_only=False, the wrong advice for a file holding pickled
    objects; the message names the file, says what was wrong, in one line."""
    path = tmp_path / "checkpoint.pt"
    torch.save({"format": "torchrl-dsc-checkpoint", "format_version": FORMAT_VERSION, "payload": Path("x")}, path)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert str(path) in message and "pickled" in message
    assert "weights_only=False" not in message and "\n" not in message
