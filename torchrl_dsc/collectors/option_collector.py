"""OptionCollector: executes options in a TorchRL env and emits primitive and SMDP transitions."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import BaseCollector
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_dsc.collectors.noise import GaussianNoise, OUNoise
from torchrl_dsc.modules.option import Option, OptionPhase
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions

__all__ = ["GaussianNoise", "OUNoise", "OptionCollector"]


class OptionCollector(BaseCollector):
    """Runs Algorithm 1's option control loop in a (possibly batched) TorchRL env.

    At every step and for every env: if no option is executing, the policy over options picks one among the
    admissible options (:meth:`OptionSet.admissible <torchrl_dsc.modules.OptionSet.admissible>`, Eq. 2, then
    :meth:`PolicyOverOptions.select <torchrl_dsc.modules.PolicyOverOptions.select>`, Eq. 3); while exploring, an
    option still in its initiation period is executed whenever it is admissible, so that its executions label
    successes and time-outs (section 3.3). The executing option's actor gives the action, plus the exploration
    ``noise`` while exploring, clamped to [-1, 1]. The option ends when its termination holds at the next state, after
    its budget of ``T`` steps, or when the episode ends. Each env runs its own option. The env is stepped through
    ``step_and_maybe_reset`` (``step`` and ``step_mdp`` for :meth:`step_envs` without reset), so its transforms and
    hooks apply.

    Each yielded batch is a TensorDict with batch size ``[]`` holding:

    * ``"primitive"``, ``[n_envs, frames_per_batch]``: ``observation``, ``action``, ``option``, ``option_steps``
      (steps the option had run before this action), ``initiation`` (I_o(s) for every option, used to route the
      transition to every option whose initiation set holds s, appendix A.2), ``segment_observation`` (where the
      executing option started) and ``next`` with the env's entries plus ``initiation`` at s' and ``option_end``.
    * ``"smdp"``, ``[n_rows]``: for each option execution that ended in the batch, one row per visited state
      s_{t+i} (i = 0 .. tau-1): ``observation`` = s_{t+i}, ``option``, ``segment_offset`` = i,
      ``steps_to_next_obs`` = tau - i, ``("next", "reward")`` = sum_j gamma^j r_{t+i+j}, ``("next", "observation")``
      = s_{t+tau}, ``("next", "terminated")`` / ``"done"`` from the env, ``in_initiation`` = I_o(s_{t+i}),
      ``success`` (beta_o(s_{t+tau})), ``timed_out`` and ``segment_id``. Rows with offset 0 are the SMDP
      transitions of Eq. 4; rows with ``in_initiation`` are intra-option ones (appendix A.2).

    The masks are the option set's (:meth:`OptionSet.initiation_mask <torchrl_dsc.modules.OptionSet.initiation_mask>`
    of each state, once); call :meth:`invalidate_masks` after changing a classifier outside the
    :class:`~torchrl_dsc.chaining.SkillChainer`.

    Args:
        env: a TorchRL env with ``batch_size`` ``[]`` or ``[n_envs]``, an ``observation_key`` entry of the options'
            dtype (float32; a float64 one is refused at once, naming ``DoubleToFloat``), ``"reward"``, ``"done"``
            and ``"terminated"``; :func:`torchrl_dsc.envs.prepare_env` readies a gymnasium or TorchRL env.
        option_set, policy: the repertoire and the policy over options (None: a flat agent, whose global option
            acts at every step).
        frames_per_batch: primitive steps per env in each batch.
        total_frames: stop after this many frames over all envs (-1: never).
        gamma: discount used for the SMDP returns.
        noise: the exploration noise (:class:`GaussianNoise` by default, or :class:`OUNoise`: any object with
            ``perturb(option, actions)``, ``state_dict`` and ``load_state_dict``); ``explore=False`` turns off noise,
            epsilon and forced executions, and acts with the actors' deterministic outputs.
        observation_key: the observation entry.
        reset_td: entries for the first reset (e.g. ``start_index``).
        smdp_transitions: whether batches carry the SMDP transitions (``"smdp"``); ``False`` skips their
            bookkeeping and ``"smdp"`` is then an empty TensorDict. Default: only when there is a ``policy``.

    Examples:
        >>> from torchrl_dsc.envs import make_env
        >>> from torchrl_dsc.modules import Option, OptionSet, PolicyOverOptions
        >>> env = make_env("point_maze", seed=0)
        >>> info = env.task_info
        >>> o_G = Option(0, obs_dim=info.obs_dim, action_dim=info.action_dim, goal_test=info.goal_test,
        ...              classifier_indices=info.classifier_indices, is_global=True)
        >>> options = OptionSet(o_G, option_kwargs={"time_budget": 100})
        >>> collector = OptionCollector(env, options, PolicyOverOptions(info.obs_dim), frames_per_batch=5,
        ...                             total_frames=10)
        >>> [tuple(b["primitive"].batch_size) for b in collector]
        [(1, 5), (1, 5)]
    """

    def __init__(
        self,
        env: EnvBase,
        option_set: OptionSet,
        policy: PolicyOverOptions | None,
        frames_per_batch: int,
        total_frames: int = -1,
        gamma: float = 0.99,
        noise: GaussianNoise | None = None,
        explore: bool = True,
        observation_key: str = "observation",
        reset_td: TensorDictBase | None = None,
        smdp_transitions: bool | None = None,
    ) -> None:
        super().__init__()
        if frames_per_batch < 1:
            raise ValueError(f"OptionCollector: frames_per_batch must be >= 1, got {frames_per_batch}")
        if env.batch_size.numel() > 1 and len(env.batch_size) != 1:
            raise ValueError(f"OptionCollector: env batch_size must be [] or [n_envs], got {env.batch_size}")
        self.env = env
        self.option_set = option_set
        self.policy = policy
        self.frames_per_batch = int(frames_per_batch)
        self.requested_frames_per_batch = self.frames_per_batch
        self.total_frames = int(total_frames)
        self.gamma = float(gamma)
        self.noise = noise if noise is not None else GaussianNoise()
        self.explore = bool(explore)
        self.observation_key = observation_key
        self.smdp_transitions = policy is not None if smdp_transitions is None else bool(smdp_transitions)
        self._batched = len(env.batch_size) == 1
        self.n_envs = int(env.batch_size.numel()) if self._batched else 1
        self.frames = 0
        self._segment_counter = 0
        self.reset_options: dict[str, torch.Tensor] = {}
        self.reset(reset_td)

    # ------------------------------------------------------------------ state
    def reset(self, reset_td: TensorDictBase | None = None) -> None:
        """Reset the envs and forget any executing option (starts new episodes)."""
        self.option_set.refresh()
        self._td = self.env.reset(reset_td.clone()) if reset_td is not None else self.env.reset()
        n = self.n_envs
        obs = self.current_observation
        self._check_observation(obs)
        self._option = torch.full((n,), -1, dtype=torch.long)  # the executing option of each env (-1: none)
        self._option_steps = torch.zeros(n, dtype=torch.long)
        self._segment_obs = obs.clone()  # where each env's execution started
        self._segment: list[list[tuple[torch.Tensor, float]]] = [[] for _ in range(n)]  # (state, reward) so far
        self._init = self.option_set.initiation_mask(obs)  # I_o of the current states

    def _check_observation(self, obs: torch.Tensor) -> None:
        """Refuse observations the options' networks cannot read, naming the fix (rather than failing in a matmul
        at the first action)."""
        g = self.option_set.global_option
        param = next(g.actor.parameters(), None) if g.actor is not None else None
        if param is not None and obs.dtype != param.dtype:
            raise TypeError(
                f"OptionCollector: the env's {self.observation_key!r} is {obs.dtype} and the options' networks are "
                f"{param.dtype}: cast the observations, e.g. TransformedEnv(env, DoubleToFloat()) from torchrl.envs "
                "(gymnasium's observations are float64 by default; torchrl_dsc.envs.prepare_env does this)")
        if obs.ndim != 2 or obs.shape[-1] != g.obs_dim:
            raise ValueError(f"OptionCollector: the env's {self.observation_key!r} has shape {list(obs.shape[1:])} "
                             f"per env, the options expect a vector of obs_dim={g.obs_dim}")

    @property
    def current_observation(self) -> torch.Tensor:
        """The observation the next step acts on, ``[n_envs, obs_dim]``."""
        return self._observation(self._td)

    def _observation(self, td: TensorDictBase) -> torch.Tensor:
        obs = td.get(self.observation_key)
        return obs if self._batched else obs.unsqueeze(0)

    def set_reset_options(self, **options: torch.Tensor | bool | int) -> None:
        """Entries written into the root tensordict so that the env's automatic resets see them.

        E.g. ``set_reset_options(uniform_start=True)`` for Ant-Maze's first episodes (appendix A.3); call with
        ``uniform_start=False`` to turn it off.
        """
        for key, value in options.items():
            self.reset_options[key] = torch.as_tensor(value)

    def invalidate_masks(self) -> None:
        """Rebuild the option set's masks (:meth:`OptionSet.refresh <torchrl_dsc.modules.OptionSet.refresh>`) and
        this collector's mask of the current states: call it after an option's classifier changed."""
        self.option_set.refresh()
        self._init = self.option_set.initiation_mask(self.current_observation)

    # ------------------------------------------------------------------ one step
    def _choose_options(self, obs: torch.Tensor, need: torch.Tensor) -> None:
        """Start a new execution in the envs ``need`` (bool ``[n_envs]``)."""
        idx = need.nonzero().squeeze(-1)
        if self.policy is None:  # a flat agent: the global option is the only option, nothing to choose
            if len(self.option_set) != 1:
                raise RuntimeError(f"OptionCollector: {len(self.option_set)} options but no policy over options")
            choice = torch.zeros(len(idx), dtype=torch.long)
        else:
            admissible = self.option_set.admissible(obs[idx], self._init[idx])
            choice = self.policy.select(obs[idx], admissible, explore=self.explore).to(self._option.device)
            if self.explore:
                self.policy.step_exploration(len(idx))
                # Options in their initiation period run whenever admissible, to label successes and time-outs.
                for option in self.option_set.learned_options:
                    if option.phase == OptionPhase.INITIATION_PERIOD:
                        choice = torch.where(admissible[:, option.index], option.index, choice)
        self._option[idx] = choice
        self._option_steps[idx] = 0
        self._segment_obs = torch.where(need.unsqueeze(-1), obs, self._segment_obs)  # (a new tensor: see step_envs)
        for e in idx.tolist():
            self._segment[e] = []

    def _option_action(self, option: Option, obs: torch.Tensor) -> torch.Tensor:
        """``option``'s actions for ``obs`` ``[n, obs_dim]``: its actor, plus its noise while exploring, clamped."""
        actor = option.actor
        if actor is None:
            raise RuntimeError(f"OptionCollector: {option.name} has no policy yet (phase {option.phase.name})")
        param = next(actor.parameters(), None)
        x = obs if param is None or param.device == obs.device else obs.to(param.device)
        if (isinstance(actor, TensorDictModule) and not isinstance(actor, TensorDictSequential)
                and list(actor.in_keys) == [self.observation_key] and len(actor.out_keys) == 1):
            a = actor.module(x)  # a deterministic one-key actor: its network
        else:
            kind = ExplorationType.RANDOM if self.explore else ExplorationType.DETERMINISTIC
            with set_exploration_type(kind):
                a = actor(TensorDict({self.observation_key: x}, [len(x)])).get(option.action_key)
        if self.explore:
            a = self.noise.perturb(option.index, a)
        return a.clamp(-1.0, 1.0).to(obs)

    def _act(self, obs: torch.Tensor) -> torch.Tensor:
        if self.n_envs == 1:
            return self._option_action(self.option_set[int(self._option[0])], obs)
        action = torch.empty(self.n_envs, self.option_set.global_option.action_dim, dtype=obs.dtype)
        for k in self._option.unique().tolist():
            rows = (self._option == k).nonzero().squeeze(-1)
            action[rows] = self._option_action(self.option_set[k], obs[rows])
        return action

    @torch.no_grad()
    def step_envs(self, auto_reset: bool = True, lead: tuple[int, ...] = ()) -> tuple[TensorDict, list[TensorDict]]:
        """One step of every env: the primitive transitions (batch ``[n_envs, *lead]``, each leaf with ``lead``
        dimensions of size 1 after the env one) and the SMDP rows of the executions that ended.

        ``auto_reset=False``: no automatic reset (test rollouts that stop at the episode's end); the next step then
        starts from the last observation.
        """
        option_set, n = self.option_set, self.n_envs
        if self._init.shape[-1] != len(option_set):  # options joined since the last step
            self._init = option_set.initiation_mask(self.current_observation)
        td = self._td
        for key, value in self.reset_options.items():
            td.set(key, value.expand(td.batch_size).clone())
        obs = self._observation(td)
        need = self._option < 0
        if bool(need.any()):
            self._choose_options(obs, need)
        action = self._act(obs)
        td.set(option_set.global_option.action_key, action if self._batched else action[0])
        if auto_reset:
            out, next_td = self.env.step_and_maybe_reset(td)
        else:
            out = self.env.step(td)
            next_td = step_mdp(out)
        nxt = out.get("next")
        next_obs = self._observation(nxt)
        next_init = option_set.initiation_mask(next_obs)
        option, option_steps = self._option, self._option_steps
        beta = option_set.termination_mask(next_obs, next_init).gather(-1, option.unsqueeze(-1)).squeeze(-1)
        done = nxt.get("done").reshape(n)
        steps_after = option_steps + 1
        timed_out = steps_after >= torch.tensor([option_set[k].time_budget for k in option.tolist()])
        end = beta | timed_out | done
        # The step's entries, each [n_envs, *lead, ...]; the tensors are this step's own (later steps make new ones).
        def shaped(t: torch.Tensor) -> torch.Tensor:
            return t.reshape(n, *lead, *t.shape[1:])

        entries = {key: shaped(value if self._batched else value.unsqueeze(0)) for key, value in nxt.items()}
        entries.update(initiation=shaped(next_init), option_end=shaped(end))
        size = torch.Size([n, *lead])
        primitive = TensorDict(
            {
                self.observation_key: shaped(obs),
                option_set.global_option.action_key: shaped(action),
                "option": shaped(option),
                "option_steps": shaped(option_steps),
                "initiation": shaped(self._init),
                "segment_observation": shaped(self._segment_obs),
                "next": TensorDict(entries, batch_size=size),
            },
            batch_size=size,
            device=nxt.device,
        )
        smdp_rows: list[TensorDict] = []
        if self.smdp_transitions:
            reward = nxt.get("reward").reshape(n).tolist()
            terminated = nxt.get("terminated").reshape(n)
            for e in range(n):
                self._segment[e].append((obs[e], reward[e]))
            for e in end.nonzero().squeeze(-1).tolist():
                smdp_rows.append(self._segment_rows(e, int(option[e]), next_obs[e], bool(terminated[e]),
                                                    bool(done[e]), bool(beta[e]), bool(timed_out[e] & ~beta[e])))
        self._option = torch.where(end, -1, option)
        self._option_steps = torch.where(end, 0, steps_after)
        self._td = next_td
        if auto_reset and bool(done.any()):  # the next step starts from a fresh state where an episode ended
            rows = done.nonzero().squeeze(-1)
            next_init = next_init.clone()
            next_init[rows] = option_set.initiation_mask(self._observation(next_td)[rows])
        self._init = next_init
        self.frames += n
        return primitive, smdp_rows

    def _segment_rows(self, e: int, option: int, next_obs: torch.Tensor, terminated: bool, done: bool,
                      success: bool, timed_out: bool) -> TensorDict:
        """The SMDP rows of env ``e``'s execution of ``option`` that just ended in ``next_obs``."""
        segment = self._segment[e]
        states = torch.stack([s for s, _ in segment])
        rewards = torch.tensor([r for _, r in segment], dtype=torch.float32).tolist()  # float32, as stored
        n = len(rewards)
        # Discounted suffix sums R_i = sum_{j >= i} gamma^(j - i) r_j, in double precision, stored as float32.
        returns = [0.0] * n
        acc = 0.0
        for i in range(n - 1, -1, -1):
            acc = rewards[i] + self.gamma * acc
            returns[i] = acc
        seg_id = self._segment_counter
        self._segment_counter += 1
        self._segment[e] = []
        device = states.device
        offsets = torch.arange(n, device=device)
        return TensorDict(
            {
                self.observation_key: states,
                "option": torch.full((n,), option, dtype=torch.long, device=device),
                "segment_offset": offsets,
                "segment_id": torch.full((n,), seg_id, dtype=torch.long, device=device),
                "steps_to_next_obs": (n - offsets).unsqueeze(-1),
                "in_initiation": self.option_set[option].initiation(states).to(device),
                "success": torch.full((n,), success, device=device),
                "timed_out": torch.full((n,), timed_out, device=device),
                "next": {
                    self.observation_key: next_obs.expand(n, -1).clone(),
                    "reward": torch.tensor(returns, dtype=torch.float32, device=device).unsqueeze(-1),
                    "terminated": torch.full((n, 1), terminated, device=device),
                    "done": torch.full((n, 1), done, device=device),
                },
            },
            batch_size=[n],
        )

    # ------------------------------------------------------------------ iteration
    def rollout_batch(self) -> TensorDictBase:
        """Collect one batch of ``frames_per_batch`` steps per env."""
        if self.explore and self.policy is not None:  # epsilon in primitive steps, where that is its unit
            self.policy.step_frames(self.frames_per_batch * self.n_envs)
        if self.frames_per_batch == 1:
            primitive, smdps = self.step_envs(lead=(1,))
        else:
            steps = [self.step_envs() for _ in range(self.frames_per_batch)]
            primitive = torch.stack([p for p, _ in steps], dim=1)
            smdps = [row for _, rows in steps for row in rows]
        smdp = smdps[0] if len(smdps) == 1 else torch.cat(smdps) if smdps else TensorDict({}, batch_size=[0])
        return TensorDict({"primitive": primitive, "smdp": smdp}, batch_size=[])

    def iterator(self) -> Iterator[TensorDictBase]:
        while self.total_frames < 0 or self.frames < self.total_frames:
            yield self.rollout_batch()

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        return self.env.set_seed(seed, static_seed=static_seed)

    def shutdown(self, *args, **kwargs) -> None:
        if not self.env.is_closed:
            self.env.close()

    def update_policy_weights_(self, *args, **kwargs) -> None:
        """The collector runs the learner's own modules in-process: there are no weights to send."""

    def state_dict(self) -> dict:
        return {"frames": self.frames, "noise": self.noise.state_dict(), "segment_counter": self._segment_counter}

    def load_state_dict(self, state_dict: dict) -> None:
        self.frames = int(state_dict["frames"])
        self.noise.load_state_dict(state_dict["noise"])
        self._segment_counter = int(state_dict["segment_counter"])
