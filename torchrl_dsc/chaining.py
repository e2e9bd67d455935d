"""Algorithm 1 of the paper (appendix A.5): gestation, initiation period, child options, when chaining stops.

The :class:`SkillChainer` watches the collector's batches and grows the skill tree:

1. *Gestation* (section 3.3): every option in ``option_set.pending`` waits for N trajectories that trigger its
   termination region (the task goal for the goal option, the parent's initiation set otherwise). An episode is one
   trajectory: it contributes at most ``hits_per_episode`` hits (default 1, as the original code's
   ``uo_episode_terminated``), over all pending options. The last K states before each hit become positive
   examples (minus the states inside an existing sibling, appendix A.1 rule 1); the SMDP decision under way at the
   hit is remembered for the optimistic initial Q-value (section 3.2).
2. After N hits the option's one-class SVM is fitted, its DDPG starts as a copy of the global option's, it joins
   the :class:`~torchrl_dsc.modules.OptionSet` and the policy over options gets an optimistic output.
3. *Initiation period*: for the next ``initiation_period`` episodes in which it ran, the option executes whenever
   it is admissible (the collector forces it); successful executions add their states as positives, time-outs add
   their start state as a negative. Then a two-class SVM is fitted (with the siblings' positives as extra negatives,
   appendix A.1 rule 2) and, as in the original code, a one-class SVM is refitted on the positives it accepts (an
   RBF SVC alone can call everything far from the data "inside"); the classifier is fixed and the option is done.
4. A done option gets a child that targets its initiation set (Algorithm 1's ``create_child_option``). In a
   skill tree (B > 1) it gets none if that set holds a start state: that chain has reached its start ("until a
   learned initiation set classifier contains the start state", section 3.3), and branches reach the other starts.
   A chain (B = 1) has no branches, so it goes on until every start is covered. Chaining stops once every start
   state lies in a done option's initiation set; options still gestating are then dropped.
5. *Skill trees* (B > 1, section 3.4 and appendix A.1): an event (the goal, or a done option's initiation set)
   whose children are all done and number fewer than B gets another child when a trajectory reaches the event
   from a part of the state space no skill covers yet: the state just before the hit lies in no learned option's
   initiation set ("it creates a new option to target such a salient event", section 3). That hit is the new
   option's first. While it gestates, a hit counts for it only if it too comes from outside every learned
   option's set, and rule 1 of A.1 removes the states inside its siblings' sets from its positives. (Counting
   hits from outside the siblings' sets alone, the paper's silence read literally, let a walk backwards from a
   parent's set into its child's set branch the child, and E-Maze trees grew dozens of skills.) So the tree
   branches where trajectories from different starts reach an option from different sides (Figure 4c), and there
   is at most one untrained option per event, as Algorithm 1 keeps one untrained option per chain.

Where the paper is silent we chose (and document here): the initiation period counts the episodes in which the
option was executed at least once; a hit is the transition into the target region (beta(s') and not beta(s)).
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable

import torch
from tensordict import TensorDictBase

from torchrl_dsc.modules.option import Option, OptionPhase
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.objectives.smdp_dqn import SMDPQLearner

__all__ = ["SkillChainer"]

log = logging.getLogger(__name__)


class SkillChainer:
    """Discovers options backward from the goal (Algorithm 1).

    Args:
        option_set: the skill tree; its ``option_kwargs`` configure new options.
        q_learner: the policy over options' learner; gets a new optimistic output for each option that joins.
        join: called with each option that joins the set: gives it a learner whose networks start as copies of the
            global option's (section 3.2), e.g. :meth:`torchrl_dsc.agent.DSCAgent.join`.
        start_observations: ``[n_starts, obs_dim]`` start states; chaining stops when all are covered.
        gestation_period: N, hits needed before an option's classifier is learned (Table 3).
        initiation_period: episodes of two-class refinement (Table 3; 0: skip).
        buffer_length: K, the states before each hit kept as positives (Table 3).
        max_skills: cap on learned options, for the paper's Figure 5 ablation only; None (default) = no cap.
        n_envs: number of envs in the collector's batches.
        min_positives: the fewest positives (after A.1 filtering) a hit must contribute to count.
        hits_per_episode: the most gestation hits one env's episode contributes, over all pending options (None: no
            limit). With 1, an option that just joined cannot get a child from the states that made it, later in the
            same trajectory.
        observation_key: the observation entry of the collector's batches.
    """

    def __init__(
        self,
        option_set: OptionSet,
        q_learner: SMDPQLearner,
        join: Callable[[Option], None],
        start_observations: torch.Tensor,
        gestation_period: int = 5,
        initiation_period: int = 1,
        buffer_length: int = 20,
        max_skills: int | None = None,
        n_envs: int = 1,
        min_positives: int = 1,
        observation_key: str = "observation",
        hits_per_episode: int | None = 1,
    ) -> None:
        if gestation_period < 1:
            raise ValueError(f"SkillChainer: gestation_period must be >= 1, got {gestation_period}")
        if initiation_period < 0:
            raise ValueError(f"SkillChainer: initiation_period must be >= 0, got {initiation_period}")
        if buffer_length < 1:
            raise ValueError(f"SkillChainer: buffer_length must be >= 1, got {buffer_length}")
        if hits_per_episode is not None and hits_per_episode < 1:
            raise ValueError(f"SkillChainer: hits_per_episode must be >= 1 or None, got {hits_per_episode}")
        if max_skills is not None and max_skills < 0:
            raise ValueError(f"SkillChainer: max_skills must be >= 0 or None, got {max_skills}")
        self.option_set = option_set
        self.q_learner = q_learner
        self.join = join
        self.start_observations = torch.as_tensor(start_observations, dtype=torch.float32)
        self.gestation_period = int(gestation_period)
        self.initiation_period = int(initiation_period)
        self.buffer_length = int(buffer_length)
        self.max_skills = max_skills
        self.min_positives = int(min_positives)
        self.n_envs = int(n_envs)
        self.observation_key = observation_key
        self.finished = False
        self.hits_per_episode = hits_per_episode
        self._history: list[deque[torch.Tensor]] = [deque(maxlen=self.buffer_length) for _ in range(self.n_envs)]
        self._episode_hits = [0] * self.n_envs
        self._executed: list[set[int]] = [set() for _ in range(self.n_envs)]
        self.events: list[dict] = []  # what happened, for logs: {"event": "joined", "option": 3, ...}
        self._branch_cache: tuple[int, list[Option | None]] | None = None
        if not self.option_set.pending and not self.option_set.learned_options:
            self._create(None)

    # ------------------------------------------------------------------ public
    @property
    def n_skills(self) -> int:
        return len(self.option_set.learned_options)

    def observe(self, batch: TensorDictBase) -> list[int]:
        """Process one collector batch; returns the envs whose episode ended in it (in order of time)."""
        primitive = batch.get("primitive")
        smdp = batch.get("smdp")
        if smdp.batch_size.numel():
            self._label_initiation_period(smdp)
        ended: list[int] = []
        for t in range(primitive.shape[1]):
            step = primitive[:, t]
            if not self.finished and (self.option_set.pending or self.option_set.branching_factor > 1):
                self._gestation_step(step)
            done = step.get(("next", "done")).reshape(self.n_envs)
            option = step.get("option")
            for e in range(self.n_envs):
                self._executed[e].add(int(option[e]))
            for e in done.nonzero().squeeze(-1).tolist():
                self._end_episode(e)
                ended.append(e)
        return ended

    def is_covered(self) -> bool:
        return bool(self.option_set.covers(self.start_observations).all())

    # ------------------------------------------------------------------ gestation
    def _event_mask(self, target: Option | None, obs: torch.Tensor, init: torch.Tensor) -> torch.Tensor:
        """Where ``obs`` lies in ``target``'s initiation set (``None``: the task goal)."""
        if target is None:
            return self.option_set.global_option.goal_test(obs)
        return init[:, target.index]

    def _target_mask(self, option: Option, obs: torch.Tensor, init: torch.Tensor) -> torch.Tensor:
        return self._event_mask(option.parent, obs, init)

    def _branch_targets(self) -> list[Option | None]:
        """Events that may get another child now: some children, all done, fewer than B (skill trees only).

        The answer changes only with the tree, and every change of the tree appends to :attr:`events`, so it is
        recomputed only then, not at every step."""
        key = len(self.events)
        if self._branch_cache is not None and self._branch_cache[0] == key:
            return self._branch_cache[1]
        out: list[Option | None] = []
        if self.option_set.branching_factor > 1 and self._room_for_more():
            targets = [None] + [o for o in self.option_set.learned_options if o.phase == OptionPhase.DONE]
            for target in targets:
                children = self.option_set.children(target)
                if (children and all(c.phase == OptionPhase.DONE for c in children)
                        and self.option_set.can_create_child(target)):
                    out.append(target)
        self._branch_cache = (key, out)
        return out

    def _inside_tree(self, init: torch.Tensor, e: int) -> bool:
        """Whether env ``e``'s state (its ``init`` row) lies in any joined learned option's initiation set."""
        return any(bool(init[e, o.index]) for o in self.option_set.learned_options if o.index < init.shape[-1])

    def _episode_spent(self, e: int) -> bool:
        """Whether env ``e``'s episode has contributed all the gestation hits it may (``hits_per_episode``)."""
        return self.hits_per_episode is not None and self._episode_hits[e] >= self.hits_per_episode

    def _is_branch(self, option: Option) -> bool:
        return any(c is not option for c in self.option_set.children(option.parent, include_pending=False))

    def _branch_step(self, obs: torch.Tensor, next_obs: torch.Tensor, init: torch.Tensor,
                     next_init: torch.Tensor) -> None:
        for target in self._branch_targets():
            hits = self._event_mask(target, next_obs, next_init) & ~self._event_mask(target, obs, init)
            for e in hits.nonzero().squeeze(-1).tolist():
                if self._episode_spent(e):
                    continue  # (the branch's first hit could not count)
                if not self._inside_tree(init, e) and self._create(target, reason="branch") is not None:
                    log.info("a new branch towards %s: a hit from outside every skill's initiation set",
                             "the goal" if target is None else target.name)
                    break

    def _gestation_step(self, step: TensorDictBase) -> None:
        obs = step.get(self.observation_key)
        next_obs = step.get(("next", self.observation_key))
        init = step.get("initiation")
        next_init = step.get(("next", "initiation"))
        for e in range(self.n_envs):
            self._history[e].append(obs[e])
        self._branch_step(obs, next_obs, init, next_init)
        for option in list(self.option_set.pending):
            if option.phase != OptionPhase.GESTATION:
                continue
            before = self._target_mask(option, obs, init)
            after = self._target_mask(option, next_obs, next_init)
            for e in (after & ~before).nonzero().squeeze(-1).tolist():
                if self._episode_spent(e):
                    continue
                if self._is_branch(option) and self._inside_tree(init, e):
                    continue  # a branch learns only where no skill applies yet (see the module docstring)
                positives = torch.stack(list(self._history[e]))
                positives = self.option_set.filter_positives(option, positives)
                if len(positives) < self.min_positives:
                    continue
                option.add_examples(positives=positives)
                option.add_triggers(step.get("segment_observation")[e : e + 1], step.get("option")[e : e + 1])
                option.gestation_hits += 1
                self._episode_hits[e] += 1
                if option.gestation_hits >= self.gestation_period:
                    self._end_gestation(option)
                    break
        done = step.get(("next", "done")).reshape(self.n_envs)
        for e in done.nonzero().squeeze(-1).tolist():
            self._history[e].clear()
            self._episode_hits[e] = 0

    def _end_gestation(self, option: Option) -> None:
        option.classifier.fit_one_class(option.positive_states)
        value = self.q_learner.policy.optimistic_value(option.trigger_states, option.trigger_options)
        option.init_networks_from(self.option_set.global_option)
        index = self.option_set.add(option)
        self.join(option)
        q_index = self.q_learner.on_option_added(value)
        if q_index != index:
            raise RuntimeError(f"SkillChainer: option {index} got output {q_index} in the policy over options")
        option.phase = OptionPhase.INITIATION_PERIOD
        self.events.append({"event": "joined", "option": index, "parent": option.parent_index,
                            "positives": len(option.positive_states), "initial_q": value})
        log.info("option %d joined (parent %d, %d positives, initial Q %.3f)", index, option.parent_index,
                 len(option.positive_states), value)
        if self.initiation_period == 0:
            self._end_initiation(option)

    # ------------------------------------------------------------------ initiation period
    def _label_initiation_period(self, smdp: TensorDictBase) -> None:
        starts = smdp[smdp.get("segment_offset") == 0]
        for r in range(starts.shape[0]):
            index = int(starts.get("option")[r])
            option = self.option_set[index]
            if option.is_global:
                continue
            option.executions += 1
            success = bool(starts.get("success")[r])
            option.successes += int(success)
            if option.phase != OptionPhase.INITIATION_PERIOD:
                continue
            if success:
                seg = smdp.get("segment_id") == starts.get("segment_id")[r]
                option.add_examples(positives=smdp.get(self.observation_key)[seg])
            elif bool(starts.get("timed_out")[r]):
                option.add_examples(negatives=starts.get(self.observation_key)[r : r + 1])

    def _end_episode(self, env: int) -> None:
        for index in self._executed[env]:
            option = self.option_set[index]
            if option.phase == OptionPhase.INITIATION_PERIOD:
                option.initiation_episodes += 1
                if option.initiation_episodes >= self.initiation_period:
                    self._end_initiation(option)
        self._executed[env] = set()

    def _end_initiation(self, option: Option) -> None:
        negatives = torch.cat([option.negative_states, self.option_set.sibling_negatives(option)])
        # As the original code: the SVC picks the positives, a one-class SVM around them keeps the set bounded.
        option.classifier.fit_two_class(option.positive_states, negatives, refit_one_class=True)
        self.option_set.refresh()  # the masks now use the refitted set
        option.phase = OptionPhase.DONE
        self.events.append({"event": "done", "option": option.index,
                            "classifier": option.classifier.kind_name,
                            "positives": len(option.positive_states), "negatives": len(negatives)})
        log.info("option %d done (%s classifier, %d positives, %d negatives)", option.index,
                 option.classifier.kind_name, len(option.positive_states), len(negatives))
        self._expand(option)

    # ------------------------------------------------------------------ growth
    def _room_for_more(self) -> bool:
        if self.max_skills is None:
            return True
        return len(self.option_set.learned_options) + len(self.option_set.pending) < self.max_skills

    def _create(self, target: Option | None, reason: str = "chain") -> Option | None:
        if not self._room_for_more() or not self.option_set.can_create_child(target):
            return None
        child = self.option_set.create_child(target)
        self.events.append({"event": "created", "parent": -1 if target is None else target.index, "reason": reason})
        return child

    def _expand(self, option: Option) -> None:
        if self.finished:  # an option that was in its initiation period when chaining finished: nothing to grow
            return
        if self.is_covered():
            self.finished = True
            dropped = len(self.option_set.pending)
            self.option_set.discard_pending()
            self.events.append({"event": "finished", "skills": self.n_skills, "dropped_pending": dropped})
            log.info("chaining finished: every start state is covered by %d skills", self.n_skills)
            return
        if self.option_set.branching_factor > 1 and bool(option.initiation(self.start_observations).any()):
            log.info("option %d holds a start state: its chain is complete", option.index)
            return
        self._create(option)  # further branches towards an event come from hits, in _branch_step

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {"finished": self.finished, "events": list(self.events)}

    def load_state_dict(self, state: dict) -> None:
        self.finished = bool(state["finished"])
        self.events = list(state["events"])
        self._branch_cache = None
