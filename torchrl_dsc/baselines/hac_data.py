"""HAC's goals and its three kinds of transition (Levy et al., ICLR 2019, section 4; HAC code ``layer.py``).

A level's goals, and the subgoals a level above proposes, live in the task's classifier features (x, y; and
``has_key`` in Four Rooms): :class:`GoalSpace` projects observations there, bounds the subgoals, and says when a
goal is hit. :class:`HindsightSequence` records one level's run of at most H attempts and turns it into the
transitions its replay buffer stores:

1. **hindsight action** (every attempt): the action a level above *would* have chosen to end where it did: the
   subgoal it proposed if the level below hit it, else the state reached (its projection). Level 0 keeps its
   primitive action. Reward 0 and ``terminated`` if the attempt hit the level's own goal, else -1.
2. **hindsight goal** (when the sequence ends): ``num_replay_goals`` attempts are picked (the last one always,
   the others uniformly, repeats allowed), and each one's reached goal relabels *every* transition of the
   sequence: reward 0 and ``terminated`` where that transition's reached goal hits it, else -1. (All of them,
   later ones too, as the HAC code does: its ``finalize_goal_replay`` loops over the whole sequence.)
3. **subgoal test penalty**: when a level tested its subgoal (the levels below acted greedily) and the level below
   used all its H attempts without hitting it, ``(s, subgoal, -H, s')`` with ``terminated``: target -H, discount 0.

Transition keys (``"desired_goal"`` as TorchRL's :class:`~torchrl.data.HERReplayBuffer` names a goal):

=================================  ==========================================================================
``observation``                    the env's observation at the attempt's start, float32
``desired_goal``                   the level's goal (relabelled in hindsight goal transitions), also in ``next``
``action``                         primitive action (level 0) or subgoal; hindsight except in penalties
``transition``                     int64 kind: 0 hindsight action, 1 hindsight goal, 2 subgoal test penalty
``("next", "observation")``        where the attempt ended
``("next", "reward")``             0 / -1, or -H for a penalty, ``[1]`` float32
``("next", "terminated")``         goal hit (or a penalty): the TD target does not bootstrap, ``[1]`` bool
``("next", "done")``               the same as ``terminated`` (TorchRL's losses read both)
=================================  ==========================================================================

Why not TorchRL's :class:`~torchrl.data.HERReplayBuffer`: it relabels a fraction of each *sampled* batch (HAC
writes every relabelled copy once, when a sequence ends), recomputes the reward but not ``terminated`` (HAC's
discount depends on it), finds episodes from done flags (a level's sequences are not episodes) and would relabel
penalty transitions too. HAC's store-time relabelling into a plain ``TensorDictReplayBuffer`` is what fits.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict

from torchrl_dsc.envs.base import GoalTest, TaskInfo
from torchrl_dsc.envs.layout import MazeLayout

__all__ = ["GOAL_REPLAY", "HINDSIGHT_ACTION", "SUBGOAL_PENALTY", "GoalSpace", "HindsightSequence"]

HINDSIGHT_ACTION, GOAL_REPLAY, SUBGOAL_PENALTY = 0, 1, 2


class GoalSpace:
    """The task's goal features: projection, bounds, the end goal and the goal test of every level.

    Args:
        indices: observation entries that make a goal (the task's ``classifier_indices``).
        low, high: bounds of each goal entry (where subgoals are proposed).
        distance_dims: goal entries compared by Euclidean distance (the positions).
        flag_dims: binary goal entries (``has_key``): hit when within 0.5 of the goal's value.
        end_goal: the task's goal in these features.
        goal_radius: the task's success radius (the top level's threshold).

    A goal ``g`` is hit by a state whose projection ``p`` has ``|p[distance_dims] - g[distance_dims]| <= radius``
    and ``|p[f] - g[f]| <= 0.5`` for each flag ``f``; with the task's radius and end goal that is the task's goal
    test (:meth:`from_task` builds it so).

    Examples:
        >>> from torchrl_dsc.envs import make_core
        >>> core = make_core("four_rooms_key")
        >>> space = GoalSpace.from_task(core.task_info, core.layout)
        >>> space.end_goal.tolist(), space.low.tolist(), space.high.tolist()
        ([0.0, 8.0, 1.0], [-3.0, -3.0, 0.0], [11.0, 11.0, 1.0])
        >>> obs = torch.tensor([[0.2, 8.3, 1.0, 0, 0, 0, 0], [0.2, 8.3, 0.0, 0, 0, 0, 0]])
        >>> space.achieved(space.project(obs), space.end_goal, space.goal_radius).tolist()
        [True, False]
    """

    def __init__(
        self,
        indices: Sequence[int],
        low: Sequence[float],
        high: Sequence[float],
        distance_dims: Sequence[int],
        flag_dims: Sequence[int],
        end_goal: Sequence[float],
        goal_radius: float,
    ) -> None:
        self.indices = tuple(int(i) for i in indices)
        self.low = torch.tensor(low, dtype=torch.float32)
        self.high = torch.tensor(high, dtype=torch.float32)
        self.distance_dims = list(distance_dims)
        self.flag_dims = list(flag_dims)
        self.end_goal = torch.tensor(end_goal, dtype=torch.float32)
        self.goal_radius = float(goal_radius)
        if not (len(self.indices) == len(self.low) == len(self.high) == len(self.end_goal)):
            raise ValueError("GoalSpace: indices, low, high and end_goal must have one entry per goal dimension")
        if not bool((self.low < self.high).all()):
            raise ValueError(f"GoalSpace: low {self.low.tolist()} must be below high {self.high.tolist()}")

    @property
    def dim(self) -> int:
        return len(self.indices)

    @classmethod
    def from_task(cls, info: TaskInfo, layout: MazeLayout | None = None) -> GoalSpace:
        """The goal space of a task: its classifier features, the bounding box of a maze's free cells (``layout``,
        else ``info``'s map: the fingertip's reach for the reacher), ``[0, 1]`` for ``has_key``; the goal test's
        centre (with the key held) as the end goal."""
        test = info.goal_test
        if not isinstance(test, GoalTest):
            raise ValueError(f"HAC: the goal test of {info.name} must be a GoalTest (a ball around a fixed centre)")
        ix, iy = info.map_indices
        boxes: dict[int, tuple[float, float] | None] = {ix: None, iy: None}
        if layout is not None:
            half = 0.5 * layout.cell_size
            centres = torch.tensor([layout.cell_center(r, c) for r, c in layout.free_cells], dtype=torch.float64)
            lo, hi = centres.min(0).values - half, centres.max(0).values + half
            boxes = {ix: (float(lo[0]), float(hi[0])), iy: (float(lo[1]), float(hi[1]))}
        elif info.map is not None and info.map.circles:
            cx, cy, r = info.map.circles[0]
            boxes = {ix: (cx - r, cx + r), iy: (cy - r, cy + r)}
        elif info.map is not None:
            x0, x1, y0, y1 = info.map.extent
            boxes = {ix: (x0, x1), iy: (y0, y1)}
        low: list[float] = []
        high: list[float] = []
        end: list[float] = []
        distance_dims: list[int] = []
        flag_dims: list[int] = []
        for d, obs_index in enumerate(info.classifier_indices):
            if obs_index in test.indices:
                box = boxes.get(obs_index)
                if box is None:
                    raise ValueError(f"HAC: no subgoal bounds for {info.observation_names[obs_index]!r} in "
                                     f"{info.name}")
                low.append(box[0])
                high.append(box[1])
                end.append(test.center[test.indices.index(obs_index)])
                distance_dims.append(d)
            elif obs_index == test.require_index:
                low.append(0.0)
                high.append(1.0)
                end.append(1.0)
                flag_dims.append(d)
            else:
                raise ValueError(f"HAC: the goal feature {info.observation_names[obs_index]!r} of {info.name} is "
                                 "neither a goal-test position nor its required flag")
        if len(distance_dims) != len(test.indices):
            raise ValueError(f"HAC: the goal test of {info.name} reads entries outside its classifier features")
        return cls(info.classifier_indices, low, high, distance_dims, flag_dims, end, test.radius)

    def project(self, obs: torch.Tensor) -> torch.Tensor:
        """The goal a state reaches: ``obs[..., indices]``."""
        return obs[..., list(self.indices)]

    def achieved(self, reached: torch.Tensor, goal: torch.Tensor, radius: float) -> torch.Tensor:
        """Whether reached goals ``[..., dim]`` hit ``goal`` ``[..., dim]`` (bool ``[...]``)."""
        diff = reached - goal
        hit = torch.linalg.vector_norm(diff[..., self.distance_dims], dim=-1) <= radius
        if self.flag_dims:
            hit = hit & (diff[..., self.flag_dims].abs() <= 0.5).all(-1)
        return hit

    def clip(self, goal: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(goal, self.high), self.low)


class HindsightSequence:
    """One level's sequence of at most H attempts and the transitions HAC makes of it.

    Args:
        goal_space: projects states to the goals they reach and tests hits.
        radius: this level's goal threshold (the task's radius at the top, the subgoal radius below).
        horizon: H of this level; a penalty transition's reward is -H.

    Call :meth:`add` after every attempt, :meth:`finalize` when the level returns (or starts a new sequence).

    Examples:
        >>> space = GoalSpace((0, 1), low=(-2, -2), high=(10, 10), distance_dims=(0, 1), flag_dims=(),
        ...                   end_goal=(0, 8), goal_radius=0.6)
        >>> seq = HindsightSequence(space, radius=0.6, horizon=10)
        >>> s0, s1 = torch.zeros(6), torch.tensor([1.0, 0, 0, 1, 0, 0])
        >>> seq.add(s0, torch.tensor([1.0, 1]), torch.tensor([1.0, 0]), s1, torch.tensor([1.0, 1]),
        ...         hit=False, penalise=True)
        >>> td = seq.finalize(num_replay_goals=2, indices=[0])
        >>> td["transition"].tolist(), td["next", "reward"][:, 0].tolist(), td["next", "terminated"][:, 0].tolist()
        ([0, 2, 1], [-1.0, -10.0, 0.0], [False, True, True])
    """

    def __init__(self, goal_space: GoalSpace, radius: float, horizon: int) -> None:
        self.goal_space = goal_space
        self.radius = float(radius)
        self.horizon = int(horizon)
        self._rows: list[tuple] = []  # (obs, goal, action, kind, next_obs, reward, terminated)
        self._attempts: list[tuple] = []  # (obs, hindsight action, next_obs, reached goal)

    def __len__(self) -> int:
        return len(self._attempts)

    def add(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        hindsight_action: torch.Tensor,
        next_obs: torch.Tensor,
        goal: torch.Tensor,
        hit: bool,
        penalise: bool,
    ) -> None:
        """Record one attempt: ``action`` as proposed, ``hindsight_action`` as achieved, ``hit`` whether ``next_obs``
        hit ``goal``, ``penalise`` whether it was a tested subgoal the level below missed in all its attempts."""
        self._rows.append((obs, goal, hindsight_action, HINDSIGHT_ACTION, next_obs, 0.0 if hit else -1.0, hit))
        if penalise:
            self._rows.append((obs, goal, action, SUBGOAL_PENALTY, next_obs, -float(self.horizon), True))
        self._attempts.append((obs, hindsight_action, next_obs, self.goal_space.project(next_obs)))

    def replay_indices(self, num_replay_goals: int) -> list[int]:
        """The attempts whose reached goals relabel the sequence: the last, and ``num_replay_goals - 1`` drawn
        uniformly (with repeats) from the torch RNG; fewer when the sequence is shorter (HAC code)."""
        n = len(self._attempts)
        k = min(int(num_replay_goals), n)
        drawn = torch.randint(n, (k - 1,)).tolist() if k > 1 else []
        return sorted(drawn + [n - 1]) if k else []

    def finalize(self, num_replay_goals: int, indices: Sequence[int] | None = None) -> TensorDict:
        """All the sequence's transitions (hindsight action and penalties in attempt order, then the hindsight goal
        copies, one full copy of the sequence per index of ``indices``, by default :meth:`replay_indices`), as a
        tensordict ``[n]``; the sequence is then empty."""
        rows = list(self._rows)
        if self._attempts:
            indices = self.replay_indices(num_replay_goals) if indices is None else list(indices)
            reached = torch.stack([a[3] for a in self._attempts])
            for j in indices:
                new_goal = reached[j]
                hits = self.goal_space.achieved(reached, new_goal, self.radius).tolist()
                for (obs, act, nxt, _), hit in zip(self._attempts, hits):
                    rows.append((obs, new_goal, act, GOAL_REPLAY, nxt, 0.0 if hit else -1.0, hit))
        self._rows, self._attempts = [], []
        return _as_tensordict(rows)


def _as_tensordict(rows: list[tuple]) -> TensorDict:
    n = len(rows)
    if n == 0:
        return TensorDict({}, [0])
    obs, goals, action, kind, nxt, reward, term = zip(*rows)
    goal = torch.stack(goals)
    terminated = torch.tensor(term, dtype=torch.bool).unsqueeze(-1)
    return TensorDict(
        {
            "observation": torch.stack(obs),
            "desired_goal": goal,
            "action": torch.stack(action),
            "transition": torch.tensor(kind, dtype=torch.int64),
            "next": {
                "observation": torch.stack(nxt),
                "desired_goal": goal.clone(),
                "reward": torch.tensor(reward, dtype=torch.float32).unsqueeze(-1),
                "terminated": terminated,
                "done": terminated.clone(),
            },
        },
        [n],
    )

