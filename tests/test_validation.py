"""Bad input fails before any work: a clear one-line message naming the key, a non-zero exit, no traceback."""

import subprocess
import sys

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
                                       ("task.cell_size", -1.0), ("eval_rollouts", 0)])
def test_validate_names_key_value_and_allowed(key, value, tiny_cfg):
    from torchrl_dsc.config import ConfigError, validate

    with pytest.raises(ConfigError) as info:
        validate(tiny_cfg(**{key: value}))
    assert info.value.key == key and str(value) in str(info.value)
