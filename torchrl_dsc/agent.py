"""Everything a DSC agent learns, built from a config and a task (modules, learners, the skill chainer)."""

from __future__ import annotations

import functools
import math
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_dsc.chaining import SkillChainer
from torchrl_dsc.collectors.noise import GaussianNoise, OUNoise
from torchrl_dsc.data.replay import StagedReplayBuffer
from torchrl_dsc.data.routing import relabel_for_option, route_to_options, smdp_for_policy
from torchrl_dsc.envs.base import TaskInfo
from torchrl_dsc.modules.option import Option
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions
from torchrl_dsc.objectives.option_learner import TorchRLLearners, ddpg_loss, td3_loss
from torchrl_dsc.objectives.smdp_dqn import SMDPQLearner
from torchrl_dsc.objectives.stacked import StackedDDPG, StackedTD3

__all__ = ["OPTION_LEARNERS", "DSCAgent", "NonFiniteError", "make_option_learners"]

#: the back ends of the options' learning (``agent.learner``)
OPTION_LEARNERS = ("stacked", "torchrl")


class NonFiniteError(FloatingPointError):
    """NaN or inf in an observation or a loss.

    ``state_is_good`` says whether the agent is still untouched by it: a bad observation is caught before it is
    stored or learned from; a bad loss is caught after the update that produced it.
    """

    def __init__(self, message: str, state_is_good: bool) -> None:
        super().__init__(message)
        self.state_is_good = state_is_good


def make_option_learners(a: Any) -> StackedDDPG | TorchRLLearners:
    """The options' learners for an :class:`~torchrl_dsc.config.AgentConfig` ``a``: ``a.learner="stacked"``,
    :class:`~torchrl_dsc.objectives.StackedDDPG` / :class:`~torchrl_dsc.objectives.StackedTD3`; ``"torchrl"``,
    :class:`~torchrl_dsc.objectives.TorchRLLearners` on ``DDPGLoss`` / ``TD3Loss`` (``a.algorithm``). The two give
    equal updates."""
    kw = {"tau": a.tau, "actor_lr": a.actor_lr, "critic_lr": a.critic_lr, "critic_weight_decay": a.critic_weight_decay}
    td3 = {"policy_noise": a.policy_noise, "noise_clip": a.noise_clip}
    if a.learner == "stacked":
        if a.algorithm == "ddpg":
            return StackedDDPG(gamma=a.gamma, **kw)
        return StackedTD3(gamma=a.gamma, policy_delay=a.policy_delay, **td3, **kw)
    if a.algorithm == "ddpg":
        return TorchRLLearners(functools.partial(ddpg_loss, gamma=a.gamma), **kw)
    return TorchRLLearners(functools.partial(td3_loss, gamma=a.gamma, **td3), policy_delay=a.policy_delay, **kw)


class _LearnerSlot:
    """One option's replay buffer and learning state as the checkpoint code reads them (``agent.learners[k]``)."""

    def __init__(self, agent: DSCAgent, index: int) -> None:
        self.buffer = agent.buffers[index]
        self._learners, self._index = agent.option_learners, index

    def __len__(self) -> int:
        return len(self.buffer)

    def state_dict(self) -> dict:
        if isinstance(self._learners, TorchRLLearners):
            return self._learners[self._index].state_dict()
        return {"num_updates": self._learners.updates[self._index]}

    def load_state_dict(self, state: dict) -> None:
        if isinstance(self._learners, TorchRLLearners):
            self._learners[self._index].load_state_dict(state)
        elif "loss" in state:
            self._learners.load_learner_state(self._index, state)


class DSCAgent:
    """The global option, the skill tree, the policy over options, every option's learner and the chainer.

    With ``cfg.options.enabled = False`` it is a flat agent: the global option's DDPG (or TD3) alone, the paper's
    baseline, sharing every other part (networks, noise, env, evaluation).

    Attributes: ``option_set`` (:class:`~torchrl_dsc.modules.OptionSet`), ``policy``
    (:class:`~torchrl_dsc.modules.PolicyOverOptions`) and its learner ``q_learner``
    (:class:`~torchrl_dsc.objectives.SMDPQLearner`), ``option_learners`` (:func:`make_option_learners`), ``buffers``
    (each option's :class:`~torchrl_dsc.data.StagedReplayBuffer`, by index), ``noise`` and ``chainer``
    (:class:`~torchrl_dsc.chaining.SkillChainer`, None for a flat agent). :meth:`store` and :meth:`learn` take the
    collector's batches.

    Args:
        cfg: a :class:`~torchrl_dsc.config.DSCConfig` (or an OmegaConf node of it); ``cfg.task.observation_key``
            is the observation entry every module reads.
        info: the task's :class:`~torchrl_dsc.envs.TaskInfo`, of which the agent reads ``obs_dim``,
            ``action_dim``, ``goal_test``, ``classifier_indices`` and ``start_observations``; for a TorchRL env of
            your own, :func:`torchrl_dsc.envs.task_info_for_env` makes it from the env's specs and a goal test.
        n_envs: envs the collector runs.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from torchrl_dsc.config import DSCConfig, TaskConfig
        >>> from torchrl_dsc.envs import make_env
        >>> cfg = OmegaConf.structured(DSCConfig(task=TaskConfig(name="point_maze")))
        >>> agent = DSCAgent(cfg, make_env("point_maze").task_info)
        >>> type(agent.option_learners).__name__, len(agent.option_set), len(agent.option_set.pending)
        ('StackedDDPG', 1, 1)
    """

    def __init__(self, cfg, info: TaskInfo, n_envs: int = 1) -> None:
        self.cfg = cfg
        self.info = info
        self.device = torch.device(cfg.device)
        self.observation_key = key = str(getattr(cfg.task, "observation_key", "observation"))
        a, o = cfg.agent, cfg.options
        # read at every step (OmegaConf access is slow)
        self._intra_option_learning, self._batch_size = bool(o.intra_option_learning), int(a.batch_size)
        svm_gamma = o.svm_gamma if o.svm_gamma == "scale" else float(o.svm_gamma)
        g = Option(
            0,
            obs_dim=info.obs_dim,
            action_dim=info.action_dim,
            goal_test=info.goal_test,
            classifier_indices=info.classifier_indices,
            is_global=True,
            hidden=tuple(a.hidden_sizes),
            observation_key=key,
            device=self.device,
        )
        option_kwargs = {
            "time_budget": cfg.task.option_timeout,
            "reward_type": o.reward_type,
            "subgoal_reward": o.subgoal_reward,
            "step_penalty": o.step_penalty,
            "nu": o.nu,
            "gamma": svm_gamma,
            "separate_indicators": o.separate_indicators,
        }
        self.option_set = OptionSet(g, branching_factor=cfg.task.branching_factor, option_kwargs=option_kwargs,
                                    observation_key=key)
        p = cfg.policy_over_options
        self.policy = PolicyOverOptions(
            info.obs_dim,
            n_options=1,
            hidden=tuple(p.hidden_sizes),
            eps_init=p.eps_init,
            eps_end=p.eps_end,
            annealing_num_steps=p.eps_annealing_steps,
            annealing_unit=p.eps_annealing_unit,
            observation_key=key,
            device=self.device,
        )
        self.q_learner = SMDPQLearner(
            self.policy, self.option_set, gamma=a.gamma, lr=p.lr, tau=p.tau, batch_size=p.batch_size,
            buffer_size=p.buffer_size, loss_function=p.loss_function, device=self.device, learner=p.learner,
            write_interval=a.buffer_write_interval,
        )
        #: every option's learning (``agent.learner``: stacked or torchrl, see :func:`make_option_learners`)
        self.option_learners = make_option_learners(a)
        self.option_learners.add(g)
        #: every option's replay buffer of primitive transitions, labelled with its own reward and termination
        self.buffers: dict[int, StagedReplayBuffer] = {0: self._make_buffer()}
        self.noise: GaussianNoise
        if a.noise_type == "ou":
            self.noise = OUNoise(a.noise_sigma_init, a.noise_sigma_end, a.noise_annealing_steps,
                                 ou_sigma=a.ou_sigma, ou_theta=a.ou_theta, ou_dt=a.ou_dt)
        else:
            self.noise = GaussianNoise(a.noise_sigma_init, a.noise_sigma_end, a.noise_annealing_steps)
        self.chainer: SkillChainer | None = None
        if o.enabled:
            self.chainer = SkillChainer(
                self.option_set,
                self.q_learner,
                self.join,
                torch.as_tensor(info.start_observations, dtype=torch.float32),
                gestation_period=cfg.task.gestation_period,
                initiation_period=cfg.task.initiation_period,
                buffer_length=cfg.task.buffer_length,
                max_skills=o.max_skills,
                n_envs=n_envs,
                hits_per_episode=o.hits_per_episode,
                observation_key=key,
            )

    @property
    def hierarchical(self) -> bool:
        return self.chainer is not None

    @property
    def stacked(self) -> StackedDDPG | None:
        """The options' learners when they are stacked (``agent.learner=stacked``), else None."""
        return self.option_learners if isinstance(self.option_learners, StackedDDPG) else None

    @property
    def learners(self) -> dict[int, _LearnerSlot]:
        """Each option's replay buffer (``.buffer``) and learning state (``state_dict`` / ``load_state_dict``), as
        the checkpoint code reads them."""
        return {k: _LearnerSlot(self, k) for k in self.buffers}

    def _make_buffer(self) -> StagedReplayBuffer:
        a = self.cfg.agent
        return StagedReplayBuffer(a.buffer_size, a.batch_size, a.buffer_write_interval, device=self.device)

    def join(self, option: Option) -> None:
        """Give an option that just joined the set a replay buffer and a learner starting from the global option's
        networks (online and target, section 3.2)."""
        self.noise.start_option(option.index)  # exploration starts at the global option's current sigma
        k = self.option_learners.add(option, copy_from=0)
        if k != option.index:
            raise RuntimeError(f"DSCAgent.join: option {option.index} got learner {k}")
        self.buffers[option.index] = self._make_buffer()
        if self.cfg.options.warm_start_buffer:
            self.warm_start(option)

    def warm_start(self, option: Option, chunk: int = 65_536) -> int:
        """Copy into ``option``'s replay buffer every transition of the global option's buffer whose state lies in
        ``option``'s initiation set, relabelled with ``option``'s own reward and termination: intra-option learning
        (appendix A.2) applied to the experience gathered before the option existed. Returns the rows copied."""
        source, target = self.buffers[0], self.buffers[option.index]
        copied = 0
        for start in range(0, len(source), chunk):
            rows = source[start : min(start + chunk, len(source))]
            inside = option.initiation(rows.get(self.observation_key))
            if bool(inside.any()):
                target.extend(relabel_for_option(rows[inside], option, self.observation_key))
                copied += int(inside.sum())
        return copied

    # ------------------------------------------------------------------ data
    def store(self, batch: TensorDictBase) -> None:
        """Route primitive transitions to the options' buffers and SMDP transitions to the policy over options."""
        primitive = batch.get("primitive")
        key = self.observation_key
        if not bool(torch.isfinite(primitive.get(("next", key))).all()):
            raise NonFiniteError("NaN or inf in an observation returned by the env", state_is_good=True)
        if self._intra_option_learning:
            for k, rows in route_to_options(primitive, self.option_set, key).items():
                self.buffers[k].extend(rows)
        else:
            flat = primitive.reshape(-1)
            executing = flat.get("option")
            for k in executing.unique().tolist():
                self.buffers[k].extend(relabel_for_option(flat[executing == k], self.option_set[k], key))
        if self.hierarchical:
            smdp = batch.get("smdp")
            if smdp.batch_size.numel():
                if not self._intra_option_learning:
                    smdp = smdp[smdp.get("segment_offset") == 0]
                self.q_learner.extend(smdp_for_policy(smdp, key))

    def write_buffers(self) -> None:
        """Write every buffer's staged transitions to its TorchRL storage (:meth:`StagedReplayBuffer.flush`);
        checkpoints call this first."""
        for buffer in self.buffers.values():
            buffer.flush()
        self.q_learner.buffer.flush()

    # ------------------------------------------------------------------ learning
    def learn(self, batch: TensorDictBase) -> dict[str, float]:
        """One round of updates per collected step, as in the paper: the global option, every option whose
        initiation set holds the current state, and the policy over options."""
        init = batch.get("primitive").get("initiation")  # [n_envs, T, n_options]
        losses: dict[str, float] = {}
        for t in range(init.shape[1]):
            active = init[:, t].any(0).tolist()
            ready = [k for k, on in enumerate(active)
                     if (on or k == 0) and k in self.buffers and len(self.buffers[k]) >= self._batch_size]
            if ready:
                out = self.option_learners.update({k: self.buffers[k].sample() for k in ready})
                values = {name: v.tolist() for name, v in out.items()}
                for j, k in enumerate(ready):
                    option_losses = {name: v[j] for name, v in values.items()}
                    _check_finite(option_losses, f"option {k}")
                    if k == 0:
                        losses.update({f"global/{name}": v for name, v in option_losses.items()})
            if self.hierarchical and self.q_learner.ready:
                q = self.q_learner.update()
                _check_finite({"loss": q}, "policy over options")
                losses["policy_over_options/loss"] = q
        return losses


def _check_finite(losses: dict[str, float], who: str) -> None:
    for name, value in losses.items():
        if not math.isfinite(value):
            raise NonFiniteError(f"{who}: {name} is {value}", state_is_good=False)
