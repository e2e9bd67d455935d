"""DDPG and TD3 for many options at once: stacked weights, a hand-written batched backward pass, a fused Adam.

TorchRL's ``DDPGLoss`` + ``torch.optim.Adam`` + ``SoftUpdate`` costs ~10 ms per update on a 2-core CPU
with the paper's 400-300 networks, much of it per-op TensorDict and autograd overhead paid once per
option. :class:`StackedDDPG` keeps every option's actor, critic, target networks and Adam moments in
stacked tensors (one row per option), runs the forward and backward passes of all the options it updates
with one ``baddbmm`` / ``bmm`` per layer (gradients written by hand: no autograd graph), applies Adam with
``torch._fused_adam_`` (per-option step counts) and the soft target update with ``_foreach_lerp_``.

The math is TorchRL's ``DDPGLoss(actor, critic, delay_actor=True, delay_value=True)`` with TD(0):
``y = r + gamma**n * (1 - terminated) * Q'(s', mu'(s'))`` (``n`` is ``steps_to_next_obs`` when the
batch has it, else 1); ``loss_value = mean((Q(s, a) - y)**2)`` (DDPGLoss's default ``"l2"`` is
``F.mse_loss``: no 1/2 factor); ``loss_actor = -mean(Q(s, mu(s)))`` with the critic held fixed; one Adam
step of the critic on ``loss_value`` (``critic_weight_decay`` is L2 added to the gradient, as in
``torch.optim.Adam``), one of the actor on ``loss_actor``, then ``target += tau * (online - target)``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor, nn

from torchrl_dsc.modules.networks import is_linear_relu_chain, mlp_layers

__all__ = ["StackedDDPG", "StackedTD3"]

_NETS = ("actor", "critic")
_KINDS = ("online", "target", "exp_avg", "exp_avg_sq")


def _mlp_layers(module: nn.Module, name: str) -> tuple[list[nn.Linear], bool]:
    """The Linear layers of ``Linear, ReLU, ..., Linear[, Tanh]`` and whether it ends with a Tanh."""
    leaves = mlp_layers(module) or []
    tanh = bool(leaves) and type(leaves[-1]) is nn.Tanh
    body = leaves[:-1] if tanh else leaves
    if not is_linear_relu_chain(body) or any(m.bias is None for m in body[::2]):
        kinds = [type(m).__name__ for m in module.modules() if not list(m.children())]
        raise ValueError(
            f"StackedDDPG: the {name} must be Linear, ReLU, ..., Linear (with biases), optionally "
            f"ending in Tanh, in nn.Sequential containers; got {kinds}"
        )
    return list(body[::2]), tanh


class StackedDDPG:
    """The DDPG updates of K options (or of one flat DDPG agent) over stacked parameters.

    Option ``k`` owns row ``k`` of stacked tensors: online actor and critic (``[K, out, in]`` weights,
    ``[K, out]`` biases, per layer), target actor and critic, Adam's two moments and a step count. The
    given ``actor`` / ``critic`` modules are *rebound* to row ``k``: their ``nn.Linear`` weights and
    biases become ``nn.Parameter`` views of the stacked storage, so ``option.actor`` acts with the
    trained weights after every :meth:`update`, without any copy. (Do not ``.to()`` / ``.float()`` those
    modules afterwards, which would break the aliasing; loading a module's ``state_dict`` is fine: it
    writes into the stack.) Target networks exist only as stacked tensors (:meth:`target_parameters`).

    :meth:`update` trains any subset of options (``active``), each on its own batch; the others'
    parameters, targets, Adam moments and step counts are left untouched, so the result equals K
    independent ``DDPGLoss`` + ``Adam`` + ``SoftUpdate`` learners to float tolerance. A run of
    consecutive indices (the one option of flat DDPG, or all options) is processed on views; any other
    subset first gathers its online and target weights (one ``index_select`` per tensor).

    On a CPU with T >= 2 torch threads, MKL's batched product of G options gives each thread whole products, so
    it takes as long as ``ceil(G / T)`` of them; one option alone spreads its products over every thread. An
    update of G > T options with G % T == 1 (3 or 5 options at 2 threads: the global option and a run of the
    chain, in DSC) therefore runs as two passes: one option alone and the other G - 1 together, split where the
    rest is a run of consecutive indices (views, no gather). Each option's update is independent of the
    others', so the results are the same. At 2 threads (``benchmarks/update_speed.py``'s sizes): options
    ``[0, 6, 7]`` take 11.2 ms instead of 12.7, ``[0, 2, ..., 7]`` 22.7 instead of 29.1. (Measured with MKL,
    torch's CPU BLAS on x86; a build without it keeps one pass.)

    Args:
        actors: deterministic actors ``observation -> action``, each a ``TensorDictModule`` over
            ``Linear, ReLU, ..., Linear[, Tanh]`` (e.g. :func:`~torchrl_dsc.modules.make_ddpg_actor`).
        critics: one critic ``(observation, action) -> state_action_value`` per actor, over
            ``Linear, ReLU, ..., Linear`` (e.g. :func:`~torchrl_dsc.modules.networks.make_ddpg_critic`).
            All actors (critics) must have the same sizes. Targets start as copies of the online nets.
        gamma, tau: discount and soft-update rate (Table 2: 0.99, 0.01).
        actor_lr, critic_lr: Adam learning rates (Table 2: 1e-4, 1e-3).
        critic_weight_decay: L2 added to the critic's gradient, as ``torch.optim.Adam(weight_decay=...)``.
        betas, eps: Adam's settings (torch's defaults).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic
        >>> _ = torch.manual_seed(0)
        >>> actors = [make_ddpg_actor(4, 2, (32, 32)) for _ in range(3)]
        >>> critics = [make_ddpg_critic(4, 2, (32, 32)) for _ in range(3)]
        >>> learner = StackedDDPG(actors, critics)
        >>> def batch(n):
        ...     return TensorDict({
        ...         "observation": torch.randn(n, 4), "action": torch.rand(n, 2) * 2 - 1,
        ...         "next": {"observation": torch.randn(n, 4), "reward": -torch.ones(n, 1),
        ...                  "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
        >>> before = actors[1].module[0][0].weight.clone()
        >>> out = learner.update({0: batch(16), 2: batch(16)})  # options 0 and 2 learn, not 1
        >>> out["loss_value"].shape
        torch.Size([2])
        >>> bool((actors[1].module[0][0].weight == before).all()), learner.steps.tolist()
        (True, [1, 0, 1])
        >>> new_actor, new_critic = make_ddpg_actor(4, 2, (32, 32)), make_ddpg_critic(4, 2, (32, 32))
        >>> k = learner.add(new_actor, new_critic, copy_from=0)
        >>> k, bool((new_actor.module[0][0].weight == actors[0].module[0][0].weight).all())
        (3, True)
        >>> _ = learner.update(batch(16), active=[3])  # one option, one batch of shape [B]
    """

    def __init__(
        self,
        actors: Sequence[TensorDictModule],
        critics: Sequence[TensorDictModule],
        gamma: float = 0.99,
        tau: float = 0.01,
        actor_lr: float = 1e-4,
        critic_lr: float = 1e-3,
        critic_weight_decay: float = 0.0,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        actors, critics = list(actors), list(critics)
        if not actors or len(actors) != len(critics):
            raise ValueError(
                f"{type(self).__name__}: need one critic per actor (>= 1), got {len(actors)} and {len(critics)}"
            )
        self.gamma, self.tau = float(gamma), float(tau)
        self.lr = {"actor": float(actor_lr), "critic": float(critic_lr)}
        self.weight_decay = {"actor": 0.0, "critic": float(critic_weight_decay)}
        #: the stacked networks of each option; subclasses add more (TD3: a twin critic, ``"critic2"``)
        self._nets: tuple[str, ...] = _NETS
        self.betas, self.eps = (float(betas[0]), float(betas[1])), float(eps)
        #: Adam through ``torch._fused_adam_`` (one kernel per network); False: ``_foreach`` ops.
        self.fused_adam = hasattr(torch, "_fused_adam_")
        self._setup_keys(actors[0], critics[0])
        layers_a, tanh_a = _mlp_layers(actors[0].module, "actor")
        layers_c, tanh_c = _mlp_layers(critics[0].module, "critic")
        self._tanh = {"actor": tanh_a, "critic": tanh_c}
        self._shapes = {
            net: [s for lin in layers for s in (lin.weight.shape, lin.bias.shape)]
            for net, layers in (("actor", layers_a), ("critic", layers_c))
        }
        self._init_extra_nets()
        if self._shapes["critic"][-1] != torch.Size([1]):
            raise ValueError(f"{type(self).__name__}: the critic must output one value")
        self.obs_dim, self.action_dim = layers_a[0].in_features, layers_a[-1].out_features
        if layers_c[0].in_features != self.obs_dim + self.action_dim:
            raise ValueError(f"{type(self).__name__}: the critic's input is not observation + action")
        w = layers_a[0].weight
        self.device, self.dtype = w.device, w.dtype
        self.actors: list[TensorDictModule] = []
        self.critics: list[TensorDictModule] = []
        self._capacity = 0
        self._allocate(len(actors))
        for actor, critic in zip(actors, critics):
            self.add(actor, critic)

    # ------------------------------------------------------------------ structure
    def _setup_keys(self, actor: TensorDictModule, critic: TensorDictModule) -> None:
        if len(actor.in_keys) != 1 or len(actor.out_keys) != 1:
            raise ValueError(f"{type(self).__name__}: the actor must read one key and write one, got {actor.in_keys}")
        self.observation_key, self.action_key = actor.in_keys[0], actor.out_keys[0]
        expected = [self.observation_key, self.action_key]
        if sorted(map(str, critic.in_keys)) != sorted(map(str, expected)):
            raise ValueError(f"{type(self).__name__}: the critic must read {expected}, got {critic.in_keys}")
        self._obs_first = critic.in_keys[0] == self.observation_key
        self.value_key = critic.out_keys[0]

    def __len__(self) -> int:
        return len(self.actors)

    @property
    def num_options(self) -> int:
        return len(self.actors)

    @property
    def steps(self) -> Tensor:
        """Adam steps (= updates) taken by each option, ``[K]`` long."""
        return self._steps[: len(self)].long()

    def _allocate(self, capacity: int) -> None:
        """(Re)allocate the stacks for ``capacity`` options, keeping the first ``len(self)`` rows."""
        k = len(self)
        kw = {"device": self.device, "dtype": self.dtype}
        old = getattr(self, "_store", None)
        store: dict[str, dict[str, list[Tensor]]] = {}
        for kind in (*_KINDS, "grad"):
            store[kind] = {net: [torch.zeros(capacity, *s, **kw) for s in self._shapes[net]] for net in self._nets}
            if old is not None and kind != "grad":
                for net in self._nets:
                    for new_t, old_t in zip(store[kind][net], old[kind][net]):
                        new_t[:k].copy_(old_t[:k])
        steps = torch.zeros(capacity, device=self.device, dtype=torch.float32)
        if old is not None:
            steps[:k] = self._steps[:k]
        self._store, self._steps, self._capacity = store, steps, capacity
        # Per-option views (rows), built once: the optimizer and the target update take lists of them.
        self._rows = {
            kind: {net: [[t[i] for t in store[kind][net]] for i in range(capacity)] for net in self._nets}
            for kind in store
        }
        self._step_rows = [steps[i] for i in range(capacity)]
        self._slices: dict[tuple[str, str, int, int], list[Tensor]] = {}
        self._fwd: dict[tuple[str, str, int, int], list[Tensor]] = {}
        for i in range(k):
            self._bind(i)

    def _slice(self, kind: str, net: str, start: int, stop: int) -> list[Tensor]:
        """Rows ``start:stop`` of the ``kind`` stacks of ``net`` (cached views)."""
        key = (kind, net, start, stop)
        views = self._slices.get(key)
        if views is None:
            views = self._slices[key] = [t[start:stop] for t in self._store[kind][net]]
        return views

    def _fwd_slice(self, kind: str, net: str, start: int, stop: int) -> list[Tensor]:
        """The same rows laid out for :func:`_forward` (cached views)."""
        key = (kind, net, start, stop)
        views = self._fwd.get(key)
        if views is None:
            views = self._fwd[key] = _forward_layout(self._slice(kind, net, start, stop))
        return views

    def _bind(self, i: int) -> None:
        """Make option ``i``'s modules' parameters views of row ``i`` of the online stacks."""
        for net, module in (("actor", self.actors[i]), ("critic", self.critics[i])):
            layers, _ = _mlp_layers(module.module, net)
            rows = self._rows["online"][net][i]
            for j, lin in enumerate(layers):
                lin.weight = nn.Parameter(rows[2 * j], requires_grad=lin.weight.requires_grad)
                lin.bias = nn.Parameter(rows[2 * j + 1], requires_grad=lin.bias.requires_grad)

    @torch.no_grad()
    def add(self, actor: TensorDictModule, critic: TensorDictModule, copy_from: int | None = None) -> int:
        """Append an option; returns its index (options are numbered 0, 1, ... as they are added).

        Its online networks are the modules' current weights or, with ``copy_from``, copies of option
        ``copy_from``'s (section 3.2: a new option starts from the global option's DDPG); its targets are
        copies of its online networks, or of ``copy_from``'s targets. Adam starts afresh (zero moments,
        step 0). The modules are rebound to the stacked storage (see the class docstring).
        """
        if copy_from is not None and not 0 <= copy_from < len(self):
            raise IndexError(f"{type(self).__name__}.add: no option {copy_from} to copy from ({len(self)} options)")
        for net, module in (("actor", actor), ("critic", critic)):
            layers, tanh = _mlp_layers(module.module, net)
            shapes = [s for lin in layers for s in (lin.weight.shape, lin.bias.shape)]
            if shapes != self._shapes[net] or tanh != self._tanh[net]:
                raise ValueError(f"{type(self).__name__}.add: the {net}'s layers differ from the first option's")
        i = len(self)
        if i == self._capacity:
            self._allocate(max(1, 2 * self._capacity))
        for net, module in (("actor", actor), ("critic", critic)):
            layers, _ = _mlp_layers(module.module, net)
            if copy_from is None:
                online = target = [p for lin in layers for p in (lin.weight, lin.bias)]
            else:
                online, target = self._rows["online"][net][copy_from], self._rows["target"][net][copy_from]
            for kind, src in (("online", online), ("target", target)):
                for dst, s in zip(self._rows[kind][net][i], src):
                    dst.copy_(s)
            for kind in ("exp_avg", "exp_avg_sq"):
                for dst in self._rows[kind][net][i]:
                    dst.zero_()
        self._add_extra_nets(i, critic, copy_from)
        self._steps[i] = 0
        self.actors.append(actor)
        self.critics.append(critic)
        self._bind(i)
        return i

    def _init_extra_nets(self) -> None:
        """Hook: declare networks beyond the actor and the critic (in ``_nets``, ``_shapes``, ``_tanh``)."""

    def _add_extra_nets(self, i: int, critic: TensorDictModule, copy_from: int | None) -> None:
        """Hook: fill option ``i``'s rows of the extra networks (see :meth:`add`)."""

    # TorchRL loss-state names of each network's online / target parameters (OptionLearner checkpoints).
    _LOSS_PREFIXES = {"actor": ("actor_network_params.", "target_actor_network_params."),
                      "critic": ("value_network_params.", "target_value_network_params.")}

    @torch.no_grad()
    def load_learner_state(self, i: int, state: Mapping) -> None:
        """Load option ``i`` from an :class:`~torchrl_dsc.objectives.OptionLearner`'s ``state_dict`` (its TorchRL
        loss, its two Adams and its update count): checkpoints written by the TorchRL implementation
        (``agent.implementation=torchrl``, and every TD3 run before :class:`StackedTD3` existed) resume on the
        stacked one."""
        if not 0 <= i < len(self):
            raise IndexError(f"{type(self).__name__}.load_learner_state: no option {i} ({len(self)} options)")
        missing = [k for k in ("loss", "actor_optim", "critic_optim", "num_updates") if k not in state]
        if missing:
            raise KeyError(f"{type(self).__name__}.load_learner_state: not a TorchRL learner state (no {missing})")
        tensors = self._learner_tensors(state["loss"])
        moments, steps = self._learner_optim_state(state)
        name = type(self).__name__
        # Everything is checked before anything is written: a refused state leaves option i as it was.
        updates = int(state["num_updates"])
        if steps["critic"] != updates:
            raise ValueError(f"{name}.load_learner_state: critic optimizer at step {steps['critic']:g}, "
                             f"learner at update {updates}")
        writes: list[tuple[Tensor, Tensor | None]] = []
        for kind in ("online", "target"):
            for net in self._nets:
                writes += list(zip(self._rows[kind][net][i], tensors[kind][net], strict=True))
        for net in self._nets:
            for kind in ("exp_avg", "exp_avg_sq"):
                values = moments[net][kind] or [None] * len(self._shapes[net])  # never stepped: zeros
                writes += list(zip(self._rows[kind][net][i], values, strict=True))
        for dst, src in writes:
            if src is not None and src.shape != dst.shape:
                raise ValueError(f"{name}.load_learner_state: a tensor of shape {tuple(src.shape)} for one of "
                                 f"{tuple(dst.shape)} (networks of another size?)")
        for dst, src in writes:
            dst.zero_() if src is None else dst.copy_(src)
        self._steps[i] = float(updates)
        self._set_learner_steps(i, steps)

    def _learner_optim_state(self, state: Mapping) -> tuple[dict, dict[str, float]]:
        """Adam moments per network and step counts (``"critic"``, ``"actor"``) from a learner state."""
        actor = _adam_moments(state["actor_optim"], len(self._shapes["actor"]))
        critic = _adam_moments(state["critic_optim"], len(self._shapes["critic"]))
        if actor["step"] != critic["step"]:
            raise ValueError(f"{type(self).__name__}.load_learner_state: actor optimizer at step {actor['step']:g}, "
                             f"critic optimizer at {critic['step']:g} (DDPG steps both at every update)")
        return {"actor": actor, "critic": critic}, {"critic": critic["step"], "actor": actor["step"]}

    def _set_learner_steps(self, i: int, steps: dict[str, float]) -> None:
        """Hook: step counters beyond ``_steps`` (TD3: the actor's)."""

    def _learner_tensors(self, loss: Mapping[str, Tensor]) -> dict[str, dict[str, list[Tensor]]]:
        out: dict[str, dict[str, list[Tensor]]] = {kind: {} for kind in _KINDS}
        for net, (online, target) in self._LOSS_PREFIXES.items():
            for kind, prefix in (("online", online), ("target", target)):
                values = [v for k, v in loss.items() if k.startswith(prefix)]
                if len(values) != len(self._shapes[net]):
                    raise ValueError(f"{type(self).__name__}.load_learner_state: {len(values)} tensors under "
                                     f"{prefix!r}, expected {len(self._shapes[net])}")
                out[kind][net] = values
        return out

    def target_parameters(self, i: int, net: str = "actor") -> list[Tensor]:
        """Option ``i``'s target ``net`` (``"actor"``, ``"critic"``, and for TD3 ``"critic2"``):
        ``[W0, b0, W1, b1, ...]`` views."""
        return list(self._rows["target"][net][i])

    def online_parameters(self, i: int, net: str = "actor") -> list[Tensor]:
        """Option ``i``'s online ``net`` as ``[W0, b0, ...]`` views (the storage its module uses; TD3's
        ``"critic2"`` has no module)."""
        return list(self._rows["online"][net][i])

    @torch.no_grad()
    def act(self, observation: Tensor, option: int | Tensor = 0) -> Tensor:
        """The deterministic action of option ``option``'s online actor, without TensorDict overhead.

        ``observation`` is ``[..., obs_dim]``; ``option`` an index, or a long tensor ``[...]`` giving each
        row's option. Returns ``[..., action_dim]``, the same as ``self.actors[k](td)[action_key]`` (to float
        rounding: a row's products may be blocked differently). Rows of several options run in one batched call
        over the stacked weights: the rows are grouped by option and padded to the largest group, ``[G, m, in]``.
        The groups are the options from the lowest to the highest present (their weights are views) unless
        fewer than half of those are present; then they are the ``P`` options present (one gather).
        """
        obs = observation.to(self.dtype)
        lead = obs.shape[:-1]
        x = obs.reshape(-1, self.obs_dim)
        if isinstance(option, Tensor):
            if option.is_floating_point() or option.dtype == torch.bool:
                raise TypeError(f"{type(self).__name__}.act: options must be integers, got {option.dtype}")
            which = option.reshape(-1).to(device=obs.device, dtype=torch.long)
            if which.shape[0] != x.shape[0]:
                raise ValueError(f"{type(self).__name__}.act: {which.shape[0]} options for {x.shape[0]} observations")
            if not len(which):
                return x.new_zeros(*lead, self.action_dim, device=self.device)
            present = which.unique()
            idx = present.tolist()
            if len(idx) == 1:
                return self.act(observation, idx[0])
            if idx[0] < 0 or idx[-1] >= len(self):
                raise IndexError(f"{type(self).__name__}.act: option index out of range in {idx} ({len(self)} options)")
            lo, hi = idx[0], idx[-1] + 1
            if hi - lo <= 2 * len(idx):  # the options lo .. hi-1 as views (absent ones get no rows)
                weights = self._fwd_slice("online", "actor", lo, hi)
                group = which - lo
                n_groups = hi - lo
            else:  # a few options far apart: gather their weights
                weights = _forward_layout([t.index_select(0, present.to(self.device))
                                           for t in self._store["online"]["actor"]])
                group = torch.searchsorted(present, which)
                n_groups = len(idx)
            counts = torch.bincount(group, minlength=n_groups)
            order = group.argsort(stable=True)
            group = group[order]
            pos = torch.arange(len(order), device=x.device) - (counts.cumsum(0) - counts)[group]
            xp = x.new_zeros(n_groups, int(counts.max()), self.obs_dim)
            xp[group, pos] = x[order]
            yp = _forward(weights, xp.to(self.device), None, self._tanh["actor"])
            out = yp.new_empty(len(order), self.action_dim)
            out[order.to(yp.device)] = yp[group.to(yp.device), pos.to(yp.device)]
            return out.reshape(*lead, self.action_dim)
        i = int(option)
        if not 0 <= i < len(self):
            raise IndexError(f"{type(self).__name__}.act: no option {i} ({len(self)} options)")
        weights = self._fwd_slice("online", "actor", i, i + 1)
        out = _forward(weights, x.unsqueeze(0).to(self.device), None, self._tanh["actor"])
        return out.reshape(*lead, self.action_dim)

    # ------------------------------------------------------------------ update
    def _inputs(self, batch, active) -> tuple[list[int], tuple[Tensor | None, ...]]:
        if not isinstance(batch, TensorDictBase):  # {option: TensorDict [B]}
            idx = sorted(batch) if active is None else _as_index_list(active, len(self))
            _check_range(idx, len(self))
            parts = [_fields(batch[i], self.observation_key, self.action_key) for i in idx]
            fields = tuple(torch.stack(f) if f[0] is not None else None for f in zip(*parts))
        else:
            fields = _fields(batch, self.observation_key, self.action_key)
            if batch.batch_dims == 1:
                idx = [0] if active is None else _as_index_list(active, len(self))
                if len(idx) != 1:
                    raise ValueError(f"{type(self).__name__}.update: a batch of shape [B] trains exactly one option")
                fields = tuple(f.unsqueeze(0) if f is not None else None for f in fields)
            elif batch.batch_dims == 2:
                idx = list(range(len(self))) if active is None else _as_index_list(active, len(self))
                if batch.shape[0] != len(idx):
                    raise ValueError(f"{type(self).__name__}.update: batch {tuple(batch.shape)} for {len(idx)} options")
            else:
                raise ValueError(f"{type(self).__name__}.update: batch must be [B] or [K_active, B], got {batch.shape}")
        if len(set(idx)) != len(idx):
            raise ValueError(f"{type(self).__name__}.update: repeated option in {idx}")
        return idx, fields

    @torch.no_grad()
    def update(
        self,
        batch: TensorDictBase | Mapping[int, TensorDictBase],
        active: Sequence[int] | Tensor | None = None,
    ) -> dict[str, Tensor]:
        """One DDPG step for each option in ``active``, each on its own batch.

        Args:
            batch: ``{option index: TensorDict [B]}`` (``active`` defaults to its sorted keys); or a
                TensorDict ``[K_active, B]`` whose row ``j`` is option ``active[j]``'s batch (``active``
                defaults to all options); or a TensorDict ``[B]`` for one option (``active`` defaults to
                option 0: flat DDPG). Keys: ``observation``, ``action``, ``("next", "observation")``,
                ``("next", "reward")``, ``("next", "terminated")`` (else ``("next", "done")``), and
                ``steps_to_next_obs`` if present (SMDP discount ``gamma ** n``). One B for all options.
            active: option indices (a list or a long tensor), or a bool mask over the K options.

        Returns:
            ``{"loss_actor": [K_active], "loss_value": [K_active]}`` in the order of ``active``.
        """
        idx, fields = self._inputs(batch, active)
        fields = (*fields, *self._draws(fields[0].shape[0], fields[0].shape[1]))
        parts = _passes(idx, self.device)
        if len(parts) == 1:
            return self._update(idx, fields)
        outs = [self._update(idx[lo:hi], tuple(f if f is None else f[lo:hi] for f in fields)) for lo, hi in parts]
        return {key: torch.cat([out[key] for out in outs]) for key in outs[0]}

    def _draws(self, g: int, b: int) -> tuple[Tensor, ...]:
        """Random tensors ``[G, B, ...]`` that an update of ``G`` options draws, all at once before any pass
        (so that splitting the update in passes keeps the draws); none for DDPG."""
        return ()

    def _update(self, idx: list[int], fields: tuple[Tensor | None, ...]) -> dict[str, Tensor]:
        """One DDPG step of options ``idx`` in one pass; ``fields`` are :func:`_fields`'s tensors ``[G, B, ...]``
        (then :meth:`_draws`'s)."""
        s, a, r, s2, term, n_steps = fields
        g, b = s.shape[0], s.shape[1]
        online, fwd, fwd_target, grads = self._weights(idx)
        dtype = self.dtype
        s, s2, r = s.to(dtype), s2.to(dtype), r.reshape(g, b, 1).to(dtype)
        # TD(0) target with the target networks: y = r + gamma^n * (1 - terminated) * Q'(s', mu'(s')).
        mu2 = _forward(fwd_target["actor"], s2, None, self._tanh["actor"])
        q2 = _forward(fwd_target["critic"], self._critic_input(s2, mu2), None, self._tanh["critic"])
        y = self._td_target(r, q2, term, n_steps)
        # The online actor on s; the online critic on (s, a) and (s, mu(s)) stacked: [G, 2B, in].
        acts_a: list[Tensor] = []
        mu = _forward(fwd["actor"], s, acts_a, self._tanh["actor"])
        x = torch.cat([self._critic_input(s, a.to(dtype)), self._critic_input(s, mu)], 1)
        acts_c: list[Tensor] = []
        q = _forward(fwd["critic"], x, acts_c, self._tanh["critic"])
        diff = q[:, :b] - y
        loss_value = diff.square().mean((1, 2))
        loss_actor = -q[:, b:].mean((1, 2))
        self._critic_and_actor_backward(online, grads, acts_a, mu, acts_c, q, diff)
        self._optimizer_step(idx)
        return {"loss_actor": loss_actor, "loss_value": loss_value}

    def _td_target(self, r: Tensor, q2: Tensor, term: Tensor, n_steps: Tensor | None) -> Tensor:
        """``y = r + gamma**n * (1 - terminated) * q2`` over ``[G, B, 1]`` (``n`` = 1 without
        ``steps_to_next_obs``); ``q2`` is overwritten."""
        g, b = q2.shape[0], q2.shape[1]
        q2 = q2.masked_fill_(term.reshape(g, b, 1).bool(), 0.0)
        if n_steps is None:
            return torch.add(r, q2, alpha=self.gamma)
        return torch.addcmul(r, self.gamma ** n_steps.reshape(g, b, 1).to(q2.dtype), q2)

    def _critic_and_actor_backward(self, online, grads, acts_a, mu, acts_c, q, diff) -> None:
        """Gradients of the critic's loss and of the actor's: the critic ran on ``(s, a)`` then ``(s, mu(s))``
        (``q`` is ``[G, 2B, 1]``, ``diff = Q(s, a) - y``). dL/dq is 2 (q - y) / B on the critic-loss rows and
        -1 / B on the actor-loss rows; the critic's weights learn from the first, the actor from the second."""
        b = diff.shape[1]
        gq = torch.cat([diff * (2.0 / b), torch.full_like(diff, -1.0 / b)], 1)
        if self._tanh["critic"]:
            gq = torch.ops.aten.tanh_backward(gq, q)
        cols = slice(self.obs_dim, None) if self._obs_first else slice(0, self.action_dim)
        g_mu = _backward(online["critic"], acts_c, gq, grads["critic"], rows=b, input_cols=cols)
        if self._tanh["actor"]:
            g_mu = torch.ops.aten.tanh_backward(g_mu, mu)
        _backward(online["actor"], acts_a, g_mu, grads["actor"], rows=None, input_cols=None)

    def _weights(self, idx: list[int]):
        """Options ``idx``'s online weights, the same and their targets in :func:`_forward`'s layout, and
        the gradient rows, for every stacked network: ``{net: [W0, b0, ...]}`` each."""
        g = len(idx)
        if _consecutive(idx):  # consecutive options: views, no copy
            lo, hi = idx[0], idx[0] + g
            online = {net: self._slice("online", net, lo, hi) for net in self._nets}
            fwd = {net: self._fwd_slice("online", net, lo, hi) for net in self._nets}
            fwd_target = {net: self._fwd_slice("target", net, lo, hi) for net in self._nets}
        else:
            sel = torch.tensor(idx, device=self.device)
            online = {net: [t.index_select(0, sel) for t in self._store["online"][net]] for net in self._nets}
            fwd = {net: _forward_layout(online[net]) for net in self._nets}
            target = {net: [t.index_select(0, sel) for t in self._store["target"][net]] for net in self._nets}
            fwd_target = {net: _forward_layout(target[net]) for net in self._nets}
        grads = {net: self._slice("grad", net, 0, g) for net in self._nets}
        return online, fwd, fwd_target, grads

    def _critic_input(self, obs: Tensor, action: Tensor) -> Tensor:
        return torch.cat([obs, action] if self._obs_first else [action, obs], -1)

    def _optimizer_step(self, idx: list[int]) -> None:
        """Adam for options ``idx`` (their gradients in rows ``0..len(idx)-1`` of the grad stacks), then
        the soft target update."""
        torch._foreach_add_([self._step_rows[i] for i in idx], 1.0)
        for net in self._nets:
            self._adam(net, idx, list(range(len(idx))), self._step_rows)
        self._soft_update(idx)

    def _adam(self, net: str, idx: list[int], grad_rows: list[int], step_rows: list[Tensor]) -> None:
        """One Adam step of ``net`` for options ``idx`` (this step already counted in their ``step_rows``),
        whose gradients are rows ``grad_rows`` of the grad stacks."""
        rows = self._rows
        n = len(self._shapes[net])
        params = [p for i in idx for p in rows["online"][net][i]]
        grads = [p for j in grad_rows for p in rows["grad"][net][j]]
        exp_avg = [p for i in idx for p in rows["exp_avg"][net][i]]
        exp_avg_sq = [p for i in idx for p in rows["exp_avg_sq"][net][i]]
        if self.fused_adam:
            state_steps = [step_rows[i] for i in idx for _ in range(n)]
            torch._fused_adam_(
                params, grads, exp_avg, exp_avg_sq, [], state_steps, lr=self.lr[net],
                beta1=self.betas[0], beta2=self.betas[1], weight_decay=self.weight_decay[net],
                eps=self.eps, amsgrad=False, maximize=False,
            )
        else:
            counts = [float(step_rows[i]) for i in idx for _ in range(n)]
            self._foreach_adam(net, params, grads, exp_avg, exp_avg_sq, counts)

    def _soft_update(self, idx: list[int]) -> None:
        rows = self._rows
        targets = [p for net in self._nets for i in idx for p in rows["target"][net][i]]
        sources = [p for net in self._nets for i in idx for p in rows["online"][net][i]]
        torch._foreach_lerp_(targets, sources, self.tau)

    def _foreach_adam(self, net, params, grads, exp_avg, exp_avg_sq, counts: list[float]) -> None:
        """``torch.optim.Adam``'s single-tensor update (the fallback when there is no fused Adam)."""
        beta1, beta2 = self.betas
        if self.weight_decay[net]:
            torch._foreach_add_(grads, params, alpha=self.weight_decay[net])
        torch._foreach_lerp_(exp_avg, grads, 1 - beta1)
        torch._foreach_mul_(exp_avg_sq, beta2)
        torch._foreach_addcmul_(exp_avg_sq, grads, grads, 1 - beta2)
        denom = torch._foreach_sqrt(exp_avg_sq)
        torch._foreach_div_(denom, [math.sqrt(1 - beta2**c) for c in counts])
        torch._foreach_add_(denom, self.eps)
        step_sizes = [-self.lr[net] / (1 - beta1**c) for c in counts]
        torch._foreach_addcdiv_(params, exp_avg, denom, step_sizes)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Tensor]:
        """Online and target weights, Adam moments and step counts (``[K, ...]`` each): tensors only."""
        k = len(self)
        state = {
            f"{kind}.{net}.{j}": t[:k].clone()
            for kind in _KINDS
            for net in self._nets
            for j, t in enumerate(self._store[kind][net])
        }
        state["steps"] = self._steps[:k].clone()
        return state

    def _state_keys(self) -> list[str]:
        keys = [f"{kind}.{net}.{j}" for kind in _KINDS for net in self._nets for j in range(len(self._shapes[net]))]
        return [*keys, "steps"]

    @torch.no_grad()
    def load_state_dict(self, state: Mapping[str, Tensor]) -> None:
        """Restore :meth:`state_dict`'s output; as many options must have been added already. A state of another
        algorithm (a :class:`StackedTD3`'s into a :class:`StackedDDPG` or back) is refused, naming the keys."""
        k = len(self)
        expected = set(self._state_keys())
        if set(state) != expected:
            extra, missing = sorted(set(state) - expected), sorted(expected - set(state))
            raise KeyError(f"{type(self).__name__}.load_state_dict: not a {type(self).__name__} state "
                           f"(unexpected keys {extra[:4]}, missing {missing[:4]})")
        if state["steps"].shape[0] != k:
            saved = state["steps"].shape[0]
            raise ValueError(f"{type(self).__name__}.load_state_dict: {saved} options saved, {k} here")
        for kind in _KINDS:
            for net in self._nets:
                for j, t in enumerate(self._store[kind][net]):
                    t[:k].copy_(state[f"{kind}.{net}.{j}"])
        self._steps[:k].copy_(state["steps"])


# ---------------------------------------------------------------------- helpers
def _adam_moments(optim_state: Mapping, n: int) -> dict:
    """Adam's moments and step count of parameters ``0..n-1`` from a ``torch.optim.Adam`` state dict (empty
    lists and step 0 before its first step)."""
    per_param = optim_state["state"]
    if not per_param:
        return {"exp_avg": [], "exp_avg_sq": [], "step": 0.0}
    if len(per_param) != n:
        raise ValueError(f"optimizer state for {len(per_param)} parameters, expected {n}")
    order = sorted(per_param)
    return {
        "exp_avg": [per_param[j]["exp_avg"] for j in order],
        "exp_avg_sq": [per_param[j]["exp_avg_sq"] for j in order],
        "step": float(per_param[order[0]]["step"]),
    }


def _consecutive(idx: list[int]) -> bool:
    return idx == list(range(idx[0], idx[0] + len(idx)))


#: torch runs CPU batched products through MKL, which gives each thread whole products (what ``_passes`` works around)
_MKL = torch.backends.mkl.is_available()


def _passes(idx: list[int], device: torch.device) -> list[tuple[int, int]]:
    """The update of options ``idx`` as passes over positions ``[lo, hi)`` of ``idx`` (see :class:`StackedDDPG`):
    one pass, or on a CPU with MKL, T >= 2 threads and ``len(idx) % T == 1``, one option alone and the others."""
    g, t = len(idx), torch.get_num_threads()
    if device.type != "cpu" or not _MKL or t < 2 or g <= t or g % t != 1:
        return [(0, g)]
    if _consecutive(idx[1:]) or not _consecutive(idx[:-1]):
        return [(0, 1), (1, g)]
    return [(0, g - 1), (g - 1, g)]


def _check_range(idx: list[int], n: int) -> None:
    if not idx:
        raise ValueError("StackedDDPG.update: no active option")
    if min(idx) < 0 or max(idx) >= n:
        raise IndexError(f"StackedDDPG.update: option index out of range in {idx} ({n} options)")


def _as_index_list(active, n: int) -> list[int]:
    if isinstance(active, Tensor):
        if active.dtype == torch.bool:
            if active.shape != (n,):
                raise ValueError(f"StackedDDPG.update: bool mask {tuple(active.shape)} for {n} options")
            active = active.nonzero().squeeze(-1)
        idx = active.reshape(-1).tolist()
    else:
        idx = [int(i) for i in active]
    _check_range(idx, n)
    return idx


def _fields(td: TensorDictBase, obs_key, action_key) -> tuple[Tensor | None, ...]:
    nxt = td.get("next")
    term = nxt.get("terminated", None)
    if term is None:
        term = nxt.get("done")
    return (
        td.get(obs_key), td.get(action_key), nxt.get("reward"), nxt.get(obs_key), term,
        td.get("steps_to_next_obs", None),
    )


def _forward_layout(ws: list[Tensor]) -> list[Tensor]:
    """``[W [G, out, in], b [G, out], ...]`` -> ``[W^T [G, in, out], b [G, 1, out], ...]`` (views)."""
    return [w.transpose(-1, -2) if i % 2 == 0 else w.unsqueeze(-2) for i, w in enumerate(ws)]


def _forward(ws: list[Tensor], x: Tensor, keep: list[Tensor] | None, tanh: bool) -> Tensor:
    """``Linear, ReLU, ..., Linear[, Tanh]`` over stacked weights (in :func:`_forward_layout`):
    ``x [G, N, in] -> [G, N, out]``. ``keep`` collects each layer's input (for the backward pass)."""
    n = len(ws) // 2
    h = x
    for i in range(n):
        if keep is not None:
            keep.append(h)
        h = torch.baddbmm(ws[2 * i + 1], h, ws[2 * i])
        if i < n - 1:
            h = h.relu_()
    return h.tanh_() if tanh else h


def _backward(
    ws: list[Tensor], acts: list[Tensor], g: Tensor, out: list[Tensor], rows: int | None,
    input_cols: slice | None,
) -> Tensor | None:
    """Back-propagate ``g = dL/d(output) [G, N, out]`` through the ReLU MLP with layer inputs ``acts``.

    Weight and bias gradients, from the first ``rows`` rows only (all rows when None), go into ``out``;
    the other rows only carry the gradient down to the input. Returns ``dL/d(input)[..., input_cols]``
    of those other rows (None when ``input_cols`` is None)."""
    n = len(ws) // 2
    for i in reversed(range(n)):
        h = acts[i]
        gw, hw = (g, h) if rows is None else (g[:, :rows], h[:, :rows])
        torch.bmm(gw.transpose(1, 2), hw, out=out[2 * i])
        torch.sum(gw, 1, out=out[2 * i + 1])
        if i > 0:
            g = torch.ops.aten.threshold_backward(torch.bmm(g, ws[2 * i]), h, 0)
        elif input_cols is not None:
            gi = g if rows is None else g[:, rows:]
            # (the transposed product: a few output columns of a row-major product are slow in MKL, 46 vs 29 us at
            # [64, 400] x [400, 2]; the same numbers, and laid out as before, so what follows sums in the same order)
            return torch.bmm(ws[0][:, :, input_cols].transpose(1, 2), gi.transpose(1, 2)).transpose(1, 2).contiguous()
    return None


class StackedTD3(StackedDDPG):
    """TD3 (Fujimoto et al., 2018) for K options over stacked weights: twin critics, target policy smoothing and a
    delayed actor, with the same hand-written batched passes and fused Adam as :class:`StackedDDPG`.

    The math is TorchRL's ``TD3Loss(actor, critic, delay_actor=True, delay_qvalue=True, loss_function="l2")``
    stepped as :class:`~torchrl_dsc.objectives.OptionLearner` steps it (the reference in
    ``tests/objectives/test_stacked_td3.py``): with ``a' = clamp(mu'(s') + clamp(N(0, policy_noise), +-noise_clip),
    low, high)``, ``y = r + gamma**n * (1 - terminated) * min(Q1'(s', a'), Q2'(s', a'))``;
    ``loss_value = mean((Q1(s, a) - y)**2) + mean((Q2(s, a) - y)**2)`` (TD3Loss's ``loss_qvalue``);
    ``loss_actor = -mean(Q1(s, mu(s)))``, which :meth:`update` returns at every update (as ``TD3Loss`` computes
    it) with ``loss_value``, one entry per active option. Both critics take an Adam step at every update, the
    actor at updates 0, ``policy_delay``, 2 ``policy_delay``, ... of each option (its own count), and every
    target network moves by ``tau`` at every update. The noise is drawn as one ``torch.randn`` of
    ``[K_active, B, action_dim]`` from torch's global generator, so one option's draw is TD3Loss's
    ``randn_like(action)``.

    The first critic is the option's ``critic`` module (rebound to the stack, as the actor); the twin exists
    only as stacked tensors. A new option's twin is its critic re-initialised by ``reset_parameters``, or, with
    ``copy_from``, that option's twin. (TorchRL's ``TD3Loss`` instead draws both twins afresh, uniformly within
    each tensor's range, and never trains the critic module itself: the updates are equal, a fresh run's first
    critics are not. In DSC the random draws also come in another order: all options' batches, then one noise
    tensor, where ``OptionLearner`` alternates per option.)

    Args:
        policy_delay: actor (and nothing else) updates every this many updates (TD3: 2).
        policy_noise, noise_clip: target policy smoothing (TD3 and TorchRL: 0.2, 0.5).
        action_low, action_high: the action bounds the smoothed target action is clamped to.
        Others: as :class:`StackedDDPG`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic
        >>> _ = torch.manual_seed(0)
        >>> learner = StackedTD3([make_ddpg_actor(4, 2, (32, 32))], [make_ddpg_critic(4, 2, (32, 32))])
        >>> batch = TensorDict({
        ...     "observation": torch.randn(16, 4), "action": torch.rand(16, 2) * 2 - 1,
        ...     "next": {"observation": torch.randn(16, 4), "reward": -torch.ones(16, 1),
        ...              "terminated": torch.zeros(16, 1, dtype=torch.bool)}}, [16])
        >>> for _ in range(3):
        ...     out = learner.update(batch)
        >>> learner.steps.tolist(), learner.actor_steps.tolist()  # the actor learns at updates 0 and 2
        ([3], [2])
    """

    _LOSS_PREFIXES = {"actor": ("actor_network_params.", "target_actor_network_params."),
                      "critic": ("qvalue_network_params.", "target_qvalue_network_params.")}

    def __init__(
        self,
        actors: Sequence[TensorDictModule],
        critics: Sequence[TensorDictModule],
        gamma: float = 0.99,
        tau: float = 0.01,
        actor_lr: float = 1e-4,
        critic_lr: float = 1e-3,
        critic_weight_decay: float = 0.0,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        policy_delay: int = 2,
        policy_noise: float = 0.2,
        noise_clip: float = 0.5,
        action_low: float = -1.0,
        action_high: float = 1.0,
    ) -> None:
        if int(policy_delay) < 1:
            raise ValueError(f"StackedTD3: policy_delay must be >= 1, got {policy_delay}")
        if policy_noise < 0 or noise_clip < 0:
            raise ValueError(f"StackedTD3: policy_noise and noise_clip must be >= 0, got {policy_noise}, {noise_clip}")
        if not action_low < action_high:
            raise ValueError(f"StackedTD3: action_low ({action_low}) must be below action_high ({action_high})")
        self.policy_delay = int(policy_delay)
        self.policy_noise, self.noise_clip = float(policy_noise), float(noise_clip)
        self.action_low, self.action_high = float(action_low), float(action_high)
        super().__init__(actors, critics, gamma=gamma, tau=tau, actor_lr=actor_lr, critic_lr=critic_lr,
                         critic_weight_decay=critic_weight_decay, betas=betas, eps=eps)

    def _init_extra_nets(self) -> None:
        self._nets = (*_NETS, "critic2")
        self._shapes["critic2"] = self._shapes["critic"]
        self._tanh["critic2"] = self._tanh["critic"]
        self.lr["critic2"] = self.lr["critic"]
        self.weight_decay["critic2"] = self.weight_decay["critic"]

    def _allocate(self, capacity: int) -> None:
        old = getattr(self, "_actor_steps", None)
        k = len(self)
        super()._allocate(capacity)
        self._actor_steps = torch.zeros(capacity, device=self.device, dtype=torch.float32)
        if old is not None:
            self._actor_steps[:k] = old[:k]
        self._actor_step_rows = [self._actor_steps[i] for i in range(capacity)]

    @torch.no_grad()
    def _add_extra_nets(self, i: int, critic: TensorDictModule, copy_from: int | None) -> None:
        rows = self._rows
        if copy_from is None:
            twin = copy.deepcopy(critic.module)
            for m in twin.modules():
                if hasattr(m, "reset_parameters"):
                    m.reset_parameters()
            layers, _ = _mlp_layers(twin, "critic")
            online = target = [p for lin in layers for p in (lin.weight, lin.bias)]
        else:
            online, target = rows["online"]["critic2"][copy_from], rows["target"]["critic2"][copy_from]
        for kind, src in (("online", online), ("target", target)):
            for dst, s in zip(rows[kind]["critic2"][i], src):
                dst.copy_(s)
        for kind in ("exp_avg", "exp_avg_sq"):
            for dst in rows[kind]["critic2"][i]:
                dst.zero_()
        self._actor_steps[i] = 0

    @property
    def actor_steps(self) -> Tensor:
        """Adam steps taken by each option's actor, ``[K]`` long (``steps`` counts the critics' = updates)."""
        return self._actor_steps[: len(self)].long()

    def _draws(self, g: int, b: int) -> tuple[Tensor, ...]:
        """The target policy smoothing noise of all ``G`` options, one ``torch.randn``."""
        return (torch.randn(g, b, self.action_dim, device=self.device, dtype=self.dtype),)

    def _update(self, idx: list[int], fields: tuple[Tensor | None, ...]) -> dict[str, Tensor]:
        s, a, r, s2, term, n_steps, noise = fields
        g, b = s.shape[0], s.shape[1]
        online, fwd, fwd_target, grads = self._weights(idx)
        dtype = self.dtype
        s, s2, a, r = s.to(dtype), s2.to(dtype), a.to(dtype), r.reshape(g, b, 1).to(dtype)
        noise = noise.mul(self.policy_noise).clamp_(-self.noise_clip, self.noise_clip)
        mu2 = _forward(fwd_target["actor"], s2, None, self._tanh["actor"])
        a2 = (mu2 + noise).clamp_(self.action_low, self.action_high)
        x2 = self._critic_input(s2, a2)
        q2 = torch.minimum(
            _forward(fwd_target["critic"], x2, None, self._tanh["critic"]),
            _forward(fwd_target["critic2"], x2, None, self._tanh["critic2"]),
        )
        y = self._td_target(r, q2, term, n_steps)
        # Critic 1 on (s, a) and (s, mu(s)) stacked, critic 2 on (s, a).
        acts_a: list[Tensor] = []
        mu = _forward(fwd["actor"], s, acts_a, self._tanh["actor"])
        xa = self._critic_input(s, a)
        acts_c: list[Tensor] = []
        q = _forward(fwd["critic"], torch.cat([xa, self._critic_input(s, mu)], 1), acts_c, self._tanh["critic"])
        acts_c2: list[Tensor] = []
        q_b = _forward(fwd["critic2"], xa, acts_c2, self._tanh["critic2"])
        diff, diff_b = q[:, :b] - y, q_b - y
        loss_value = diff.square().mean((1, 2)) + diff_b.square().mean((1, 2))
        loss_actor = -q[:, b:].mean((1, 2))
        # The options whose actor learns at this update (each by its own update count).
        counts = self._steps[idx].tolist()
        learn_actor = [j for j, c in enumerate(counts) if int(c) % self.policy_delay == 0]
        gq_b = diff_b * (2.0 / b)
        if self._tanh["critic2"]:
            gq_b = torch.ops.aten.tanh_backward(gq_b, q_b)
        _backward(online["critic2"], acts_c2, gq_b, grads["critic2"], rows=None, input_cols=None)
        if learn_actor:
            self._critic_and_actor_backward(online, grads, acts_a, mu, acts_c, q, diff)
        else:  # the critic's gradient only: its (s, a) rows
            gq = diff * (2.0 / b)
            if self._tanh["critic"]:
                gq = torch.ops.aten.tanh_backward(gq, q[:, :b])
            _backward(online["critic"], [h[:, :b] for h in acts_c], gq, grads["critic"], rows=None,
                      input_cols=None)
        torch._foreach_add_([self._step_rows[i] for i in idx], 1.0)
        for net in ("critic", "critic2"):
            self._adam(net, idx, list(range(g)), self._step_rows)
        if learn_actor:
            actor_idx = [idx[j] for j in learn_actor]
            torch._foreach_add_([self._actor_step_rows[i] for i in actor_idx], 1.0)
            self._adam("actor", actor_idx, learn_actor, self._actor_step_rows)
        self._soft_update(idx)
        return {"loss_actor": loss_actor, "loss_value": loss_value}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Tensor]:
        state = super().state_dict()
        state["actor_steps"] = self._actor_steps[: len(self)].clone()
        return state

    def _state_keys(self) -> list[str]:
        return [*super()._state_keys(), "actor_steps"]

    @torch.no_grad()
    def load_state_dict(self, state: Mapping[str, Tensor]) -> None:
        super().load_state_dict(state)
        self._actor_steps[: len(self)].copy_(state["actor_steps"])

    def _learner_tensors(self, loss: Mapping[str, Tensor]) -> dict[str, dict[str, list[Tensor]]]:
        out = super()._learner_tensors(loss)  # critic: the twin stack [2, ...]
        for kind in ("online", "target"):
            twins = out[kind]["critic"]
            out[kind]["critic"] = [t[0] for t in twins]
            out[kind]["critic2"] = [t[1] for t in twins]
        return out

    def _learner_optim_state(self, state: Mapping) -> tuple[dict, dict[str, float]]:
        actor = _adam_moments(state["actor_optim"], len(self._shapes["actor"]))
        critic = _adam_moments(state["critic_optim"], len(self._shapes["critic"]))
        moments = {"actor": actor}
        for twin, net in ((0, "critic"), (1, "critic2")):  # TD3Loss's critic moments are [2, ...] stacks
            moments[net] = {kind: [t[twin] for t in critic[kind]] for kind in ("exp_avg", "exp_avg_sq")}
        return moments, {"critic": critic["step"], "actor": actor["step"]}

    def _set_learner_steps(self, i: int, steps: dict[str, float]) -> None:
        self._actor_steps[i] = steps["actor"]
