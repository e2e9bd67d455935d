"""Shared builders for the module tests: 4-d point observations (x, y, vx, vy), box-shaped initiation sets.

Classifiers are fitted on dense grids of hand-chosen boxes in (x, y) with an RBF gamma of 1, so membership is
known at every test point used, each at least half a unit inside or outside a box (test_option_set.py checks
the whole membership table).
"""

from __future__ import annotations

import torch

from torchrl_dsc.envs import GoalTest
from torchrl_dsc.modules import Option, OptionPhase, OptionSet

OBS_DIM = 4
ACTION_DIM = 2
HIDDEN = (32, 32)
GOAL = GoalTest(indices=(0, 1), center=(9.0, 0.0), radius=0.5)
# raw units: boxes stay boxes
OPTION_KWARGS = {"time_budget": 10, "nu": 0.05, "gamma": 1.0, "separate_indicators": False}


def obs(*xy: tuple[float, float]) -> torch.Tensor:
    """Observations at the given (x, y) with zero velocity, ``[n, 4]``."""
    pts = torch.tensor(xy, dtype=torch.float32).reshape(-1, 2)
    return torch.cat([pts, torch.zeros(len(pts), 2)], -1)


def box_grid(x0: float, x1: float, y0: float, y1: float, step: float = 0.25) -> torch.Tensor:
    xs = torch.arange(x0, x1 + 1e-6, step)
    ys = torch.arange(y0, y1 + 1e-6, step)
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    pts = torch.stack([gx.flatten(), gy.flatten()], -1)
    # Velocities vary: the classifier must ignore them (it looks at x, y only).
    return torch.cat([pts, torch.randn(len(pts), 2, generator=torch.Generator().manual_seed(0))], -1)


def make_global(**kwargs) -> Option:
    torch.manual_seed(0)
    return Option(0, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
                  is_global=True, hidden=HIDDEN, **kwargs)


def make_set(branching_factor: int = 2) -> OptionSet:
    return OptionSet(make_global(), branching_factor=branching_factor, option_kwargs=dict(OPTION_KWARGS))


def join(option_set: OptionSet, option: Option, box: tuple[float, float, float, float]) -> Option:
    """Fit ``option`` (one-class) on a grid of ``box``, give it networks, add it to the set, mark it DONE."""
    positives = box_grid(*box)
    option.add_examples(positives=positives)
    option.initiation_classifier.fit_one_class(option.positive_states)
    option.init_networks_from(option_set.global_option)
    option_set.add(option)
    option.phase = OptionPhase.DONE
    return option


def build_tree():
    """global (0); o1 (1): goal option on [5.5, 10] x [-1, 1]; o2 (2): child of o1 on [3, 7] x [-1, 1];
    o3 (3): second goal child on [8, 12] x [-1, 1]. The goal (9, 0) lies in I_1 and I_3; I_2 overlaps I_1."""
    s = make_set(branching_factor=2)
    o1 = join(s, s.create_child(None), (5.5, 10.0, -1.0, 1.0))
    o2 = join(s, s.create_child(o1), (3.0, 7.0, -1.0, 1.0))
    o3 = join(s, s.create_child(None), (8.0, 12.0, -1.0, 1.0))
    return s, o1, o2, o3
