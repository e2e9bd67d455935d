"""OptionLearner: DDPG (Table 2) trains the option's networks in place; init_from copies online and target."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_dsc.envs import GoalTest
from torchrl_dsc.modules import Option
from torchrl_dsc.objectives import OptionLearner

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
    learner = OptionLearner(option, batch_size=16, buffer_size=100, tau=0.5)
    actor_ids = {id(p) for p in option.actor.parameters()}
    critic_ids = {id(p) for p in option.critic.parameters()}
    assert {id(p) for p in learner.loss.actor_network_params.values(True, True)} == actor_ids
    assert {id(p) for p in learner.loss.value_network_params.values(True, True)} == critic_ids
    actor0, critic0 = _snapshot(option.actor), _snapshot(option.critic)
    target_actor0 = _params(learner.loss.target_actor_network_params)
    target_value0 = _params(learner.loss.target_value_network_params)
    losses = learner.update(_batch())
    assert set(losses) == {"loss_actor", "loss_value"} and all(math.isfinite(v) for v in losses.values())
    assert learner.num_updates == 1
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


def test_ddpg_update_from_buffer():
    option = _option(1)
    learner = OptionLearner(option, batch_size=16, buffer_size=100)
    assert not learner.ready
    learner.extend(_batch(40))
    assert len(learner) == 40 and learner.ready
    actor0 = _snapshot(option.actor)
    learner.update()
    assert all(_changed(actor0, option.actor))


def test_init_from_copies_online_and_target_parameters():
    src_option = _option(2)
    src = OptionLearner(src_option, batch_size=16, buffer_size=100, tau=0.1)
    for s in range(3):
        src.update(_batch(seed=s))
    dst_option = _option(3, index=1)
    dst = OptionLearner(dst_option, batch_size=16, buffer_size=100, tau=0.1)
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
    learner = OptionLearner(option, algorithm="td3", batch_size=16, buffer_size=100, policy_delay=2)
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
    other = OptionLearner(_option(5, index=1), algorithm="td3", batch_size=16, buffer_size=100)
    other.init_from(learner)
    for k, v in _params(learner.loss.qvalue_network_params).items():
        assert torch.equal(other.loss.qvalue_network_params.get(k), v)


@pytest.mark.xfail(reason="TD3Loss trains stacked copies of the critic; option.critic itself stays as built",
                   strict=False)
def test_td3_trains_option_critic_in_place():
    option = _option(6)
    learner = OptionLearner(option, algorithm="td3", batch_size=16, buffer_size=100)
    critic0 = _snapshot(option.critic)
    learner.update(_batch())
    assert all(_changed(critic0, option.critic))


def test_invalid_uses_raise():
    option = _option(7)
    with pytest.raises(ValueError):
        OptionLearner(option, algorithm="sac")
    gestating = Option(1, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
                       hidden=HIDDEN)
    with pytest.raises(ValueError):
        OptionLearner(gestating)
    with pytest.raises(ValueError):
        td3 = OptionLearner(_option(8), algorithm="td3", batch_size=4)
        OptionLearner(option, batch_size=4).init_from(td3)
