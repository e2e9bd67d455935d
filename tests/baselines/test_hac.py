"""HAC: its three kinds of transition on a scripted trajectory, its bounded TD targets, the goal space of every task,
the run directory it writes (metrics, summary, checkpoint, resume), its config checks, and learning on a tiny
corridor."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_dsc.baselines import GoalSpace, HACAgent, HACConfig, HACRunConfig, HACTrainer, HindsightSequence
from torchrl_dsc.baselines.hac_data import GOAL_REPLAY, HINDSIGHT_ACTION, SUBGOAL_PENALTY
from torchrl_dsc.baselines.hac_level import HACLevel
from torchrl_dsc.checkpoint import CheckpointError, load_checkpoint
from torchrl_dsc.config import ConfigError, TaskConfig
from torchrl_dsc.envs import TASKS, make_core, make_env
from torchrl_dsc.trainer import METRICS

#: Two rows of four cells: start (0, 0), goal (3, 0); a point agent heading east covers it in 3 steps.
CORRIDOR = "######|#S..G#|#....#|######"
#: One row of three cells: start (0, 0), goal (2, 0).
SHORT_CORRIDOR = "#####|#S.G#|#####"
#: The keys of the DSC trainer's summary.json.
SUMMARY_KEYS = {"task", "method", "seed", "episodes", "steps", "final_eval_success", "best_eval_success",
                "episodes_to_0.8_eval_success", "success_window", "options", "wall_time_s"}


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _tiny_cfg(layout=CORRIDOR, steps=20, **hac):
    hac = {"subgoal_horizon": 3, "batch_size": 64, "learning_starts": 20, "updates_per_episode": 4, **hac}
    task = TaskConfig(name="point_maze", layout=layout, cell_size=1.0, max_episode_steps=steps)
    return OmegaConf.structured(HACRunConfig(task=task, hac=HACConfig(**hac), episodes=3, progress=False,
                                             plots=False, checkpoint_interval=0))


def _xy(obs: torch.Tensor) -> list[list[float]]:
    return [[round(v, 3) for v in row] for row in obs[:, :2].tolist()]


# ------------------------------------------------------------------------------------------ transitions
class _Scripted:
    """Level 1 proposes the given subgoals in turn; level 0 steps one unit east while its subgoal lies east of it,
    else stands still; the given subgoal-test decisions are taken in turn."""

    def __init__(self, agent: HACAgent, subgoals, tests) -> None:
        self.subgoals, self.tests = iter(subgoals), iter(tests)
        agent.levels[1].act = lambda obs, goal: torch.tensor(next(self.subgoals))
        agent.levels[0].act = lambda obs, goal: torch.tensor([1.0 if goal[0] > obs[0] + 0.5 else 0.0, 0.0])
        agent._test_subgoal = lambda level: next(self.tests)
        self.stored: list[list[TensorDict]] = [[], []]
        for i, level in enumerate(agent.levels):
            level.extend = self.stored[i].append


def _rows(td: TensorDict) -> list[tuple]:
    """(kind, xy, goal, action, reward, terminated, next xy) per transition."""
    return list(zip(td["transition"].tolist(), _xy(td["observation"]), td["desired_goal"].tolist(),
                    td["action"].tolist(), td["next", "reward"][:, 0].tolist(), td["next", "terminated"][:, 0].tolist(),
                    _xy(td["next", "observation"])))


def test_three_kinds_of_transition_on_a_scripted_trajectory(monkeypatch):
    """Two levels with H = 2 on the corridor, noise and random actions off, no reset noise. The top level proposes
    (1, 0) (hit in one step), then (1, -1) as a test (level 0 stands still twice: missed, maxed out -> penalty),
    then, in its second sequence of H attempts, (3, 0) (hit in two steps: the task's goal, the episode ends)."""
    env = make_env("point_maze", layout=CORRIDOR.replace("|", "\n"), cell_size=1.0, max_episode_steps=10,
                   reset_noise=0.0)
    cfg = HACConfig(subgoal_horizon=2, random_action_prob=0.0, atomic_noise=0.0, subgoal_noise=0.0)
    agent = HACAgent.for_env(cfg, env)
    # hindsight goals: the first and the last attempt (the draw itself is tested below)
    monkeypatch.setattr(HindsightSequence, "replay_indices", lambda self, k: sorted({0, len(self) - 1}))
    script = _Scripted(agent, subgoals=[[1.0, 0.0], [1.0, -1.0], [3.0, 0.0]], tests=[False, True, False])
    episode = agent.run_episode(env, explore=True)
    assert (episode.steps, episode.success, episode.episode_return) == (5, True, -4.0)

    A, G, P = HINDSIGHT_ACTION, GOAL_REPLAY, SUBGOAL_PENALTY
    T, F = True, False
    level0 = [_rows(td) for td in script.stored[0]]
    assert level0 == [
        # goal (1, 0), hit at once
        [(A, [0, 0], [1, 0], [1, 0], 0.0, T, [1, 0]),
         (G, [0, 0], [1, 0], [1, 0], 0.0, T, [1, 0])],
        # goal (1, -1) under a test: greedy, missed twice; hindsight goals = where it stood, hit
        [(A, [1, 0], [1, -1], [0, 0], -1.0, F, [1, 0]),
         (A, [1, 0], [1, -1], [0, 0], -1.0, F, [1, 0]),
         (G, [1, 0], [1, 0], [0, 0], 0.0, T, [1, 0]),
         (G, [1, 0], [1, 0], [0, 0], 0.0, T, [1, 0]),
         (G, [1, 0], [1, 0], [0, 0], 0.0, T, [1, 0]),
         (G, [1, 0], [1, 0], [0, 0], 0.0, T, [1, 0])],
        # goal (3, 0) in two steps; hindsight goals (2, 0) and (3, 0) relabel both steps
        [(A, [1, 0], [3, 0], [1, 0], -1.0, F, [2, 0]),
         (A, [2, 0], [3, 0], [1, 0], 0.0, T, [3, 0]),
         (G, [1, 0], [2, 0], [1, 0], 0.0, T, [2, 0]),
         (G, [2, 0], [2, 0], [1, 0], -1.0, F, [3, 0]),
         (G, [1, 0], [3, 0], [1, 0], -1.0, F, [2, 0]),
         (G, [2, 0], [3, 0], [1, 0], 0.0, T, [3, 0])],
    ]
    level1 = [_rows(td) for td in script.stored[1]]
    assert level1 == [
        # first sequence: (1, 0) hit -> hindsight action = the subgoal; (1, -1) missed -> hindsight action = (1, 0),
        # and the tested, missed subgoal's penalty: -H = -2, terminated (gamma 0), the proposed subgoal as action
        [(A, [0, 0], [3, 0], [1, 0], -1.0, F, [1, 0]),
         (A, [1, 0], [3, 0], [1, 0], -1.0, F, [1, 0]),
         (P, [1, 0], [3, 0], [1, -1], -2.0, T, [1, 0]),
         (G, [0, 0], [1, 0], [1, 0], 0.0, T, [1, 0]),
         (G, [1, 0], [1, 0], [1, 0], 0.0, T, [1, 0]),
         (G, [0, 0], [1, 0], [1, 0], 0.0, T, [1, 0]),
         (G, [1, 0], [1, 0], [1, 0], 0.0, T, [1, 0])],
        # second sequence: (3, 0) hit, the task's goal: reward 0, terminated
        [(A, [1, 0], [3, 0], [3, 0], 0.0, T, [3, 0]),
         (G, [1, 0], [3, 0], [3, 0], 0.0, T, [3, 0])],
    ]
    for td in script.stored[0] + script.stored[1]:
        assert torch.equal(td["next", "desired_goal"], td["desired_goal"])
        assert torch.equal(td["next", "done"], td["next", "terminated"])


def test_no_penalty_without_a_test_or_when_the_level_below_returned_early():
    """A missed subgoal that was not a test gives no penalty; nor does a tested one the level below left because
    the episode ended before its H attempts."""
    env = make_env("point_maze", layout=CORRIDOR.replace("|", "\n"), cell_size=1.0, max_episode_steps=3,
                   reset_noise=0.0)
    agent = HACAgent.for_env(HACConfig(subgoal_horizon=2, random_action_prob=0.0, atomic_noise=0.0,
                                       subgoal_noise=0.0), env)
    # (1, -1) untested: missed after 2 steps; (1, -1) tested: the env's horizon (3 steps) ends it after 1 step
    script = _Scripted(agent, subgoals=[[1.0, -1.0], [1.0, -1.0]], tests=[False, True])
    episode = agent.run_episode(env, explore=True)
    assert episode.steps == 3 and not episode.success
    kinds = torch.cat([td["transition"] for td in script.stored[1]]).tolist()
    assert SUBGOAL_PENALTY not in kinds and kinds.count(HINDSIGHT_ACTION) == 2


def test_replay_indices_always_take_the_last_attempt():
    space = GoalSpace((0,), low=(0.0,), high=(10.0,), distance_dims=(0,), flag_dims=(), end_goal=(9.0,),
                      goal_radius=0.5)
    seq = HindsightSequence(space, radius=0.5, horizon=5)
    for n in range(1, 5):
        seq.add(torch.zeros(1), torch.zeros(1), torch.zeros(1), torch.full((1,), float(n)), torch.zeros(1),
                hit=False, penalise=False)
        for k in (1, 2, 3):
            torch.manual_seed(n * 10 + k)
            idx = seq.replay_indices(k)
            assert len(idx) == min(k, n) and idx[-1] == n - 1 and all(0 <= i < n for i in idx) and idx == sorted(idx)


def test_td_targets_are_hac_s_bounded_ones():
    """r + 0.98 Q(s', pi(s'), g) from the online networks, r alone where terminated (hit goals and penalties),
    clipped to [-H, 0]."""
    torch.manual_seed(0)
    H = 4
    level = HACLevel(1, obs_dim=3, goal_dim=2, action_low=-torch.ones(2), action_high=torch.ones(2), horizon=H,
                     batch_size=8, learning_starts=0)
    n = 6
    batch = TensorDict({
        "observation": torch.randn(n, 3), "desired_goal": torch.randn(n, 2), "action": torch.rand(n, 2),
        "next": {"observation": torch.randn(n, 3), "desired_goal": torch.randn(n, 2),
                 "reward": torch.tensor([[-1.0], [0.0], [-float(H)], [-1.0], [-1.0], [-1.0]]),
                 "terminated": torch.tensor([[False], [True], [True], [False], [False], [False]])}}, [n])
    batch["next", "done"] = batch["next", "terminated"].clone()
    for _ in range(3):  # move the networks off their initial values; tau = 1: the targets follow
        level.update(batch.clone())

    def expected(b):
        with torch.no_grad():
            nxt = b["next"]
            a2 = level.actor.module(nxt["observation"], nxt["desired_goal"])
            q2 = level.critic.module(nxt["observation"], nxt["desired_goal"], a2)
        y = nxt["reward"] + 0.98 * (~nxt["terminated"]).float() * q2
        return y.clamp(-H, 0).squeeze(-1)

    target = level.loss.loss_value(batch.clone())[1]["target_value"]  # what the critic step regresses on
    torch.testing.assert_close(target, expected(batch))
    assert target[1] == 0.0 and target[2] == -H  # a hit goal; a penalty: -H, no bootstrap
    # A critic near its floor -H: -1 + 0.98 * (-H) < -H, so the target is clipped to -H.
    with torch.no_grad():
        level.critic.module.mlp[-1].bias.fill_(50.0)
        level.loss.target_value_network_params.update_(level.loss.value_network_params)
    target = level.loss.loss_value(batch.clone())[1]["target_value"]
    assert torch.equal(target[[0, 3, 4, 5]], torch.full((4,), -float(H)))
    # and the critic itself never leaves [-H, 0]
    q = level.critic.module(batch["observation"], batch["desired_goal"], batch["action"])
    assert bool(((q >= -H) & (q <= 0)).all())


def test_targets_come_from_the_online_networks_with_tau_one():
    level = HACLevel(0, obs_dim=3, goal_dim=2, action_low=-torch.ones(2), action_high=torch.ones(2), horizon=5,
                     batch_size=8, learning_starts=0)
    n = 8
    batch = TensorDict({
        "observation": torch.randn(n, 3), "desired_goal": torch.randn(n, 2), "action": torch.rand(n, 2),
        "next": {"observation": torch.randn(n, 3), "desired_goal": torch.randn(n, 2), "reward": -torch.ones(n, 1),
                 "terminated": torch.zeros(n, 1, dtype=torch.bool), "done": torch.zeros(n, 1, dtype=torch.bool)}},
        [n])
    before = level.act(torch.zeros(3), torch.zeros(2))
    level.update(batch)
    assert not torch.equal(before, level.act(torch.zeros(3), torch.zeros(2)))  # acting uses the trained actor
    for online, target in ((level.loss.actor_network_params, level.loss.target_actor_network_params),
                           (level.loss.value_network_params, level.loss.target_value_network_params)):
        for key, value in online.items(True, True):
            assert torch.equal(value, target[key]), key


# ------------------------------------------------------------------------------------------ goal space
@pytest.mark.parametrize("task", TASKS)
def test_the_top_level_goal_test_is_the_task_s(task):
    core = make_core(task)
    info = core.task_info
    space = GoalSpace.from_task(info, getattr(core, "layout", None))
    assert space.indices == info.classifier_indices
    assert bool((space.low <= space.end_goal).all() and (space.end_goal <= space.high).all())
    torch.manual_seed(0)
    obs = torch.as_tensor(info.start_observations[:1]).repeat(400, 1)
    centre = torch.tensor(info.goal_test.center)
    cols = list(info.goal_test.indices)
    obs[:, cols] = centre + (torch.rand(400, len(cols)) * 2 - 1) * 2 * info.goal_test.radius
    if info.goal_test.require_index is not None:
        obs[:, info.goal_test.require_index] = (torch.rand(400) < 0.5).float()
    hits = space.achieved(space.project(obs), space.end_goal, space.goal_radius)
    assert torch.equal(hits, info.goal_test(obs)) and 0 < int(hits.sum()) < 400


def test_point_maze_subgoal_bounds_are_the_fork_s():
    core = make_core("point_maze")
    space = GoalSpace.from_task(core.task_info, core.layout)
    assert space.low.tolist() == [-2.0, -2.0] and space.high.tolist() == [10.0, 10.0]  # fork: [-2, 10]^2


# ------------------------------------------------------------------------------------------ run directory
def test_run_directory_matches_the_dsc_trainer_s(tmp_path):
    cfg = _tiny_cfg()
    summary = HACTrainer(cfg, tmp_path).train()
    assert set(summary) == SUMMARY_KEYS and summary["method"] == "hac" and summary["episodes"] == 3
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    with open(tmp_path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0].keys()) == METRICS and [int(r["episode"]) for r in rows] == [1, 2, 3]
    assert int(rows[-1]["steps"]) == sum(int(r["train/length"]) for r in rows) == summary["steps"]
    for r in rows:
        assert -20.0 <= float(r["train/return"]) <= 0.0 and float(r["eval/success"]) in (0.0, 1.0)
        assert int(r["options/count"]) == 0 and float(r["time/steps_per_s"]) > 0
    payload = load_checkpoint(tmp_path / "checkpoint.pt", task="point_maze", method="hac")  # weights_only inside
    assert payload["episode"] == 3 and len(payload["agent"]["levels"]) == 2
    trajectories = torch.load(tmp_path / "eval_trajectories.pt", weights_only=True)
    assert len(trajectories) == 1 and trajectories[0]["observations"].shape[1] == 6
    assert (tmp_path / "logs").is_dir()
    # the comparison reads it like any other method's run
    from torchrl_dsc.plotting import compare_runs, find_runs

    (row,) = compare_runs(find_runs(tmp_path), [3], window=2)
    assert (row["task"], row["group"], row["seeds"], row["median"]["success_at"]["3"]["n"]) == ("point_maze", "hac", 1,
                                                                                                1)


def test_resume_auto_continues_exactly(tmp_path):
    """Three episodes in one go equal two, a checkpoint, and a resumed third (same metrics, same networks)."""
    whole = HACTrainer(_tiny_cfg(), tmp_path / "whole")
    whole.train()
    cfg = _tiny_cfg()
    cfg.episodes = 2
    HACTrainer(cfg, tmp_path / "split").train()
    cfg.episodes, cfg.resume = 3, "auto"
    resumed = HACTrainer(cfg, tmp_path / "split")
    assert resumed.episode == 2
    resumed.train()

    def metrics(run):
        with open(tmp_path / run / "metrics.csv", newline="") as f:
            return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in csv.DictReader(f)]

    assert metrics("whole") == metrics("split")
    for a, b in zip(whole.agent.levels, resumed.agent.levels):
        for key, value in a.loss.state_dict().items():
            assert torch.equal(value, b.loss.state_dict()[key]), key
        assert len(a.buffer) == len(b.buffer)


def test_resume_refuses_a_checkpoint_of_another_configuration(tmp_path):
    cfg = _tiny_cfg()
    cfg.episodes = 1
    HACTrainer(cfg, tmp_path).train()
    cfg.episodes, cfg.resume, cfg.hac.gamma = 2, "auto", 0.9
    with pytest.raises(CheckpointError, match=r"hac\.gamma=0\.98 in the checkpoint, 0\.9 now"):
        HACTrainer(cfg, tmp_path)


def test_test_rollouts_end_a_dead_lock_as_the_evaluation_rule_says():
    """A greedy rollout whose goal features stay put ``stall_steps`` steps ends as a failure, the rest of the horizon
    charged the last reward (torchrl_dsc.evaluation's rule, as for DSC)."""
    env = make_env("point_maze", layout=CORRIDOR.replace("|", "\n"), cell_size=1.0, max_episode_steps=20)
    agent = HACAgent.for_env(HACConfig(subgoal_horizon=3), env)
    agent.levels[1].act = lambda obs, goal: torch.tensor([3.0, 0.0])
    agent.levels[0].act = lambda obs, goal: torch.zeros(2)  # stands still
    episode = agent.run_episode(env, explore=False, stall_steps=5)
    assert (episode.steps, episode.episode_return, episode.success, episode.stalled_steps) == (5, -20.0, False, 20)
    episode = agent.run_episode(env, explore=False, stall_steps=0)
    assert (episode.steps, episode.episode_return, episode.stalled_steps) == (20, -20.0, 0)


# ------------------------------------------------------------------------------------------ config
@pytest.mark.parametrize(("key", "value", "message"), [
    ("hac.levels", 1, "hac.levels"),
    ("hac.horizons", [5], "hac.horizons"),
    ("hac.subgoal_test_prob", 1.5, "hac.subgoal_test_prob"),
    ("hac.q_init", -5.0, "hac.q_init"),
    ("hac.target_tau", 0.0, "hac.target_tau"),
    ("episodes", 0, "episodes"),
    ("task.name", "maze", "task.name"),
])
def test_bad_values_are_refused_with_their_key(key, value, message, tmp_path):
    cfg = _tiny_cfg()
    OmegaConf.update(cfg, key, value, merge=False)
    with pytest.raises(ConfigError, match=message):
        HACTrainer(cfg, tmp_path)
    assert not (tmp_path / "metrics.csv").exists()


def test_recipe_trains_and_refuses_a_bad_value(tmp_path):
    from conftest import run_recipe

    overrides = ["+task=point_maze", f"task.layout='{CORRIDOR}'", "task.cell_size=1.0", "task.max_episode_steps=10",
                 "hac.subgoal_horizon=3", "hac.batch_size=16", "hac.learning_starts=8", "hac.updates_per_episode=2",
                 "episodes=2", "progress=false", "plots=false"]
    run_recipe("hac", *overrides, f"hydra.run.dir={tmp_path / 'ok'}", check=True)
    summary = json.loads((tmp_path / "ok" / "summary.json").read_text())
    assert (summary["method"], summary["task"], summary["episodes"]) == ("hac", "point_maze", 2)
    bad = run_recipe("hac", *overrides, "hac.subgoal_test_prob=2", f"hydra.run.dir={tmp_path / 'bad'}")
    assert bad.returncode == 2 and "hac.subgoal_test_prob=2" in bad.stderr, bad.stderr
    # an unknown key, even added with "+", is refused in one line naming HAC's closest key (recipes/_common.py)
    typo = run_recipe("hac", *overrides, "+hac.actorlr=1e-3", f"hydra.run.dir={tmp_path / 'typo'}")
    assert typo.returncode == 2 and "did you mean hac.actor_lr?" in typo.stderr, typo.stderr
    assert "Traceback" not in typo.stderr and not (tmp_path / "typo" / "metrics.csv").exists()


def test_per_level_horizons_and_task_defaults():
    env = make_env("point_maze")
    agent = HACAgent.for_env(HACConfig(levels=3, horizons=[5, 6, 7]), env)
    assert [lv.horizon for lv in agent.levels] == [5, 6, 7]
    assert [lv.critic.module.q_limit for lv in agent.levels] == [-5.0, -6.0, -7.0]
    agent = HACAgent.for_env(HACConfig(), env)  # the fork's Point-Maze H and subgoal noise
    assert [lv.horizon for lv in agent.levels] == [10, 10]
    torch.testing.assert_close(agent.noise_std[1], torch.tensor([0.03 * 6, 0.03 * 6]))
    torch.testing.assert_close(agent.noise_std[0], torch.tensor([0.1, 0.1]))


# ------------------------------------------------------------------------------------------ learning
def test_hac_solves_a_short_corridor(tmp_path):
    """On a three-cell corridor (start two steps from the goal) the greedy test rollout reaches the goal within a
    few episodes and keeps reaching it."""
    cfg = _tiny_cfg(layout=SHORT_CORRIDOR, steps=12, subgoal_horizon=3, batch_size=256, learning_starts=50,
                    updates_per_episode=40)
    cfg.episodes = 15
    cfg.seed = 0
    HACTrainer(cfg, tmp_path).train()
    with open(tmp_path / "metrics.csv", newline="") as f:
        success = [float(r["eval/success"]) for r in csv.DictReader(f)]
    assert sum(success[-5:]) >= 4, success
