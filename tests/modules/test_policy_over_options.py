"""PolicyOverOptions: growth by one optimistic output (section 3.2), optimistic value, masked selection."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_dsc.modules import PolicyOverOptions

OBS_DIM = 6
HIDDEN = (32, 32)


def _policy(n_options: int = 1, seed: int = 0, **kwargs) -> PolicyOverOptions:
    torch.manual_seed(seed)
    return PolicyOverOptions(obs_dim=OBS_DIM, n_options=n_options, hidden=HIDDEN, **kwargs)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_add_option_keeps_existing_q_values_and_sets_new_one_optimistic(seed):
    pi = _policy(n_options=2, seed=seed)
    g = torch.Generator().manual_seed(100 + seed)
    states = torch.randn(500, OBS_DIM, generator=g) * 3.0
    before = pi.q_values(states).clone()
    values = [-7.25, 3.5, 0.0]
    for k, v in enumerate(values):
        index = pi.add_option(v)
        assert index == 2 + k
        assert pi.n_options == 3 + k
        q = pi.q_values(states).detach()
        assert q.shape == (500, 3 + k)
        torch.testing.assert_close(q[:, :2], before, rtol=0, atol=1e-6)
        for j, vj in enumerate(values[: k + 1]):
            torch.testing.assert_close(q[:, 2 + j], torch.full((500,), vj), rtol=0, atol=1e-6)
    # Nothing else in the network moved.
    assert torch.equal(pi.qnet[-1].weight[2:], torch.zeros(3, HIDDEN[-1]))


def test_add_option_rejects_non_finite_value():
    pi = _policy()
    with pytest.raises(ValueError):
        pi.add_option(float("inf"))
    with pytest.raises(ValueError):
        pi.add_option(float("nan"))
    assert pi.n_options == 1


def test_optimistic_value_is_max_over_trigger_q_values():
    pi = _policy(n_options=3, seed=3)
    pi.add_option(100.0)  # an option no trigger used: its (largest) Q-values must not count
    g = torch.Generator().manual_seed(7)
    states = torch.randn(9, OBS_DIM, generator=g)
    options = torch.tensor([0, 2, 1, 1, 0, 2, 2, 0, 1])
    q = pi.q_values(states).detach()
    hand = max(float(q[i, int(o)]) for i, o in enumerate(options))
    assert hand < 50.0
    assert pi.optimistic_value(states, options) == pytest.approx(hand, abs=1e-6)
    # A single trigger gives its own Q-value.
    assert pi.optimistic_value(states[4:5], options[4:5]) == pytest.approx(float(q[4, 0]), abs=1e-6)
    with pytest.raises(ValueError):
        pi.optimistic_value(states[:0], options[:0])


def test_growth_keeps_epsilon_state():
    pi = _policy(eps_init=1.0, eps_end=0.1, annealing_num_steps=100)
    pi.step_exploration(40)
    eps = pi.epsilon
    assert eps == pytest.approx(1.0 - 0.9 * 40 / 100, abs=1e-6)
    pi.add_option(1.0)
    assert pi.epsilon == pytest.approx(eps, abs=1e-7)
    pi.step_exploration(10)
    assert pi.epsilon == pytest.approx(1.0 - 0.9 * 50 / 100, abs=1e-6)
    pi.add_option(2.0)
    assert pi.epsilon == pytest.approx(1.0 - 0.9 * 50 / 100, abs=1e-6)
    pi.step_exploration(1000)
    assert pi.epsilon == pytest.approx(0.1, abs=1e-6)


def _random_masks(n: int, k: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(n, k, generator=g) < 0.4
    mask[:, 0] = True  # the global option is always admissible
    return mask


@pytest.mark.parametrize("exploration", [ExplorationType.DETERMINISTIC, ExplorationType.RANDOM])
def test_masked_options_never_chosen(exploration):
    pi = _policy(n_options=1, eps_init=1.0, eps_end=1.0)
    # Masked options get the highest Q-values so that an unmasked argmax would pick them.
    for v in (50.0, 40.0, 30.0, 20.0):
        pi.add_option(v)
    n, k = 4000, pi.n_options
    states = torch.randn(n, OBS_DIM, generator=torch.Generator().manual_seed(1))
    mask = _random_masks(n, k, seed=2)
    td = TensorDict({"observation": states, "admissible": mask}, [n])
    with set_exploration_type(exploration):
        chosen = pi(td)["option"]
    assert chosen.shape == (n,)
    assert bool(mask.gather(-1, chosen.unsqueeze(-1)).all())
    q = pi.q_values(states).detach()
    if exploration is ExplorationType.DETERMINISTIC:
        hand = torch.where(mask, q, torch.full_like(q, -float("inf"))).argmax(-1)
        assert torch.equal(chosen, hand)
        # The mask mattered: the unmasked argmax is a masked option in many rows.
        assert int((q.argmax(-1) != hand).sum()) > n // 4
    else:
        assert pi.epsilon == 1.0
        # eps = 1: uniform among admissible options (in a row with m admissible options, each has 1 / m).
        expected = (mask.float() / mask.sum(-1, keepdim=True)).sum(0)
        counts = torch.bincount(chosen, minlength=k).float()
        assert torch.all((counts - expected).abs() < 5 * expected.sqrt() + 1)


def test_select_equals_the_tensordict_path():
    """select() (the collector's plain-tensor path) chooses what forward() chooses greedily, and explores over
    admissible options only, at rate epsilon."""
    import torch
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_dsc.modules import PolicyOverOptions

    torch.manual_seed(0)
    pi = PolicyOverOptions(obs_dim=6, n_options=1)
    for v in (3.0, 1.0, 2.0):
        pi.add_option(v)
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(4000, 6, generator=g)
    adm = torch.rand(4000, 4, generator=g) < 0.5
    adm[:, 0] = True
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = pi(TensorDict({"observation": obs, "admissible": adm}, [4000]))["option"]
    assert torch.equal(pi.select(obs, adm, explore=False), greedy)
    assert len(greedy.unique()) > 1
    pi.egreedy.eps.fill_(0.5)
    explored = pi.select(obs, adm, explore=True)
    assert bool(adm.gather(1, explored.unsqueeze(1)).all())  # never an inadmissible option
    changed = (explored != greedy).float().mean()
    # P(change) = eps * (1 - 1/n_admissible) averaged over rows
    expected = 0.5 * (1 - 1 / adm.sum(-1).float()).mean()
    assert abs(float(changed) - float(expected)) < 0.03


@pytest.mark.parametrize("eps", [0.0, 0.3, 1.0])
def test_forward_is_select(eps):
    """The module's forward writes select's choice (greedy, or epsilon-greedy under the random exploration type),
    with the same random draws, and the Q-values it chose from."""
    pi = _policy(n_options=1, seed=2)
    for v in (3.0, 3.0, -1.0):
        pi.add_option(v)
    pi.egreedy.eps.fill_(eps)
    g = torch.Generator().manual_seed(4)
    obs = torch.randn(200, OBS_DIM, generator=g)
    adm = torch.rand(200, 4, generator=g) < 0.5
    adm[:, 0] = True
    for kind, explore in ((ExplorationType.RANDOM, True), (ExplorationType.DETERMINISTIC, False)):
        torch.manual_seed(1)
        expected = pi.select(obs, adm, explore=explore)
        torch.manual_seed(1)
        with set_exploration_type(kind):
            td = pi(TensorDict({"observation": obs, "admissible": adm}, [200]))
        assert torch.equal(td["option"], expected) and bool(adm.gather(-1, expected[:, None]).all())
        assert torch.equal(td["chosen_option_value"], td["option_value"].gather(-1, expected[:, None]))


def test_a_state_with_the_old_policy_entries_loads():
    """States written before 0.2 also held the value network and epsilon module again under ``policy.``."""
    pi = _policy(n_options=2)
    state = dict(pi.state_dict())
    state.update({f"policy.module.0.{k}": v for k, v in pi.value_network.state_dict().items()})
    fresh = _policy(n_options=2, seed=5)
    fresh.load_state_dict(state)
    assert torch.equal(fresh.qnet[0].weight, pi.qnet[0].weight)


def test_epsilon_anneals_in_its_own_unit_only():
    """annealing_unit="steps": primitive steps anneal epsilon and decisions do not; "decisions": the reverse."""
    steps = _policy(eps_init=1.0, eps_end=0.0, annealing_num_steps=100, annealing_unit="steps")
    steps.step_exploration(40)
    assert steps.epsilon == pytest.approx(1.0)
    steps.step_frames(40)
    assert steps.epsilon == pytest.approx(0.6)
    decisions = _policy(eps_init=1.0, eps_end=0.0, annealing_num_steps=100, annealing_unit="decisions")
    decisions.step_frames(40)
    assert decisions.epsilon == pytest.approx(1.0)
    decisions.step_exploration(40)
    assert decisions.epsilon == pytest.approx(0.6)
    with pytest.raises(ValueError, match="annealing_unit"):
        _policy(annealing_unit="episodes")
