"""PPOC: its option-critic gradient terms against hand computations on a tiny MDP, the estimator, the shared-Adam
termination step, learning a tiny task in seconds, and the run directory it shares with the DSC trainer."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_dsc.baselines.ppoc import (
    OptionCriticCollector,
    PPOCAgentConfig,
    PPOCConfig,
    PPOCLearner,
    PPOCNetworks,
    PPOCTrainer,
    greedy_rollout,
    train_ppoc,
    validate_ppoc,
)
from torchrl_dsc.checkpoint import CheckpointError, load_checkpoint
from torchrl_dsc.config import ConfigError, TaskConfig
from torchrl_dsc.trainer import METRICS, RunDirectoryInUse

REPO = Path(__file__).resolve().parents[2]
CORRIDOR = "######|#S..G#|#....#|######"  # the suite's tiny corridor (tests/conftest.py)
SUMMARY_KEYS = ["task", "method", "seed", "episodes", "steps", "final_eval_success", "best_eval_success",
                "episodes_to_0.8_eval_success", "success_window", "options", "wall_time_s"]  # trainer.py's


class ChainEnv(EnvBase):
    """A 1-D chain: ``x`` starts at 0, ``x += 0.25 a`` with ``a`` in [-1, 1]; reaching ``x >= 1`` terminates with
    reward 0, every other step gives -1; episodes are truncated after ``horizon`` steps."""

    def __init__(self, horizon: int = 20) -> None:
        super().__init__(batch_size=torch.Size([]))
        self.horizon = horizon
        self.observation_spec = Composite(observation=Unbounded(shape=(1,)))
        self.action_spec = Bounded(-1.0, 1.0, shape=(1,))
        self.reward_spec = Unbounded(shape=(1,))
        self.done_spec = Composite(**{k: Categorical(2, shape=(1,), dtype=torch.bool)
                                      for k in ("done", "terminated", "truncated")})
        self.x, self.t = 0.0, 0

    def _reset(self, tensordict=None, **kwargs):
        if tensordict is not None:
            tensordict.pop("start_index", None)
        self.x, self.t = 0.0, 0
        false = torch.zeros(1, dtype=torch.bool)
        return TensorDict({"observation": torch.zeros(1), "done": false, "terminated": false.clone(),
                           "truncated": false.clone()}, [])

    def _step(self, tensordict):
        self.x += 0.25 * float(tensordict["action"].clamp(-1, 1))
        self.t += 1
        terminated = self.x >= 1.0
        truncated = self.t >= self.horizon
        return TensorDict({"observation": torch.tensor([self.x]),
                           "reward": torch.tensor([0.0 if terminated else -1.0]),
                           "done": torch.tensor([terminated or truncated]), "terminated": torch.tensor([terminated]),
                           "truncated": torch.tensor([truncated])}, [])

    def _set_seed(self, seed):
        return seed


def _tiny_rollout(seed: int = 0, steps: int = 14, horizon: int = 5, xi: float = 0.0):
    """A batch of the chain (episodes of at most 5 steps: both time-outs and goal hits occur) and its learner."""
    torch.manual_seed(seed)
    nets = PPOCNetworks(obs_dim=1, action_dim=1, n_options=2, hidden_sizes=[8, 8])
    with torch.no_grad():  # an obs filter that has seen data, and a policy that moves right: the batch has both ends
        nets.obs_norm.update(torch.linspace(-1, 1, 11)[:, None])
        nets.action_mean.bias.fill_(1.0)
    collector = OptionCriticCollector(ChainEnv(horizon), nets, reward_scale=0.1, deliberation_cost=xi)
    for _ in range(steps):
        collector.step()
    learner = PPOCLearner(nets, PPOCAgentConfig(deliberation_cost=xi, minibatch_size=steps))
    return collector.take(), nets, learner


def _grad(loss: torch.Tensor, param: torch.nn.Parameter) -> torch.Tensor:
    (g,) = torch.autograd.grad(loss, [param], retain_graph=True, allow_unused=True)
    return torch.zeros_like(param) if g is None else g


# ---------------------------------------------------------------------------------------------------- estimator
@pytest.mark.parametrize("bootstrap_truncated", [True, False])
def test_gae_on_option_values_matches_the_hand_recursion(bootstrap_truncated):
    batch, nets, _ = _tiny_rollout()
    done = batch["next", "done"].squeeze(-1)
    assert bool((batch["next", "terminated"].squeeze(-1)).any()) and bool((done & ~batch["next", "terminated"]
                                                                            .squeeze(-1)).any())
    learner = PPOCLearner(nets, PPOCAgentConfig(bootstrap_truncated=bootstrap_truncated))
    with torch.no_grad():
        q = nets.option_values(batch["observation"]).gather(-1, batch["option"][:, None]).squeeze(-1).tolist()
        q_next = nets.option_values(batch["next", "observation"]).gather(
            -1, batch["next", "option"][:, None]).squeeze(-1).tolist()
    reward = batch["next", "reward"].squeeze(-1).tolist()
    stop = (done if not bootstrap_truncated else batch["next", "terminated"].squeeze(-1)).tolist()
    done = done.tolist()
    adv, running = [0.0] * len(reward), 0.0
    for t in reversed(range(len(reward))):  # GAE with Q(s_t, o_t) and the bootstrap Q(s_{t+1}, o_{t+1})
        delta = reward[t] + 0.99 * q_next[t] * (not stop[t]) - q[t]
        running = delta + 0.99 * 0.95 * (not done[t]) * running
        adv[t] = running
    learner.estimate(batch)
    assert batch["advantage"].squeeze(-1).tolist() == pytest.approx(adv, abs=1e-5)
    assert batch["value_target"].squeeze(-1).tolist() == pytest.approx([a + v for a, v in zip(adv, q)], abs=1e-5)


def test_prepare_standardises_advantages_and_scores_option_choices_against_v():
    batch, nets, learner = _tiny_rollout()
    with torch.no_grad():
        obs = batch["observation"]
        q = nets.option_values(obs)
        v = (torch.softmax(nets.option_logits(obs), -1) * q).sum(-1)
    learner.prepare(batch)
    adv = batch["advantage"].squeeze(-1)
    assert float(adv.mean()) == pytest.approx(0.0, abs=1e-5) and float(adv.std()) == pytest.approx(1.0, abs=1e-4)
    raw = batch["value_target"].squeeze(-1) - v  # G^lambda - V(s): the advantage of the option choice
    dec = batch["decision"]
    expected = (raw - raw[dec].mean()) / raw[dec].std()
    assert torch.allclose(batch["option_advantage"], expected, atol=1e-5)
    # the old log-probabilities are those of the updated observation filter: the first ratios are exactly 1
    dist = learner.loss.actor_network.get_dist(batch.select("observation", "option"))
    assert torch.allclose(dist.log_prob(batch["action"]), batch["action_log_prob"])


# ---------------------------------------------------------------------------------------------------- gradients
def test_intra_option_policy_and_critic_gradients_match_the_hand_computation():
    batch, nets, learner = _tiny_rollout()
    learner.prepare(batch)
    n = batch.shape[0]
    # push one positive-advantage sample far beyond the clip range: PPO's min() then gives it no gradient
    adv = batch["advantage"].squeeze(-1)
    clipped = int(torch.nonzero(adv > 0)[0])
    batch["action_log_prob"][clipped] -= 1.0  # ratio e = 2.7 > 1.2
    out = learner.loss(batch)
    with torch.no_grad():
        loc, scale = nets.intra_option(batch["observation"], batch["option"])
        logp = torch.distributions.Normal(loc, scale).log_prob(batch["action"]).sum(-1)
        ratio = (logp - batch["action_log_prob"]).exp()
        q = nets.option_values(batch["observation"]).gather(-1, batch["option"][:, None]).squeeze(-1)
    a, mu, sd = batch["action"][:, 0], loc[:, 0], scale[:, 0]
    target = batch["value_target"].squeeze(-1)
    for o in range(2):
        mean_grad = log_std_grad = critic_grad = 0.0
        for t in range(n):
            if int(batch["option"][t]) != o:
                continue
            critic_grad += 2.0 / n * float(q[t] - target[t])  # d/dQ mean (Q - G)^2
            if t == clipped:
                continue
            w = -float(adv[t] * ratio[t]) / n  # d(-mean r A)/d log pi, unclipped samples
            mean_grad += w * float((a[t] - mu[t]) / sd[t] ** 2)
            log_std_grad += w * float((a[t] - mu[t]) ** 2 / sd[t] ** 2 - 1.0)
        assert float(_grad(out["loss_objective"], nets.action_mean.bias)[o, 0]) == pytest.approx(mean_grad, abs=1e-6)
        assert float(_grad(out["loss_objective"], nets.log_std)[o, 0]) == pytest.approx(log_std_grad, abs=1e-6)
        assert float(_grad(out["loss_critic"], nets.q_head.bias)[o, 0]) == pytest.approx(critic_grad, abs=1e-5)


def test_policy_over_options_gradient_matches_the_hand_computation():
    batch, nets, learner = _tiny_rollout(seed=1)
    learner.prepare(batch)
    out = learner.loss(batch)
    with torch.no_grad():
        p = torch.softmax(nets.option_logits(batch["observation"]), -1)
    entropy = -(p * p.log()).sum(-1)
    dec, o, adv = batch["decision"], batch["option"], batch["option_advantage"]
    m, n, c = int(dec.sum()), batch.shape[0], 0.1
    hand = torch.zeros(2)
    for t in range(n):
        for k in range(2):
            if dec[t]:  # -(1/m) A (1[k = o_t] - p_k): the policy gradient at decision states only
                hand[k] -= float(adv[t]) * (float(k == int(o[t])) - float(p[t, k])) / m
            hand[k] += c * float(p[t, k] * (p[t, k].log() + entropy[t])) / n  # -c dH/dz_k = c p_k (log p_k + H)
    assert 0 < m < n
    assert torch.allclose(_grad(out["loss_option_policy"], nets.option_head.bias), hand, atol=1e-6)


def test_termination_gradient_uses_the_termination_advantage_at_the_next_state():
    xi = 0.25
    batch, nets, learner = _tiny_rollout(seed=2, xi=xi)
    learner.prepare(batch)
    out = learner.loss(batch)
    nxt = batch["next", "observation"]
    with torch.no_grad():
        beta = nets.terminations(nxt)
        q = nets.option_values(nxt)
        v = (torch.softmax(nets.option_logits(nxt), -1) * q).sum(-1)
    hand, advs = torch.zeros(2), []
    for t in range(batch.shape[0]):
        if bool(batch["next", "done"][t]):
            continue  # no termination decision after an episode end
        o = int(batch["option"][t])
        adv = float(q[t, o] - v[t])  # Q(s', o) - V(s'), V(s') = sum_o' pi_O(o' | s') Q(s', o')
        advs.append(adv)
        hand[o] += float(beta[t, o] * (1 - beta[t, o])) * (adv + xi)  # d beta / d bias = beta (1 - beta)
    grad = _grad(out["loss_termination"], nets.termination_head.bias)[:, 0]
    assert torch.allclose(grad, hand, atol=1e-6)
    assert float(out["termination_advantage"]) == pytest.approx(sum(advs) / len(advs), abs=1e-6)
    # the termination loss reaches the termination head only, the other losses never reach it
    main = out["loss_objective"] + out["loss_critic"] + out["loss_option_policy"]
    for name, param in nets.named_parameters():
        if name.startswith("termination_head"):
            assert not _grad(main, param).any(), name
        else:
            assert not _grad(out["loss_termination"], param).any(), name


def test_the_shared_adam_moves_terminations_at_the_main_step_size():
    """PPOC's termination step (lr 5e-7) and main step (lr 3e-4) go through one Adam: on the very first update the
    main step moves the termination head by its momentum, lr * (0.09 / 0.19) / sqrt(0.000999 / 0.001999)."""
    batch, nets, learner = _tiny_rollout()
    learner.prepare(batch)
    before = nets.termination_head.bias.detach().clone()
    out = learner.loss(batch)
    g = _grad(out["loss_termination"], nets.termination_head.bias)
    learner.step(batch)
    moved = (nets.termination_head.bias.detach() - before)
    big = g.abs() > 1e-3  # far above Adam's eps
    assert bool(big.any())
    expected = -torch.sign(g) * (5e-7 + 3e-4 * (0.09 / 0.19) / math.sqrt(0.000999 / 0.001999))
    assert torch.allclose(moved[big], expected[big], rtol=1e-3)


# ---------------------------------------------------------------------------------------------------- learning
def test_ppoc_solves_the_chain_in_seconds():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    env = ChainEnv(horizon=20)
    nets = PPOCNetworks(obs_dim=1, action_dim=1, n_options=2)
    collector = OptionCriticCollector(env, nets, reward_scale=0.1)
    learner = PPOCLearner(nets, PPOCAgentConfig(rollout_steps=256))
    assert not greedy_rollout(ChainEnv(), nets).success  # the initial means barely move
    solved_at = None
    for iteration in range(15):
        for _ in range(256):
            collector.step()
        learner.update(collector.take())
        if greedy_rollout(ChainEnv(), nets).success:
            solved_at = iteration
            break
    assert solved_at is not None
    for _ in range(3):  # a few more batches: the greedy policy heads straight for the goal
        for _ in range(256):
            collector.step()
        learner.update(collector.take())
    result = greedy_rollout(ChainEnv(), nets)
    assert result.success and result.steps <= 8, (solved_at, result.steps)
    assert set(result.options.tolist()) <= {1, 2}  # PPOC's options 0, 1 as EvalResult numbers them (0: DSC's global)


# ---------------------------------------------------------------------------------------------------- the run
def _corridor_config(episodes: int, **kw) -> PPOCConfig:
    return PPOCConfig(task=TaskConfig(name="point_maze", layout=CORRIDOR, cell_size=1.0, max_episode_steps=30),
                      agent=PPOCAgentConfig(rollout_steps=64, epochs=2, hidden_sizes=[16, 16]), episodes=episodes,
                      progress=False, plots=False, checkpoint_interval=2, **kw)


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_run_directory_like_the_dsc_trainer_and_an_exact_resume(tmp_path):
    torch.set_num_threads(1)
    straight = tmp_path / "straight"
    summary = train_ppoc(_corridor_config(5), straight)
    rows = _rows(straight / "metrics.csv")
    assert tuple(rows[0].keys()) == METRICS and [int(r["episode"]) for r in rows] == [1, 2, 3, 4, 5]
    assert int(rows[-1]["steps"]) == sum(int(r["train/length"]) for r in rows) == summary["steps"]
    assert all(r["options/count"] == "2" and r["options/pending"] == "nan" for r in rows)
    assert all(float(r["eval/success"]) in (0.0, 1.0) and -30 <= float(r["eval/return"]) <= 0 for r in rows)
    assert list(json.loads((straight / "summary.json").read_text())) == SUMMARY_KEYS
    assert summary["method"] == "ppoc" and summary["options"] == 2
    payload = load_checkpoint(straight / "checkpoint.pt", task="point_maze", method="ppoc")  # weights_only=True
    assert payload["episode"] == 5 and payload["agent"]["updates"] == summary["steps"] // 64
    assert (straight / "eval_trajectories.pt").is_file() and (straight / "logs").is_dir()

    # 3 episodes, then resume=auto to 5: the same episodes, the same weights
    resumed = tmp_path / "resumed"
    train_ppoc(_corridor_config(3), resumed)
    train_ppoc(_corridor_config(5, resume="auto"), resumed)
    again = _rows(resumed / "metrics.csv")
    keys = [k for k in METRICS if not k.startswith("time/")]
    assert [[r[k] for k in keys] for r in again] == [[r[k] for k in keys] for r in rows]
    a = load_checkpoint(straight / "checkpoint.pt")["agent"]["networks"]
    b = load_checkpoint(resumed / "checkpoint.pt")["agent"]["networks"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_used_run_directory_is_refused_and_a_resume_must_match(tmp_path):
    """Issue 23 items 1, 2 and 9 for PPOC: a second run into a used directory wiped it; resume=auto without a
    checkpoint emptied metrics.csv; a resume with another seed or task setting mixed two experiments."""
    torch.set_num_threads(1)

    def episodes():
        return [int(r["episode"]) for r in _rows(tmp_path / "metrics.csv")]
    train_ppoc(_corridor_config(2), tmp_path)
    with pytest.raises(RunDirectoryInUse, match="already holds a run.*resume=auto"):
        PPOCTrainer(_corridor_config(1), tmp_path)
    other = _corridor_config(3, resume="auto", seed=3)
    other.task.max_episode_steps = 40
    with pytest.raises(CheckpointError) as info:
        PPOCTrainer(other, tmp_path)
    assert "seed=0 in the checkpoint, 3 now" in str(info.value)
    assert "task.max_episode_steps=30 in the checkpoint, 40 now" in str(info.value)
    assert episodes() == [1, 2] and load_checkpoint(tmp_path / "checkpoint.pt")["episode"] == 2
    (tmp_path / "checkpoint.pt").unlink()
    with pytest.raises(RunDirectoryInUse, match="no checkpoint.pt to continue from"):
        PPOCTrainer(_corridor_config(3, resume="auto"), tmp_path)
    assert episodes() == [1, 2]
    train_ppoc(_corridor_config(1, overwrite=True), tmp_path)  # asked explicitly: started afresh
    assert episodes() == [1]


def test_config_errors_name_the_key(tmp_path):
    bad = _corridor_config(1)
    bad.agent.n_options = 0
    with pytest.raises(ConfigError, match="agent.n_options"):
        PPOCTrainer(bad, tmp_path)
    bad = _corridor_config(1)
    bad.task.name = "maze"
    with pytest.raises(ConfigError, match="task.name"):
        validate_ppoc(bad)


def test_the_reward_setting_is_per_task_dense_on_ant_maze_only():
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from torchrl_dsc.baselines.ppoc import register_ppoc_configs

    register_ppoc_configs()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        dense = {t: compose("ppoc", overrides=[f"+task={t}"]).task.dense_reward
                 for t in ("point_maze", "four_rooms_key", "point_e_maze", "reacher", "ant_maze")}
        cfg = compose("ppoc", overrides=["+task=ant_maze", "task.dense_reward=false", "agent.n_options=4"])
    GlobalHydra.instance().clear()
    assert dense == {"point_maze": False, "four_rooms_key": False, "point_e_maze": False, "reacher": False,
                     "ant_maze": True}
    assert cfg.task.dense_reward is False and cfg.agent.n_options == 4 and cfg.method == "ppoc"
    assert cfg.task.max_episode_steps == 2000  # the task's own settings still come from conf/task
    validate_ppoc(cfg)


def _recipe(*overrides: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, HYDRA_FULL_ERROR="0")
    return subprocess.run([sys.executable, str(REPO / "recipes" / "ppoc.py"), *overrides], capture_output=True,
                          text=True, timeout=600, env=env, cwd=REPO)


def test_the_recipe_writes_the_shared_metrics_and_refuses_bad_input(tmp_path):
    proc = _recipe("+task=point_maze", f"task.layout='{CORRIDOR}'", "task.cell_size=1.0", "task.max_episode_steps=30",
                   "agent.rollout_steps=32", "agent.epochs=1", "episodes=2", "progress=false", "plots=false",
                   "num_threads=1", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr
    rows = _rows(tmp_path / "metrics.csv")
    assert tuple(rows[0].keys()) == METRICS and len(rows) == 2
    assert json.loads((tmp_path / "summary.json").read_text())["method"] == "ppoc"
    missing = _recipe()
    assert missing.returncode == 2 and "+task=<name>" in missing.stderr
