"""PPOC's losses and its update (``pposgd_simple.py`` of ``mklissa/PPOC``), on TorchRL's PPO parts.

:class:`PPOCLoss` is TorchRL's ``ClipPPOLoss`` on the intra-option policies and the option values (the clipped
surrogate on ``pi(a | s, o)`` with ``Q(s, o)`` as the critic; the PPOC code's loss exactly: no action entropy,
squared-error critic with coefficient 1), plus the two option-critic terms ``ClipPPOLoss`` has no place for:

- the policy over options, ``-log pi_O(o_t | s_t) A_O(s_t, o_t) - c H(pi_O(s_t))``, with the option advantage
  ``A_O = G^lambda_t - V(s_t)`` and ``V(s) = sum_o pi_O(o | s) Q(s, o)``;
- the terminations (option-critic's termination gradient), ``sum_t beta(s_{t+1}, o_t) (Q(s_{t+1}, o_t) -
  V(s_{t+1}) + xi)`` over the steps whose next state is not an episode end, ``Q`` and ``V`` taken from the current
  critic without gradient. Minimising it lowers ``beta`` where continuing the option is worth more than the
  average option (plus the deliberation cost ``xi``).

:class:`PPOCLearner` computes GAE over a batch with TorchRL's ``GAE`` (``Q(s_t, o_t)``, bootstrapping on
``Q(s_{t+1}, o_{t+1})`` with the option that acts at ``s_{t+1}``), standardises the advantages over the batch,
then runs ``epochs`` passes of minibatch updates over each option's own steps, as the PPOC code does.

Where we depart from the PPOC code, and why:

- the policy-over-options term is taken at decision states (an episode start or a termination: where
  ``pi_O`` actually chose ``o_t``) with the advantage ``G^lambda_t - V(s_t)``; the code applies it to the first
  state of each minibatch only (``log_pi[0]``), with the action advantage ``G^lambda_t - Q(s_t, o_t)``, which
  scores the action taken rather than the option chosen (the entropy bonus stays on every state);
- the termination term is taken at ``s_{t+1}``, where the termination is sampled (option-critic's gradient);
  the code evaluates it at ``s_t``;
- an option with fewer steps than a minibatch trains on one minibatch of all of them; the code skips it (or
  reuses its previous batch, below 160 steps).

Kept from the code: the termination step goes through the *same* Adam as the rest (``MpiAdam``), as a second
step per minibatch at ``termination_lr`` with zero gradients elsewhere, before the main step at ``lr`` with zero
gradients on the termination head. The main step therefore also moves the termination head by its Adam
momentum, at roughly ``lr`` rather than ``termination_lr`` (a test measures it).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from torchrl_dsc.baselines.ppoc.config import PPOCAgentConfig, minibatch_size
from torchrl_dsc.baselines.ppoc.networks import PPOCNetworks, make_intra_option_actor, make_option_value

__all__ = ["PPOCLearner", "PPOCLoss"]

_LOGGED = ("loss_objective", "loss_critic", "loss_option_policy", "loss_termination", "termination_advantage",
           "option_entropy", "clip_fraction")


class PPOCLoss(ClipPPOLoss):
    """``ClipPPOLoss`` on the intra-option policies plus the policy-over-options and termination losses of PPOC.

    Args:
        nets: the :class:`~torchrl_dsc.baselines.ppoc.networks.PPOCNetworks` to train.

    Keyword Args:
        clip_epsilon: PPO's clip range (0.2).
        entropy_coeff: entropy bonus of the intra-option policies (PPOC: 0, no bonus).
        option_entropy_coeff: entropy bonus of the policy over options (PPOC: 0.1).
        deliberation_cost: ``xi``, added to the termination advantage.

    The input tensordict holds ``ClipPPOLoss``'s keys (``observation``, ``action``, ``action_log_prob``,
    ``advantage``, ``value_target``) and ``option`` (int64 ``[B]``), ``decision`` (bool ``[B]``: ``pi_O`` chose
    ``option`` at this state), ``option_advantage`` (``[B]``), ``("next", "observation")`` and ``("next", "done")``.
    The output has ``ClipPPOLoss``'s entries plus ``loss_option_policy`` and ``loss_termination`` (a sum over the
    batch, as the PPOC code's), and ``option_entropy`` and ``termination_advantage`` (mean of ``Q - V`` without
    ``xi``) for logging. ``loss_termination`` only reaches the termination head, the others never reach it:
    :class:`PPOCLearner` steps them separately. ``set_keys`` renames ``decision``, ``option_advantage`` and
    ``ClipPPOLoss``'s keys; ``observation`` and ``option`` are the networks' inputs.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> nets = PPOCNetworks(obs_dim=3, action_dim=1, n_options=2)
        >>> loss = PPOCLoss(nets)
        >>> B = 4
        >>> td = TensorDict({
        ...     "observation": torch.randn(B, 3), "option": torch.tensor([0, 0, 1, 1]),
        ...     "decision": torch.tensor([True, False, True, False]), "action": torch.randn(B, 1),
        ...     "advantage": torch.randn(B, 1), "value_target": torch.randn(B, 1), "option_advantage": torch.randn(B),
        ...     "next": {"observation": torch.randn(B, 3), "done": torch.zeros(B, 1, dtype=torch.bool)}}, [B])
        >>> with torch.no_grad():
        ...     td["action_log_prob"] = loss.actor_network.get_dist(td).log_prob(td["action"])
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_critic', 'loss_objective', 'loss_option_policy', 'loss_termination']
    """

    @dataclass
    class _AcceptedKeys(ClipPPOLoss._AcceptedKeys):
        """ClipPPOLoss's keys plus the option-critic's (see the class docstring)."""

        decision: NestedKey = "decision"
        option_advantage: NestedKey = "option_advantage"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self, nets: PPOCNetworks, *, clip_epsilon: float = 0.2, entropy_coeff: float = 0.0,
        option_entropy_coeff: float = 0.1, deliberation_cost: float = 0.0,
    ) -> None:
        super().__init__(
            make_intra_option_actor(nets), make_option_value(nets), clip_epsilon=clip_epsilon,
            entropy_bonus=entropy_coeff > 0, entropy_coeff=entropy_coeff if entropy_coeff > 0 else None,
            critic_coeff=1.0, loss_critic_type="l2", normalize_advantage=False, functional=False,
        )
        self.nets = nets
        self.option_entropy_coeff = float(option_entropy_coeff)
        self.deliberation_cost = float(deliberation_cost)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # the option-critic keys are not the value estimator's: forward only ClipPPOLoss's own
        own = {k: v for k, v in kwargs.items() if k not in ("decision", "option_advantage")}
        super()._forward_value_estimator_keys(**own)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = super().forward(tensordict)
        keys, nets = self.tensor_keys, self.nets
        obs = tensordict.get("observation")  # the keys the actor and the critic read
        option = tensordict.get("option").long()

        # policy over options, at the decision states
        log_pi = torch.log_softmax(nets.option_logits(obs), dim=-1)
        entropy = -(log_pi.exp() * log_pi).sum(-1)
        decision = tensordict.get(keys.decision).reshape(option.shape).to(log_pi.dtype)
        advantage = tensordict.get(keys.option_advantage).reshape(option.shape)
        chosen = log_pi.gather(-1, option.unsqueeze(-1)).squeeze(-1)
        policy_gradient = -(decision * chosen * advantage).sum() / decision.sum().clamp_min(1.0)
        out.set("loss_option_policy", policy_gradient - self.option_entropy_coeff * entropy.mean())
        out.set("option_entropy", entropy.detach().mean())

        # terminations at s_{t+1}, with the advantage Q(s', o) - V(s') + xi of the current critic
        next_obs = tensordict.get(("next", "observation"))
        alive = ~tensordict.get(("next", keys.done)).reshape(option.shape)
        beta = nets.terminations(next_obs).gather(-1, option.unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            q = nets.option_values(next_obs)
            v = (torch.softmax(nets.option_logits(next_obs), dim=-1) * q).sum(-1)
            term_adv = q.gather(-1, option.unsqueeze(-1)).squeeze(-1) - v
        weight = alive.to(beta.dtype)
        out.set("loss_termination", (beta * (term_adv + self.deliberation_cost) * weight).sum())
        out.set("termination_advantage", (term_adv * weight).sum() / weight.sum().clamp_min(1.0))
        return out


class PPOCLearner:
    """PPOC's update of one on-policy batch: GAE, advantage standardisation, then ``epochs`` of minibatch updates
    per option, each a termination step and a main step of one Adam.

    Args:
        nets: the networks to train.
        cfg: the agent's hyperparameters (:class:`~torchrl_dsc.baselines.ppoc.config.PPOCAgentConfig`).

    A batch is a ``[N]`` tensordict of consecutive steps (the collector's): ``observation``, ``option``,
    ``decision``, ``action``, ``action_log_prob`` and ``("next", ...)`` with ``observation``, ``option`` (the
    option acting at ``s_{t+1}``), ``reward`` (scaled, deliberation cost charged), ``done``, ``terminated``.
    """

    def __init__(self, nets: PPOCNetworks, cfg: PPOCAgentConfig) -> None:
        self.nets, self.cfg = nets, cfg
        self.loss = PPOCLoss(nets, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                             option_entropy_coeff=cfg.option_entropy_coeff, deliberation_cost=cfg.deliberation_cost)
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda,
                                       deactivate_vmap=True)
        self.params = list(nets.parameters())
        self.termination_params = nets.termination_parameters()
        ids = {id(p) for p in self.termination_params}
        self.main_params = [p for p in self.params if id(p) not in ids]
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.lr, eps=cfg.adam_eps)
        self.minibatch_size = minibatch_size(cfg)

    @torch.no_grad()
    def estimate(self, batch: TensorDictBase) -> TensorDictBase:
        """TorchRL's GAE on the option values, in place: ``state_value`` ``Q(s_t, o_t)``, ``("next", "state_value")``
        ``Q(s_{t+1}, o_{t+1})``, ``advantage`` and ``value_target``. Without ``bootstrap_truncated`` every episode
        end counts as terminal (``("next", "terminated")`` is set to ``("next", "done")``), as in the PPOC code."""
        if not self.cfg.bootstrap_truncated:
            batch.set(("next", "terminated"), batch.get(("next", "done")).clone())
        return self.loss.value_estimator(batch)

    @torch.no_grad()
    def prepare(self, batch: TensorDictBase) -> TensorDictBase:
        """:meth:`estimate`, standardise ``advantage`` over the batch, fill ``option_advantage`` (standardised over
        the decision states), then update the observation filter with the batch and recompute ``action_log_prob``
        under it (the PPOC code's order: its old policy is evaluated after the filter update). In place."""
        self.estimate(batch)
        obs = batch.get("observation")
        q = self.nets.option_values(obs)
        v = (torch.softmax(self.nets.option_logits(obs), dim=-1) * q).sum(-1)
        option_adv = batch.get("value_target").squeeze(-1) - v
        decision = batch.get("decision")
        if int(decision.sum()) > 1:
            sel = option_adv[decision]
            option_adv = (option_adv - sel.mean()) / (sel.std() + 1e-8)
        batch.set("option_advantage", option_adv)
        adv = batch.get("advantage")
        batch.set("advantage", (adv - adv.mean()) / (adv.std() + 1e-8))
        self.nets.obs_norm.update(obs)
        dist = self.loss.actor_network.get_dist(batch.select("observation", "option"))
        batch.set("action_log_prob", dist.log_prob(batch.get("action")))
        return batch

    def minibatches(self, indices: torch.Tensor) -> list[torch.Tensor]:
        """One epoch's minibatches of one option's step ``indices``: shuffled and cut into full minibatches (the
        remainder is dropped, as ``baselines``' ``Dataset.iterate_once``); fewer steps than a minibatch give one
        minibatch of all of them."""
        idx = indices[torch.randperm(indices.numel(), device=indices.device)]
        n_full = idx.numel() // self.minibatch_size
        return [idx] if n_full == 0 else list(idx[: n_full * self.minibatch_size].split(self.minibatch_size))

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """:meth:`prepare` the batch, then PPOC's epochs; returns the mean of each logged loss entry."""
        self.prepare(batch)
        sums: dict[str, float] = {}
        count = 0
        option = batch.get("option")
        for o in range(self.nets.n_options):  # option by option, each for all its epochs, as pposgd_simple.py
            indices = torch.nonzero(option == o).squeeze(-1)
            if indices.numel() == 0:
                continue
            for _ in range(self.cfg.epochs):
                for idx in self.minibatches(indices):
                    out = self.step(batch[idx])
                    for k in _LOGGED:
                        sums[k] = sums.get(k, 0.0) + float(out.get(k))
                    count += 1
        return {k: v / max(count, 1) for k, v in sums.items()}

    def step(self, minibatch: TensorDictBase) -> TensorDictBase:
        """One minibatch: both gradients from the same parameters, then the termination step at
        ``termination_lr`` and the main step at ``lr`` through the one Adam (``pposgd_simple.py``'s two
        ``adam.update`` calls). Returns the loss tensordict (detached)."""
        out = self.loss(minibatch)
        main = out.get("loss_objective") + out.get("loss_critic") + out.get("loss_option_policy")
        if "loss_entropy" in out.keys():  # noqa: SIM118 (a TensorDict)
            main = main + out.get("loss_entropy")
        for p in self.params:  # zero, not None: MpiAdam steps every parameter (a zero gradient decays the moments)
            if p.grad is None:
                p.grad = torch.zeros_like(p)
            else:
                p.grad.zero_()
        (main + out.get("loss_termination")).backward()  # the two losses reach disjoint parameters
        main_grads = [_grad(p).clone() for p in self.main_params]
        for p in self.main_params:
            _grad(p).zero_()
        self._adam_step(self.cfg.termination_lr)
        for p, g in zip(self.main_params, main_grads):
            _grad(p).copy_(g)
        for p in self.termination_params:
            _grad(p).zero_()
        self._adam_step(self.cfg.lr)
        return out.detach()

    def _adam_step(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.step()

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])


def _grad(p: torch.Tensor) -> torch.Tensor:
    """``p.grad``, which :meth:`PPOCLearner.update` has set for every parameter."""
    if p.grad is None:  # pragma: no cover - every parameter gets a gradient tensor before backward
        raise RuntimeError("PPOCLearner: a parameter has no gradient")
    return p.grad
