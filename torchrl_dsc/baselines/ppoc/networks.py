"""PPOC's networks (``mlp_policy.py`` of ``mklissa/PPOC``) and the TorchRL modules that read them.

:class:`PPOCNetworks` holds two tanh trunks over running-normalised observations:

- the policy trunk, with one Gaussian head per option (intra-option policies: a state-dependent mean and a
  state-independent log-std per option) and a softmax head over options (the policy over options) that reads the
  trunk through a stop-gradient;
- the critic trunk, with one head per option (the option values ``Q(s, o)``) and a sigmoid head per option (the
  terminations ``beta(s, o)``) that reads the trunk through a stop-gradient.

The stop-gradients are the original's: the losses of the policy over options and of the terminations train their
heads only. Initialisation is ``normc`` (each unit's incoming weights scaled to a fixed norm) as in the
original; its per-option heads are ``[n_options, in, out]`` tensors whose ``normc`` normalises *across options*
(the original's ``normc_initializer`` sums over the first axis), which :class:`OptionHeads` reproduces.

:func:`make_intra_option_actor` wraps the intra-option policies as a TorchRL ``ProbabilisticActor``
(``IndependentNormal`` over ``"loc"`` / ``"scale"``, ``"action_log_prob"`` written) and
:func:`make_option_value` the option values as a ``ValueOperator``: both read ``("observation", "option")``, which
is what ``ClipPPOLoss`` and ``GAE`` need.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

__all__ = [
    "OptionHeads", "PPOCNetworks", "RunningNorm", "action_distribution", "make_intra_option_actor", "make_option_value",
    "normc_",
]


def normc_(weight: torch.Tensor, std: float, dim: int) -> torch.Tensor:
    """``baselines``' ``normc_initializer(std)`` in place: standard normal entries scaled so that the norm over
    ``dim`` is ``std`` (``dim`` = the input axis for a layer, the option axis for PPOC's per-option heads)."""
    with torch.no_grad():
        weight.normal_()
        weight.mul_(std / weight.square().sum(dim=dim, keepdim=True).sqrt())
    return weight


class RunningNorm(nn.Module):
    """``baselines``' ``RunningMeanStd`` observation filter: ``clip((x - mean) / std, -clip, clip)``.

    The statistics start at count 1e-2 and sums 0 and are updated once per batch with :meth:`update`; the std is
    floored at ``sqrt(1e-2)``, as in the original. They are float64 buffers (in ``state_dict``).
    """

    sum: torch.Tensor
    sumsq: torch.Tensor
    count: torch.Tensor

    def __init__(self, size: int, clip: float = 5.0) -> None:
        super().__init__()
        self.clip = float(clip)
        self.register_buffer("sum", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("sumsq", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("count", torch.full((), 1e-2, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).to(torch.float64)
        self.sum += x.sum(0)
        self.sumsq += x.square().sum(0)
        self.count += x.shape[0]

    def mean_std(self) -> tuple[torch.Tensor, torch.Tensor]:
        mean = self.sum / self.count
        std = (self.sumsq / self.count - mean.square()).clamp_min(1e-2).sqrt()
        return mean, std

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.mean_std()
        return ((x - mean.to(x.dtype)) / std.to(x.dtype)).clamp(-self.clip, self.clip)


class OptionHeads(nn.Module):
    """One linear head per option, evaluated for all options at once: ``[..., in] -> [..., n_options, out]``."""

    def __init__(self, in_features: int, out_features: int, n_options: int, std: float) -> None:
        super().__init__()
        self.weight = nn.Parameter(normc_(torch.empty(n_options, in_features, out_features), std, dim=0))
        self.bias = nn.Parameter(torch.zeros(n_options, out_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.einsum("...i,kio->...ko", x, self.weight) + self.bias


def _trunk(in_features: int, hidden_sizes: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden_sizes:
        linear = nn.Linear(in_features, int(h))
        normc_(linear.weight, 1.0, dim=1)
        nn.init.zeros_(linear.bias)
        layers += [linear, nn.Tanh()]
        in_features = int(h)
    return nn.Sequential(*layers)


def _gather(per_option: torch.Tensor, option: torch.Tensor) -> torch.Tensor:
    """``per_option[..., option, :]`` row by row: ``[..., K, d]`` and ``[...]`` -> ``[..., d]``."""
    index = option.long().reshape(*option.shape, 1, 1).expand(*option.shape, 1, per_option.shape[-1])
    return per_option.gather(-2, index).squeeze(-2)


class PPOCNetworks(nn.Module):
    """Every network of PPOC; plain tensors in and out (see the module docstring).

    Args:
        obs_dim: observation size.
        action_dim: action size.
        n_options: number of options.
        hidden_sizes: sizes of both tanh trunks.
        obs_clip: the normalised observations are clipped to ``+-obs_clip``.

    Examples:
        >>> import torch
        >>> _ = torch.manual_seed(0)
        >>> nets = PPOCNetworks(obs_dim=6, action_dim=2, n_options=2)
        >>> obs = torch.zeros(5, 6)
        >>> nets.option_values(obs).shape, nets.terminations(obs).shape, nets.option_logits(obs).shape
        (torch.Size([5, 2]), torch.Size([5, 2]), torch.Size([5, 2]))
        >>> loc, scale = nets.intra_option(obs, torch.tensor([0, 1, 1, 0, 1]))
        >>> loc.shape, scale[0].tolist()  # log-std starts at 0
        (torch.Size([5, 2]), [1.0, 1.0])
    """

    def __init__(
        self, obs_dim: int, action_dim: int, n_options: int, hidden_sizes: Sequence[int] = (64, 64),
        obs_clip: float = 5.0,
    ) -> None:
        super().__init__()
        self.obs_dim, self.action_dim, self.n_options = int(obs_dim), int(action_dim), int(n_options)
        width = int(hidden_sizes[-1])
        self.obs_norm = RunningNorm(obs_dim, obs_clip)
        self.policy_trunk = _trunk(obs_dim, hidden_sizes)  # mlp_policy.py "polfc*"
        self.action_mean = OptionHeads(width, action_dim, n_options, std=0.01)  # "polfinal", normc(0.01)
        self.log_std = nn.Parameter(torch.zeros(n_options, action_dim))  # "logstd", zeros
        self.option_head = nn.Linear(width, n_options)  # "OPfc", normc(1.0)
        normc_(self.option_head.weight, 1.0, dim=1)
        nn.init.zeros_(self.option_head.bias)
        self.critic_trunk = _trunk(obs_dim, hidden_sizes)  # "vffc*"
        self.q_head = OptionHeads(width, 1, n_options, std=1.0)  # "vffinal", normc(1.0)
        self.termination_head = OptionHeads(width, 1, n_options, std=1.0)  # "termhead", normc(1.0)

    def intra_option(self, observation: torch.Tensor, option: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The Gaussian of ``option`` at each state: ``(loc, scale)``, each ``[..., action_dim]``."""
        features = self.policy_trunk(self.obs_norm(observation))
        loc = _gather(self.action_mean(features), option)
        scale = _gather(self.log_std.exp().expand(*option.shape, *self.log_std.shape), option)
        return loc, scale

    def option_logits(self, observation: torch.Tensor) -> torch.Tensor:
        """Logits of the policy over options, ``[..., n_options]`` (the policy trunk's gradient is stopped)."""
        return self.option_head(self.policy_trunk(self.obs_norm(observation)).detach())

    def option_values(self, observation: torch.Tensor) -> torch.Tensor:
        """``Q(s, o)`` for every option, ``[..., n_options]``."""
        return self.q_head(self.critic_trunk(self.obs_norm(observation))).squeeze(-1)

    def terminations(self, observation: torch.Tensor) -> torch.Tensor:
        """``beta(s, o)`` for every option, ``[..., n_options]`` (the critic trunk's gradient is stopped)."""
        features = self.critic_trunk(self.obs_norm(observation)).detach()
        return torch.sigmoid(self.termination_head(features)).squeeze(-1)

    def termination_parameters(self) -> list[nn.Parameter]:
        """The parameters only the termination loss trains (its own step, at ``termination_lr``)."""
        return list(self.termination_head.parameters())


class _IntraOption(nn.Module):
    def __init__(self, nets: PPOCNetworks) -> None:
        super().__init__()
        self.nets = nets

    def forward(self, observation: torch.Tensor, option: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.nets.intra_option(observation, option)


class _OptionValue(nn.Module):
    def __init__(self, nets: PPOCNetworks) -> None:
        super().__init__()
        self.nets = nets

    def forward(self, observation: torch.Tensor, option: torch.Tensor) -> torch.Tensor:
        return _gather(self.nets.option_values(observation).unsqueeze(-1), option)


def action_distribution(nets: PPOCNetworks, observation: torch.Tensor, option: torch.Tensor) -> IndependentNormal:
    """The intra-option policy of ``option`` at ``observation``: the ``IndependentNormal`` that
    :func:`make_intra_option_actor`'s actor builds (its ``deterministic_sample`` is the mean).

    Examples:
        >>> import torch
        >>> nets = PPOCNetworks(6, 2, 2)
        >>> obs, option = torch.zeros(6), torch.tensor(1)
        >>> dist = action_distribution(nets, obs, option)
        >>> dist.sample().shape, torch.equal(dist.deterministic_sample, nets.intra_option(obs, option)[0])
        (torch.Size([2]), True)
    """
    return IndependentNormal(*nets.intra_option(observation, option))


def make_intra_option_actor(
    nets: PPOCNetworks, observation_key: str = "observation", option_key: str = "option"
) -> ProbabilisticActor:
    """The intra-option policies as a ``ProbabilisticActor`` reading ``(observation, option)``: it writes ``"loc"``,
    ``"scale"``, ``"action"`` (sampled, or the mean under ``ExplorationType.DETERMINISTIC``) and
    ``"action_log_prob"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> actor = make_intra_option_actor(PPOCNetworks(6, 2, 2))
        >>> td = actor(TensorDict({"observation": torch.zeros(3, 6), "option": torch.tensor([0, 1, 0])}, [3]))
        >>> td["action"].shape, td["action_log_prob"].shape
        (torch.Size([3, 2]), torch.Size([3]))
    """
    module = TensorDictModule(_IntraOption(nets), in_keys=[observation_key, option_key], out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                              return_log_prob=True)


def make_option_value(
    nets: PPOCNetworks, observation_key: str = "observation", option_key: str = "option"
) -> ValueOperator:
    """``Q(s, o)`` of the executing option as a ``ValueOperator`` writing ``"state_value"`` ``[..., 1]``: the critic
    of ``ClipPPOLoss`` and the value network of ``GAE`` (which reads ``("next", "option")`` for ``Q(s', o')``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> nets = PPOCNetworks(6, 2, 2)
        >>> td = TensorDict({"observation": torch.zeros(3, 6), "option": torch.tensor([0, 1, 1])}, [3])
        >>> value = make_option_value(nets)(td)["state_value"]
        >>> torch.equal(value[:, 0], nets.option_values(torch.zeros(3, 6))[[0, 1, 2], [0, 1, 1]])
        True
    """
    return ValueOperator(_OptionValue(nets), in_keys=[observation_key, option_key], out_keys=["state_value"])
