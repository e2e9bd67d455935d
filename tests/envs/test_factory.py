"""make_env, task_info, the gymnasium ids and the TorchRL env's specs, resets and truncation."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import torchrl_dsc.envs as E
from torchrl_dsc.envs import GYM_IDS, TASKS, TaskInfo, make_env, task_info

EXPECTED = {
    "point_maze": ("torchrl_dsc/PointMaze-v0", 6, 2, 1000, (0, 1)),
    "four_rooms_key": ("torchrl_dsc/FourRoomsKey-v0", 7, 2, 5000, (0, 1, 2)),
    "point_e_maze": ("torchrl_dsc/PointEMaze-v0", 6, 2, 1500, (0, 1)),
    "reacher": ("torchrl_dsc/FixedReacher-v0", 8, 2, 500, (0, 1)),
    "ant_maze": ("torchrl_dsc/AntMaze-v0", 29, 8, 2000, (0, 1)),
}


def test_task_table():
    assert tuple(EXPECTED) == TASKS
    for task, (gym_id, obs_dim, act_dim, steps, idx) in EXPECTED.items():
        info = task_info(task)
        assert isinstance(info, TaskInfo) and info.name == task and GYM_IDS[task] == gym_id
        assert (info.obs_dim, info.action_dim, info.max_episode_steps, info.classifier_indices) == (
            obs_dim,
            act_dim,
            steps,
            idx,
        )
        assert len(info.observation_names) == obs_dim
        assert info.start_observations.dtype == np.float32 and info.start_observations.shape[1] == obs_dim
        assert info.map is not None and info.map.walls.shape[1] == 4
        # the nominal starts are not goals
        assert not info.goal_test(torch.as_tensor(info.start_observations)).any()
    assert task_info("point_e_maze").n_starts == 2
    names = task_info("four_rooms_key").observation_names
    assert names == ("x", "y", "has_key", "theta", "vx", "vy", "vtheta")
    fr = task_info("four_rooms_key").map
    assert fr.key is not None and fr.lock is not None
    assert task_info("four_rooms_key").goal_test.require_index == 2


@pytest.mark.parametrize("task", TASKS)
def test_make_env_passes_check_env_specs(task):
    env = make_env(task, seed=0)
    check_env_specs(env, seed=0)
    assert env.task_info.name == task
    td = env.rollout(4)
    assert td["next", "observation"].dtype == torch.float32
    assert td["next", "observation"].shape == (4, EXPECTED[task][1])
    assert td["next", "step_count"][:, 0].tolist() == [1, 2, 3, 4]
    assert (td["next", "reward"] == -1).all()
    assert env.action_spec.space.low.min() == -1 and env.action_spec.space.high.max() == 1


@pytest.mark.parametrize("task", TASKS)
def test_gymnasium_ids_pass_check_env(task):
    env = gym.make(GYM_IDS[task])
    assert env.spec.max_episode_steps == EXPECTED[task][3]
    assert isinstance(env.unwrapped.task_info, TaskInfo)
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=".*Box observation space (minimum|maximum) value is.*infinity"
        )
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)


def test_gymnasium_time_limit_and_registration_is_idempotent():
    env = gym.make(GYM_IDS["point_maze"], max_episode_steps=3)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]
    E.register_gym_envs()  # a second registration is a no-op


def test_torchrl_truncates_at_max_episode_steps_and_resets():
    env = make_env("point_maze", max_episode_steps=5)
    td = env.rollout(12, break_when_any_done=False)
    truncated = td["next", "truncated"][:, 0].tolist()
    assert truncated == [False] * 4 + [True] + [False] * 4 + [True] + [False] * 2
    assert td["next", "done"][:, 0].tolist() == truncated
    assert not td["next", "terminated"].any()
    assert td["next", "step_count"][:, 0].tolist() == [1, 2, 3, 4, 5, 1, 2, 3, 4, 5, 1, 2]


def test_torchrl_terminates_at_the_goal():
    from envs_waypoints import cell_path, waypoint_action

    env = make_env("point_maze", seed=0)
    layout = env.core.layout
    td = env.reset()
    route = cell_path(layout, td["observation"][:2].tolist(), layout.goal)
    for _ in range(100):
        x, y, th = td["observation"][:3].tolist()
        while len(route) > 1 and np.hypot(route[0][0] - x, route[0][1] - y) < 0.3:
            route.pop(0)
        td["action"] = torch.from_numpy(waypoint_action(x, y, th, *route[0]))
        td = env.step(td)
        if td["next", "done"]:
            break
        td = td["next"]
    assert td["next", "terminated"].item() and not td["next", "truncated"].item()
    assert td["next", "reward"].item() == 0.0
    assert env.task_info.goal_test(td["next", "observation"]).item()


def test_reset_tensordict_keys():
    env = make_env("point_e_maze", seed=0)
    starts = torch.as_tensor(env.task_info.start_observations[:, :2])
    for i in (1, 0, 1):
        reset_in = TensorDict({"start_index": torch.tensor(i, dtype=torch.int64)}, [])
        td = env.reset(reset_in)
        assert (td["observation"][:2] - starts[i]).abs().max() <= 0.1 + 1e-6
        assert "start_index" not in td  # consumed: it does not leak into later resets
    with pytest.raises(ValueError, match="start_index"):
        env.reset(TensorDict({"start_index": torch.tensor(5)}, []))
    with pytest.raises(ValueError, match="start_index"):
        env.reset(TensorDict({"start_index": torch.tensor(0.5)}, []))
    ant = make_env("ant_maze", seed=0)
    far = 0
    for _ in range(20):
        td = ant.reset(TensorDict({"uniform_start": torch.tensor(True)}, []))
        far += bool(td["observation"][:2].norm() > 1.0)
    assert far >= 10
    td = ant.reset()
    assert td["observation"][:2].norm() < 0.2


def test_automatic_resets_read_and_consume_root_options():
    env = make_env("point_e_maze", seed=0, max_episode_steps=2)
    top = torch.as_tensor(env.task_info.start_observations[1, :2])
    td = env.reset()
    starts = []
    for _ in range(12):
        td.set("action", torch.zeros(2))
        td.set("start_index", torch.tensor(1))  # as a collector writes its reset options before every step
        _, td = env.step_and_maybe_reset(td)
        if td["step_count"].item() == 0:
            starts.append((td["observation"][:2] - top).norm().item())
            assert "start_index" not in td and "_reset" not in td
    assert len(starts) == 6 and max(starts) <= 0.15  # every automatic reset took the top start
    # without the option the draws are uniform over both starts again
    td, firsts = env.reset(), []
    for _ in range(40):
        td.set("action", torch.zeros(2))
        _, td = env.step_and_maybe_reset(td)
        if td["step_count"].item() == 0:
            firsts.append((td["observation"][:2] - top).norm().item() <= 0.15)
    assert 0 < sum(firsts) < len(firsts)
    ant = make_env("ant_maze", seed=0, max_episode_steps=1)
    td, far = ant.reset(), 0
    for _ in range(10):
        td.set("action", torch.zeros(8))
        td.set("uniform_start", torch.tensor(True))
        _, td = ant.step_and_maybe_reset(td)
        far += bool(td["observation"][:2].norm() > 1.0)
    assert far >= 5


def test_seeding_matches_gymnasium_and_is_reproducible():
    a, b = make_env("point_e_maze", seed=7), make_env("point_e_maze", seed=7)
    oa, ob = a.reset()["observation"], b.reset()["observation"]
    assert torch.equal(oa, ob)
    g = gym.make(GYM_IDS["point_e_maze"])
    og, _ = g.reset(seed=7)
    np.testing.assert_array_equal(oa.numpy(), og)
    assert not torch.equal(make_env("point_e_maze", seed=8).reset()["observation"], oa)
    # the reacher's target follows make_env's seed
    assert make_env("reacher", seed=1).core.target != make_env("reacher", seed=2).core.target
    assert (
        make_env("reacher", seed=1).task_info.goal_test.center
        == task_info("reacher", seed=1).goal_test.center
    )


def test_dense_reward_through_make_env():
    env = make_env("point_maze", seed=0, dense_reward=True)
    td = env.rollout(5)
    dist = env.task_info.goal_test.distance(td["next", "observation"])
    torch.testing.assert_close(td["next", "reward"][:, 0], -dist)


def test_bad_inputs():
    with pytest.raises(ValueError, match="unknown task 'nope'; known tasks: point_maze, four_rooms_key"):
        make_env("nope")
    with pytest.raises(ValueError, match=r"unknown override\(s\) \['goal_radus'\].*allowed: .*goal_radius"):
        make_env("point_maze", goal_radus=1.0)
    with pytest.raises(ValueError, match="unknown task"):
        task_info("ant")
    env = make_env("point_maze")
    td = env.reset()
    td["action"] = torch.tensor([float("nan"), 0.0])
    with pytest.raises(ValueError, match="finite"):
        env.step(td)
    with pytest.raises(ValueError, match="row 1, column 2"):
        make_env("point_maze", layout="#####\n#Gx.#\n###.#\n#S..#\n#####", cell_size=4)


def test_overrides_build_a_new_maze():
    env = make_env("point_maze", layout="######\n#S..G#\n######", cell_size=2, max_episode_steps=50)
    assert env.task_info.goal_test.center == (6.0, 0.0) and env.max_episode_steps == 50
    check_env_specs(env)


def test_device_is_honoured():
    env = make_env("point_maze", device="cpu")
    td = env.rollout(2)
    assert td.device == torch.device("cpu") and td["next", "observation"].device.type == "cpu"
    if torch.cuda.is_available():
        env = make_env("point_maze", device="cuda")
        td = env.rollout(2)
        assert td["next", "observation"].device.type == "cuda"


def test_the_eval_env_is_the_same_task_with_other_starts():
    from torchrl_dsc.envs import make_eval_env

    train, test = make_env("reacher", seed=5), make_eval_env("reacher", seed=5)
    # the fixed target is the training env's (test rollouts judge success there), the start draws differ
    assert train.task_info.goal_test.center == test.task_info.goal_test.center
    assert make_env("reacher", seed=6).task_info.goal_test.center != train.task_info.goal_test.center
    assert not torch.equal(train.reset()["observation"], test.reset()["observation"])


def test_the_reacher_task_config_sets_the_goal_tolerance_of_both_envs():
    from pathlib import Path

    from omegaconf import OmegaConf

    from torchrl_dsc.config import TaskConfig
    from torchrl_dsc.tasks import make_task_envs

    conf = Path(__file__).parents[2] / "conf" / "task" / "reacher.yaml"
    task = OmegaConf.merge(OmegaConf.structured(TaskConfig), OmegaConf.load(conf))
    envs = make_task_envs(task, seed=0)
    train, test = envs.env, envs.eval_env
    # the original code's gym Reacher tolerance: fingertip within 0.02 of the target
    assert train.task_info.goal_test.radius == pytest.approx(0.02)
    assert test.task_info.goal_test.radius == pytest.approx(0.02)
    assert make_env("reacher", seed=0).task_info.goal_test.radius == pytest.approx(0.06)  # the env's default
