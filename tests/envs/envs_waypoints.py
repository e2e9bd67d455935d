"""Shared test helpers: a scripted waypoint controller for the point tasks."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from torchrl_dsc.envs.layout import MazeLayout


def cell_path(
    layout: MazeLayout, src: tuple[float, float], dst: tuple[float, float]
) -> list[tuple[float, float]]:
    """Centres of the cells on a shortest 4-connected path from the cell of ``src`` to the cell of ``dst``."""
    start, goal = layout.cell_of(*src), layout.cell_of(*dst)
    parent = {start: None}
    todo = deque([start])
    while todo:
        rc = todo.popleft()
        if rc == goal:
            break
        r, c = rc
        for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if nxt not in parent and not layout.is_wall(*nxt):
                parent[nxt] = rc
                todo.append(nxt)
    path, rc = [], goal
    while rc is not None:
        path.append(layout.cell_center(*rc))
        rc = parent[rc]
    return path[::-1][1:] + [tuple(dst)]


def waypoint_action(x: float, y: float, theta: float, wx: float, wy: float) -> np.ndarray:
    """Turn toward the waypoint; step forward once roughly facing it."""
    err = math.remainder(math.atan2(wy - y, wx - x) - theta, 2 * math.pi)
    turn = max(-1.0, min(1.0, err))
    forward = min(1.0, math.hypot(wx - x, wy - y)) if abs(err - turn) < 0.3 else 0.0
    return np.array([forward, turn], dtype=np.float32)


def drive(env, waypoints, obs, x_i=0, theta_i=2, max_steps=10_000, reach=0.3):
    """Follow ``waypoints`` with :func:`waypoint_action` until the episode ends.

    Returns ``(steps, obs, terminated)``.
    """
    core = env.unwrapped
    queue = list(waypoints)
    for t in range(1, max_steps + 1):
        x, y, theta = float(obs[x_i]), float(obs[x_i + 1]), float(obs[theta_i])
        while len(queue) > 1 and math.hypot(queue[0][0] - x, queue[0][1] - y) < reach:
            queue.pop(0)
        obs, _, terminated, truncated, _ = core.step(waypoint_action(x, y, theta, *queue[0]))
        if terminated or truncated:
            return t, obs, terminated
    return max_steps, obs, False
