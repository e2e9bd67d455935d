"""The option repertoire and skill tree (paper sections 3.2, 3.4; appendix A.1)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, cast

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from torchrl_dsc.modules.initiation import ClassifierBank
from torchrl_dsc.modules.option import Option, OptionPhase

__all__ = ["OptionSet"]


class OptionSet(TensorDictModuleBase):
    """The agent's option repertoire O, organised as a skill tree, writing the ``admissible`` mask of Eq. 2.

    ``options[0]`` is the global option. An option joins the set (and takes the next index, which is also its output
    in the policy over options) when its gestation ends; options still gestating are held in :attr:`pending` and
    have no index yet. Options are only ever appended, through :meth:`add`. Every option in the set contributes a column
    of ``admissible``::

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
        self.refresh()

    # ------------------------------------------------------------------ container
    def __len__(self) -> int:
        return len(self.options)

    def __getitem__(self, index: int) -> Option:
        return cast(Option, self.options[index])

    def __iter__(self) -> Iterator[Option]:
        return (cast(Option, o) for o in self.options)

    @property
    def global_option(self) -> Option:
        return cast(Option, self.options[0])

    @property
    def learned_options(self) -> list[Option]:
        """Every option in the set except the global one."""
        return [cast(Option, o) for o in self.options][1:]

    # ------------------------------------------------------------------ masks
    def refresh(self) -> None:
        """Rebuild the :class:`ClassifierBank` of the fitted options' classifiers and the tree's parent columns.

        :meth:`add` calls it; call it after refitting, reloading or replacing an option's classifier by hand (the
        :class:`~torchrl_dsc.chaining.SkillChainer` and the :class:`~torchrl_dsc.collectors.OptionCollector` do
        for theirs). Until then the masks refuse to run rather than use the old sets.
        """
        learned = self.learned_options
        #: what the bank was built from: each learned option's classifier object and its revision
        self._built_from = [(o.classifier, o.classifier.revision) for o in learned]
        fitted = [o for o in learned if o.classifier.is_fitted]
        self._bank = ClassifierBank([o.classifier for o in fitted]) if fitted else None
        self._bank_columns = [o.index for o in fitted]
        self._all_fitted = len(fitted) == len(learned)
        parents = self.parent_indices()
        self._parents = torch.tensor([0 if p is None else p for p in parents])
        self._roots = torch.tensor([p is None for p in parents])

    def _check_current(self) -> None:
        learned = self.learned_options
        if len(learned) != len(self._built_from) or any(
                o.classifier is not c or c.revision != r for o, (c, r) in zip(learned, self._built_from)):
            raise RuntimeError("OptionSet: an option's initiation classifier changed since the masks were built; "
                               "call OptionSet.refresh()")

    def initiation_mask(self, obs: torch.Tensor) -> torch.Tensor:
        """``I_o(obs)`` for every option in the set, ``[..., n_options]`` bool: the global column True, an unfitted
        option's False, the fitted options' from one :class:`ClassifierBank` call."""
        self._check_current()
        n = len(self.options)
        if self._bank is not None and self._all_fitted:
            return F.pad(self._bank(obs), (1, 0), value=True)
        mask = torch.zeros(*obs.shape[:-1], n, dtype=torch.bool, device=obs.device)
        mask[..., 0] = True
        if self._bank is not None:
            mask[..., self._bank_columns] = self._bank(obs)
        return mask

    def termination_mask(self, obs: torch.Tensor | None, initiation: torch.Tensor | None = None,
                         goal: torch.Tensor | bool | None = None) -> torch.Tensor:
        """``beta_o(obs)`` for every option in the set, ``[..., n_options]`` bool.

        A learned option's termination is its parent's initiation set, and an option without a parent (the global
        option, the goal's children) terminates at the task goal. ``initiation`` (:meth:`initiation_mask` of
        ``obs``) and ``goal`` (the global option's goal test of ``obs``: a bool tensor ``[...]``, or a Python bool
        for one observation) are reused when given; ``obs`` may then be None.
        """
        if initiation is None or goal is None:
            if obs is None:
                raise ValueError("OptionSet.termination_mask: obs is needed without initiation and goal")
            initiation = self.initiation_mask(obs) if initiation is None else initiation
            goal = self.global_option.goal_test(obs) if goal is None else goal
        parents, roots = self._parents.to(initiation.device), self._roots.to(initiation.device)
        selected = initiation.index_select(-1, parents)
        if isinstance(goal, bool):
            return selected.masked_fill_(roots, goal)
        return torch.where(roots, goal.unsqueeze(-1), selected)

    def parent_indices(self) -> list[int | None]:
        """Each option's parent index (None for an option that targets the task goal), as a Python list."""
        return [None if o.parent is None else o.parent.index for o in self]

    def admissible(self, obs: torch.Tensor | None, initiation: torch.Tensor | None = None,
                   goal: torch.Tensor | bool | None = None) -> torch.Tensor:
        """Eq. 2 for every option, ``[..., n_options]`` bool: ``I_o(s) and not beta_o(s)``; the global option is
        always admissible. ``initiation`` and ``goal`` as in :meth:`termination_mask`."""
        if initiation is None:
            if obs is None:
                raise ValueError("OptionSet.admissible: obs is needed without initiation")
            initiation = self.initiation_mask(obs)
        mask = initiation & ~self.termination_mask(obs, initiation, goal)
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
        self.refresh()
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
