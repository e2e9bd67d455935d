"""One option o = (I_o, pi_o, beta_o, T) of deep skill chaining (paper sections 2.1, 3.1, 3.2; appendix A.6)."""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from enum import IntEnum
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase

from torchrl_dsc.modules._utils import resize_buffers_for_load
from torchrl_dsc.modules.initiation import InitiationClassifier
from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic

if TYPE_CHECKING:
    from torchrl_dsc.envs.base import GoalTest

__all__ = ["Option", "OptionPhase"]

REWARD_TYPES = ("sparse", "dense")
#: the counters of an option, each a 0-d long buffer of that name (``option.gestation_hits`` ...)
COUNTERS = ("gestation_hits", "initiation_episodes", "executions", "successes")


class OptionPhase(IntEnum):
    """Where an option is in its life (paper section 3.3)."""

    GESTATION = 0  #: collecting the N trajectories that trigger its termination; no classifier, no policy yet
    INITIATION_PERIOD = 1  #: one-class classifier fitted; executions label successes and time-outs
    DONE = 2  #: classifier fixed; a full member of the repertoire


class Option(TensorDictModuleBase):
    """An option: initiation classifier I_o, policy pi_o (a DDPG actor and critic), termination beta_o, budget T.

    The termination beta_o of a learned option is its parent's initiation set (skill chaining: beta_{o_i} =
    I_{o_{i-1}}); an option without a parent targets the task goal 1_g. The global option (``is_global=True``)
    initiates everywhere, terminates at the task goal and runs for one step (T = 1).

    As a TensorDict module the option reads ``observation`` and writes ``action`` with its actor.

    Its own reward (:meth:`reward`) for a transition ``(s, a, s')``: ``sparse`` gives ``subgoal_reward`` when
    beta_o(s') holds and ``step_penalty`` otherwise (section 3.1); ``dense`` gives 0 when beta_o(s') holds and
    otherwise the negative distance of s' to the target: ``-||s' - g||`` for the task goal, and the parent
    classifier's signed decision value (negative outside its set) for a parent option. This is the text of appendix
    A.6 ("the negative distance from the state to the parent option's initiation classifier"); Eq. 5's printed
    minus sign in front of ``decision_function`` would reward moving away from the target, so we follow the text.

    Args:
        index: position in the :class:`~torchrl_dsc.modules.OptionSet` (0 is the global option).
        obs_dim, action_dim: observation and action sizes.
        goal_test: the task's batched goal indicator 1_g (``obs -> bool``), with a ``distance`` method for the dense
            reward.
        classifier_indices: observation entries the initiation classifier uses (appendix A.7).
        parent: the option whose initiation set is this option's termination, or None for the task goal.
        time_budget: T, the most steps one execution may take (Table 3); forced to 1 for the global option.
        is_global: build the global option o_G.
        reward_type: ``"sparse"`` or ``"dense"``.
        subgoal_reward, step_penalty: the sparse reward's two values.
        nu, gamma, separate_indicators: the initiation classifier's settings (see :class:`InitiationClassifier`).
        hidden: hidden sizes of actor and critic (Table 2: 400, 300).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_dsc.envs import GoalTest
        >>> from torchrl_dsc.modules import Option
        >>> goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
        >>> o_G = Option(0, obs_dim=6, action_dim=2, goal_test=goal, classifier_indices=(0, 1), is_global=True)
        >>> o_g = Option(1, obs_dim=6, action_dim=2, goal_test=goal, classifier_indices=(0, 1), time_budget=100)
        >>> o_g.init_networks_from(o_G)
        >>> td = o_g(TensorDict({"observation": torch.zeros(3, 6)}, [3]))
        >>> td["action"].shape
        torch.Size([3, 2])
        >>> r, done = o_g.reward(torch.tensor([[0.0, 8.2, 0, 0, 0, 0], [0.0, 0.0, 0, 0, 0, 0]]))
        >>> r.tolist(), done.tolist()
        ([0.0, -1.0], [True, False])
    """

    positive_states: torch.Tensor
    negative_states: torch.Tensor
    trigger_states: torch.Tensor
    trigger_options: torch.Tensor
    gestation_hits: torch.Tensor
    initiation_episodes: torch.Tensor
    executions: torch.Tensor
    successes: torch.Tensor

    def __init__(
        self,
        index: int,
        *,
        obs_dim: int,
        action_dim: int,
        goal_test: GoalTest | Callable[[torch.Tensor], torch.Tensor],
        classifier_indices: Sequence[int],
        parent: Option | None = None,
        time_budget: int = 100,
        is_global: bool = False,
        reward_type: str = "sparse",
        subgoal_reward: float = 0.0,
        step_penalty: float = -1.0,
        nu: float = 0.1,
        gamma: float | str = "scale",
        separate_indicators: bool = True,
        hidden: Sequence[int] = (400, 300),
        observation_key: str = "observation",
        action_key: str = "action",
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"Option: reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        if int(time_budget) < 1:
            raise ValueError(f"Option: time_budget must be >= 1, got {time_budget}")
        if is_global and parent is not None:
            raise ValueError("Option: the global option has no parent (its termination is the task goal)")
        self.in_keys = [observation_key]
        self.out_keys = [action_key]
        self.observation_key, self.action_key = observation_key, action_key
        self.index = int(index)
        self.obs_dim, self.action_dim = int(obs_dim), int(action_dim)
        self.goal_test = goal_test
        self.is_global = bool(is_global)
        self.time_budget = 1 if is_global else int(time_budget)
        self.reward_type = reward_type
        self.subgoal_reward, self.step_penalty = float(subgoal_reward), float(step_penalty)
        self.hidden = tuple(int(h) for h in hidden)
        self.classifier_indices = tuple(int(i) for i in classifier_indices)
        # The parent is referenced, not owned: its parameters live in the OptionSet's module list.
        self.__dict__["parent"] = parent
        self.initiation_classifier = None if is_global else InitiationClassifier(
            classifier_indices, nu=nu, gamma=gamma, separate_indicators=separate_indicators)
        if self.initiation_classifier is not None and device is not None:
            self.initiation_classifier.to(device)
        self.actor: TensorDictModule | None = None
        self.critic: TensorDictModule | None = None
        phase = OptionPhase.DONE if is_global else OptionPhase.GESTATION
        self.register_buffer("_phase", torch.tensor(int(phase), dtype=torch.long))
        # What the chaining logic learned the classifier from (kept for plots, sibling rules and checkpoints).
        self.register_buffer("positive_states", torch.zeros(0, self.obs_dim))
        self.register_buffer("negative_states", torch.zeros(0, self.obs_dim))
        # SMDP decisions (start state, executing option) whose execution triggered this option's termination:
        # the max of Q over them initialises the option's output in the policy over options (section 3.2).
        self.register_buffer("trigger_states", torch.zeros(0, self.obs_dim))
        self.register_buffer("trigger_options", torch.zeros(0, dtype=torch.long))
        # What the chaining logic counts (0-d long buffers): termination hits during gestation, initiation-period
        # episodes, executions and successful executions.
        for name in COUNTERS:
            self.register_buffer(name, torch.zeros((), dtype=torch.long))
        self.register_load_state_dict_pre_hook(_prepare_load)
        if is_global:
            self.build_networks(device=device)

    # ------------------------------------------------------------------ identity
    @property
    def parent(self) -> Option | None:
        return self.__dict__["parent"]

    @property
    def classifier(self) -> InitiationClassifier:
        """The initiation classifier of a learned option (AttributeError for the global option, which has none)."""
        if self.initiation_classifier is None:
            raise AttributeError(f"{self.name} has no initiation classifier: it initiates everywhere")
        return self.initiation_classifier

    @property
    def parent_index(self) -> int:
        """The parent's index, or -1 when the option targets the task goal."""
        return -1 if self.parent is None else self.parent.index

    @property
    def phase(self) -> OptionPhase:
        return OptionPhase(int(self._phase))

    @phase.setter
    def phase(self, value: OptionPhase) -> None:
        self._phase.fill_(int(value))

    @property
    def name(self) -> str:
        return "global" if self.is_global else f"option_{self.index}"

    def add_examples(self, positives: torch.Tensor | None = None, negatives: torch.Tensor | None = None) -> None:
        """Append positive / negative example states (full observations) for the initiation classifier."""
        if positives is not None and len(positives):
            p = positives.detach().to(self.positive_states)
            self.positive_states = torch.cat([self.positive_states, p])
        if negatives is not None and len(negatives):
            n = negatives.detach().to(self.negative_states)
            self.negative_states = torch.cat([self.negative_states, n])

    def add_triggers(self, states: torch.Tensor, options: torch.Tensor) -> None:
        """Record SMDP decisions ``(s, o)`` whose execution triggered this option's termination."""
        self.trigger_states = torch.cat([self.trigger_states, states.detach().to(self.trigger_states)])
        self.trigger_options = torch.cat([self.trigger_options, options.detach().to(self.trigger_options)])

    # ------------------------------------------------------------------ networks
    def build_networks(self, device: torch.device | str | None = None) -> None:
        """Create a fresh actor and critic of the Table 2 sizes."""
        self.actor = make_ddpg_actor(self.obs_dim, self.action_dim, self.hidden, self.observation_key,
                                     self.action_key, device=device)
        self.critic = make_ddpg_critic(self.obs_dim, self.action_dim, self.hidden, self.observation_key,
                                       self.action_key, device=device)

    def init_networks_from(self, other: Option) -> None:
        """Start this option's actor and critic as copies of ``other``'s (section 3.2: of the global option)."""
        if other.actor is None or other.critic is None:
            raise RuntimeError(f"Option.init_networks_from: {other.name} has no networks to copy")
        self.actor = copy.deepcopy(other.actor)
        self.critic = copy.deepcopy(other.critic)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.actor is None:
            raise RuntimeError(f"{self.name} has no policy yet (phase {self.phase.name})")
        return self.actor(tensordict)

    # ------------------------------------------------------------- I_o and beta_o
    def initiation(self, obs: torch.Tensor) -> torch.Tensor:
        """I_o(obs) as a bool tensor ``[...]``: everywhere for the global option, nowhere while gestating."""
        if self.initiation_classifier is None:
            return torch.ones(obs.shape[:-1], dtype=torch.bool, device=obs.device)
        if not self.initiation_classifier.is_fitted:
            return torch.zeros(obs.shape[:-1], dtype=torch.bool, device=obs.device)
        return self.initiation_classifier(obs)

    def termination(self, obs: torch.Tensor) -> torch.Tensor:
        """beta_o(obs): the parent's initiation set, or the task goal 1_g for an option without a parent."""
        if self.parent is None:
            return self.goal_test(obs)
        return self.parent.initiation(obs)

    def reward(
        self, next_obs: torch.Tensor, termination: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The option's own reward and termination flag for transitions that land in ``next_obs``.

        ``termination``: beta_o(next_obs) already known (a bool tensor ``[...]``, e.g. the parent's column of the
        collector's ``("next", "initiation")`` mask), instead of evaluating it again."""
        done = self.termination(next_obs) if termination is None else termination
        if self.reward_type == "sparse":
            reward = torch.where(done, self.subgoal_reward, self.step_penalty).to(next_obs.dtype)
        else:
            if self.parent is None:
                distance = getattr(self.goal_test, "distance", None)
                if distance is None:
                    raise ValueError(f"{self.name}: the dense option reward needs a goal test with distance(obs)")
                reward = -distance(next_obs)
            else:
                reward = self.parent.classifier.decision_function(next_obs).clamp(max=0.0)
            reward = torch.where(done, torch.zeros_like(reward), reward).to(next_obs.dtype)
        return reward, done

    def extra_repr(self) -> str:
        return (
            f"index={self.index}, parent={self.parent_index}, T={self.time_budget}, phase={self.phase.name}, "
            f"reward={self.reward_type}"
        )


def _prepare_load(module: Option, state_dict: dict, prefix: str, *args) -> None:
    # Example and trigger states grow as the option learns: take the saved shapes before loading. A state written
    # before the counters had names holds them as one ``counters`` tensor, in COUNTERS' order.
    resize_buffers_for_load(
        module, state_dict, prefix, ("positive_states", "negative_states", "trigger_states", "trigger_options")
    )
    packed = state_dict.pop(prefix + "counters", None)
    if packed is not None:
        for name, value in zip(COUNTERS, packed):
            state_dict[prefix + name] = value.clone()
