"""The point tasks: reaching the goal, walls, the lock and key, E-Maze starts, velocities, rewards."""

import math

import numpy as np
import pytest
import torch
from envs_waypoints import cell_path, drive, waypoint_action

from torchrl_dsc.envs import make_core

POINT_TASKS = ["point_maze", "point_e_maze", "four_rooms_key"]


def _xy_theta_index(env):
    return 3 if env.has_key_slot else 2


def _route(env, xy):
    """Waypoints from ``xy`` to the goal, through the key where there is one."""
    layout = env.layout
    if layout.key is None:
        return cell_path(layout, xy, layout.goal)
    return cell_path(layout, xy, layout.key) + cell_path(layout, layout.key, layout.goal)


@pytest.mark.parametrize("task", POINT_TASKS)
def test_waypoint_controller_reaches_the_goal_from_every_start(task):
    env = make_core(task)
    info = env.task_info
    for i in range(info.n_starts):
        for seed in range(3):
            obs, _ = env.reset(seed=seed, options={"start_index": i})
            assert np.abs(obs[:2] - info.start_observations[i, :2]).max() <= 0.1 + 1e-6
            steps, obs, terminated = drive(env, _route(env, obs[:2]), obs, theta_i=_xy_theta_index(env))
            assert terminated, (task, i, seed, obs)
            assert steps < info.max_episode_steps / 10
            assert bool(info.goal_test(torch.as_tensor(obs)))
            assert math.dist(obs[:2], info.goal_test.center) <= info.goal_test.radius


@pytest.mark.parametrize("task", POINT_TASKS)
def test_full_speed_into_walls_never_crosses_them(task):
    env = make_core(task)
    rects = env.layout.wall_rects()
    th_i = _xy_theta_index(env)
    rng = np.random.default_rng(0)
    ts = np.linspace(0.0, 1.0, 50)[:, None]
    blocked_steps = 0
    for episode in range(12):
        obs, _ = env.reset(seed=episode, options={"uniform_start": True})
        heading = rng.uniform(-np.pi, np.pi)
        for _ in range(4):  # turn in place to face a random direction
            err = math.remainder(heading - float(obs[th_i]), 2 * math.pi)
            obs, *_ = env.step(np.array([0.0, np.clip(err, -1, 1)], np.float32))
        for _ in range(60):  # then full speed ahead, with a little wobble
            prev = obs[:2].astype(np.float64)
            obs, *_ = env.step(np.array([1.0, rng.uniform(-0.05, 0.05)], np.float32))
            pts = prev + ts * (obs[:2] - prev)
            inside = (rects[:, 0] < pts[:, :1]) & (pts[:, :1] < rects[:, 2])
            inside &= (rects[:, 1] < pts[:, 1:]) & (pts[:, 1:] < rects[:, 3])
            assert not inside.any(), (task, episode, prev, obs[:2])
            blocked_steps += bool(np.all(obs[:2] == prev.astype(np.float32)))
    assert blocked_steps > 100  # the walls were actually hit, many times


def test_straight_into_a_wall_stops_and_stays():
    env = make_core("point_maze")
    obs, _ = env.reset(seed=0)
    for _ in range(3):  # face +y (the inner wall at y = 2)
        err = math.remainder(math.pi / 2 - float(obs[2]), 2 * math.pi)
        obs, *_ = env.step(np.array([0.0, np.clip(err, -1, 1)], np.float32))
    ys = []
    for _ in range(50):
        obs, reward, terminated, _, _ = env.step(np.array([1.0, 0.0], np.float32))
        ys.append(float(obs[1]))
    assert max(ys) < 2.0 and ys[-1] == ys[10] and max(ys) > 1.0
    assert obs[3] == 0 and obs[4] == 0  # no motion, no velocity
    assert reward == -1.0 and not terminated


def test_lock_needs_the_key():
    env = make_core("four_rooms_key")
    info, layout = env.task_info, env.layout
    obs, _ = env.reset(seed=0)
    # Straight to the lock through the bottom-left room's door, without the key.
    steps, obs, terminated = drive(
        env, cell_path(layout, obs[:2], layout.goal), obs, theta_i=3, max_steps=200
    )
    assert steps == 200 and not terminated
    assert math.dist(obs[:2], layout.goal) <= 0.6 and obs[2] == 0.0
    assert not bool(info.goal_test(torch.as_tensor(obs)))
    # Linger on the lock: still -1, still not over.
    for _ in range(5):
        obs, reward, terminated, _, _ = env.step(np.array([0.0, 0.5], np.float32))
        assert reward == -1.0 and not terminated
    # Fetch the key, come back: now it ends with reward 0.
    route = cell_path(layout, obs[:2], layout.key) + cell_path(layout, layout.key, layout.goal)
    steps, obs, terminated = drive(env, route, obs, theta_i=3, max_steps=500)
    assert terminated and obs[2] == 1.0
    assert bool(info.goal_test(torch.as_tensor(obs)))


def test_key_is_picked_up_within_its_radius_and_reset_clears_it():
    env = make_core("four_rooms_key")
    layout = env.layout
    obs, _ = env.reset(seed=1)
    seen_key_at = None
    route = cell_path(layout, obs[:2], layout.key)
    queue = list(route)
    for _ in range(300):
        while len(queue) > 1 and math.dist(queue[0], obs[:2]) < 0.3:
            queue.pop(0)
        prev_key = obs[2]
        obs, *_ = env.step(waypoint_action(float(obs[0]), float(obs[1]), float(obs[3]), *queue[0]))
        if obs[2] == 1.0 and prev_key == 0.0:
            seen_key_at = obs[:2].copy()
            break
    assert seen_key_at is not None and math.dist(seen_key_at, layout.key) <= 0.6
    obs, _ = env.reset()
    assert obs[2] == 0.0


def test_e_maze_uses_both_starts():
    env = make_core("point_e_maze")
    starts = env.task_info.start_observations[:, :2]
    assert starts.tolist() == [[0.0, 0.0], [0.0, 16.0]]
    used = []
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        d = np.linalg.norm(starts - obs[:2], axis=1)
        assert d.min() <= 0.15
        used.append(int(d.argmin()))
    assert set(used) == {0, 1} and 4 <= sum(used) <= 16
    for i in (0, 1):
        obs, _ = env.reset(options={"start_index": i})
        assert np.linalg.norm(starts[i] - obs[:2]) <= 0.15
    with pytest.raises(ValueError, match=r"start_index must be an int in \[0, 2\)"):
        env.reset(options={"start_index": 2})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"start": 0})


@pytest.mark.parametrize("task", POINT_TASKS)
def test_velocities_are_finite_differences_and_mujoco_holds_the_state(task):
    env = make_core(task)
    th = _xy_theta_index(env)
    obs, _ = env.reset(seed=0)
    assert np.all(obs[th + 1 :] == 0)
    rng = np.random.default_rng(1)
    for _ in range(300):
        action = rng.uniform(-1, 1, size=2).astype(np.float32)
        prev = obs
        obs, *_ = env.step(action)
        np.testing.assert_allclose(obs[th + 1 : th + 3], obs[:2] - prev[:2], atol=1e-5)
        assert obs[th + 3] == pytest.approx(float(action[1]))
        assert math.remainder(float(obs[th] - prev[th] - action[1]), 2 * math.pi) == pytest.approx(
            0, abs=1e-5
        )
        assert -math.pi <= obs[th] <= math.pi
        assert np.linalg.norm(obs[th + 1 : th + 3]) <= abs(float(action[0])) + 1e-5
        np.testing.assert_allclose(env.data.qpos[:2], obs[:2], atol=1e-5)  # MuJoCo's state is the observation
        np.testing.assert_allclose(
            env.data.qvel[:2] * env.model.opt.timestep, obs[th + 1 : th + 3], atol=1e-5
        )
        assert env.observation_space.contains(obs)


@pytest.mark.parametrize("task", POINT_TASKS)
def test_dense_reward_is_minus_the_distance(task):
    env = make_core(task, dense_reward=True)
    goal = np.array(env.task_info.goal_test.center)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, size=2).astype(np.float32))
        if env.layout.key is None:
            assert reward == pytest.approx(-np.linalg.norm(obs[:2] - goal), abs=1e-5)
            dist = float(env.task_info.goal_test.distance(torch.as_tensor(obs)))
            assert reward == pytest.approx(-dist, abs=1e-5)
        else:  # no key yet: the two straight legs via the key
            key = env.layout.key
            expected = np.linalg.norm(obs[:2] - key) + np.linalg.norm(key - goal)
            assert obs[2] == 0 and reward == pytest.approx(-expected, abs=1e-5)


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0]])
def test_nan_or_inf_action_raises(bad):
    env = make_core("point_maze")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array(bad, np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))


def test_actions_outside_the_box_are_clipped():
    env = make_core("point_maze")
    obs, _ = env.reset(seed=0)
    obs2, *_ = env.step(np.array([5.0, 0.0], np.float32))
    assert np.linalg.norm(obs2[:2] - obs[:2]) == pytest.approx(1.0, abs=1e-5)


def test_uniform_start_over_the_point_maze():
    env = make_core("point_maze")
    layout = env.layout
    cells = set()
    for seed in range(200):
        obs, _ = env.reset(seed=seed, options={"uniform_start": True})
        row, col = layout.cell_of(float(obs[0]), float(obs[1]))
        assert not layout.is_wall(row, col)
        cells.add((row, col))
        assert math.dist(obs[:2], layout.goal) > 0.6
    assert cells == set(layout.free_cells)


@pytest.mark.parametrize("indices", [(0, 1), (-2, -1), (2, 0), (-1,)])
def test_goal_test_distance_reads_its_indices(indices):
    import copy
    import pickle

    from torchrl_dsc.envs.base import GoalTest

    obs = torch.tensor([[5.0, 1.0, 2.0, 3.0], [0.5, 0.0, 4.0, 1.2]])
    center = tuple(float(c) for c in range(1, len(indices) + 1))
    goal = GoalTest(indices=indices, center=center, radius=1.5)
    expected = (obs[..., list(indices)] - torch.tensor(center)).norm(dim=-1)
    for g in (goal, copy.deepcopy(goal), pickle.loads(pickle.dumps(goal))):
        assert torch.equal(g.distance(obs), expected)
        assert torch.equal(g(obs), expected <= 1.5)
