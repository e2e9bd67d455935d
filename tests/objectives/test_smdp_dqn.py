"""SMDPQLearner: Eq. 4's double-DQN target with gamma^tau and admissible masks, against a hand computation."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_dsc.envs import GoalTest
from torchrl_dsc.modules import Option, OptionPhase, OptionSet, PolicyOverOptions
from torchrl_dsc.objectives import SMDPQLearner

OBS_DIM, ACTION_DIM, HIDDEN = 4, 2, (32, 32)
GAMMA = 0.9
GOAL = GoalTest(indices=(0, 1), center=(20.0, 20.0), radius=0.5)  # far from every state used here
# Centres of the sampled next states: inside I_1 only, inside I_2 only, outside both.
NEAR_1, NEAR_2, FAR = (0.0, 0.0), (5.0, 5.0), (10.0, -10.0)


def _grid(cx: float, cy: float, half: float = 1.0, step: float = 0.125) -> torch.Tensor:
    xs = torch.arange(-half, half + 1e-6, step)
    gx, gy = torch.meshgrid(xs + cx, xs + cy, indexing="ij")
    pts = torch.stack([gx.flatten(), gy.flatten()], -1)
    return torch.cat([pts, torch.zeros(len(pts), 2)], -1)


def _option_set() -> OptionSet:
    """global, o1 on [-1, 1]^2 and o2 on [4, 6]^2 (both target the far-away goal, B = 2)."""
    torch.manual_seed(0)
    g = Option(0, obs_dim=OBS_DIM, action_dim=ACTION_DIM, goal_test=GOAL, classifier_indices=(0, 1),
               is_global=True, hidden=HIDDEN)
    s = OptionSet(g, branching_factor=2, option_kwargs={"time_budget": 10, "nu": 0.05, "gamma": 0.3})
    for centre in (NEAR_1, NEAR_2):
        o = s.create_child(None)
        o.initiation_classifier.fit_one_class(_grid(*centre))
        o.init_networks_from(g)
        s.add(o)
        o.phase = OptionPhase.DONE
    return s


def _around(centre, n: int, g: torch.Generator) -> torch.Tensor:
    xy = torch.tensor(centre) + (torch.rand(n, 2, generator=g) - 0.5)
    return torch.cat([xy, torch.randn(n, 2, generator=g) * 0.1], -1)


def _batch(seed: int, n_each: int = 16) -> tuple[TensorDict, torch.Tensor]:
    """SMDP transitions with next states in each region, varied tau, some terminated; and the hand mask."""
    g = torch.Generator().manual_seed(seed)
    next_obs = torch.cat([_around(c, n_each, g) for c in (NEAR_1, NEAR_2, FAR)])
    n = len(next_obs)
    hand_mask = torch.tensor([[True, True, False]] * n_each + [[True, False, True]] * n_each
                             + [[True, False, False]] * n_each)
    tau = torch.randint(1, 13, (n, 1), generator=g)
    terminated = torch.rand(n, 1, generator=g) < 0.3
    batch = TensorDict(
        {
            "observation": torch.randn(n, OBS_DIM, generator=g) * 3,
            "option": torch.randint(0, 3, (n,), generator=g),
            "steps_to_next_obs": tau,
            "next": {
                "observation": next_obs,
                "reward": -7.0 - torch.rand(n, 1, generator=g),  # well below every Q: pred - target > 0
                "terminated": terminated,
                "done": terminated.clone(),
            },
        },
        [n],
    )
    return batch, hand_mask


def _setup(seed: int = 0, loss_function: str = "l2", learner: str = "torchrl"):
    option_set = _option_set()
    torch.manual_seed(seed)
    policy = PolicyOverOptions(obs_dim=OBS_DIM, n_options=3, hidden=HIDDEN)
    with torch.no_grad():
        last = policy.qnet[-1]
        last.weight.mul_(0.05)
        last.bias.copy_(torch.tensor([4.0, 6.0, 1.0]))  # what the target network keeps
    dqn = SMDPQLearner(policy, option_set, gamma=GAMMA, batch_size=8, buffer_size=1000,
                       loss_function=loss_function, learner=learner)
    target = copy.deepcopy(policy.qnet)  # the target network is a copy taken at construction
    with torch.no_grad():
        for p in policy.qnet.parameters():  # online and target differ everywhere
            p.add_(0.01 * torch.randn_like(p))
        policy.qnet[-1].bias.copy_(torch.tensor([3.0, 2.0, 5.0]))
    return dqn, policy, target


@torch.no_grad()
def _hand_target(batch: TensorDict, mask: torch.Tensor, online, target):
    """Eq. 4 (double DQN) by hand, in float64:
    R + gamma^tau (1 - terminated) Q_target(s', argmax over admissible o' of Q_online(s', o'))."""
    s, o = batch["observation"], batch["option"]
    s2 = batch["next", "observation"]
    r = batch["next", "reward"].squeeze(-1).double()
    tau = batch["steps_to_next_obs"].squeeze(-1).double()
    term = batch["next", "terminated"].squeeze(-1)
    q_on_next = online(s2).double()
    q_tg_next = target(s2).double()
    masked = torch.where(mask, q_on_next, torch.full_like(q_on_next, -float("inf")))
    a_star = masked.argmax(-1)
    boot = q_tg_next.gather(-1, a_star.unsqueeze(-1)).squeeze(-1)
    y = r + torch.where(term, 0.0, GAMMA ** tau * boot)
    pred = online(s).double().gather(-1, o.unsqueeze(-1)).squeeze(-1)
    # What a wrong implementation would give, to show the case distinguishes them.
    alt = {
        "unmasked_argmax": r + torch.where(
            term, 0.0, GAMMA ** tau * q_tg_next.gather(-1, q_on_next.argmax(-1, keepdim=True)).squeeze(-1)),
        "target_max": r + torch.where(
            term, 0.0, GAMMA ** tau * torch.where(mask, q_tg_next, -float("inf")).max(-1).values),
        "gamma_once": r + torch.where(term, 0.0, GAMMA * boot),
        "a_star": a_star,
        "unmasked_a": q_on_next.argmax(-1),
    }
    return y, pred, alt


@pytest.mark.parametrize("seed", [0, 1])
def test_target_is_double_dqn_with_gamma_tau_and_admissible_argmax(seed):
    learner, policy, target = _setup(seed)
    batch, hand_mask = _batch(seed)
    # The hand mask is Eq. 2 on the option set (checked once; the hand computation then uses its own mask).
    assert torch.equal(learner.option_set.admissible(batch["next", "observation"]), hand_mask)
    y, pred, alt = _hand_target(batch, hand_mask, policy.qnet, target)
    term = batch["next", "terminated"].squeeze(-1)
    live = ~term
    assert 0 < int(term.sum()) < len(term) and len(batch["steps_to_next_obs"].unique()) > 5
    # The case bites: the highest online Q at s' is a masked option in live rows, and it is not used.
    hit = live & ~hand_mask.gather(-1, alt["unmasked_a"].unsqueeze(-1)).squeeze(-1)
    assert int(hit.sum()) >= 10
    assert bool((alt["unmasked_argmax"][hit] - y[hit]).abs().min() > 0.1)
    assert bool(((alt["target_max"] - y)[live]).abs().max() > 1.0)
    multi_step = live & (batch["steps_to_next_obs"].squeeze(-1) > 1)
    assert bool(((alt["gamma_once"] - y)[multi_step]).abs().min() > 1e-3)
    assert bool((pred - y).min() > 0.5)  # so the target can be read back from the squared error below

    # TorchRL's DQNLoss writes (pred - target)^2 per sample into the tensordict it is given.
    given = batch.clone()
    loss = learner.update(given)
    td_error = given["td_error"].squeeze(-1).double()
    assert td_error.shape == (len(y),)
    torch.testing.assert_close(td_error, (pred - y) ** 2, rtol=1e-5, atol=1e-5)
    recovered = pred - td_error.sqrt()
    torch.testing.assert_close(recovered, y, rtol=0, atol=1e-5)
    # Terminated samples: the target is the reward alone.
    reward = batch["next", "reward"].squeeze(-1).double()
    torch.testing.assert_close(recovered[term], reward[term], rtol=0, atol=1e-5)
    # The l2 loss is the mean squared TD error.
    assert loss == pytest.approx(float(((pred - y) ** 2).mean()), rel=1e-5)


def test_masks_written_by_with_masks():
    learner, policy, _ = _setup()
    batch, hand_mask = _batch(3)
    out = learner.with_masks(batch.clone())
    assert bool(out["admissible"].all()) and out["admissible"].shape == (48, 3)
    assert torch.equal(out["next", "admissible"], hand_mask)


@pytest.mark.parametrize("learner_name", ["torchrl", "plain"])
def test_update_trains_online_network_and_moves_target_softly(learner_name):
    learner, policy, target = _setup(learner=learner_name)
    learner.tau = 0.25
    learner._build()
    batch, _ = _batch(4)
    before = copy.deepcopy(policy.qnet)
    tgt_before = _target_params(learner)
    learner.update(batch)
    assert learner.num_updates == 1
    for (name, p), q in zip(policy.qnet.named_parameters(), before.parameters()):
        assert not torch.equal(p, q), name
    tgt_after = _target_params(learner)
    online = dict(policy.qnet.named_parameters())
    for k in tgt_before:
        # SoftUpdate: target <- (1 - tau) target + tau online
        torch.testing.assert_close(tgt_after[k], 0.75 * tgt_before[k] + 0.25 * online[k].detach(), rtol=1e-5,
                                   atol=1e-6)


def _target_params(learner: SMDPQLearner) -> dict[str, torch.Tensor]:
    if learner.learner == "plain":
        return {k: v.detach().clone() for k, v in learner.target_qnet.named_parameters()}
    out = {}
    for key, value in learner.loss.target_value_network_params.items(True, True):
        # ("module", "0", "module", i, name) -> qnet's "i.name"
        out[f"{key[-2]}.{key[-1]}"] = value.detach().clone()
    return out


@pytest.mark.parametrize("learner_name", ["torchrl", "plain"])
def test_on_option_added_keeps_target_rows_and_online_outputs(learner_name):
    option_set = _option_set()
    torch.manual_seed(5)
    policy = PolicyOverOptions(obs_dim=OBS_DIM, n_options=2, hidden=HIDDEN)
    learner = SMDPQLearner(policy, option_set, gamma=GAMMA, tau=0.3, batch_size=8, buffer_size=1000,
                           learner=learner_name)
    batch, _ = _batch(5)
    batch = batch[batch["option"] < 2]
    for _ in range(3):
        learner.update(batch.clone())
    old_target = _target_params(learner)
    online_before = dict((k, v.detach().clone()) for k, v in policy.qnet.named_parameters())
    assert any(not torch.equal(old_target[k], online_before[k]) for k in old_target)  # they differ by now
    states = torch.randn(300, OBS_DIM, generator=torch.Generator().manual_seed(6)) * 4
    q_before = policy.q_values(states).detach()
    adam_steps = {id(p): int(learner.optim.state[p]["step"]) for p in policy.qnet[0].parameters()}
    first = policy.qnet[0].weight

    index = learner.on_option_added(-2.5)
    assert index == 2 and policy.n_options == 3
    q_after = policy.q_values(states).detach()
    torch.testing.assert_close(q_after[:, :2], q_before, rtol=0, atol=1e-6)
    torch.testing.assert_close(q_after[:, 2], torch.full((300,), -2.5), rtol=0, atol=1e-6)
    new_target = _target_params(learner)
    assert new_target.keys() == old_target.keys()
    for k, old in old_target.items():
        new = new_target[k]
        if new.shape == old.shape:
            assert torch.equal(new, old), k
        else:  # the grown last layer: old rows kept, the new row is the online new row (0 weights, bias -2.5)
            assert new.shape[0] == old.shape[0] + 1
            assert torch.equal(new[: old.shape[0]], old), k
            expected = torch.tensor(-2.5) if k.endswith("bias") else torch.zeros(HIDDEN[-1])
            assert torch.equal(new[-1], expected), k
    # The loss trains the grown network, Adam keeps the unchanged parameters' statistics.
    assert policy.qnet[0].weight is first
    for p in policy.qnet[0].parameters():
        assert int(learner.optim.state[p]["step"]) == adam_steps[id(p)]
    batch3, _ = _batch(7)
    loss = learner.update(batch3)
    assert torch.isfinite(torch.tensor(loss))
    # The soft update after growth starts from the kept target: target <- 0.7 target + 0.3 online.
    stepped = _target_params(learner)
    online = dict(policy.qnet.named_parameters())
    for k in new_target:
        torch.testing.assert_close(stepped[k], 0.7 * new_target[k] + 0.3 * online[k].detach(),
                                   rtol=1e-5, atol=1e-6)
    assert learner.with_masks(batch3.clone())["next", "admissible"].shape == (48, 3)
    assert not torch.equal(policy.qnet[-1].bias[2], torch.tensor(-2.5))


@pytest.mark.parametrize("loss_function", ["l2", "smooth_l1", "l1"])
def test_plain_update_equals_torchrl_dqnloss(loss_function):
    """The plain learner gives the same losses, online parameters and target parameters as TorchRL's DQNLoss +
    SoftUpdate over many steps, with a growth of the network in between."""
    runs = {}
    for name in ("torchrl", "plain"):
        option_set = _option_set()
        torch.manual_seed(2)
        policy = PolicyOverOptions(obs_dim=OBS_DIM, n_options=2, hidden=HIDDEN)
        learner = SMDPQLearner(policy, option_set, gamma=GAMMA, tau=0.1, batch_size=8, buffer_size=1000,
                               loss_function=loss_function, learner=name)
        losses = []
        for step in range(12):
            if step == 6:
                learner.on_option_added(-1.5)
            batch, _ = _batch(100 + step)
            batch["option"] = batch["option"].clamp(max=policy.n_options - 1)
            losses.append(learner.update(batch))
        runs[name] = (losses, dict(policy.qnet.named_parameters()), _target_params(learner), learner)
    (l_ref, p_ref, t_ref, ref), (l_new, p_new, t_new, new) = runs["torchrl"], runs["plain"]
    assert l_ref == pytest.approx(l_new, rel=1e-5, abs=1e-6)
    assert len(set(l_ref)) > 6  # the losses change: the networks learn
    for k in p_ref:
        torch.testing.assert_close(p_new[k], p_ref[k], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(t_new[k], t_ref[k], rtol=1e-5, atol=1e-6)
    assert ref.num_updates == new.num_updates == 12
    # The state round trip of the plain learner restores its target network; a state of the other learner (or one
    # written before 0.2 by the other implementation) is refused by name; a 0.1 "fused" state loads.
    state = copy.deepcopy(new.state_dict())
    before = _target_params(new)
    new.update(_batch(200)[0])
    new.load_state_dict(state)
    for k, v in _target_params(new).items():
        assert torch.equal(v, before[k])
    with pytest.raises(ValueError, match="policy_over_options.learner=plain"):
        ref.load_state_dict(state)
    old = {"implementation": "fused", **{k: v for k, v in state.items() if k != "learner"}}
    new.load_state_dict(old)


def test_buffer_extend_sample_and_update():
    learner, policy, _ = _setup()
    batch, _ = _batch(8)
    assert not learner.ready
    learner.extend(batch)
    assert len(learner) == 48 and learner.ready
    loss = learner.update()
    assert loss > 0 and learner.num_updates == 1


@pytest.mark.parametrize("exploration", [ExplorationType.DETERMINISTIC, ExplorationType.RANDOM])
def test_masked_options_never_selected_on_option_set_masks(exploration):
    learner, policy, _ = _setup()
    policy.egreedy.eps.fill_(1.0)
    g = torch.Generator().manual_seed(9)
    states = torch.cat([_around(c, 700, g) for c in (NEAR_1, NEAR_2, FAR)])
    adm = learner.option_set.admissible(states)
    td = TensorDict({"observation": states, "admissible": adm}, [len(states)])
    with set_exploration_type(exploration):
        chosen = policy(td)["option"]
    assert bool(adm.gather(-1, chosen.unsqueeze(-1)).all())
    # Option 2 has the highest Q everywhere; it is admissible only near (5, 5).
    assert bool((policy.q_values(states).argmax(-1) == 2).all())
    counts = torch.bincount(chosen, minlength=3)
    if exploration is ExplorationType.DETERMINISTIC:
        assert counts.tolist() == [1400, 0, 700]
    else:
        # eps = 1: uniform over the admissible options of each row (2 each near I_1 and I_2, 1 far away).
        assert abs(int(counts[1]) - 350) < 80 and abs(int(counts[2]) - 350) < 80
        assert abs(int(counts[0]) - 1400) < 80
