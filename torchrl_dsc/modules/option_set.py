"""The option repertoire and skill tree (paper sections 3.2, 3.4; appendix A.1)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from torchrl_dsc.modules.initiation import ClassifierBank, InitiationClassifier
from torchrl_dsc.modules.option import Option, OptionPhase

__all__ = ["OptionSet"]


_TRUE = np.ones(1, dtype=bool)  # the global option's column of a one-state mask


class OptionSet(TensorDictModuleBase):
    """The agent's option repertoire O, organised as a skill tree, writing the ``admissible`` mask of Eq. 2.

    ``options[0]`` is the global option. An option joins the set (and takes the next index, which is also its output
    in the policy over options) when its gestation ends; options still gestating are held in :attr:`pending` and
    have no index yet. Options are only ever appended, through :meth:`add` (the masks' caches rely on it: replacing
    an entry of ``options`` in place is not supported). Every option in the set contributes a column of ``admissible``::

        admissible[..., i] = I_{o_i}(s) and not beta_{o_i}(s)      (Eq. 2; the global option: always True)

    The tree: each target event (the task goal, or a joined option's initiation set) has at most
    ``branching_factor`` children (B, section 3.4). Appendix A.1's two rules are :meth:`filter_positives` (a new
    sibling's positive examples exclude states already inside an existing sibling's initiation set) and
    :meth:`sibling_negatives` (a sibling's positives are the other siblings' negatives).

    Args:
        global_option: the global option o_G; its settings are the template for every child option.
        branching_factor: B, the most options that may target one event (1 = skill chains).
        option_kwargs: keyword arguments for every new :class:`Option` (time budget, reward type, SVM settings...).
        observation_key, admissible_key: tensordict keys read and written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.envs import GoalTest
        >>> from torchrl_dsc.modules import Option, OptionSet
        >>> goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
        >>> o_G = Option(0, obs_dim=6, action_dim=2, goal_test=goal, classifier_indices=(0, 1), is_global=True)
        >>> options = OptionSet(o_G, option_kwargs={"time_budget": 100})
        >>> o_g = options.create_child(None)          # the goal option, gestating
        >>> near_goal = torch.tensor([[x, y] for x in (-0.5, 0.0, 0.5) for y in (6.5, 7.0, 7.5)])
        >>> _ = o_g.initiation_classifier.fit_one_class(near_goal)
        >>> options.add(o_g)
        1
        >>> td = options(TensorDict({"observation": torch.tensor([[0.0, 7.0, 0, 0, 0, 0]])}, [1]))
        >>> td["admissible"].tolist()
        [[True, True]]
    """

    def __init__(
        self,
        global_option: Option,
        branching_factor: int = 1,
        option_kwargs: dict[str, Any] | None = None,
        observation_key: str = "observation",
        admissible_key: str = "admissible",
    ) -> None:
        super().__init__()
        if not global_option.is_global:
            raise ValueError("OptionSet: the first option must be the global option (is_global=True)")
        if int(branching_factor) < 1:
            raise ValueError(f"OptionSet: branching_factor must be >= 1, got {branching_factor}")
        self.in_keys = [observation_key]
        self.out_keys = [admissible_key]
        self.observation_key, self.admissible_key = observation_key, admissible_key
        self.branching_factor = int(branching_factor)
        self.option_kwargs = dict(option_kwargs or {})
        global_option.index = 0
        self.options = nn.ModuleList([global_option])
        self.pending: list[Option] = []
        self._listeners: list[Callable[[Option], None]] = []
        self._bank: ClassifierBank | None = None
        self._fitted_cache: tuple | None = None  # (key, fitted indices, whether they are 1 .. n-1, their bank)
        self._parents_cache: dict = {}  # (n options, device) -> (parent columns, root options)
        self._parent_list: list[int | None] | None = None
        self._option_list: list[Option] | None = None

    _CACHES = {"_bank": None, "_fitted_cache": None, "_parents_cache": dict, "_parent_list": None,
               "_option_list": None}

    def __getstate__(self) -> dict:
        # The mask caches key on InitiationClassifier.changes, a counter of this process: a copy or a pickle starts
        # without them (they are rebuilt at the first mask).
        state = super().__getstate__()
        state.update({name: value() if callable(value) else value for name, value in self._CACHES.items()})
        return state

    def __setstate__(self, state: dict) -> None:
        super().__setstate__(state)
        # (also for a set pickled before its caches were dropped on pickling)
        for name, value in self._CACHES.items():
            self.__dict__[name] = value() if callable(value) else value

    # ------------------------------------------------------------------ container
    def __len__(self) -> int:
        return len(self.options)

    def _list(self) -> list[Option]:
        # The options as a plain list (indexing a ModuleList costs microseconds, and the collector indexes at every
        # step); options are only ever appended (add), so the length says whether it is current.
        cached = self._option_list
        if cached is None or len(cached) != len(self.options):
            cached = self._option_list = list(self.options)
        return cached

    def __getitem__(self, index: int) -> Option:
        return self._list()[index]

    def __iter__(self) -> Iterator[Option]:
        return iter(self._list())

    @property
    def global_option(self) -> Option:
        return self._list()[0]

    @property
    def learned_options(self) -> list[Option]:
        """Every option in the set except the global one."""
        return self._list()[1:]

    # ------------------------------------------------------------------ masks
    def initiation_mask(self, obs: torch.Tensor) -> torch.Tensor:
        """``I_o(obs)`` for every option in the set, ``[..., n_options]`` (the global column is True).

        The fitted classifiers are evaluated together in one :class:`ClassifierBank` call (rebuilt only when an
        option joins or a classifier is refitted or reloaded); equal to stacking each ``Option.initiation``. One
        observation on the CPU is evaluated in double precision (:meth:`ClassifierBank.row_membership`), which can
        differ from that only for a state within float32 rounding of a set's boundary.
        """
        n = len(self.options)
        if n == 1:  # the global option alone (a flat agent, or before the first skill)
            return torch.ones(*obs.shape[:-1], 1, dtype=torch.bool, device=obs.device)
        fitted, all_learned, bank = self._fitted_state(n)
        if not fitted:
            mask = torch.zeros(*obs.shape[:-1], n, dtype=torch.bool, device=obs.device)
            mask[..., 0] = True
            return mask
        if bank is None:  # classifiers over different entries: evaluate one by one
            return torch.stack([o.initiation(obs) for o in self.options], dim=-1)
        row = bank.row_membership(obs)
        if row is not None:  # one observation on the CPU (the one-env collector's case): numpy, double precision
            if all_learned:
                mask = np.concatenate((_TRUE, row))
            else:
                mask = np.zeros(n, dtype=bool)
                mask[0] = True
                mask[fitted] = row
            return torch.from_numpy(mask.reshape((*obs.shape[:-1], n)))
        inside = bank(obs)
        if all_learned:  # the global column, True, in front
            return F.pad(inside, (1, 0), value=True)
        mask = torch.zeros(*obs.shape[:-1], n, dtype=torch.bool, device=obs.device)
        mask[..., 0] = True
        mask[..., fitted] = inside
        return mask

    def _fitted_state(self, n: int) -> tuple[list[int], bool, ClassifierBank | None]:
        # Options are only ever appended, and a classifier changes only through a fit, a load, a device move or
        # being replaced on its option (each bumps InitiationClassifier.changes), so which options are fitted, and
        # their bank, are cached on that: a step that changes nothing pays one comparison.
        key = (n, InitiationClassifier.changes)
        cached = self._fitted_cache
        if cached is None or cached[0] != key:
            cached = self._fitted_cache = (key, *self._fitted_bank(n))
        return cached[1:]

    def initiation_rows(self, obs: torch.Tensor) -> torch.Tensor | None:
        """:meth:`initiation_mask` of each row of ``obs`` ``[B, obs_dim]`` as if each were evaluated alone,
        ``[B, n_options]``, bit for bit (one :meth:`ClassifierBank.rows_membership` call in double precision,
        where one row takes :meth:`ClassifierBank.row_membership`); None where that does not apply (a bank on
        another device, classifiers over different entries, another dtype): evaluate the rows one at a time then.
        The one-env collector computes a batch's masks this way."""
        n = len(self.options)
        if obs.dim() != 2:
            return None
        if n == 1:
            return torch.ones(len(obs), 1, dtype=torch.bool, device=obs.device)
        fitted, all_learned, bank = self._fitted_state(n)
        if not fitted:
            mask = torch.zeros(len(obs), n, dtype=torch.bool, device=obs.device)
            mask[:, 0] = True
            return mask
        rows = None if bank is None else bank.rows_membership(obs)
        if rows is None:
            return None
        mask = np.zeros((len(obs), n), dtype=bool)
        mask[:, 0] = True
        mask[:, fitted] = rows
        return torch.from_numpy(mask)

    def in_initiation(self, obs: torch.Tensor, index: int) -> bool | None:
        """Whether option ``index``'s initiation set holds one observation (``[obs_dim]`` or ``[1, obs_dim]``):
        :meth:`initiation_mask`'s value in that column, bit for bit, without the other options'
        (:meth:`ClassifierBank.row_member`); None where :meth:`initiation_mask` would not take the one-row path."""
        found = self._column(index)
        if isinstance(found, bool) or found is None:
            return found
        bank, position = found
        return bank.row_member(obs, position)

    def _column(self, index: int) -> tuple[ClassifierBank, int] | bool | None:
        """Where option ``index``'s column of a one-row mask comes from: ``(bank, position)``, or the column itself
        (the global option: True; an unfitted option: False), or None (the classifiers are not in one bank)."""
        n = len(self.options)
        if not 0 <= index < n:
            raise IndexError(f"OptionSet.in_initiation: option index {index} of {n} options")
        if index == 0:
            return True
        fitted, _, bank = self._fitted_state(n)
        if index not in fitted:
            return False
        return None if bank is None else (bank, fitted.index(index))

    def _fitted_bank(self, n: int) -> tuple[list[int], bool, ClassifierBank | None]:
        """The fitted learned options' indices, whether they are all of 1 .. n-1, and their bank (None when the
        classifiers look at different entries)."""
        fitted_options = [o for o in self.learned_options if o.initiation_classifier.is_fitted]
        fitted = [o.index for o in fitted_options]
        bank = None
        if fitted:
            classifiers = [o.initiation_classifier for o in fitted_options]
            bank = self._bank
            if bank is None or not bank.matches(classifiers):
                try:
                    bank = ClassifierBank(classifiers)
                except ValueError:
                    bank = None
                else:
                    self._bank = bank
        return fitted, fitted == list(range(1, n)), bank

    def termination_mask(self, obs: torch.Tensor, initiation: torch.Tensor | None = None,
                         goal: torch.Tensor | bool | None = None) -> torch.Tensor:
        """``beta_o(obs)`` for every option in the set, ``[..., n_options]``.

        A learned option's termination is its parent's initiation set, so a precomputed ``initiation`` mask
        (from :meth:`initiation_mask`) is reused instead of evaluating each classifier twice; likewise ``goal``, the
        global option's goal test of ``obs`` (a bool tensor ``[...]``, or a Python bool for one observation).
        """
        if initiation is None:
            initiation = self.initiation_mask(obs)
        if goal is None:
            goal = self.global_option.goal_test(obs)
        key = (len(self.options), initiation.device)
        cached = self._parents_cache.get(key)
        if cached is None:  # options are only ever appended, and an option's parent is set before it joins
            parents = self.parent_indices()
            cached = self._parents_cache[key] = (
                torch.tensor([0 if p is None else p for p in parents], device=initiation.device),
                torch.tensor([p is None for p in parents], device=initiation.device),
            )
        parents, roots = cached
        selected = initiation.index_select(-1, parents)
        if isinstance(goal, bool):
            return selected.masked_fill_(roots, goal)
        return torch.where(roots, goal.unsqueeze(-1), selected)

    def parent_indices(self) -> list[int | None]:
        """Each option's parent index (None for an option that targets the task goal), as a Python list."""
        n = len(self.options)
        cached = self._parent_list
        if cached is None or len(cached) != n:
            cached = self._parent_list = [None if o.parent is None else o.parent.index for o in self.options]
        return cached

    def admissible(self, obs: torch.Tensor) -> torch.Tensor:
        """Eq. 2 for every option, ``[..., n_options]``; the global option is always admissible."""
        init = self.initiation_mask(obs)
        mask = init & ~self.termination_mask(obs, init)
        mask[..., 0] = True
        return mask

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.admissible_key, self.admissible(tensordict.get(self.observation_key)))
        return tensordict

    # ------------------------------------------------------------------ tree
    def children(self, target: Option | None, include_pending: bool = True) -> list[Option]:
        """The options whose termination is ``target``'s initiation set (``None``: the task goal)."""
        pool: Sequence[Option] = list(self.learned_options) + (self.pending if include_pending else [])
        return [o for o in pool if o.parent is target]

    def can_create_child(self, target: Option | None) -> bool:
        """Whether ``target`` (``None``: the task goal) still has fewer than B children."""
        if target is not None and target.phase != OptionPhase.DONE:
            return False
        return len(self.children(target)) < self.branching_factor

    def create_child(self, target: Option | None, **overrides: Any) -> Option:
        """A new gestating option whose termination is ``target``'s initiation set (``None``: the task goal).

        The option goes to :attr:`pending`; :meth:`add` gives it an index once its gestation is over.
        """
        if target is not None and target.phase != OptionPhase.DONE:
            raise ValueError(f"OptionSet.create_child: {target.name} is not done ({target.phase.name}); "
                             "a child may only target a fixed initiation set")
        if not self.can_create_child(target):
            raise ValueError(
                f"OptionSet.create_child: {'the task goal' if target is None else target.name} already has "
                f"{self.branching_factor} children (branching_factor={self.branching_factor})"
            )
        g = self.global_option
        kwargs = dict(self.option_kwargs)
        kwargs.update(overrides)
        kwargs.setdefault("classifier_indices", g.classifier_indices)
        option = Option(
            -1,
            obs_dim=g.obs_dim,
            action_dim=g.action_dim,
            goal_test=g.goal_test,
            parent=target,
            hidden=g.hidden,
            observation_key=g.observation_key,
            action_key=g.action_key,
            device=g.positive_states.device,
            **kwargs,
        )
        self.pending.append(option)
        return option

    def add(self, option: Option) -> int:
        """Move a pending option into the set; returns its new index. Listeners (learners) are told."""
        if option in self.pending:
            self.pending.remove(option)
        option.index = len(self.options)
        self.options.append(option)
        for listener in self._listeners:
            listener(option)
        return option.index

    def discard_pending(self) -> None:
        """Drop every option still gestating (chaining is over)."""
        self.pending.clear()

    def register_listener(self, fn: Callable[[Option], None]) -> None:
        """Call ``fn(option)`` whenever an option joins the set."""
        self._listeners.append(fn)

    # ------------------------------------------------------------------ A.1
    def siblings(self, option: Option) -> list[Option]:
        """Joined options that target the same event as ``option``."""
        return [o for o in self.children(option.parent, include_pending=False) if o is not option]

    def filter_positives(self, option: Option, states: torch.Tensor) -> torch.Tensor:
        """Appendix A.1, rule 1: keep only the states outside every existing sibling's initiation set."""
        keep = torch.ones(states.shape[:-1], dtype=torch.bool, device=states.device)
        for sib in self.siblings(option):
            if sib.initiation_classifier is not None and sib.initiation_classifier.is_fitted:
                keep &= ~sib.initiation(states)
        return states[keep]

    def sibling_negatives(self, option: Option) -> torch.Tensor:
        """Appendix A.1, rule 2: the positive examples of ``option``'s siblings, as negatives for ``option``."""
        parts = [s.positive_states for s in self.siblings(option)]
        if not parts:
            return option.negative_states.new_zeros(0, option.obs_dim)
        return torch.cat(parts)

    def covers(self, obs: torch.Tensor) -> torch.Tensor:
        """Whether each state lies inside some learned option's initiation set (when chaining stops)."""
        learned = [o for o in self.learned_options if o.phase == OptionPhase.DONE]
        if not learned:
            return torch.zeros(obs.shape[:-1], dtype=torch.bool, device=obs.device)
        return torch.stack([o.initiation(obs) for o in learned], -1).any(-1)

    def extra_repr(self) -> str:
        return f"n_options={len(self.options)}, pending={len(self.pending)}, branching_factor={self.branching_factor}"
