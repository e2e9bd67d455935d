"""DDPG and TD3 for many options at once over stacked weights (the ``agent.learner=stacked`` back end).

Each network kind (actor, critic, TD3's twin critic) of all K options lives in one ``[K, P]`` tensor, a row per
option holding its layers' weights and biases one after the other; the target networks likewise. An update of G
options runs each layer of the G networks as one batched product (``torch.baddbmm`` / ``torch.bmm``) with the
gradients written out by hand (ordinary tensor arithmetic: ``Linear, ReLU, ..., Linear[, Tanh]`` only), then one
``torch.optim.Adam`` step whose parameters are the rows (so each option keeps its own step count and an option that
does not learn is left exactly as it was) and the soft target update ``target.lerp_(online, tau)``.

The math is TorchRL's (``tests/objectives/test_stacked*.py`` compare both on the same batches):
``DDPGLoss(actor, critic, delay_actor=True, delay_value=True)`` with TD(0),
``y = r + gamma**n * (1 - terminated) * Q'(s', mu'(s'))`` (``n`` is ``steps_to_next_obs`` when the batch has it,
else 1), ``loss_value = mean((Q(s, a) - y)**2)`` (``F.mse_loss``: no 1/2 factor), ``loss_actor = -mean(Q(s, mu(s)))``
with the critic held fixed, an Adam step of each network (``critic_weight_decay`` is L2 added to the gradient, as
``torch.optim.Adam(weight_decay=...)``), then ``target += tau * (online - target)``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.modules import MLP

__all__ = ["StackedDDPG", "StackedTD3"]


def _linear_layers(module: nn.Module, name: str) -> tuple[list[nn.Linear], bool]:
    """The Linear layers of ``Linear, ReLU, ..., Linear[, Tanh]`` (leaves of ``nn.Sequential`` / TorchRL ``MLP``
    containers) and whether it ends with a Tanh; ValueError for any other network."""
    leaves = [m for m in module.modules()
              if not (type(m) is nn.Sequential or (type(m) is MLP and isinstance(m.out_features, int)))]
    tanh = bool(leaves) and type(leaves[-1]) is nn.Tanh
    body = leaves[:-1] if tanh else leaves
    plain = len(body) % 2 == 1 and all(type(m) is (nn.Linear if i % 2 == 0 else nn.ReLU) for i, m in enumerate(body))
    if not plain or any(m.bias is None for m in body[::2]):
        raise ValueError(f"Stacked learners: the {name} must be Linear, ReLU, ..., Linear (with biases), optionally "
                         f"ending in Tanh, in nn.Sequential containers; got {[type(m).__name__ for m in leaves]}")
    return list(body[::2]), tanh  # type: ignore[arg-type]


def _forward(ws: list[Tensor], x: Tensor, keep: list[Tensor] | None, tanh: bool) -> Tensor:
    """``Linear, ReLU, ..., Linear[, Tanh]`` of G networks: weights ``ws`` = ``[W [G, out, in], b [G, out], ...]``,
    ``x [G, N, in] -> [G, N, out]``. ``keep`` collects each layer's input (for the backward pass)."""
    n = len(ws) // 2
    h = x
    for i in range(n):
        if keep is not None:
            keep.append(h)
        h = torch.baddbmm(ws[2 * i + 1].unsqueeze(1), h, ws[2 * i].transpose(1, 2))
        if i < n - 1:
            h = h.relu_()
    return h.tanh_() if tanh else h


def _backward(ws: list[Tensor], acts: list[Tensor], g: Tensor, out: list[Tensor], rows: int | None = None,
              input_cols: slice | None = None) -> Tensor | None:
    """Back-propagate ``g = dL/d(output) [G, N, out]`` through :func:`_forward`'s ReLU network (its layer inputs
    ``acts``). Weight and bias gradients, from the first ``rows`` rows of the batch (all when None), are written into
    ``out``; returns ``dL/d(input)[..., input_cols]`` of the other rows (None when ``input_cols`` is None)."""
    n = len(ws) // 2
    for i in reversed(range(n)):
        h = acts[i]
        gw, hw = (g, h) if rows is None else (g[:, :rows], h[:, :rows])
        torch.bmm(gw.transpose(1, 2), hw, out=out[2 * i])
        torch.sum(gw, 1, out=out[2 * i + 1])
        if i > 0:
            g = torch.bmm(g, ws[2 * i]).mul_(h.sign())  # ReLU: h = relu(.) >= 0, so sign(h) is its derivative
        elif input_cols is not None:
            gi = g if rows is None else g[:, rows:]
            return torch.bmm(gi, ws[0][:, :, input_cols])
    return None


class StackedDDPG:
    """The DDPG updates of K options (or of one flat DDPG agent) over stacked weights.

    Option ``k`` owns row ``k`` of each stacked tensor (see the module docstring). The option's ``actor`` and
    ``critic`` modules are *rebound* to that row: their ``nn.Linear`` weights and biases become ``nn.Parameter`` views
    of the stack, so the option acts with the trained weights after every :meth:`update`, without a copy. (Do not
    ``.to()`` those modules afterwards, which would break the aliasing; loading a module's ``state_dict`` is fine: it
    writes into the stack.) Target networks exist only in the stack (:meth:`target_parameters`).

    :meth:`update` trains any subset of the options, each on its own batch; the others' parameters, targets, Adam
    moments and step counts are left untouched, so the result equals K independent TorchRL learners (``DDPGLoss`` +
    two ``Adam`` + ``SoftUpdate``) to float tolerance.

    Args:
        options: the first options (anything with ``actor`` and ``critic`` modules: ``observation -> action`` over
            ``Linear, ReLU, ..., Linear[, Tanh]`` and ``(observation, action) -> state_action_value`` over ``Linear,
            ReLU, ..., Linear``, e.g. :func:`~torchrl_dsc.modules.make_ddpg_actor` / ``make_ddpg_critic``); more
            join with :meth:`add`. Every option's networks have the first one's sizes.
        gamma, tau: discount and soft-update rate (Table 2: 0.99, 0.01).
        actor_lr, critic_lr: Adam learning rates (Table 2: 1e-4, 1e-3).
        critic_weight_decay: L2 added to the critic's gradient, as ``torch.optim.Adam(weight_decay=...)``.

    Examples:
        >>> import torch
        >>> from types import SimpleNamespace
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.modules import make_ddpg_actor, make_ddpg_critic
        >>> _ = torch.manual_seed(0)
        >>> def option():
        ...     return SimpleNamespace(actor=make_ddpg_actor(4, 2, (32, 32)), critic=make_ddpg_critic(4, 2, (32, 32)))
        >>> options = [option() for _ in range(3)]
        >>> learner = StackedDDPG(options)
        >>> def batch(n):
        ...     return TensorDict({
        ...         "observation": torch.randn(n, 4), "action": torch.rand(n, 2) * 2 - 1,
        ...         "next": {"observation": torch.randn(n, 4), "reward": -torch.ones(n, 1),
        ...                  "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
        >>> before = options[1].actor.module[0][0].weight.clone()
        >>> out = learner.update({0: batch(16), 2: batch(16)})  # options 0 and 2 learn, not 1
        >>> out["loss_value"].shape, learner.updates
        (torch.Size([2]), [1, 0, 1])
        >>> bool((options[1].actor.module[0][0].weight == before).all())
        True
        >>> new = option()
        >>> learner.add(new, copy_from=0)  # starts as a copy of option 0, online and target
        3
        >>> bool((new.actor.module[0][0].weight == options[0].actor.module[0][0].weight).all())
        True
    """

    #: the stacked networks of each option (TD3 adds its twin critic)
    nets: tuple[str, ...] = ("actor", "critic")

    def __init__(self, options: Sequence[Any] = (), gamma: float = 0.99, tau: float = 0.01, actor_lr: float = 1e-4,
                 critic_lr: float = 1e-3, critic_weight_decay: float = 0.0) -> None:
        self.gamma, self.tau = float(gamma), float(tau)
        self.lr = {"actor": float(actor_lr), "critic": float(critic_lr), "critic2": float(critic_lr)}
        self.weight_decay = {"actor": 0.0, "critic": float(critic_weight_decay), "critic2": float(critic_weight_decay)}
        self.modules: list[tuple[TensorDictModule, TensorDictModule]] = []  # each option's (actor, critic)
        #: DDPG updates taken by each option
        self.updates: list[int] = []
        self.optim: torch.optim.Adam | None = None
        for option in options:
            self.add(option)

    def __len__(self) -> int:
        return len(self.modules)

    # ------------------------------------------------------------------ structure
    def _layout(self, actor: TensorDictModule, critic: TensorDictModule) -> None:
        """Read the first option's sizes, keys and device; allocate the stacks."""
        if len(actor.in_keys) != 1 or len(actor.out_keys) != 1:
            raise ValueError(f"{type(self).__name__}: the actor must read one key and write one, got {actor.in_keys}")
        self.observation_key, self.action_key = actor.in_keys[0], actor.out_keys[0]
        if sorted(map(str, critic.in_keys)) != sorted(map(str, [self.observation_key, self.action_key])):
            raise ValueError(f"{type(self).__name__}: the critic must read {[self.observation_key, self.action_key]}, "
                             f"got {critic.in_keys}")
        self._obs_first = critic.in_keys[0] == self.observation_key
        layers = {"actor": _linear_layers(actor.module, "actor"), "critic": _linear_layers(critic.module, "critic")}
        layers["critic2"] = layers["critic"]
        self._tanh = {net: tanh for net, (_, tanh) in layers.items()}
        self._shapes = {net: [s for lin in lins for s in (lin.weight.shape, lin.bias.shape)]
                        for net, (lins, _) in layers.items()}
        if self._shapes["critic"][-1] != torch.Size([1]):
            raise ValueError(f"{type(self).__name__}: the critic must output one value")
        lins = layers["actor"][0]
        self.obs_dim, self.action_dim = lins[0].in_features, lins[-1].out_features
        if layers["critic"][0][0].in_features != self.obs_dim + self.action_dim:
            raise ValueError(f"{type(self).__name__}: the critic's input is not observation + action")
        self.device, self.dtype = lins[0].weight.device, lins[0].weight.dtype
        self._stack: dict[tuple[str, str], Tensor] = {}
        self._allocate(1)

    def _allocate(self, capacity: int) -> None:
        """(Re)allocate the stacks for ``capacity`` options, keeping the first ``len(self)`` rows."""
        k, old = len(self), self._stack
        self._stack = {}
        for net in self.nets:
            size = sum(s.numel() for s in self._shapes[net])
            for kind in ("online", "target", "grad"):
                t = torch.zeros(capacity, size, device=self.device, dtype=self.dtype)
                if (kind, net) in old:
                    t[:k] = old[kind, net][:k]
                self._stack[kind, net] = t
        self._capacity = capacity
        # The optimizer's parameters are the rows of the online stacks; its state follows them to the new storage.
        rows = {net: [nn.Parameter(self._stack["online", net][i]) for i in range(k)] for net in self.nets}
        optim = self._make_optim(rows)
        if self.optim is not None:
            for net, group in zip(self.nets, self.optim.param_groups):
                for old_p, new_p in zip(group["params"], rows[net]):
                    if old_p in self.optim.state:
                        optim.state[new_p] = self.optim.state[old_p]
        self.optim = optim
        for i in range(k):
            self._bind(i)

    def _make_optim(self, rows: dict[str, list[nn.Parameter]]) -> torch.optim.Adam:
        groups = [{"params": rows[net], "lr": self.lr[net], "weight_decay": self.weight_decay[net]}
                  for net in self.nets]
        try:  # one fused kernel per network (torch's fused Adam runs on the CPU and CUDA)
            return torch.optim.Adam(groups, fused=True)
        except (RuntimeError, TypeError):
            return torch.optim.Adam(groups)

    def _views(self, flat: Tensor, net: str) -> list[Tensor]:
        """``flat`` ``[..., P]`` (rows of a ``net`` stack) as its layers ``[W0, b0, W1, b1, ...]`` (views)."""
        out, offset = [], 0
        for shape in self._shapes[net]:
            n = shape.numel()
            out.append(flat[..., offset:offset + n].unflatten(-1, shape))
            offset += n
        return out

    def _bind(self, i: int) -> None:
        """Make option ``i``'s modules' parameters views of row ``i`` of the online stacks."""
        for net, module in zip(("actor", "critic"), self.modules[i]):
            layers, _ = _linear_layers(module.module, net)
            views = self._views(self._stack["online", net][i], net)
            for j, lin in enumerate(layers):
                lin.weight = nn.Parameter(views[2 * j], requires_grad=lin.weight.requires_grad)
                lin.bias = nn.Parameter(views[2 * j + 1], requires_grad=lin.bias.requires_grad)

    @torch.no_grad()
    def add(self, option: Any, copy_from: int | None = None) -> int:
        """Append an option (its ``actor`` and ``critic`` modules); returns its index (0, 1, ... as added).

        Its online networks are the modules' current weights or, with ``copy_from``, copies of option ``copy_from``'s
        (section 3.2: a new option starts from the global option's DDPG); its targets are copies of its online
        networks, or of ``copy_from``'s targets. Adam starts afresh. The modules are rebound to the stack.
        """
        actor, critic = option.actor, option.critic
        if not self.modules:
            self._layout(actor, critic)
        if copy_from is not None and not 0 <= copy_from < len(self):
            raise IndexError(f"{type(self).__name__}.add: no option {copy_from} to copy from ({len(self)} options)")
        flat = {}
        for net, module in (("actor", actor), ("critic", critic)):
            layers, tanh = _linear_layers(module.module, net)
            shapes = [s for lin in layers for s in (lin.weight.shape, lin.bias.shape)]
            if shapes != self._shapes[net] or tanh != self._tanh[net]:
                raise ValueError(f"{type(self).__name__}.add: the {net}'s layers differ from the first option's")
            flat[net] = torch.cat([p.detach().reshape(-1) for lin in layers for p in (lin.weight, lin.bias)])
        if "critic2" in self.nets:
            flat["critic2"] = self._fresh_twin(critic)
        i = len(self)
        if i == self._capacity:
            self._allocate(2 * self._capacity)
        for net in self.nets:
            online, target = self._stack["online", net], self._stack["target", net]
            if copy_from is None:
                online[i], target[i] = flat[net], flat[net]
            else:
                online[i], target[i] = online[copy_from], target[copy_from]
        self.modules.append((actor, critic))
        self.updates.append(0)
        for net, group in zip(self.nets, self.optim.param_groups):  # type: ignore[union-attr]
            group["params"].append(nn.Parameter(self._stack["online", net][i]))
        self._bind(i)
        return i

    def _fresh_twin(self, critic: TensorDictModule) -> Tensor:
        raise NotImplementedError  # (TD3 only)

    def online_parameters(self, i: int, net: str = "actor") -> list[Tensor]:
        """Option ``i``'s online ``net`` (``"actor"``, ``"critic"``, TD3's ``"critic2"``) as ``[W0, b0, ...]``
        views (the storage its module uses)."""
        return self._views(self._stack["online", net][i], net)

    def target_parameters(self, i: int, net: str = "actor") -> list[Tensor]:
        """Option ``i``'s target ``net`` as ``[W0, b0, ...]`` views."""
        return self._views(self._stack["target", net][i], net)

    # ------------------------------------------------------------------ update
    def _inputs(self, batches: Mapping[int, TensorDictBase]) -> tuple[list[int], tuple[Tensor, ...], Tensor | None]:
        """The sorted option indices, the batches' ``(s, a, r, s', terminated)`` stacked ``[G, B, ...]`` on the
        learner's device, and their ``steps_to_next_obs`` (None when the batches have none)."""
        idx = sorted(int(k) for k in batches)
        if not idx:
            raise ValueError(f"{type(self).__name__}.update: no batch")
        if idx[0] < 0 or idx[-1] >= len(self):
            raise IndexError(f"{type(self).__name__}.update: option index out of range in {idx} ({len(self)} "
                             "options)")
        fields, n_steps = [], []
        for k in idx:
            td, nxt = batches[k], batches[k].get("next")
            term = nxt.get("terminated", None)
            fields.append((td.get(self.observation_key), td.get(self.action_key), nxt.get("reward"),
                           nxt.get(self.observation_key), nxt.get("done") if term is None else term))
            n_steps.append(td.get("steps_to_next_obs", None))
        stacked = tuple(torch.stack(f).to(self.device) for f in zip(*fields))
        steps = None if n_steps[0] is None else torch.stack(n_steps).to(self.device)
        return idx, stacked, steps

    def _weights(self, idx: list[int], kind: str) -> dict[str, list[Tensor]]:
        """Options ``idx``'s ``kind`` networks as :func:`_forward`'s weights; consecutive options are views."""
        lo, g = idx[0], len(idx)
        out = {}
        for net in self.nets:
            stack = self._stack[kind, net]
            rows = stack[lo:lo + g] if idx == list(range(lo, lo + g)) else stack[idx]
            out[net] = self._views(rows, net)
        return out

    def _td_target(self, r: Tensor, q2: Tensor, term: Tensor, n_steps: Tensor | None) -> Tensor:
        """``y = r + gamma**n * (1 - terminated) * q2`` over ``[G, B, 1]`` (``n = 1`` without ``steps_to_next_obs``)."""
        g, b = q2.shape[0], q2.shape[1]
        q2 = q2.masked_fill_(term.reshape(g, b, 1).bool(), 0.0)
        r = r.reshape(g, b, 1).to(q2.dtype)
        if n_steps is None:
            return torch.add(r, q2, alpha=self.gamma)
        return torch.addcmul(r, self.gamma ** n_steps.reshape(g, b, 1).to(q2.dtype), q2)

    def _critic_input(self, obs: Tensor, action: Tensor) -> Tensor:
        return torch.cat([obs, action] if self._obs_first else [action, obs], -1)

    def _critic_and_actor_backward(self, online, grads, acts_a, mu, acts_c, diff) -> None:
        """Gradients of the critic's loss and of the actor's: the critic ran on ``(s, a)`` then ``(s, mu(s))``
        (``diff = Q(s, a) - y``, ``[G, B, 1]``). dL/dq is 2 (q - y) / B on the critic-loss rows and -1 / B on the
        actor-loss rows; the critic's weights learn from the first, the actor from the second."""
        b = diff.shape[1]
        gq = torch.cat([diff * (2.0 / b), torch.full_like(diff, -1.0 / b)], 1)
        cols = slice(self.obs_dim, None) if self._obs_first else slice(0, self.action_dim)
        g_mu = _backward(online["critic"], acts_c, gq, grads["critic"], rows=b, input_cols=cols)
        assert g_mu is not None
        if self._tanh["actor"]:
            g_mu = g_mu.mul_(1.0 - mu * mu)
        _backward(online["actor"], acts_a, g_mu, grads["actor"])

    def _step(self, idx: list[int], learn: Mapping[str, list[int]]) -> None:
        """Adam for options ``idx`` (their gradients in rows ``0 .. len(idx) - 1`` of the grad stacks; ``learn[net]``:
        the positions in ``idx`` whose ``net`` learns), then their soft target update."""
        for net, group in zip(self.nets, self.optim.param_groups):  # type: ignore[union-attr]
            for p in group["params"]:
                p.grad = None
            grad = self._stack["grad", net]
            for j in learn.get(net, range(len(idx))):
                group["params"][idx[j]].grad = grad[j]
        self.optim.step()  # type: ignore[union-attr]
        lo, g = idx[0], len(idx)
        for net in self.nets:
            online, target = self._stack["online", net], self._stack["target", net]
            if idx == list(range(lo, lo + g)):
                target[lo:lo + g].lerp_(online[lo:lo + g], self.tau)
            else:
                for i in idx:
                    target[i].lerp_(online[i], self.tau)
        for i in idx:
            self.updates[i] += 1

    @torch.no_grad()
    def update(self, batches: Mapping[int, TensorDictBase]) -> dict[str, Tensor]:
        """One DDPG step for each option in ``batches``, on its own batch.

        Args:
            batches: ``{option index: TensorDict [B]}`` (one ``B`` for all) with ``observation``, ``action``,
                ``("next", "observation")``, ``("next", "reward")``, ``("next", "terminated")`` (else
                ``("next", "done")``) and, if present, ``steps_to_next_obs`` (SMDP discount ``gamma ** n``).

        Returns:
            ``{"loss_actor": [G], "loss_value": [G]}`` in the order of the sorted option indices.
        """
        idx, (s, a, r, s2, term), n_steps = self._inputs(batches)
        b = s.shape[1]
        online, target = self._weights(idx, "online"), self._weights(idx, "target")
        grads = {net: self._views(self._stack["grad", net][: len(idx)], net) for net in self.nets}
        # TD(0) target with the target networks.
        mu2 = _forward(target["actor"], s2, None, self._tanh["actor"])
        q2 = _forward(target["critic"], self._critic_input(s2, mu2), None, self._tanh["critic"])
        y = self._td_target(r, q2, term, n_steps)
        # The online actor on s; the online critic on (s, a) and (s, mu(s)) stacked: [G, 2B, in].
        acts_a: list[Tensor] = []
        mu = _forward(online["actor"], s, acts_a, self._tanh["actor"])
        acts_c: list[Tensor] = []
        x = torch.cat([self._critic_input(s, a.to(self.dtype)), self._critic_input(s, mu)], 1)
        q = _forward(online["critic"], x, acts_c, self._tanh["critic"])
        diff = q[:, :b] - y
        self._critic_and_actor_backward(online, grads, acts_a, mu, acts_c, diff)
        self._step(idx, {})
        return {"loss_actor": -q[:, b:].mean((1, 2)), "loss_value": diff.square().mean((1, 2))}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Online and target weights (``[K, P]`` per network), the Adam state and the update counts."""
        k = len(self)
        state: dict[str, Any] = {f"{kind}.{net}": self._stack[kind, net][:k].clone()
                                 for kind in ("online", "target") for net in self.nets}
        state["optim"] = self.optim.state_dict() if self.optim is not None else {}
        state["updates"] = torch.tensor(self.updates, dtype=torch.long)
        return state

    @torch.no_grad()
    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output (also a state written before 0.2, one tensor per layer); as many
        options must have been added already. A state of the other algorithm is refused, naming the keys."""
        if "online.actor.0" in state:
            state = self._convert_0_1(state)
        expected = {f"{kind}.{net}" for kind in ("online", "target") for net in self.nets} | {"optim", "updates"}
        if set(state) != expected:
            raise KeyError(f"{type(self).__name__}.load_state_dict: not a {type(self).__name__} state (unexpected "
                           f"keys {sorted(set(state) - expected)[:4]}, missing {sorted(expected - set(state))[:4]})")
        k = len(self)
        if len(state["updates"]) != k:
            raise ValueError(f"{type(self).__name__}.load_state_dict: {len(state['updates'])} options saved, {k} here")
        for kind in ("online", "target"):
            for net in self.nets:
                self._stack[kind, net][:k].copy_(state[f"{kind}.{net}"])
        self.optim.load_state_dict(state["optim"])  # type: ignore[union-attr]
        self.updates = [int(u) for u in state["updates"]]

    def _convert_0_1(self, old: Mapping[str, Tensor]) -> dict[str, Any]:
        """A 0.1 state (``"{kind}.{net}.{layer}"`` tensors ``[K, ...]``, Adam moments among them, ``"steps"``; TD3's
        ``"actor_steps"``) in :meth:`state_dict`'s format."""
        k = len(old["steps"])
        flat = {(kind, net): torch.cat([old[f"{kind}.{net}.{j}"].reshape(k, -1) for j in range(len(self._shapes[net]))],
                                       1)
                for kind in ("online", "target", "exp_avg", "exp_avg_sq") for net in self.nets}
        steps = {net: old["steps"] for net in self.nets}
        if "actor_steps" in old:
            steps["actor"] = old["actor_steps"]
        optim_state, param_groups, p = {}, [], 0
        for net, group in zip(self.nets, self.optim.param_groups):  # type: ignore[union-attr]
            ids = list(range(p, p + k))
            for i, pid in enumerate(ids):
                if float(steps[net][i]) > 0:
                    optim_state[pid] = {"step": torch.tensor(float(steps[net][i])),
                                        "exp_avg": flat["exp_avg", net][i].clone(),
                                        "exp_avg_sq": flat["exp_avg_sq", net][i].clone()}
            param_groups.append({**{key: v for key, v in group.items() if key != "params"}, "params": ids})
            p += k
        state: dict[str, Any] = {f"{kind}.{net}": flat[kind, net] for kind in ("online", "target") for net in self.nets}
        state["optim"] = {"state": optim_state, "param_groups": param_groups}
        state["updates"] = old["steps"].long()
        return state

    def load_learner_state(self, i: int, state: Mapping) -> None:
        """Refuse a per-option state of the ``torchrl`` back end (checkpoints do not convert between back ends)."""
        raise ValueError("this checkpoint was written with agent.learner=torchrl (TorchRL losses); resume it with "
                         "agent.learner=torchrl")


class StackedTD3(StackedDDPG):
    """TD3 (Fujimoto et al., 2018) for K options over stacked weights: twin critics, target policy smoothing and a
    delayed actor, with the passes of :class:`StackedDDPG`.

    The math is TorchRL's ``TD3Loss(actor, critic, delay_actor=True, delay_qvalue=True, loss_function="l2")`` as the
    ``torchrl`` back end steps it: with ``a' = clamp(mu'(s') + clamp(N(0, policy_noise), +-noise_clip), low,
    high)``, ``y = r + gamma**n * (1 - terminated) * min(Q1'(s', a'), Q2'(s', a'))``; ``loss_value = mean((Q1(s, a)
    - y)**2) + mean((Q2(s, a) - y)**2)`` (TD3Loss's ``loss_qvalue``); ``loss_actor = -mean(Q1(s, mu(s)))``, returned
    at every update. Both critics take an Adam step at every update, the actor at updates 0, ``policy_delay``, 2
    ``policy_delay``, ... of each option, and every target network moves by ``tau`` at every update. The noise is one
    ``torch.randn`` of ``[G, B, action_dim]``, so one option's draw is TD3Loss's ``randn_like(action)``.

    The first critic is the option's ``critic`` module (rebound to the stack, as the actor); the twin exists only in
    the stack. A new option's twin is its critic re-initialised by ``reset_parameters``, or, with ``copy_from``, that
    option's twin. (TorchRL's ``TD3Loss`` instead draws both twins afresh and never trains the critic module itself:
    the updates are equal, a fresh run's first critics are not.)

    Args:
        policy_delay: the actor learns every this many updates (TD3: 2).
        policy_noise, noise_clip: target policy smoothing (TD3 and TorchRL: 0.2, 0.5).
        action_low, action_high: the bounds the smoothed target action is clamped to.
        Others: as :class:`StackedDDPG`.

    Examples:
        >>> import torch
        >>> from types import SimpleNamespace
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.modules import make_ddpg_actor, make_ddpg_critic
        >>> _ = torch.manual_seed(0)
        >>> option = SimpleNamespace(actor=make_ddpg_actor(4, 2, (32, 32)), critic=make_ddpg_critic(4, 2, (32, 32)))
        >>> learner = StackedTD3([option])
        >>> batch = TensorDict({
        ...     "observation": torch.randn(16, 4), "action": torch.rand(16, 2) * 2 - 1,
        ...     "next": {"observation": torch.randn(16, 4), "reward": -torch.ones(16, 1),
        ...              "terminated": torch.zeros(16, 1, dtype=torch.bool)}}, [16])
        >>> for _ in range(3):
        ...     out = learner.update({0: batch})
        >>> learner.updates, learner.actor_updates  # the actor learns at updates 0 and 2
        ([3], [2])
    """

    nets = ("actor", "critic", "critic2")

    def __init__(self, options: Sequence[Any] = (), gamma: float = 0.99, tau: float = 0.01, actor_lr: float = 1e-4,
                 critic_lr: float = 1e-3, critic_weight_decay: float = 0.0, policy_delay: int = 2,
                 policy_noise: float = 0.2, noise_clip: float = 0.5, action_low: float = -1.0,
                 action_high: float = 1.0) -> None:
        if int(policy_delay) < 1:
            raise ValueError(f"StackedTD3: policy_delay must be >= 1, got {policy_delay}")
        if policy_noise < 0 or noise_clip < 0:
            raise ValueError(f"StackedTD3: policy_noise and noise_clip must be >= 0, got {policy_noise}, {noise_clip}")
        if not action_low < action_high:
            raise ValueError(f"StackedTD3: action_low ({action_low}) must be below action_high ({action_high})")
        self.policy_delay = int(policy_delay)
        self.policy_noise, self.noise_clip = float(policy_noise), float(noise_clip)
        self.action_low, self.action_high = float(action_low), float(action_high)
        super().__init__(options, gamma=gamma, tau=tau, actor_lr=actor_lr, critic_lr=critic_lr,
                         critic_weight_decay=critic_weight_decay)

    @property
    def actor_updates(self) -> list[int]:
        """Adam steps taken by each option's actor (``updates`` counts the critics')."""
        return [(u + self.policy_delay - 1) // self.policy_delay for u in self.updates]

    def _fresh_twin(self, critic: TensorDictModule) -> Tensor:
        twin: nn.Module = copy.deepcopy(critic.module)
        for m in twin.modules():
            reset = getattr(m, "reset_parameters", None)
            if callable(reset):
                reset()
        layers, _ = _linear_layers(twin, "critic")
        return torch.cat([p.detach().reshape(-1) for lin in layers for p in (lin.weight, lin.bias)])

    @torch.no_grad()
    def update(self, batches: Mapping[int, TensorDictBase]) -> dict[str, Tensor]:
        """One TD3 step for each option in ``batches`` (as :meth:`StackedDDPG.update`)."""
        idx, (s, a, r, s2, term), n_steps = self._inputs(batches)
        g, b = s.shape[0], s.shape[1]
        noise = torch.randn(g, b, self.action_dim, device=self.device, dtype=self.dtype)
        online, target = self._weights(idx, "online"), self._weights(idx, "target")
        grads = {net: self._views(self._stack["grad", net][:g], net) for net in self.nets}
        noise = noise.mul(self.policy_noise).clamp_(-self.noise_clip, self.noise_clip)
        a2 = (_forward(target["actor"], s2, None, self._tanh["actor"]) + noise).clamp_(self.action_low,
                                                                                         self.action_high)
        x2 = self._critic_input(s2, a2)
        q2 = torch.minimum(_forward(target["critic"], x2, None, self._tanh["critic"]),
                           _forward(target["critic2"], x2, None, self._tanh["critic2"]))
        y = self._td_target(r, q2, term, n_steps)
        # Critic 1 on (s, a) and (s, mu(s)) stacked, critic 2 on (s, a).
        acts_a: list[Tensor] = []
        mu = _forward(online["actor"], s, acts_a, self._tanh["actor"])
        xa = self._critic_input(s, a.to(self.dtype))
        acts_c: list[Tensor] = []
        q = _forward(online["critic"], torch.cat([xa, self._critic_input(s, mu)], 1), acts_c, self._tanh["critic"])
        acts_c2: list[Tensor] = []
        q_b = _forward(online["critic2"], xa, acts_c2, self._tanh["critic2"])
        diff, diff_b = q[:, :b] - y, q_b - y
        _backward(online["critic2"], acts_c2, diff_b * (2.0 / b), grads["critic2"])
        learn_actor = [j for j, i in enumerate(idx) if self.updates[i] % self.policy_delay == 0]
        if learn_actor:
            self._critic_and_actor_backward(online, grads, acts_a, mu, acts_c, diff)
        else:  # the critic's gradient only: its (s, a) rows
            _backward(online["critic"], [h[:, :b] for h in acts_c], diff * (2.0 / b), grads["critic"])
        self._step(idx, {"actor": learn_actor})
        return {"loss_actor": -q[:, b:].mean((1, 2)),
                "loss_value": diff.square().mean((1, 2)) + diff_b.square().mean((1, 2))}
