"""Everything a DSC agent learns, built from a config and a task (modules, learners, the skill chainer)."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from torchrl_dsc.chaining import SkillChainer
from torchrl_dsc.collectors.option_collector import GaussianNoise, OUNoise
from torchrl_dsc.data.routing import relabel_for_option, route_rows, smdp_for_policy
from torchrl_dsc.envs.base import TaskInfo
from torchrl_dsc.modules.option import Option
from torchrl_dsc.modules.option_set import OptionSet
from torchrl_dsc.modules.policy_over_options import PolicyOverOptions
from torchrl_dsc.objectives.option_learner import OptionLearner
from torchrl_dsc.objectives.smdp_dqn import SMDPQLearner
from torchrl_dsc.objectives.stacked import StackedDDPG, StackedTD3

__all__ = ["DSCAgent", "NonFiniteError"]


class NonFiniteError(FloatingPointError):
    """NaN or inf in an observation or a loss.

    ``state_is_good`` says whether the agent is still untouched by it: a bad observation is caught before it is
    stored or learned from; a bad loss is caught after the update that produced it.
    """

    def __init__(self, message: str, state_is_good: bool) -> None:
        super().__init__(message)
        self.state_is_good = state_is_good


class DSCAgent:
    """The global option, the skill tree, the policy over options, every option's learner and the chainer.

    With ``cfg.options.enabled = False`` it is a flat agent: the global option's DDPG (or TD3) alone, the paper's
    baseline, sharing every other part (networks, noise, env, evaluation).

    Args:
        cfg: a :class:`~torchrl_dsc.config.DSCConfig` (or an OmegaConf node of it); ``cfg.task.observation_key``
            is the observation entry every module reads.
        info: the task's :class:`~torchrl_dsc.envs.TaskInfo`, of which the agent reads ``obs_dim``,
            ``action_dim``, ``goal_test``, ``classifier_indices`` and ``start_observations``; for a TorchRL env of
            your own, :func:`torchrl_dsc.envs.task_info_for_env` makes it from the env's specs and a goal test.
        n_envs: envs the collector runs.
    """

    def __init__(self, cfg, info: TaskInfo, n_envs: int = 1) -> None:
        self.cfg = cfg
        self.info = info
        self.device = torch.device(cfg.device)
        self.observation_key = key = str(getattr(cfg.task, "observation_key", "observation"))
        a, o = cfg.agent, cfg.options
        self._intra_option_learning = bool(o.intra_option_learning)  # read at every step (OmegaConf access is slow)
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
            buffer_size=p.buffer_size, loss_function=p.loss_function, device=self.device,
            implementation=p.implementation, write_interval=a.buffer_write_interval,
        )
        # agent.implementation="fused": every option's update in one batched call over stacked weights, equal to
        # separate DDPGLoss / TD3Loss updates (tests/objectives/test_stacked*.py); "torchrl": those losses per option.
        self.stacked: StackedDDPG | None = None
        if a.implementation == "fused":
            kw = {"gamma": a.gamma, "tau": a.tau, "actor_lr": a.actor_lr, "critic_lr": a.critic_lr,
                  "critic_weight_decay": a.critic_weight_decay}
            if a.algorithm == "ddpg":
                self.stacked = StackedDDPG([g.actor], [g.critic], **kw)
            else:
                self.stacked = StackedTD3([g.actor], [g.critic], policy_delay=a.policy_delay,
                                          policy_noise=a.policy_noise, noise_clip=a.noise_clip, **kw)
        self.learners: dict[int, OptionLearner] = {0: self.make_learner(g)}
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

    def make_learner(self, option: Option) -> OptionLearner:
        """The option's replay buffer and, with ``agent.implementation="torchrl"``, its TorchRL loss (otherwise the
        updates go through :attr:`stacked`)."""
        a = self.cfg.agent
        return OptionLearner(
            option, algorithm=a.algorithm, gamma=a.gamma, tau=a.tau, actor_lr=a.actor_lr, critic_lr=a.critic_lr,
            critic_weight_decay=a.critic_weight_decay, batch_size=a.batch_size, buffer_size=a.buffer_size,
            policy_delay=a.policy_delay, policy_noise=a.policy_noise, noise_clip=a.noise_clip, device=self.device,
            build_loss=self.stacked is None, write_interval=a.buffer_write_interval,
        )

    def join(self, option: Option) -> None:
        """Give an option that just joined the set its learner, starting from the global option's networks (online
        and target, section 3.2)."""
        learner = self.make_learner(option)
        self.noise.start_option(option.index)  # exploration starts at the global option's current sigma
        if self.stacked is not None:
            k = self.stacked.add(option.actor, option.critic, copy_from=0)
            if k != option.index:
                raise RuntimeError(f"DSCAgent.join: option {option.index} got stacked slot {k}")
        else:
            learner.init_from(self.learners[0])
        self.learners[option.index] = learner
        if self.cfg.options.warm_start_buffer:
            self.warm_start(option)

    def warm_start(self, option: Option, chunk: int = 65_536) -> int:
        """Copy into ``option``'s replay buffer every transition of the global option's buffer whose state lies in
        ``option``'s initiation set, relabelled with ``option``'s own reward and termination: intra-option learning
        (appendix A.2) applied to the experience gathered before the option existed. Returns the rows copied."""
        source, target = self.learners[0].buffer, self.learners[option.index]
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
        obs = primitive.get(("next", key))
        if obs.is_cpu and obs.numel() <= 64:  # a step or a few: Python floats are cheaper than two torch calls
            finite = all(map(math.isfinite, obs.reshape(-1).tolist()))
        else:
            finite = bool(torch.isfinite(obs).all())
        if not finite:
            raise NonFiniteError("NaN or inf in an observation returned by the env", state_is_good=True)
        if self._intra_option_learning:
            for k, rows in route_rows(primitive, self.option_set, key).items():  # (route_to_options, no tensordicts)
                self.learners[k].extend_rows(rows, key)
        else:
            flat = primitive.reshape(-1)
            executing = flat.get("option")
            for k in executing.unique().tolist():
                self.learners[k].extend(relabel_for_option(flat[executing == k], self.option_set[k], key))
        if self.hierarchical:
            smdp = batch.get("smdp")
            if smdp.batch_size.numel():
                if not self._intra_option_learning:
                    smdp = smdp[smdp.get("segment_offset") == 0]
                self.q_learner.extend(smdp_for_policy(smdp, key))

    def write_buffers(self) -> None:
        """Register every buffer's staged transitions with its TorchRL storage (:meth:`StagedReplayBuffer.flush`).

        Each buffer stages ``agent.buffer_write_interval`` rows between TorchRL ``extend`` calls (one costs about
        0.5 ms on a CPU, whatever its size); sampling sees the staged rows. Checkpoints call this first.
        """
        for learner in self.learners.values():
            learner.buffer.flush()
        self.q_learner.buffer.flush()

    # ------------------------------------------------------------------ learning
    def learn(self, batch: TensorDictBase) -> dict[str, float]:
        """One round of updates per collected step, as in the paper: the global option, every option whose
        initiation set holds the current state, and the policy over options."""
        primitive = batch.get("primitive")
        init = primitive.get("initiation")  # [n_envs, T, n_options]
        losses: dict[str, float] = {}
        learners = self.learners
        for t in range(primitive.shape[1]):
            active = init[:, t].any(0).tolist()
            ready = [k for k, on in enumerate(active) if (on or k == 0) and k in learners and learners[k].ready]
            if ready and self.stacked is not None:
                out = self.stacked.update({k: learners[k].buffer.sample() for k in ready})
                out = {n: v.tolist() for n, v in out.items()}
                for j, k in enumerate(ready):
                    values = {n: v[j] for n, v in out.items()}
                    _check_finite(values, f"option {k}")
                    if k == 0:
                        losses.update({f"global/{n}": v for n, v in values.items()})
            elif ready:
                for k in ready:
                    out = self.learners[k].update()
                    _check_finite(out, f"option {k}")
                    if k == 0:
                        losses.update({f"global/{n}": v for n, v in out.items()})
            if self.hierarchical and self.q_learner.ready:
                q = self.q_learner.update()
                _check_finite({"loss": q}, "policy over options")
                losses["policy_over_options/loss"] = q
        return losses


def _check_finite(losses: dict[str, float], who: str) -> None:
    for name, value in losses.items():
        if not math.isfinite(value):
            raise NonFiniteError(f"{who}: {name} is {value}", state_is_good=False)
