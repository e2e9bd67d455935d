"""Fixed Reacher and Ant-Maze: fixed target, reaching it, uniform starts, walls, goal events."""

import math

import numpy as np
import pytest
import torch

from torchrl_dsc.envs import make_core


def _ik(x, y, l1=0.12, l2=0.12):
    q2 = math.acos(max(-1.0, min(1.0, (x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2))))
    return math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2)), q2


def test_reacher_target_is_fixed_within_a_seed_and_drawn_per_seed():
    env = make_core("reacher", seed=0)
    target = np.array(env.target)
    assert env.task_info.goal_test.center == pytest.approx(tuple(target))
    joints = []
    for seed in range(8):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_allclose(obs[:2] + obs[6:8], target, atol=1e-6)  # fingertip + to_target
        joints.append(obs[2:4])
        for _ in range(5):
            obs, *_ = env.step(np.random.default_rng(seed).uniform(-1, 1, 2).astype(np.float32))
        np.testing.assert_allclose(obs[:2] + obs[6:8], target, atol=1e-6)
    assert np.ptp(np.array(joints), axis=0).min() > 0.5  # the joints are redrawn every episode
    targets = {tuple(np.round(make_core("reacher", seed=s).target, 6)) for s in range(4)}
    assert len(targets) == 4
    assert make_core("reacher", seed=3).target == make_core("reacher", seed=3).target
    for t in targets:
        assert 0.05 - 1e-9 <= math.hypot(*t) <= 0.20 + 1e-9  # dm_control's target annulus


def test_reacher_observation_is_the_arm_geometry():
    env = make_core("reacher", seed=0)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        q1, q2 = float(obs[2]), float(obs[3])
        finger = 0.12 * np.array([math.cos(q1), math.sin(q1)]) + 0.12 * np.array(
            [math.cos(q1 + q2), math.sin(q1 + q2)]
        )
        np.testing.assert_allclose(obs[:2], finger, atol=1e-5)
        assert -math.pi <= q1 <= math.pi and abs(q2) <= math.radians(160) + 1e-6


def test_reacher_pd_controller_reaches_the_target_and_the_episode_ends():
    env = make_core("reacher", seed=0)
    info = env.task_info
    q1_star, q2_star = _ik(*env.target)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        assert not bool(info.goal_test(torch.as_tensor(obs)))
        for _ in range(info.max_episode_steps):
            e1 = math.remainder(q1_star - float(obs[2]), 2 * math.pi)
            e2 = q2_star - float(obs[3])
            action = np.clip([8 * e1 - obs[4], 8 * e2 - obs[5]], -1, 1).astype(np.float32)
            obs, reward, terminated, _, _ = env.step(action)
            assert bool(info.goal_test(torch.as_tensor(obs))) == terminated
            if terminated:
                break
        assert terminated and reward == 0.0
        assert np.linalg.norm(obs[6:8]) <= 0.05 + 0.01


def test_reacher_dense_reward_and_bad_actions():
    env = make_core("reacher", seed=0, dense_reward=True)
    obs, _ = env.reset(seed=0)
    obs, reward, *_ = env.step(np.zeros(2, np.float32))
    assert reward == pytest.approx(-float(np.linalg.norm(obs[6:8])), abs=1e-6)
    assert reward == pytest.approx(-float(env.task_info.goal_test.distance(torch.as_tensor(obs))), abs=1e-6)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))


def test_ant_uniform_start_covers_the_maze_and_never_a_wall():
    env = make_core("ant_maze")
    layout, clearance = env.layout, env.wall_clearance
    cells = set()
    for seed in range(150):
        obs, _ = env.reset(seed=seed, options={"uniform_start": True})
        x, y = float(obs[0]), float(obs[1])
        row, col = layout.cell_of(x, y)
        assert not layout.is_wall(row, col)
        assert layout.distance_to_wall(x, y) >= clearance
        assert math.dist((x, y), layout.goal) > env.goal_radius
        cells.add((row, col))
    assert cells == set(layout.free_cells)
    obs, _ = env.reset(seed=0)  # without the option: the U-maze start
    assert np.abs(obs[:2]).max() <= 0.1 + 1e-6


def test_ant_stays_inside_the_maze_and_on_the_floor():
    env = make_core("ant_maze")
    layout = env.layout
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    assert env.task_info.start_observations.shape == (1, 29)
    lowest = np.inf
    for _ in range(400):
        obs, reward, terminated, _, _ = env.step(rng.uniform(-1, 1, 8).astype(np.float32))
        assert not layout.is_wall(*layout.cell_of(float(obs[0]), float(obs[1])))
        lowest = min(lowest, float(obs[2]))
        assert reward == -1.0 and not terminated
    assert lowest > 0.2  # the torso (radius 0.25) never sinks through the floor
    assert np.all(np.isfinite(obs))


def test_ant_goal_event_and_dense_reward():
    env = make_core("ant_maze", dense_reward=True)
    info = env.task_info
    assert info.goal_test.center == (0.0, 4.0)
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, _, _ = env.step(np.zeros(8, np.float32))
    assert reward == pytest.approx(-math.dist(obs[:2], (0.0, 4.0)), abs=1e-5) and not terminated
    sparse = make_core("ant_maze")
    sparse.reset(seed=0)
    sparse.data.qpos[:2] = (0.1, 3.9)  # put the ant on the goal
    obs, reward, terminated, _, _ = sparse.step(np.zeros(8, np.float32))
    assert terminated and reward == 0.0 and bool(info.goal_test(torch.as_tensor(obs)))
    with pytest.raises(ValueError, match="finite"):
        sparse.step(np.full(8, np.inf, np.float32))
    with pytest.raises(ValueError, match="shape"):
        sparse.step(np.zeros(2, np.float32))


def test_ant_walls_are_solid():
    import mujoco

    env = make_core("ant_maze")
    model, data = env.model, env.data
    walls = {
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"wall{i}")
        for i in range(len(env.layout.wall_rects()))
    }
    env.reset(seed=0)
    data.qvel[1] = 6.0  # thrown at the inner wall (y from 1 to 3) at 6 units/s
    touched, top = 0, -np.inf
    for _ in range(60):
        obs, *_ = env.step(np.zeros(8, np.float32))
        touched += any(c.geom1 in walls or c.geom2 in walls for c in data.contact[: data.ncon])
        top = max(top, float(obs[1]))
    assert touched > 0
    assert top < 1.0 - 0.25 + 0.05  # the torso sphere never gets into the wall
    for vz in (4.0, 6.0, 8.0):  # nor over it: a jump at the wall (1-high walls let vz = 6 land in the goal room)
        env.reset(seed=0)
        data.qvel[1], data.qvel[2] = 4.0, vz
        top = max(float(env.step(np.zeros(8, np.float32))[0][1]) for _ in range(100))
        assert top < 1.0 - 0.25 + 0.05, vz
