"""StackedDDPG equals K separate TorchRL DDPGLoss + Adam + SoftUpdate learners; only active options learn."""

import copy

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic
from torchrl_dsc.objectives import stacked
from torchrl_dsc.objectives.stacked import StackedDDPG, _passes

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
    actors = [make_ddpg_actor(OBS, ACT, hidden) for _ in range(k)]
    return actors, [make_ddpg_critic(OBS, ACT, hidden) for _ in range(k)]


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
    return [p.detach() for p in (*learner.actors[k].parameters(), *learner.critics[k].parameters())]


def _target(learner, k):
    return learner.target_parameters(k, "actor") + learner.target_parameters(k, "critic")


def _assert_close(xs, ys, atol=ATOL):
    assert len(xs) == len(ys)
    for x, y in zip(xs, ys):
        assert x.shape == y.shape
        torch.testing.assert_close(x, y, atol=atol, rtol=0)


SCHEDULE = [[0, 1, 2], [0, 2], [1], [2, 0], [0, 1], [1, 2], [2], [0, 1, 2]]


@pytest.mark.parametrize("torch_threads", [1, 2], indirect=True)
@pytest.mark.parametrize("wd, fused", [(0.0, True), (1e-2, True), (1e-2, False)])
def test_matches_separate_torchrl_learners(wd, fused, torch_threads):
    # At 2 threads an update of 3 options runs as two passes (one option alone, then two): the same results.
    split = torch_threads == 2 and stacked._MKL
    assert _passes([0, 1, 2], torch.device("cpu")) == ([(0, 1), (1, 3)] if split else [(0, 3)])
    torch.manual_seed(0)
    actors, critics = _nets(3)
    refs = [_Reference(a, c, wd=wd) for a, c in zip(actors, critics)]
    learner = StackedDDPG(actors, critics, critic_weight_decay=wd)
    learner.fused_adam = fused and learner.fused_adam  # False: the _foreach fallback
    gen = torch.Generator().manual_seed(1)
    counts = [0, 0, 0]
    for active in SCHEDULE:
        batches = {k: _batch(16, gen=gen) for k in active}
        out = learner.update(batches, active=active)
        for j, k in enumerate(active):
            loss_actor, loss_value = refs[k].update(batches[k])
            torch.testing.assert_close(out["loss_actor"][j], loss_actor, atol=ATOL, rtol=1e-5)
            torch.testing.assert_close(out["loss_value"][j], loss_value, atol=ATOL, rtol=1e-5)
            counts[k] += 1
    assert learner.steps.tolist() == counts
    for k in range(3):
        _assert_close(_online(learner, k), refs[k].online())
        _assert_close(_target(learner, k), refs[k].target())


def test_matches_torchrl_with_paper_sizes_and_smdp_discount():
    torch.manual_seed(0)
    actors, critics = _nets(2, hidden=(400, 300))
    refs = [_Reference(a, c) for a, c in zip(actors, critics)]
    learner = StackedDDPG(actors, critics)
    gen = torch.Generator().manual_seed(2)
    for active in ([0, 1], [1]):
        batch = torch.stack([_batch(64, steps=True, gen=gen) for _ in active])  # [K_active, B]
        out = learner.update(batch, active=torch.tensor(active))
        for j, k in enumerate(active):
            _, loss_value = refs[k].update(batch[j])
            torch.testing.assert_close(out["loss_value"][j], loss_value, atol=ATOL, rtol=1e-5)
    for k in range(2):
        _assert_close(_online(learner, k), refs[k].online())
        _assert_close(_target(learner, k), refs[k].target())


def test_single_option_flat_ddpg():
    torch.manual_seed(0)
    actors, critics = _nets(1)
    ref = _Reference(actors[0], critics[0])
    learner = StackedDDPG(actors, critics)
    gen = torch.Generator().manual_seed(3)
    for _ in range(4):
        batch = _batch(32, gen=gen)
        learner.update(batch)  # [B] batch, option 0
        ref.update(batch)
    _assert_close(_online(learner, 0), ref.online())
    _assert_close(_target(learner, 0), ref.target())


def test_inactive_options_untouched_exactly():
    torch.manual_seed(0)
    learner = StackedDDPG(*_nets(4))
    learner.update(TensorDict.stack([_batch(8) for _ in range(4)]))  # non-zero Adam state everywhere
    before = learner.state_dict()
    learner.update({1: _batch(8), 3: _batch(8)})
    after = learner.state_dict()
    for name, value in before.items():
        assert torch.equal(after[name][[0, 2]], value[[0, 2]]), name
        if name != "steps":
            assert not torch.equal(after[name][[1, 3]], value[[1, 3]]), name
    assert learner.steps.tolist() == [1, 2, 1, 2]


def test_batch_formats_agree():
    torch.manual_seed(0)
    actors, critics = _nets(3)
    learners = [StackedDDPG(copy.deepcopy(actors), copy.deepcopy(critics)) for _ in range(3)]
    batches = {0: _batch(8), 2: _batch(8)}
    learners[0].update(batches)
    learners[1].update(torch.stack([batches[0], batches[2]]), active=[0, 2])
    learners[2].update(torch.stack([batches[0], batches[2]]), active=torch.tensor([True, False, True]))
    for other in learners[1:]:
        for name, value in learners[0].state_dict().items():
            assert torch.equal(other.state_dict()[name], value), name


def test_modules_act_with_trained_weights():
    torch.manual_seed(0)
    actors, critics = _nets(2)
    learner = StackedDDPG(actors, critics)
    obs = TensorDict({"observation": torch.randn(5, OBS)}, [5])
    before = actors[1](obs.clone())["action"]
    learner.update(_batch(16), active=[1])
    assert not torch.equal(actors[1](obs.clone())["action"], before)
    first = actors[1].module[0][0].weight
    assert first.data_ptr() == learner.online_parameters(1, "actor")[0].data_ptr()
    assert first.requires_grad


def test_add_copies_online_and_target_and_starts_fresh_adam():
    torch.manual_seed(0)
    learner = StackedDDPG(*_nets(1))
    for _ in range(3):
        learner.update(_batch(8))
    new_actor, new_critic = _nets(1)
    k = learner.add(new_actor[0], new_critic[0], copy_from=0)
    assert k == 1 and len(learner) == 2
    _assert_close(_online(learner, 1), _online(learner, 0), atol=0)
    _assert_close(_target(learner, 1), _target(learner, 0), atol=0)
    assert not torch.equal(_online(learner, 1)[0], _target(learner, 1)[0])
    state = learner.state_dict()
    assert state["steps"].tolist() == [3, 0]
    assert all(not state[n][1].any() for n in state if n.startswith("exp_avg"))
    # The copy then learns like a fresh TorchRL learner started from option 0's online + target weights.
    ref = _Reference(new_actor[0], new_critic[0])
    for name, net in (("target_actor_network_params", "actor"), ("target_value_network_params", "critic")):
        params = getattr(ref.loss, name)
        params.update_(dict(zip(params.keys(True, True), learner.target_parameters(0, net))))
    option0 = [p.clone() for p in _online(learner, 0)]
    for _ in range(2):
        batch = _batch(8)
        learner.update(batch, active=[1])
        ref.update(batch)
    _assert_close(_online(learner, 1), ref.online())
    _assert_close(_target(learner, 1), ref.target())
    _assert_close(_online(learner, 0), option0, atol=0)


def test_add_grows_storage_and_keeps_modules_bound():
    torch.manual_seed(0)
    actors, critics = _nets(1)
    learner = StackedDDPG(actors, critics)
    for _ in range(4):  # capacity 1 -> 2 -> 4 -> 8
        a, c = _nets(1)
        learner.add(a[0], c[0])
    assert len(learner) == 5
    _assert_close(_target(learner, 4), _online(learner, 4), atol=0)  # no copy_from: target = online
    w0 = actors[0].module[0][0].weight.clone()
    learner.update(TensorDict.stack([_batch(8) for _ in range(5)]))
    assert not torch.equal(actors[0].module[0][0].weight, w0)
    for k in range(5):
        assert learner.actors[k].module[0][0].weight.data_ptr() == learner.online_parameters(k)[0].data_ptr()


def test_state_dict_round_trip(tmp_path):
    torch.manual_seed(0)
    actors, critics = _nets(3)
    learner = StackedDDPG(actors, critics, critic_weight_decay=1e-2)
    learner.update({0: _batch(8), 2: _batch(8)})
    torch.save(learner.state_dict(), tmp_path / "stacked.pt")
    state = torch.load(tmp_path / "stacked.pt", weights_only=True)
    restored = StackedDDPG(*_nets(3), critic_weight_decay=1e-2)
    restored.load_state_dict(state)
    for k in range(3):
        _assert_close(_online(restored, k), _online(learner, k), atol=0)
    batches = {1: _batch(8), 2: _batch(8)}
    learner.update(batches)
    restored.update(batches)
    for name, value in learner.state_dict().items():
        assert torch.equal(restored.state_dict()[name], value), name
    with pytest.raises(ValueError, match="options saved"):
        StackedDDPG(*_nets(2)).load_state_dict(state)


def test_rejects_bad_inputs():
    learner = StackedDDPG(*_nets(2))
    with pytest.raises(ValueError, match="repeated"):
        learner.update(torch.stack([_batch(4), _batch(4)]), active=[1, 1])
    with pytest.raises(IndexError):
        learner.update(_batch(4), active=[2])
    with pytest.raises(ValueError, match="exactly one"):
        learner.update(_batch(4), active=[0, 1])
    with pytest.raises(ValueError, match="layers differ"):
        a, c = _nets(1, hidden=(16, 16))
        learner.add(a[0], c[0])
    odd = make_ddpg_actor(OBS, ACT, SMALL)
    odd.module[0][1] = nn.Tanh()
    with pytest.raises(ValueError, match="Linear, ReLU"):
        StackedDDPG([odd], [make_ddpg_critic(OBS, ACT, SMALL)])


def test_act_matches_the_modules():
    torch.manual_seed(0)
    actors, critics = _nets(3)
    learner = StackedDDPG(actors, critics)
    learner.update({0: _batch(8), 1: _batch(8), 2: _batch(8)})
    obs = torch.randn(5, OBS)
    expected = torch.stack([a(TensorDict({"observation": obs}, [5]))["action"] for a in actors])
    torch.testing.assert_close(learner.act(obs, 2), expected[2], atol=1e-6, rtol=0)
    torch.testing.assert_close(learner.act(obs[0], 1), expected[1, 0], atol=1e-6, rtol=0)
    # rows of several options: one batched call, grouped and padded (consecutive options: views; others: a gather)
    for which in ([2, 0, 1, 1, 0], [2, 0, 2, 2, 0], [1, 1, 1, 2, 1], [0, 0, 0, 0, 0]):
        which = torch.tensor(which)
        got = learner.act(obs, which)
        torch.testing.assert_close(got, expected[which, torch.arange(5)], atol=1e-6, rtol=0)
        torch.testing.assert_close(learner.act(obs.reshape(5, 1, OBS), which.reshape(5, 1)), got.reshape(5, 1, ACT))
    with pytest.raises(IndexError):
        learner.act(obs, 3)
    with pytest.raises(IndexError, match="act: option index out of range"):
        learner.act(obs, torch.tensor([0, 1, 3, 0, 0]))
    # two options far apart among six: their weights are gathered instead of viewing the range between them
    actors, critics = _nets(6)
    learner = StackedDDPG(actors, critics)
    expected = torch.stack([a(TensorDict({"observation": obs}, [5]))["action"] for a in actors])
    which = torch.tensor([5, 0, 5, 5, 0])
    torch.testing.assert_close(learner.act(obs, which), expected[which, torch.arange(5)], atol=1e-6, rtol=0)
    for dtype in (torch.uint8, torch.int16, torch.int32):  # any integer dtype
        torch.testing.assert_close(learner.act(obs, which.to(dtype)), expected[which, torch.arange(5)], atol=1e-6,
                                   rtol=0)
    assert learner.act(obs[:0], which[:0]).shape == (0, ACT)  # no rows
    with pytest.raises(TypeError, match="integers"):
        learner.act(obs, which.float())


@pytest.mark.parametrize("torch_threads", [2], indirect=True)
def test_passes_split_one_option_off_where_the_rest_is_a_run(torch_threads, monkeypatch):
    monkeypatch.setattr(stacked, "_MKL", True)  # the rule itself, whatever BLAS this torch has
    cpu = torch.device("cpu")
    assert _passes([0], cpu) == [(0, 1)]
    assert _passes([0, 8], cpu) == [(0, 2)]  # even: whole products per thread already
    assert _passes([0, 6, 7], cpu) == [(0, 1), (1, 3)]  # the global option alone, the run as views
    assert _passes([3, 4, 9], cpu) == [(0, 2), (2, 3)]  # the run first
    assert _passes([0, 3, 6], cpu) == [(0, 1), (1, 3)]  # no run: the rest is gathered
    assert _passes([0, 2, 3, 4, 5], cpu) == [(0, 1), (1, 5)]
    assert _passes([0, 1, 2, 3], cpu) == [(0, 4)]
    assert _passes([0, 6, 7], torch.device("meta")) == [(0, 3)]  # not a CPU: one pass
    monkeypatch.setattr(stacked, "_MKL", False)
    assert _passes([0, 6, 7], cpu) == [(0, 3)]  # another BLAS: one pass


@pytest.mark.parametrize("torch_threads", [2], indirect=True)
def test_two_passes_equal_one_pass_and_keep_the_losses_in_order(torch_threads, monkeypatch):
    monkeypatch.setattr(stacked, "_MKL", True)
    torch.manual_seed(0)
    actors, critics = _nets(8)
    learners = [StackedDDPG(copy.deepcopy(actors), copy.deepcopy(critics)) for _ in range(2)]
    gen = torch.Generator().manual_seed(4)
    schedule = [[0, 6, 7], [2, 3, 7], [0, 3, 6], [0, 2, 3, 4, 5]]
    batches = [{k: _batch(16, gen=gen) for k in active} for active in schedule]
    outs = [learners[0].update(b) for b in batches]
    monkeypatch.setattr(stacked, "_passes", lambda idx, device: [(0, len(idx))])
    refs = [learners[1].update(b) for b in batches]
    for out, ref in zip(outs, refs):
        for key in ("loss_actor", "loss_value"):
            torch.testing.assert_close(out[key], ref[key], atol=ATOL, rtol=1e-5)
    for name, value in learners[1].state_dict().items():
        torch.testing.assert_close(learners[0].state_dict()[name], value, atol=ATOL, rtol=0)
    assert learners[0].steps.tolist() == [3, 0, 2, 3, 1, 1, 2, 2]
