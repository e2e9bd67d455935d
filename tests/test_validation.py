"""Bad input fails before any work: a clear one-line message naming the key, a non-zero exit, no traceback."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, TINY_OVERRIDES

BAD = [
    ("task.gestation_period=0", "task.gestation_period"),
    ("agent.buffer_size=0", "agent.buffer_size"),
    ("options.nu=1.5", "options.nu"),
    ("policy_over_options.eps_end=1.2", "policy_over_options.eps_end"),
    ("episodes=-3", "episodes"),
    ("device=cuda:7", "device"),
    ("agent.algorithm=sac", "agent.algorithm"),
    ("seed=abc", "seed"),
    ("agent.not_a_key=1", "not_a_key"),
    ("task.option_timeout=0", "task.option_timeout"),
    ("logger.backend=paper", "logger.backend"),
    ("agent.tau=0", "agent.tau"),
]


def test_ten_bad_configurations_exit_nonzero_naming_the_key(tmp_path):
    procs = []
    for i, (override, _) in enumerate(BAD):
        cmd = [sys.executable, str(REPO / "recipes" / "dsc.py"), *TINY_OVERRIDES, override,
               f"hydra.run.dir={tmp_path / str(i)}"]
        procs.append(subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    for (override, key), proc in zip(BAD, procs):
        out, err = proc.communicate(timeout=300)
        text = out + err
        assert proc.returncode != 0, override
        assert key in text, (override, text)
        assert "Traceback" not in text, (override, text)
        # Nothing was trained: no metrics were written.
    assert not any((tmp_path / str(i) / "metrics.csv").exists() for i in range(len(BAD)))


def test_unknown_task_lists_the_tasks(tmp_path):
    proc = subprocess.run([sys.executable, str(REPO / "recipes" / "dsc.py"), "+task=point_mze"], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "point_maze" in proc.stderr + proc.stdout and "four_rooms_key" in proc.stderr + proc.stdout


def test_missing_task_says_how_to_choose_one():
    proc = subprocess.run([sys.executable, str(REPO / "recipes" / "dsc.py")], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2
    assert "+task=" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("key,value", [("task.buffer_length", 0), ("options.svm_gamma", "wide"),
                                       ("task.cell_size", -1.0), ("eval_rollouts", 0),
                                       ("task.target_size", -1.0), ("task.target_size", 0.01)])
def test_validate_names_key_value_and_allowed(key, value, tiny_cfg):
    from torchrl_dsc.config import ConfigError, validate

    with pytest.raises(ConfigError) as info:
        validate(tiny_cfg(**{key: value}))
    assert info.value.key == key and str(value) in str(info.value)


def _error_line(text):
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in text, text
    return lines[0]


ONE_LINE = [  # issue 23 items 7, 8 and 9: each ended with rc 1 over several lines, or ran with exit 0
    ("episodes=abc", "episodes=abc"),
    ("agent.actorlr=1e-3", "did you mean agent.actor_lr?"),
    ("+agent.actorlr=1e-3", "did you mean agent.actor_lr?"),
    ("++policy_over_options.learning_rate=1", "policy_over_options.learning_rate"),
    ("seed=[1", "cannot parse"),
    ("agent.batch_size=200 agent.buffer_size=100", "agent.batch_size"),
    ("policy_over_options.batch_size=20 policy_over_options.buffer_size=10", "policy_over_options.batch_size"),
]


def test_command_line_mistakes_end_in_one_line_and_exit_code_2(tmp_path):
    procs = []
    for i, (override, _) in enumerate(ONE_LINE):
        cmd = [sys.executable, str(REPO / "recipes" / "dsc.py"), *TINY_OVERRIDES, *override.split(),
               f"hydra.run.dir={tmp_path / str(i)}"]
        procs.append(subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    for (override, expected), proc in zip(ONE_LINE, procs):
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 2, (override, err)
        assert expected in _error_line(err), (override, err)
    assert not any((tmp_path / str(i) / "metrics.csv").exists() for i in range(len(ONE_LINE)))


def _immutable(path):
    """Make ``path`` unwritable, for this user: chmod, or for root (whom permissions do not stop) chattr +i."""
    if os.geteuid() != 0:
        path.chmod(0o555)
        return lambda: path.chmod(0o755)
    if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
        pytest.skip("running as root without chattr +i: cannot make a read-only directory")
    return lambda: subprocess.run(["chattr", "-i", str(path)], check=True)


def test_a_read_only_run_directory_ends_in_one_line(tmp_path):
    """Issue 23 items 8 and 9: a read-only directory failed inside Hydra with a 32-line traceback."""
    parent = tmp_path / "read_only"
    parent.mkdir()
    undo = _immutable(parent)
    try:
        proc = subprocess.run([sys.executable, str(REPO / "recipes" / "dsc.py"), *TINY_OVERRIDES,
                               f"hydra.run.dir={parent / 'run'}"], cwd=REPO, capture_output=True, text=True,
                              timeout=300)
    finally:
        undo()
    assert proc.returncode == 2
    line = _error_line(proc.stderr)
    assert str(parent / "run") in line and "hydra.run.dir" in line


def _run_in_process(cfg, run_dir, capsys):
    sys.path.insert(0, str(REPO / "recipes"))
    try:
        from _common import run
    finally:
        sys.path.remove(str(REPO / "recipes"))
    with pytest.raises(SystemExit) as info:
        run(cfg, str(run_dir))
    return info.value.code, capsys.readouterr().err


def test_a_full_disk_ends_in_one_line(tmp_path, tiny_cfg, monkeypatch, capsys):
    """Issue 23 item 6: OSError [Errno 28] ended with a traceback and rc 1; the checkpoint before stays, no temporary
    file is left."""
    from test_checkpoint import _full_disk_save

    from torchrl_dsc.checkpoint import load_checkpoint

    cfg = tiny_cfg(episodes=3, checkpoint_interval=1)
    save = __import__("torch").save
    calls = {"n": 0}

    def save_then_fill_the_disk(obj, f):  # the first checkpoint is written, the second finds the disk full
        if ".checkpoint.pt.tmp" in str(getattr(f, "name", f)):
            calls["n"] += 1
            if calls["n"] > 1:
                return _full_disk_save(obj, f)
        return save(obj, f)
    monkeypatch.setattr("torchrl_dsc.checkpoint.torch.save", save_then_fill_the_disk)
    code, err = _run_in_process(cfg, tmp_path, capsys)
    assert code == 2
    line = _error_line(err)
    assert "No space left on device" in line and "checkpoint.pt" in line
    monkeypatch.undo()
    assert load_checkpoint(tmp_path / "checkpoint.pt")["episode"] == 1
    assert not list(tmp_path.glob(".*.tmp-*"))


def test_non_finite_training_ends_in_one_line(tmp_path, tiny_cfg, monkeypatch, capsys):
    """Issue 23 item 6: NonFiniteError ended with a traceback and rc 1."""
    from torchrl_dsc.agent import DSCAgent

    learn = DSCAgent.learn
    calls = {"n": 0}

    def diverging(self, batch):
        out = learn(self, batch)
        calls["n"] += 1
        if calls["n"] > 30 and out:
            out = {k: v * float("inf") for k, v in out.items()}
            from torchrl_dsc.agent import _check_finite

            _check_finite(out, "option 0")
        return out
    monkeypatch.setattr(DSCAgent, "learn", diverging)
    code, err = _run_in_process(tiny_cfg(episodes=3), tmp_path, capsys)
    assert code == 2
    line = _error_line(err)
    assert "is inf" in line and "agent.critic_lr" in line


def test_a_shape_mismatch_names_agent_hidden_sizes(tmp_path, tiny_cfg):
    """Issue 23 item 6: the message quoted torch's size mismatch without naming the key."""
    import torch

    from torchrl_dsc.checkpoint import CheckpointError, load_checkpoint
    from torchrl_dsc.trainer import Trainer

    Trainer(tiny_cfg(episodes=1), tmp_path).train()
    with pytest.raises(CheckpointError, match=r"agent.hidden_sizes=\[32, 32\] in the checkpoint, \[64\] now"):
        Trainer(tiny_cfg(episodes=2, resume="auto", **{"agent.hidden_sizes": [64]}), tmp_path)
    # A checkpoint whose stored config agrees but whose tensors do not (edited by hand, or from older code).
    payload = load_checkpoint(tmp_path / "checkpoint.pt")
    payload["config"]["agent"]["hidden_sizes"] = [64]
    torch.save(payload, tmp_path / "checkpoint.pt")
    with pytest.raises(CheckpointError) as info:
        Trainer(tiny_cfg(episodes=2, resume="auto", **{"agent.hidden_sizes": [64]}), tmp_path)
    assert "agent.hidden_sizes" in str(info.value) and "\n" not in str(info.value)


def test_a_hostile_checkpoint_ends_in_one_line_without_torch_advice(tmp_path):
    import torch

    from torchrl_dsc.checkpoint import FORMAT_VERSION

    torch.save({"format": "torchrl-dsc-checkpoint", "format_version": FORMAT_VERSION, "x": Path("y")},
               tmp_path / "checkpoint.pt")
    proc = subprocess.run([sys.executable, str(REPO / "recipes" / "dsc.py"), *TINY_OVERRIDES, "resume=auto",
                           f"hydra.run.dir={tmp_path}"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    line = _error_line(proc.stderr)
    assert "checkpoint.pt" in line and "weights_only" not in line
