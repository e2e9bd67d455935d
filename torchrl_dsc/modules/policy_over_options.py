"""The policy over options pi_O: a DQN over options with admissible-option masking (paper section 3.2)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import EGreedyModule, QValueModule

from torchrl_dsc.modules.networks import make_option_qnet

__all__ = ["PolicyOverOptions"]


class PolicyOverOptions(TensorDictModuleBase):
    """pi_O: a Q-network over options, greedy among admissible options (Eq. 3), epsilon-greedy while exploring.

    :meth:`select` is the option choice, on plain tensors: the admissible option of highest Q-value and, while
    exploring, with probability epsilon a uniformly drawn admissible option instead. Masked options are never chosen.
    As a TensorDict module it reads ``observation`` and ``admissible`` and writes ``option``, ``option_value`` (the
    Q-values) and ``chosen_option_value``, exploring when the exploration type is random
    (``torchrl.envs.utils.set_exploration_type``).

    :attr:`value_network` (the Q-network and TorchRL's masked ``QValueModule``) is what TorchRL's ``DQNLoss`` trains;
    :attr:`egreedy` (TorchRL's ``EGreedyModule``) holds the epsilon schedule.

    The network grows as options are discovered (:meth:`add_option`); nobody sets a maximum number of options.
    A new output has zero weights and a bias equal to an optimistic value, so its initial Q-value is that value
    everywhere while every other output is unchanged (section 3.2, footnote 3). Losses built on :attr:`value_network`
    must be rebuilt after a growth (:class:`~torchrl_dsc.objectives.SMDPQLearner` does it).

    Args:
        obs_dim: observation size.
        n_options: initial number of options (1: the global option).
        hidden: hidden sizes (original code: 256, 128).
        eps_init, eps_end, annealing_num_steps: the epsilon schedule, linear over ``annealing_num_steps`` units
            (original code: 1.0 to 0.05 over 50k decisions).
        annealing_unit: what one unit of the schedule is: ``"decisions"`` (each option choice, the original code;
            :meth:`step_exploration` anneals) or ``"steps"`` (each primitive step, whichever option runs;
            :meth:`step_frames` anneals). The collector calls both; the one that does not match the unit does
            nothing. With options running tens of steps, a schedule in decisions keeps epsilon high for tens of
            times longer than the same number of steps.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> pi = PolicyOverOptions(obs_dim=6, n_options=1)
        >>> pi.add_option(-5.0)
        1
        >>> td = TensorDict({"observation": torch.randn(4, 6), "admissible": torch.tensor([[True, False]] * 4)}, [4])
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     pi(td)["option"].tolist()  # option 1 is masked: never chosen
        [0, 0, 0, 0]
    """

    def __init__(
        self,
        obs_dim: int,
        n_options: int = 1,
        hidden: Sequence[int] = (256, 128),
        eps_init: float = 1.0,
        eps_end: float = 0.05,
        annealing_num_steps: int = 50_000,
        annealing_unit: str = "decisions",
        observation_key: str = "observation",
        admissible_key: str = "admissible",
        option_key: str = "option",
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if int(n_options) < 1:
            raise ValueError(f"PolicyOverOptions: n_options must be >= 1, got {n_options}")
        for name, value in (("eps_init", eps_init), ("eps_end", eps_end)):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"PolicyOverOptions: {name} must lie in [0, 1], got {value}")
        if annealing_unit not in ("decisions", "steps"):
            raise ValueError(f"PolicyOverOptions: annealing_unit must be 'decisions' or 'steps', "
                             f"got {annealing_unit!r}")
        self.annealing_unit = annealing_unit
        self.in_keys = [observation_key, admissible_key]
        self.out_keys = [option_key, "option_value", "chosen_option_value"]
        self.observation_key, self.admissible_key, self.option_key = observation_key, admissible_key, option_key
        self.obs_dim = int(obs_dim)
        self.hidden = tuple(hidden)
        self.eps_init, self.eps_end = float(eps_init), float(eps_end)
        self.annealing_num_steps = int(annealing_num_steps)
        self.qnet = make_option_qnet(obs_dim, n_options, hidden, device=device)
        self._build_modules()
        self.register_load_state_dict_pre_hook(_drop_old_keys)

    # ------------------------------------------------------------------ modules
    def _build_modules(self) -> None:
        n = self.n_options
        spec = Categorical(n, dtype=torch.int64)
        self.value_network = TensorDictSequential(
            TensorDictModule(self.qnet, in_keys=[self.observation_key], out_keys=["option_value"]),
            QValueModule(
                action_space="categorical",
                action_value_key="option_value",
                action_mask_key=self.admissible_key,
                out_keys=[self.option_key, "option_value", "chosen_option_value"],
                spec=spec,
            ),
        )
        old = getattr(self, "egreedy", None)
        self.egreedy = EGreedyModule(
            spec,
            eps_init=self.eps_init,
            eps_end=self.eps_end,
            annealing_num_steps=self.annealing_num_steps,
            action_key=self.option_key,
            action_mask_key=self.admissible_key,
        )
        if old is not None:
            self.egreedy.eps.copy_(old.eps)

    @property
    def n_options(self) -> int:
        return cast(nn.Linear, self.qnet[-1]).out_features

    @property
    def epsilon(self) -> float:
        return float(self.egreedy.eps)

    def step_exploration(self, decisions: int = 1) -> None:
        """Anneal epsilon by ``decisions`` decisions (only when ``annealing_unit="decisions"``)."""
        if self.annealing_unit == "decisions":
            self.egreedy.step(decisions)

    def step_frames(self, frames: int = 1) -> None:
        """Anneal epsilon by ``frames`` primitive steps (only when ``annealing_unit="steps"``)."""
        if self.annealing_unit == "steps":
            self.egreedy.step(frames)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        admissible = tensordict.get(self.admissible_key)
        q = self.q_values(obs)
        option = self.select(obs, admissible, explore=exploration_type() == ExplorationType.RANDOM, q=q)
        tensordict.set(self.option_key, option)
        tensordict.set("option_value", q)
        tensordict.set("chosen_option_value", q.gather(-1, option.unsqueeze(-1)))
        return tensordict

    @torch.no_grad()
    def select(self, obs: torch.Tensor, admissible: torch.Tensor, explore: bool,
               q: torch.Tensor | None = None) -> torch.Tensor:
        """Eq. 3: the option to run in each state.

        Greedy: the admissible option of highest Q-value (ties: the lowest index, as TorchRL's ``QValueModule``).
        With ``explore``: in each row with probability epsilon (one ``torch.rand`` per row), a uniformly drawn
        admissible option instead (one ``torch.multinomial`` over the rows that explore).

        Args:
            obs: ``[B, obs_dim]``.
            admissible: ``[B, n]`` bool, Eq. 2 (columns beyond the network's outputs are ignored).
            explore: whether epsilon applies.
            q: the Q-values of ``obs`` when already computed.

        Returns:
            ``[B]`` int64 on ``obs``'s device.
        """
        if q is None:
            q = self.q_values(obs)
        admissible = admissible[..., : q.shape[-1]].to(q.device)
        choice = q.masked_fill(~admissible, torch.finfo(q.dtype).min).argmax(-1)
        if explore:
            eps = float(self.egreedy.eps)
            if eps > 0:
                swap = torch.rand(choice.shape, device=q.device) < eps
                if bool(swap.any()):
                    choice[swap] = torch.multinomial(admissible[swap].to(q.dtype), 1).squeeze(-1)
        return choice.to(obs.device)

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Unmasked Q(s, o) for every option, ``[..., n_options]`` (on the network's device)."""
        return self.qnet(obs.to(self._device))

    @property
    def _device(self) -> torch.device:
        return cast(nn.Linear, self.qnet[0]).weight.device

    # ------------------------------------------------------------------ growth
    @torch.no_grad()
    def add_option(self, initial_value: float) -> int:
        """Add an output for a new option whose initial Q-value is ``initial_value`` everywhere.

        Returns the new option's index. Every existing output is unchanged (its weights and bias are copied).
        """
        value = float(initial_value)
        if not torch.isfinite(torch.tensor(value)):
            raise ValueError(f"PolicyOverOptions.add_option: initial_value must be finite, got {value}")
        last = cast(nn.Linear, self.qnet[-1])
        grown = nn.Linear(last.in_features, last.out_features + 1, device=last.weight.device, dtype=last.weight.dtype)
        grown.weight.zero_()
        grown.weight[:-1] = last.weight
        grown.bias[:-1] = last.bias
        grown.bias[-1] = value
        self.qnet[-1] = grown
        self._build_modules()
        return self.n_options - 1

    @torch.no_grad()
    def optimistic_value(self, states: torch.Tensor, options: torch.Tensor) -> float:
        """max_i Q(s_i, o_i) over the decisions that triggered a new option's termination (section 3.2)."""
        if len(states) == 0:
            raise ValueError("PolicyOverOptions.optimistic_value: no triggering transitions")
        q = self.q_values(states.float())
        return float(q.gather(-1, options.long().unsqueeze(-1).to(q.device)).max())

    def grow_to(self, n_options: int) -> None:
        """Grow to ``n_options`` outputs (for loading a checkpoint into a fresh policy)."""
        while self.n_options < n_options:
            self.add_option(0.0)

    def extra_repr(self) -> str:
        return f"n_options={self.n_options}, epsilon={self.epsilon:.3f}"


def _drop_old_keys(module: PolicyOverOptions, state_dict: dict, prefix: str, *args) -> None:
    # States written before 0.2 also held ``policy``, a TensorDictSequential of the value network and ``egreedy``:
    # the same tensors under a second name.
    for key in [k for k in state_dict if k.startswith(prefix + "policy.")]:
        del state_dict[key]
