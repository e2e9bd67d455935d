"""The torchrl back end: OptionLearner on TorchRL's DDPGLoss (Table 2) trains the option's networks in place and
init_from copies online and target; TD3 delays its actor; TorchRLLearners takes any LossModule (SACLoss learns the
corridor)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_dsc.envs import GoalTest
from torchrl_dsc.modules import Option
from torchrl_dsc.objectives import OptionLearner, TorchRLLearners, ddpg_loss, td3_loss

OBS_DIM, ACTION_DIM, HIDDEN = 4, 2, (32, 32)
GOAL = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)


def _option(seed: int, index: int = 0) -> Option:
    torch.manual_seed(seed)
    if index == 0:
        return Option(0, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
                      is_global=True, hidden=HIDDEN)
    o = Option(index, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
               hidden=HIDDEN)
    o.build_networks()
    return o


def _batch(n: int = 32, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    term = torch.rand(n, 1, generator=g) < 0.2
    return TensorDict(
        {
            "observation": torch.randn(n, OBS_DIM, generator=g),
            "action": torch.rand(n, ACTION_DIM, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(n, OBS_DIM, generator=g),
                "reward": -torch.rand(n, 1, generator=g) * 2,
                "terminated": term,
                "done": term.clone(),
            },
        },
        [n],
    )


def _snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.named_parameters()}


def _params(td) -> dict:
    return {k: v.detach().clone() for k, v in td.items(True, True)}


def _changed(before: dict, module: torch.nn.Module) -> list[bool]:
    return [not torch.equal(before[k], v) for k, v in module.named_parameters()]


def test_ddpg_update_trains_option_networks_in_place():
    option = _option(0)
    learner = OptionLearner(ddpg_loss(option), tau=0.5)
    actor_ids = {id(p) for p in option.actor.parameters()}
    critic_ids = {id(p) for p in option.critic.parameters()}
    assert {id(p) for p in learner.loss.actor_network_params.values(True, True)} == actor_ids
    assert {id(p) for p in learner.loss.value_network_params.values(True, True)} == critic_ids
    actor0, critic0 = _snapshot(option.actor), _snapshot(option.critic)
    target_actor0 = _params(learner.loss.target_actor_network_params)
    target_value0 = _params(learner.loss.target_value_network_params)
    losses = learner.update(_batch())
    assert set(losses) == {"loss_actor", "loss_value"} and all(math.isfinite(v) for v in losses.values())
    assert learner.num_updates == 1 and not losses["loss_value"].requires_grad
    # Every parameter tensor of the option's own actor and critic moved.
    assert all(_changed(actor0, option.actor))
    assert all(_changed(critic0, option.critic))
    # Both target networks exist (delay_actor=True, delay_value=True) and moved by tau = 0.5 toward the
    # online ones.
    for target0, target_td, online_td in (
        (target_actor0, learner.loss.target_actor_network_params, learner.loss.actor_network_params),
        (target_value0, learner.loss.target_value_network_params, learner.loss.value_network_params),
    ):
        assert len(target0) == 6
        for k, t0 in target0.items():
            torch.testing.assert_close(target_td.get(k), 0.5 * t0 + 0.5 * online_td.get(k).detach(),
                                       rtol=1e-5, atol=1e-6)


def test_init_from_copies_online_and_target_parameters():
    src_option = _option(2)
    src = OptionLearner(ddpg_loss(src_option), tau=0.1)
    for s in range(3):
        src.update(_batch(seed=s))
    dst_option = _option(3, index=1)
    dst = OptionLearner(ddpg_loss(dst_option), tau=0.1)
    names = ("actor_network_params", "value_network_params", "target_actor_network_params",
             "target_value_network_params")
    src_state = {n: _params(getattr(src.loss, n)) for n in names}
    # The source's targets lag its online networks, so copying the online ones would not pass below.
    assert any(not torch.equal(src_state["target_actor_network_params"][k], v)
               for k, v in src_state["actor_network_params"].items())
    dst_actor0 = _snapshot(dst_option.actor)
    assert any(not torch.equal(dst_actor0[k], v) for k, v in _snapshot(src_option.actor).items())

    dst.init_from(src)
    for n in names:
        got = _params(getattr(dst.loss, n))
        assert got.keys() == src_state[n].keys()
        for k in got:
            assert torch.equal(got[k], src_state[n][k]), (n, k)
    # The destination option's own modules hold the copied online networks.
    for mine, theirs in ((dst_option.actor, src_option.actor), (dst_option.critic, src_option.critic)):
        for (k, p), q in zip(mine.named_parameters(), theirs.parameters()):
            assert torch.equal(p, q), k
            assert p.data_ptr() != q.data_ptr()
    x = TensorDict({"observation": torch.randn(8, OBS_DIM)}, [8])
    assert torch.equal(dst_option(x.clone())["action"], src_option(x.clone())["action"])

    # Independent afterwards, and the soft update starts from the copied target.
    dst_target = _params(dst.loss.target_actor_network_params)
    dst.update(_batch(seed=9))
    for n in names:
        for k, v in _params(getattr(src.loss, n)).items():
            assert torch.equal(v, src_state[n][k]), (n, k)
    online = dst.loss.actor_network_params
    for k, t0 in dst_target.items():
        torch.testing.assert_close(dst.loss.target_actor_network_params.get(k),
                                   0.9 * t0 + 0.1 * online.get(k).detach(), rtol=1e-5, atol=1e-6)


def test_td3_variant_runs_with_delayed_actor():
    option = _option(4)
    learner = OptionLearner(td3_loss(option), policy_delay=2)
    assert learner.loss.loss_function == "l2"  # TD3's squared TD error, not TorchRL's smooth_l1 default
    qvalue = learner.loss.qvalue_network_params
    first = next(iter(qvalue.values(True, True)))
    assert first.shape[0] == 2  # twin critics
    for step in range(4):
        actor0 = _snapshot(option.actor)
        q0 = _params(qvalue)
        losses = learner.update(_batch(seed=step))
        assert set(losses) == {"loss_actor", "loss_value"} and all(math.isfinite(v) for v in losses.values())
        # Critics every step, the actor (trained in place) every policy_delay steps.
        assert all(not torch.equal(q0[k], v) for k, v in _params(qvalue).items())
        moved = _changed(actor0, option.actor)
        assert all(moved) if step % 2 == 0 else not any(moved)
    assert learner.num_updates == 4
    other = OptionLearner(td3_loss(_option(5, index=1)))
    other.init_from(learner)
    for k, v in _params(learner.loss.qvalue_network_params).items():
        assert torch.equal(other.loss.qvalue_network_params.get(k), v)


def test_td3_leaves_the_option_critic_as_built():
    """TD3Loss trains stacked copies of the critic (both twins drawn afresh); the option's critic module stays."""
    option = _option(6)
    learner = OptionLearner(td3_loss(option))
    critic0 = _snapshot(option.critic)
    learner.update(_batch())
    assert not any(_changed(critic0, option.critic))


def test_state_of_the_stacked_learner_is_refused_by_name():
    learner = OptionLearner(ddpg_loss(_option(7)))
    with pytest.raises(ValueError, match="agent.learner=stacked"):
        learner.load_state_dict({"num_updates": 3})


def test_torchrl_learners_update_any_subset_and_copy_on_add():
    learners = TorchRLLearners(ddpg_loss, tau=0.5)
    assert learners.add(_option(0)) == 0
    learners.update({0: _batch(seed=1)})
    assert learners.add(_option(1, index=1), copy_from=0) == 1
    for k, v in learners[0].loss.state_dict().items():
        assert torch.equal(learners[1].loss.state_dict()[k], v), k
    out = learners.update({1: _batch(seed=2), 0: _batch(seed=3)})
    assert out["loss_value"].shape == (2,) and learners.updates == [2, 1]
    state = learners.state_dict()
    fresh = TorchRLLearners(ddpg_loss, tau=0.5)
    fresh.add(_option(5))
    fresh.add(_option(6, index=1))
    fresh.load_state_dict(state)
    assert fresh.updates == [2, 1]


def test_sac_options_learn_the_corridor():
    """Any TorchRL LossModule trains an option: a flat agent whose global option is a SAC actor (TanhNormal) with a
    critic learns, through TorchRLLearners on TorchRL's SACLoss and the OptionCollector, to reach the corridor's goal
    from the start with exploration off."""
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.data import Bounded
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import SACLoss, ValueEstimators

    from torchrl_dsc.collectors import GaussianNoise, OptionCollector
    from torchrl_dsc.data import StagedReplayBuffer, route_to_options
    from torchrl_dsc.envs import make_env
    from torchrl_dsc.evaluation import rollout_episode
    from torchrl_dsc.modules import OptionSet

    torch.manual_seed(0)
    env = make_env("point_maze", seed=0, layout="######\n#S..G#\n#....#\n######", cell_size=1.0,
                   max_episode_steps=50)
    info = env.task_info
    option = Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
                    classifier_indices=info.classifier_indices, is_global=True, hidden=HIDDEN)
    net = nn.Sequential(MLP(in_features=info.obs_dim, out_features=2 * info.action_dim, num_cells=[64, 64]),
                        NormalParamExtractor())
    option.actor = ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
                                      in_keys=["loc", "scale"], distribution_class=TanhNormal,
                                      spec=Bounded(-1.0, 1.0, shape=(info.action_dim,)), out_keys=["action"])
    option.critic = ValueOperator(MLP(in_features=info.obs_dim + info.action_dim, out_features=1,
                                      num_cells=[64, 64]), in_keys=["observation", "action"])

    def sac(o):
        # a small fixed temperature: the default (auto-tuned from alpha = 1) keeps the entropy bonus above the -1
        # step reward for longer than this test's 1,500 steps
        loss = SACLoss(o.actor, o.critic, num_qvalue_nets=2, alpha_init=0.02, fixed_alpha=True)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
        return loss

    learners = TorchRLLearners(sac, actor_lr=3e-4, critic_lr=3e-4, tau=0.05)
    options = OptionSet(option)
    learners.add(option)
    buffer = StagedReplayBuffer(10_000, batch_size=64)
    collector = OptionCollector(env, options, None, frames_per_batch=1, noise=GaussianNoise(0.0, 0.0, 1))
    for _ in range(1500):
        buffer.extend(route_to_options(collector.rollout_batch()["primitive"], options)[0])
        if len(buffer) >= 64:
            out = learners.update({0: buffer.sample()})
            assert torch.isfinite(out["loss_value"]).all()
    result = rollout_episode(make_env("point_maze", seed=1, layout="######\n#S..G#\n#....#\n######",
                                      cell_size=1.0, max_episode_steps=50), options, None, start_index=0)
    assert result.success and result.steps <= 20, result.steps


def test_invalid_uses_raise():
    with pytest.raises(ValueError):
        OptionLearner(ddpg_loss(_option(7)), policy_delay=0)
    gestating = Option(1, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
                       hidden=HIDDEN)
    with pytest.raises((ValueError, AttributeError, TypeError)):
        OptionLearner(ddpg_loss(gestating))
