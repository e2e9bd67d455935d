"""SMDP Q-learning of the policy over options with TorchRL's DQNLoss (paper Eq. 4, section 3.2)."""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from torch import nn
from torch.optim import optimizer as _optimizer
from torchrl.objectives import DQNLoss, SoftUpdate, ValueEstimators

from torchrl_dsc.data.replay import StagedReplayBuffer
from torchrl_dsc.modules.networks import hooks_probe, is_linear_relu_chain, mlp_layers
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

    Two implementations give the same update (``tests/objectives/test_smdp_dqn.py`` checks them against each other
    to float tolerance): ``"torchrl"`` runs TorchRL's ``DQNLoss`` and ``SoftUpdate``; ``"fused"`` (the default,
    about 2x faster on a CPU, see ``benchmarks/train_speed.py``) computes the same double-DQN target and loss on
    plain tensors, with one forward of the online network over ``s`` and ``s'`` together and a ``torch._foreach``
    soft update of its own target network. For a ``Linear, ReLU, ..., Linear`` network it writes the gradients by
    hand, runs the target network as its ``addmm`` calls and steps the fused Adam by its kernels (bit for bit what
    the modules and ``Adam.step`` compute).

    Args:
        policy: the :class:`PolicyOverOptions` to train.
        option_set: gives the ``admissible`` masks of sampled next states.
        gamma: discount (0.99); lr, tau: Adam rate and soft target rate (original code: 1e-4, 1e-3).
        batch_size, buffer_size: replay settings (64, 1e6).
        loss_function: ``"smooth_l1"`` (Huber, original code), ``"l2"`` or ``"l1"``.
        implementation: ``"fused"`` (default) or ``"torchrl"`` (``DQNLoss``), see above.
        write_interval: the buffer's :class:`~torchrl_dsc.data.StagedReplayBuffer` ``write_interval``.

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
        implementation: str = "fused",
        write_interval: int = 64,
    ) -> None:
        if implementation not in ("fused", "torchrl"):
            raise ValueError(f"SMDPQLearner: implementation must be 'fused' or 'torchrl', got {implementation!r}")
        if loss_function not in ("smooth_l1", "l2", "l1"):
            raise ValueError(f"SMDPQLearner: loss_function must be 'smooth_l1', 'l2' or 'l1', got {loss_function!r}")
        self.implementation = implementation
        self.policy = policy
        self.option_set = option_set
        self.gamma, self.lr, self.tau = float(gamma), float(lr), float(tau)
        self.loss_function = loss_function
        self.batch_size = int(batch_size)
        self.device = torch.device(device) if device is not None else policy.qnet[0].weight.device
        self.buffer = StagedReplayBuffer(int(buffer_size), self.batch_size, write_interval, device=self.device)
        self.num_updates = 0
        self._build()

    def _build(self, old_target: TensorDictBase | None = None, old_optim: torch.optim.Optimizer | None = None) -> None:
        if self.implementation == "fused":
            self._build_fused(old_target, old_optim)
            return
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

    def _build_fused(self, old_target: nn.Module | None, old_optim: torch.optim.Optimizer | None) -> None:
        qnet = self.policy.qnet
        # Read once per network, as the optimiser's parameters are (a growth rebuilds both); hooks at every update.
        self._linears = _relu_linears(qnet)
        self._hooked = hooks_probe(list(qnet.modules()))
        params = list(qnet.parameters())
        try:  # one fused kernel for every parameter (torch's fused Adam runs on CPU and CUDA)
            self.optim = torch.optim.Adam(params, lr=self.lr, fused=True)
        except (RuntimeError, TypeError):
            self.optim = torch.optim.Adam(params, lr=self.lr, foreach=True)
        if old_optim is not None:
            for p in params:
                if p in old_optim.state:
                    self.optim.state[p] = old_optim.state[p]
        # The target starts as a copy of the online network (as SoftUpdate's constructor does); after a growth the
        # old target rows are kept and the new output takes the online values (as _copy_target).
        target = copy.deepcopy(qnet).requires_grad_(False)
        if old_target is not None:
            with torch.no_grad():
                for new, old in zip(target.parameters(), old_target.parameters()):
                    new[tuple(slice(0, s) for s in old.shape)] = old
        self.target_qnet = target
        self._online_params = params
        self._target_params = list(target.parameters())
        self._target_linears = _relu_linears(target)
        self._target_hooked = hooks_probe(list(target.modules()))

    def _target_state(self):
        if self.implementation == "fused":
            return self.target_qnet
        return self.loss.target_value_network_params.detach().clone()

    def on_option_added(self, initial_value: float) -> int:
        """Grow the policy by one option with the optimistic ``initial_value``; returns its index."""
        old_target = self._target_state()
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
        if self.implementation == "fused":
            return self._fused_update(batch)
        batch = self.with_masks(batch)
        loss = self.loss(batch)["loss"]
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        self.target_updater.step()
        self.num_updates += 1
        return float(loss.detach())

    def _fused_update(self, batch: TensorDictBase) -> float:
        # DQNLoss(double_dqn=True, delay_value=True) with the TD(0) estimator, on plain tensors:
        #   y = r + gamma^tau * (1 - terminated) * Q_target(s', argmax_{o admissible at s'} Q(s', o))
        #   loss = mean(huber(Q(s, o) - y))        (or mean squared error)
        key = self.policy.observation_key
        obs = batch.get(key)
        next_obs = batch.get(("next", key))
        option = batch.get(self.policy.option_key).reshape(-1, 1)
        reward = batch.get(("next", "reward")).reshape(-1)
        terminated = batch.get(("next", "terminated")).reshape(-1)
        steps = batch.get("steps_to_next_obs").reshape(-1)
        n = self.policy.n_options
        mask = self.option_set.admissible(next_obs)[..., :n]
        layers = None if self._hooked() else self._linears
        if layers is None:  # another network, or one with hooks: autograd
            loss = self._autograd_step(obs, next_obs, option, reward, terminated, steps, mask)
        else:
            loss = self._hand_step(layers, obs, next_obs, option, reward, terminated, steps, mask)
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._online_params, self.tau)
        self.num_updates += 1
        return float(loss.detach())

    def _target(self, q_next_online, next_obs, reward, terminated, steps, mask) -> torch.Tensor:
        """Double DQN's TD(0) target: the online argmax over admissible options at s', valued by the target net."""
        greedy = q_next_online.masked_fill(~mask, float("-inf")).argmax(-1, keepdim=True)
        q_next = self._target_values(next_obs).gather(1, greedy).squeeze(1)
        discount = torch.pow(self.gamma, steps.to(q_next.dtype))
        return reward.to(q_next) + discount * (~terminated).to(q_next) * q_next

    def _target_values(self, next_obs: torch.Tensor) -> torch.Tensor:
        """``target_qnet(next_obs)``; a ``Linear, ReLU, ..., Linear`` target without hooks runs as its ``addmm`` calls
        (what ``nn.Linear`` computes for a 2-D input, without the modules' calls)."""
        layers = self._target_linears
        if layers is None or next_obs.dim() != 2 or self._target_hooked():
            return self.target_qnet(next_obs)
        return _relu_forward(layers, next_obs)

    def _adam_step(self) -> None:
        """``self.optim.step()``. A fused ``torch.optim.Adam`` whose state exists is stepped by the two calls its
        ``step`` makes (``_foreach_add_`` of the step counts, then ``torch._fused_adam_``), without its per-step Python
        (about 0.2 ms a step on a CPU): the same kernel on the same tensors, so the same numbers, bit for bit. Any
        other case goes through ``step()``: another optimizer or setting, a tensor ``lr``, a parameter without a
        gradient or state (the first step), optimizer hooks, a ``step`` replaced on the instance (as an LR
        scheduler does), or a running profiler (whose trace then shows ``Optimizer.step`` as before). A wrapper put on
        the ``torch.optim.Adam.step`` class itself sees only those steps."""
        opt = self.optim
        groups = opt.param_groups
        group = groups[0]
        if (len(groups) != 1 or type(opt) is not torch.optim.Adam or not group.get("fused")
                or group["amsgrad"] or group["maximize"] or group.get("capturable") or group.get("differentiable")
                or group.get("decoupled_weight_decay") or isinstance(group["lr"], torch.Tensor)
                or "step" in opt.__dict__ or opt._optimizer_step_pre_hooks or opt._optimizer_step_post_hooks
                or _optimizer._global_optimizer_pre_hooks or _optimizer._global_optimizer_post_hooks
                or torch.autograd._profiler_enabled()):
            opt.step()
            return
        params = group["params"]
        state = opt.state
        try:
            states = [state[p] for p in params]
            grads = [p.grad for p in params]
            steps = [st["step"] for st in states]
            exp_avgs = [st["exp_avg"] for st in states]
            exp_avg_sqs = [st["exp_avg_sq"] for st in states]
        except KeyError:  # no state yet: torch creates it
            opt.step()
            return
        if any(g is None for g in grads):
            opt.step()
            return
        beta1, beta2 = group["betas"]
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=group["lr"],
                           beta1=float(beta1), beta2=float(beta2), weight_decay=group["weight_decay"],
                           eps=group["eps"], maximize=False, grad_scale=None, found_inf=None)

    def _loss(self, q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if self.loss_function == "smooth_l1":
            return torch.nn.functional.smooth_l1_loss(q, target)
        if self.loss_function == "l2":
            return torch.nn.functional.mse_loss(q, target)
        return torch.nn.functional.l1_loss(q, target)

    def _autograd_step(self, obs, next_obs, option, reward, terminated, steps, mask) -> torch.Tensor:
        b = obs.shape[0]
        q_both = self.policy.qnet(torch.cat([obs, next_obs]))
        q = q_both[:b].gather(1, option).squeeze(1)
        with torch.no_grad():
            target = self._target(q_both[b:], next_obs, reward, terminated, steps, mask)
        loss = self._loss(q, target)
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        return loss

    @torch.no_grad()
    def _hand_step(self, layers, obs, next_obs, option, reward, terminated, steps, mask) -> torch.Tensor:
        """The same step with the gradients of the ``Linear, ReLU, ..., Linear`` network written by hand (no
        autograd graph: about half the cost of a small network's update on a CPU)."""
        b = obs.shape[0]
        acts: list[torch.Tensor] = []
        h = _relu_forward(layers, torch.cat([obs, next_obs]), acts)
        q = h[:b].gather(1, option).squeeze(1)
        target = self._target(h[b:], next_obs, reward, terminated, steps, mask)
        loss = self._loss(q, target)
        diff = q - target
        if self.loss_function == "smooth_l1":  # d/dq of mean(huber(q - y)), beta = 1
            dq = diff.clamp(-1.0, 1.0)
        elif self.loss_function == "l2":
            dq = 2.0 * diff
        else:
            dq = diff.sign()
        g = torch.zeros_like(h[:b]).scatter_(1, option, (dq / b).unsqueeze(1))
        for i in reversed(range(len(layers))):
            lin, x = layers[i], acts[i][:b]
            lin.weight.grad = torch.mm(g.t(), x)
            lin.bias.grad = g.sum(0)
            if i > 0:
                g = torch.ops.aten.threshold_backward(torch.mm(g, lin.weight), x, 0)
        self._adam_step()
        return loss

    def state_dict(self) -> dict:
        if self.implementation == "fused":
            target = self.target_qnet.state_dict()
        else:
            target = self.loss.state_dict()
        return {"implementation": self.implementation, "target": target, "optim": self.optim.state_dict(),
                "num_updates": self.num_updates}

    def load_state_dict(self, state: dict) -> None:
        if "implementation" not in state and "loss" in state:  # written before 0.1's fused path: DQNLoss's state
            state = {"implementation": "torchrl", "target": state["loss"], "optim": state["optim"],
                     "num_updates": state["num_updates"]}
        if state.get("implementation") != self.implementation:
            raise ValueError(f"SMDPQLearner: the state is of the {state.get('implementation')!r} implementation, "
                             f"this learner is {self.implementation!r}")
        if self.implementation == "fused":
            self.target_qnet.load_state_dict(state["target"])
        else:
            self.loss.load_state_dict(state["target"])
        self.optim.load_state_dict(state["optim"])
        self.num_updates = int(state["num_updates"])


def _relu_linears(net: nn.Module) -> list[nn.Linear] | None:
    """The Linear layers of a ``Linear, ReLU, ..., Linear`` network whose layers all have biases, else None."""
    leaves = mlp_layers(net)
    if leaves is None or not is_linear_relu_chain(leaves) or any(lin.bias is None for lin in leaves[::2]):
        return None
    return leaves[::2]


def _relu_forward(layers: list[nn.Linear], x: torch.Tensor, acts: list[torch.Tensor] | None = None) -> torch.Tensor:
    """:func:`_relu_linears`' network on ``x`` ``[n, in]`` as its ``addmm`` calls (what ``nn.Linear`` computes for a
    2-D input); ``acts`` collects each layer's input, for the hand-written backward pass."""
    h = x
    for i, lin in enumerate(layers):
        if acts is not None:
            acts.append(h)
        h = torch.addmm(lin.bias, h, lin.weight.t())
        if i < len(layers) - 1:
            h = h.relu_()
    return h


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

