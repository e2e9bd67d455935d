"""StackedDDPG equals K separate TorchRL DDPGLoss + Adam + SoftUpdate learners; only active options learn."""

import copy
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic
from torchrl_dsc.objectives.stacked import StackedDDPG

OBS, ACT = 6, 2
SMALL = (32, 32)
ATOL = 1e-5


def _batch(n, *, steps=False, gen=None):
    td = TensorDict(
        {
            "observation": torch.randn(n, OBS, generator=gen),
            "action": torch.rand(n, ACT, generator=gen) * 2 - 1,
            "next": {
                "observation": torch.randn(n, OBS, generator=gen),
                "reward": torch.randn(n, 1, generator=gen),
                "terminated": torch.rand(n, 1, generator=gen) < 0.2,
                "done": torch.rand(n, 1, generator=gen) < 0.3,
            },
        },
        [n],
    )
    if steps:
        td["steps_to_next_obs"] = torch.randint(1, 6, (n, 1), generator=gen)
    return td


def _nets(k, hidden=SMALL):
    """``k`` options' networks, as the stacked learners take them (anything with ``actor`` and ``critic``)."""
    return [SimpleNamespace(actor=make_ddpg_actor(OBS, ACT, hidden), critic=make_ddpg_critic(OBS, ACT, hidden))
            for _ in range(k)]


class _Reference:
    """One option learned the TorchRL way: DDPGLoss(delay_actor, delay_value) + two Adams + SoftUpdate."""

    def __init__(self, actor, critic, gamma=0.99, tau=0.01, actor_lr=1e-4, critic_lr=1e-3, wd=0.0):
        self.actor, self.critic = copy.deepcopy(actor), copy.deepcopy(critic)
        self.loss = DDPGLoss(self.actor, self.critic, delay_actor=True, delay_value=True)
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        actor_params = list(self.loss.actor_network_params.values(True, True))
        self.actor_optim = torch.optim.Adam(actor_params, lr=actor_lr)
        self.critic_optim = torch.optim.Adam(
            list(self.loss.value_network_params.values(True, True)), lr=critic_lr, weight_decay=wd
        )
        self.updater = SoftUpdate(self.loss, tau=tau)

    def update(self, batch):
        out = self.loss(batch.clone())
        self.actor_optim.zero_grad()
        self.critic_optim.zero_grad()
        (out["loss_value"] + out["loss_actor"]).backward()
        self.critic_optim.step()
        self.actor_optim.step()
        self.updater.step()
        return out["loss_actor"].detach(), out["loss_value"].detach()

    def online(self):
        return [p.detach() for p in (*self.actor.parameters(), *self.critic.parameters())]

    def target(self):
        return [
            *self.loss.target_actor_network_params.values(True, True),
            *self.loss.target_value_network_params.values(True, True),
        ]


def _online(learner, k):
    actor, critic = learner.modules[k]
    return [p.detach() for p in (*actor.parameters(), *critic.parameters())]


def _target(learner, k):
    return learner.target_parameters(k, "actor") + learner.target_parameters(k, "critic")


def _assert_close(xs, ys, atol=ATOL):
    assert len(xs) == len(ys)
    for x, y in zip(xs, ys):
        assert x.shape == y.shape
        torch.testing.assert_close(x, y, atol=atol, rtol=0)


SCHEDULE = [[0, 1, 2], [0, 2], [1], [2, 0], [0, 1], [1, 2], [2], [0, 1, 2]]


@pytest.mark.parametrize("torch_threads", [1, 2], indirect=True)
@pytest.mark.parametrize("wd", [0.0, 1e-2])
def test_matches_separate_torchrl_learners(wd, torch_threads):
    torch.manual_seed(0)
    options = _nets(3)
    refs = [_Reference(o.actor, o.critic, wd=wd) for o in options]
    learner = StackedDDPG(options, critic_weight_decay=wd)
    gen = torch.Generator().manual_seed(1)
    counts = [0, 0, 0]
    for active in SCHEDULE:
        batches = {k: _batch(16, gen=gen) for k in active}
        out = learner.update(batches)
        for j, k in enumerate(sorted(active)):
            loss_actor, loss_value = refs[k].update(batches[k])
            torch.testing.assert_close(out["loss_actor"][j], loss_actor, atol=ATOL, rtol=1e-5)
            torch.testing.assert_close(out["loss_value"][j], loss_value, atol=ATOL, rtol=1e-5)
            counts[k] += 1
    assert learner.updates == counts
    for k in range(3):
        _assert_close(_online(learner, k), refs[k].online())
        _assert_close(_target(learner, k), refs[k].target())


def test_matches_torchrl_with_paper_sizes_and_smdp_discount():
    torch.manual_seed(0)
    options = _nets(2, hidden=(400, 300))
    refs = [_Reference(o.actor, o.critic) for o in options]
    learner = StackedDDPG(options)
    gen = torch.Generator().manual_seed(2)
    for active in ([0, 1], [1]):
        batches = {k: _batch(64, steps=True, gen=gen) for k in active}
        out = learner.update(batches)
        for j, k in enumerate(active):
            _, loss_value = refs[k].update(batches[k])
            torch.testing.assert_close(out["loss_value"][j], loss_value, atol=ATOL, rtol=1e-5)
    for k in range(2):
        _assert_close(_online(learner, k), refs[k].online())
        _assert_close(_target(learner, k), refs[k].target())


def test_inactive_options_untouched_exactly():
    torch.manual_seed(0)
    learner = StackedDDPG(_nets(4))
    learner.update({k: _batch(8) for k in range(4)})  # non-zero Adam state everywhere
    before = copy.deepcopy(learner.state_dict())
    learner.update({1: _batch(8), 3: _batch(8)})
    after = learner.state_dict()
    for name in ("online.actor", "online.critic", "target.actor", "target.critic"):
        assert torch.equal(after[name][[0, 2]], before[name][[0, 2]]), name
        assert not torch.equal(after[name][[1, 3]], before[name][[1, 3]]), name
    for pid in (0, 2, 4, 6):  # options 0 and 2 of the actor's and the critic's Adam
        for key, value in before["optim"]["state"][pid].items():
            assert torch.equal(after["optim"]["state"][pid][key], value), (pid, key)
    assert learner.updates == [1, 2, 1, 2]


def test_modules_act_with_trained_weights():
    torch.manual_seed(0)
    options = _nets(2)
    learner = StackedDDPG(options)
    obs = TensorDict({"observation": torch.randn(5, OBS)}, [5])
    before = options[1].actor(obs.clone())["action"]
    learner.update({1: _batch(16)})
    assert not torch.equal(options[1].actor(obs.clone())["action"], before)
    first = options[1].actor.module[0][0].weight
    assert first.data_ptr() == learner.online_parameters(1, "actor")[0].data_ptr()
    assert first.requires_grad


def test_add_copies_online_and_target_and_starts_fresh_adam():
    torch.manual_seed(0)
    learner = StackedDDPG(_nets(1))
    for _ in range(3):
        learner.update({0: _batch(8)})
    new = _nets(1)[0]
    assert learner.add(new, copy_from=0) == 1 and len(learner) == 2
    _assert_close(_online(learner, 1), _online(learner, 0), atol=0)
    _assert_close(_target(learner, 1), _target(learner, 0), atol=0)
    assert not torch.equal(_online(learner, 1)[0], _target(learner, 1)[0])
    assert learner.updates == [3, 0]
    # The copy then learns like a fresh TorchRL learner started from option 0's online + target weights.
    ref = _Reference(new.actor, new.critic)
    for name, net in (("target_actor_network_params", "actor"), ("target_value_network_params", "critic")):
        params = getattr(ref.loss, name)
        params.update_(dict(zip(params.keys(True, True), learner.target_parameters(0, net))))
    option0 = [p.clone() for p in _online(learner, 0)]
    for _ in range(2):
        batch = _batch(8)
        learner.update({1: batch})
        ref.update(batch)
    _assert_close(_online(learner, 1), ref.online())
    _assert_close(_target(learner, 1), ref.target())
    _assert_close(_online(learner, 0), option0, atol=0)


def test_add_grows_storage_and_keeps_modules_and_adam_bound():
    torch.manual_seed(0)
    options = _nets(1)
    learner = StackedDDPG(options)
    learner.update({0: _batch(8)})
    adam = copy.deepcopy(learner.state_dict()["optim"]["state"][0])
    for _ in range(4):  # capacity 1 -> 2 -> 4 -> 8
        learner.add(_nets(1)[0])
    assert len(learner) == 5
    for key, value in adam.items():  # the Adam state followed the stack to its new storage
        assert torch.equal(learner.state_dict()["optim"]["state"][0][key], value)
    _assert_close(_target(learner, 4), _online(learner, 4), atol=0)  # no copy_from: target = online
    w0 = options[0].actor.module[0][0].weight.clone()
    learner.update({k: _batch(8) for k in range(5)})
    assert not torch.equal(options[0].actor.module[0][0].weight, w0)
    for k in range(5):
        assert learner.modules[k][0].module[0][0].weight.data_ptr() == learner.online_parameters(k)[0].data_ptr()


def test_state_dict_round_trip(tmp_path):
    torch.manual_seed(0)
    learner = StackedDDPG(_nets(3), critic_weight_decay=1e-2)
    learner.update({0: _batch(8), 2: _batch(8)})
    torch.save(learner.state_dict(), tmp_path / "stacked.pt")
    state = torch.load(tmp_path / "stacked.pt", weights_only=True)
    restored = StackedDDPG(_nets(3), critic_weight_decay=1e-2)
    restored.load_state_dict(state)
    for k in range(3):
        _assert_close(_online(restored, k), _online(learner, k), atol=0)
    batches = {1: _batch(8), 2: _batch(8)}
    learner.update(batches)
    restored.update(batches)
    for k in range(3):
        _assert_close(_online(restored, k), _online(learner, k), atol=0)
        _assert_close(_target(restored, k), _target(learner, k), atol=0)
    with pytest.raises(ValueError, match="options saved"):
        StackedDDPG(_nets(2)).load_state_dict(state)


def _as_0_1(learner):
    """``learner``'s state in the 0.1 format: one ``[K, ...]`` tensor per layer, the Adam moments among them."""
    state = learner.state_dict()
    k = len(learner)
    old = {}
    for net_index, net in enumerate(learner.nets):
        for kind in ("online", "target", "exp_avg", "exp_avg_sq"):
            if kind in ("online", "target"):
                rows = state[f"{kind}.{net}"]
            else:
                rows = torch.stack([state["optim"]["state"][net_index * k + i][kind] for i in range(k)])
            for j, layer in enumerate(learner._views(rows, net)):
                old[f"{kind}.{net}.{j}"] = layer.clone()
    old["steps"] = torch.tensor(learner.updates, dtype=torch.float32)
    return old


def test_a_0_1_state_loads():
    torch.manual_seed(0)
    learner = StackedDDPG(_nets(2))
    for _ in range(2):
        learner.update({0: _batch(8), 1: _batch(8)})
    old = _as_0_1(learner)
    restored = StackedDDPG(_nets(2))
    restored.load_state_dict(old)
    batches = {0: _batch(8), 1: _batch(8)}
    learner.update(batches)
    restored.update(batches)
    for k in range(2):
        _assert_close(_online(restored, k), _online(learner, k), atol=0)
    assert restored.updates == [3, 3]


def test_rejects_bad_inputs():
    learner = StackedDDPG(_nets(2))
    with pytest.raises(IndexError):
        learner.update({2: _batch(4)})
    with pytest.raises(ValueError, match="layers differ"):
        learner.add(_nets(1, hidden=(16, 16))[0])
    odd = _nets(1)[0]
    odd.actor.module[0][1] = nn.Tanh()
    with pytest.raises(ValueError, match="Linear, ReLU"):
        StackedDDPG([odd])

    class Residual(nn.Sequential):
        def forward(self, x):  # not "call the children in turn"
            return x + super().forward(x)

    from tensordict.nn import TensorDictModule

    odd = _nets(1)[0]
    odd.actor = TensorDictModule(Residual(nn.Linear(6, 6), nn.ReLU(), nn.Linear(6, 6)), in_keys=["observation"],
                                 out_keys=["action"])
    with pytest.raises(ValueError, match="the actor must be Linear"):
        StackedDDPG([odd])
    with pytest.raises(ValueError, match="agent.learner=torchrl"):
        learner.load_learner_state(0, {"loss": {}})
