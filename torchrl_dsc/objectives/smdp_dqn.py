"""SMDP Q-learning of the policy over options with TorchRL's DQNLoss (paper Eq. 4, section 3.2)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import DQNLoss, SoftUpdate, ValueEstimators

from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions

__all__ = ["SMDPQLearner"]


class SMDPQLearner:
    """Double DQN on SMDP transitions ``(s_t, o, sum_i gamma^i r_{t+i}, s_{t+tau}, tau)``.

    TorchRL's ``DQNLoss`` (``double_dqn=True``) with the TD(0) estimator discounts each sample by
    ``gamma ** steps_to_next_obs`` when that root key is present, which is Eq. 4's ``gamma^tau``; the next-state
    target is taken over admissible options only (the ``("next", "admissible")`` mask). The buffer stores no mask:
    masks are recomputed from the :class:`OptionSet` when a batch is sampled, so stored transitions stay valid as
    the repertoire grows, and the mask at ``s_t`` is all-True so the taken option's prediction is never masked.

    When an option joins, :meth:`on_option_added` rebuilds the loss, the optimiser and the target updater around the
    grown network, keeping the target network and Adam's statistics of every unchanged parameter.

    Args:
        policy: the :class:`PolicyOverOptions` to train.
        option_set: gives the ``admissible`` masks of sampled next states.
        gamma: discount (0.99); lr, tau: Adam rate and soft target rate (original code: 1e-4, 1e-3).
        batch_size, buffer_size: replay settings (64, 1e6).
        loss_function: ``"smooth_l1"`` (Huber, original code) or ``"l2"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.envs import GoalTest
        >>> from torchrl_dsc.modules import Option, OptionSet, PolicyOverOptions
        >>> goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
        >>> options = OptionSet(Option(0, obs_dim=6, action_dim=2, goal_test=goal, classifier_indices=(0, 1),
        ...                            is_global=True))
        >>> learner = SMDPQLearner(PolicyOverOptions(obs_dim=6), options, batch_size=4, buffer_size=100)
        >>> n = 8
        >>> learner.extend(TensorDict({
        ...     "observation": torch.randn(n, 6), "option": torch.zeros(n, dtype=torch.long),
        ...     "steps_to_next_obs": torch.randint(1, 10, (n, 1)),
        ...     "next": {"observation": torch.randn(n, 6), "reward": -torch.ones(n, 1),
        ...              "done": torch.zeros(n, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(n, 1, dtype=torch.bool)},
        ... }, [n]))
        >>> loss = learner.update()
        >>> loss >= 0
        True
    """

    def __init__(
        self,
        policy: PolicyOverOptions,
        option_set: OptionSet,
        gamma: float = 0.99,
        lr: float = 1e-4,
        tau: float = 1e-3,
        batch_size: int = 64,
        buffer_size: int = 1_000_000,
        loss_function: str = "smooth_l1",
        device: torch.device | str | None = None,
    ) -> None:
        self.policy = policy
        self.option_set = option_set
        self.gamma, self.lr, self.tau = float(gamma), float(lr), float(tau)
        self.loss_function = loss_function
        self.batch_size = int(batch_size)
        self.device = torch.device(device) if device is not None else policy.qnet[0].weight.device
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(int(buffer_size), device=self.device), batch_size=self.batch_size
        )
        self.num_updates = 0
        self._build()

    def _build(self, old_target: TensorDictBase | None = None, old_optim: torch.optim.Optimizer | None = None) -> None:
        loss = DQNLoss(
            self.policy.value_network,
            loss_function=self.loss_function,
            delay_value=True,
            double_dqn=True,
            action_space="categorical",
        )
        loss.set_keys(action=self.policy.option_key, action_value="option_value", value="chosen_option_value")
        loss.make_value_estimator(ValueEstimators.TD0, gamma=self.gamma)
        self.loss = loss
        self.optim = torch.optim.Adam(list(loss.value_network_params.values(True, True)), lr=self.lr)
        if old_optim is not None:
            for p in self.optim.param_groups[0]["params"]:
                if p in old_optim.state:
                    self.optim.state[p] = old_optim.state[p]
        self.target_updater = SoftUpdate(loss, tau=self.tau)
        # After the updater: its constructor hard-copies the online parameters into the target ones.
        if old_target is not None:
            _copy_target(loss.target_value_network_params, old_target)

    def on_option_added(self, initial_value: float) -> int:
        """Grow the policy by one option with the optimistic ``initial_value``; returns its index."""
        old_target = self.loss.target_value_network_params.detach().clone()
        old_optim = self.optim
        index = self.policy.add_option(initial_value)
        self._build(old_target, old_optim)
        return index

    def __len__(self) -> int:
        return len(self.buffer)

    @property
    def ready(self) -> bool:
        return len(self.buffer) >= self.batch_size

    def extend(self, transitions: TensorDictBase) -> None:
        """Store SMDP transitions: ``observation``, ``option``, ``steps_to_next_obs`` and ``next`` entries."""
        if transitions.batch_size.numel():
            self.buffer.extend(transitions.to(self.device))

    def with_masks(self, batch: TensorDictBase) -> TensorDictBase:
        """Add the ``admissible`` masks: all-True at ``s_t``, Eq. 2 at ``s_{t+tau}``."""
        n = self.policy.n_options
        batch.set("admissible", torch.ones(*batch.batch_size, n, dtype=torch.bool, device=batch.device))
        next_obs = batch.get(("next", self.policy.observation_key))
        batch.set(("next", "admissible"), self.option_set.admissible(next_obs)[..., :n])
        return batch

    def update(self, batch: TensorDictBase | None = None) -> float:
        """One gradient step; returns the loss."""
        if batch is None:
            batch = self.buffer.sample()
        batch = self.with_masks(batch)
        loss = self.loss(batch)["loss"]
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        self.target_updater.step()
        self.num_updates += 1
        return float(loss.detach())

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict(), "num_updates": self.num_updates}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
        self.num_updates = int(state["num_updates"])


@torch.no_grad()
def _copy_target(new: TensorDictBase, old: TensorDictBase) -> None:
    """Copy old target parameters into a grown target; rows beyond the old size keep the online values."""
    for key, value in new.items(True, True):
        if key not in old.keys(True, True):
            continue
        prev = old.get(key)
        if prev.shape == value.shape:
            value.data.copy_(prev)
        else:
            index = tuple(slice(0, s) for s in prev.shape)
            value.data[index] = prev

