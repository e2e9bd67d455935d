"""Training speed of DSC with K learned options against flat DDPG on Point-Maze, collection speed, and memory.

Prints one JSON object (and writes it to ``benchmarks/results/train_speed.json`` with the commit and the command):

* ``training``: steps per second of the trainer's real loop (``collector.rollout_batch()``, ``agent.store``,
  ``agent.chainer.observe`` with the trainer's mask invalidation, ``agent.learn``; no evaluation, logging or
  checkpoints) for flat DDPG (``DSCAgent`` with ``options.enabled=False``) and DSC with K = 1, 4, 8, 16 learned
  options, all with the paper's networks (400-300), batch 64, one update round per step. The configurations run
  interleaved in rounds (flat, K1, K4, ... flat, K1, ...) in this one process; per configuration the median over
  rounds of steps per CPU-second (``time.process_time``, robust to other processes) and per wall-second, the ratio
  to flat (median of the per-round paired ratios, and ratio of the medians), the ms per step spent in collect /
  store / chain / learn, the mean number of learned options whose initiation set holds the current state and the
  mean number of DDPG updates per step (the global option included). Those two counts are taken after each timed
  round from the steps' initiation masks, so the timed loop is the trainer's plus four clock readings a phase, as
  the naive loop's is its own plus its clock readings.
* ``naive_torchrl_ddpg`` (in ``training``): the issue's naive TorchRL DDPG loop (TensorDictModule actor, one env
  step, ``rb.add``, ``rb.sample``, ``DDPGLoss``, backward, two Adam steps, ``SoftUpdate``; 400-300, batch 64) on
  the same env, interleaved in the same rounds, so ``flat`` / ``naive_torchrl_ddpg`` is measured in one run.
* ``learn_parts_ms`` and ``product_floor`` (in ``training``): the pieces of ``agent.learn`` timed alone (the
  global option's update, consecutive sets of 2 and 3 options, the two sets the timed rounds updated most often,
  the DQN update), and the products of one option's DDPG update timed alone, which no implementation avoids; on
  the CPU clock with one thread, else on the wall clock. ``acceptance`` turns the floor into bounds: the best
  DSC K8 / flat ratio any implementation could reach while flat stays at 2x the naive loop, and the least a
  16-option update can cost against one option's.
* ``collection``: ``OptionCollector.rollout_batch`` alone (no store, no learning) with ``frames_per_batch`` 1 and
  100, for DSC with 8 options and for flat, against the env alone (``TaskEnv.step_and_maybe_reset`` with pre-drawn
  random actions, the reference of the ratios; with ``env.rand_action``; and ``env_advance_direct``, the env's
  ``_advance`` / ``_reset`` as the collector drives a single ``TaskEnv``, without TorchRL's step wrapping),
  interleaved in the same run.
* ``memory``: in a fresh subprocess each (so ``ru_maxrss`` is that run's own peak), DSC with 8 options (and flat)
  collects and stores ``--memory-steps`` (100k) steps WITHOUT learning updates, 1e6 capacity per buffer (Table 2):
  RSS after construction, after the run, peak RSS, and the bytes each buffer's storage allocated.

The K learned options are built, not discovered: a chain along the U-maze path (free cell centres (0,0), (4,0),
(8,0), (8,4), (8,8), (4,8), (0,8)); option 1 targets the goal and option k targets option k-1. The path's arc
length [0, 24] is cut into K consecutive pieces (option 1 at the goal end), each widened by ``--overlap`` of a
piece on both sides, and each option's one-class SVM is fitted (``fit_one_class``) on ``--points-per-set``
trajectory-like points of its piece (arc length uniform, a Gaussian offset of ``--spread`` across the corridor; the
last option also gets 20 points around the start state, so that the chain covers it and chaining is over, as in a
finished chain); then the option joins as at the end of a gestation (``SkillChainer._end_gestation``), directly in
phase DONE. Uniform points of the corridors measure how many sets hold a state. Every buffer is pre-filled (short
episodes from uniform random starts, no learning) to at least a batch before timing; the timed steps then run from
the task's start state, as in training.

Usage::

    python benchmarks/train_speed.py                # full: 3 rounds of 150 steps, 100k-step memory runs
    python benchmarks/train_speed.py --quick        # a smoke test
    python benchmarks/train_speed.py --steps 200 --rounds 5 --threads 1
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.util
import io
import json
import os
import platform
import pstats
import resource
import shlex
import statistics
import subprocess
import sys
import time
from collections import Counter
from functools import partial
from pathlib import Path

os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("RL_WARNINGS", "False")

import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from torchrl_dsc.agent import DSCAgent  # noqa: E402
from torchrl_dsc.collectors.option_collector import OptionCollector  # noqa: E402
from torchrl_dsc.config import DSCConfig, TaskConfig, validate  # noqa: E402
from torchrl_dsc.envs import make_env  # noqa: E402
from torchrl_dsc.modules.option import OptionPhase  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TASK = "point_maze"
#: the U-maze path from the start to the goal (free cell centres), and the corridor half-width (cell size 4 / 2)
PATH = [(0.0, 0.0), (4.0, 0.0), (8.0, 0.0), (8.0, 4.0), (8.0, 8.0), (4.0, 8.0), (0.0, 8.0)]
HALF_WIDTH = 2.0
PATH_LENGTH = 24.0
BATCHES = (1, 2, 4, 8)  # options per batched product in product_floor
#: the clocks a figure is taken on: CPU time with one torch thread, wall time with more
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


# ---------------------------------------------------------------------- small helpers
def rss_bytes() -> int:
    """Current resident set size (``VmRSS``)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return -1


def peak_rss_bytes() -> int:
    """Peak resident set size of this process (``ru_maxrss``, KiB on Linux).

    Linux carries the pre-``exec`` peak into ``ru_maxrss`` (``exec`` folds the old address space's high-water mark
    into it), so a child started from a big parent reports at least the parent's RSS; see :func:`hwm_bytes`.
    """
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def hwm_bytes() -> int:
    """Peak resident set size of this address space since ``exec`` (``VmHWM``)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return -1


def mib(n: int) -> float:
    return round(n / 2**20, 1)


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=Path(__file__).resolve().parent).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def med(xs: list[float], nd: int = 2) -> float:
    return round(statistics.median(xs), nd)


# ---------------------------------------------------------------------- the options along the U
def arc_position(xy: torch.Tensor) -> torch.Tensor:
    """Arc length along :data:`PATH` of each point's projection on the path, ``[n]``."""
    best_d = torch.full(xy.shape[:1], float("inf"))
    best_s = torch.zeros(xy.shape[:1])
    s0 = 0.0
    for (ax, ay), (bx, by) in zip(PATH[:-1], PATH[1:]):
        a, b = torch.tensor([ax, ay]), torch.tensor([bx, by])
        seg = b - a
        length = float(seg.norm())
        u = ((xy - a) @ seg / length**2).clamp(0.0, 1.0)
        d = (xy - (a + u.unsqueeze(-1) * seg)).norm(dim=-1)
        closer = d < best_d
        best_d = torch.where(closer, d, best_d)
        best_s = torch.where(closer, s0 + u * length, best_s)
        s0 += length
    return best_s


def free_points(n_per_cell: int, generator: torch.Generator, margin: float = 0.1) -> torch.Tensor:
    """Uniform points in the seven free cells of the U, ``[7 n, 2]``."""
    h = HALF_WIDTH - margin
    pts = [torch.tensor(c) + (torch.rand(n_per_cell, 2, generator=generator) * 2 - 1) * h for c in PATH]
    return torch.cat(pts)


def path_points(lo: float, hi: float, n: int, generator: torch.Generator, spread: float = 1.2) -> torch.Tensor:
    """``n`` trajectory-like points: arc length uniform in ``[lo, hi]``, a Gaussian offset (``spread``) across the
    corridor, kept inside it; ``[n, 2]``."""
    s = lo + torch.rand(n, generator=generator) * (hi - lo)
    off = (torch.randn(n, generator=generator) * spread).clamp(-HALF_WIDTH + 0.2, HALF_WIDTH - 0.2)
    out = torch.empty(n, 2)
    s0 = 0.0
    for (ax, ay), (bx, by) in zip(PATH[:-1], PATH[1:]):
        a, b = torch.tensor([ax, ay]), torch.tensor([bx, by])
        seg = b - a
        length = float(seg.norm())
        on = (s >= s0) & (s <= s0 + length)
        u = ((s[on] - s0) / length).unsqueeze(-1)
        normal = torch.stack([-seg[1], seg[0]]) / length
        out[on] = a + u * seg + off[on].unsqueeze(-1) * normal
        s0 += length
    return out


def intervals(k: int, overlap: float) -> list[tuple[float, float]]:
    """Arc-length pieces of options 1..K: option 1 at the goal end, option K at the start, widened by ``overlap``."""
    d = PATH_LENGTH / k
    return [(max(0.0, PATH_LENGTH - j * d - overlap * d), min(PATH_LENGTH, PATH_LENGTH - (j - 1) * d + overlap * d))
            for j in range(1, k + 1)]


def build_chain(agent: DSCAgent, k: int, overlap: float, points_per_set: int, spread: float, seed: int) -> dict:
    """K chained options, as if each had just ended its gestation (then straight to DONE); returns a description."""
    g = torch.Generator().manual_seed(seed)
    chainer = agent.chainer
    # The chainer created the (pending) goal option at construction: drop it, the chain is built here.
    agent.option_set.discard_pending()
    parent = None
    sets = []
    for j, (lo, hi) in enumerate(intervals(k, overlap), start=1):
        option = agent.option_set.create_child(parent)
        xy = path_points(lo, hi, points_per_set, g, spread)
        if j == k:  # the last option's positives hold the start region (real chains end when the start is covered)
            start = torch.as_tensor(agent.info.start_observations[:, :2], dtype=torch.float32)
            xy = torch.cat([xy, start.repeat(20, 1) + (torch.rand(20 * len(start), 2, generator=g) * 2 - 1) * 0.5])
        option.initiation_classifier.fit_one_class(xy)
        # The states nearest the target with the global option as the triggering decision (section 3.2's
        # optimistic value; what the chainer reads from the trigger states it recorded).
        near = xy[arc_position(xy).argsort(descending=True)[:5]]
        trig = torch.cat([near, torch.zeros(len(near), agent.info.obs_dim - 2)], -1)
        value = agent.policy.optimistic_value(trig, torch.zeros(len(trig), dtype=torch.long))
        # == SkillChainer._end_gestation, then the phase straight to DONE
        option.init_networks_from(agent.option_set.global_option)
        index = agent.option_set.add(option)
        agent.join(option)
        q_index = agent.q_learner.on_option_added(value)
        if not index == q_index == j:
            raise RuntimeError(f"option {j} got index {index} and policy output {q_index}")
        option.phase = OptionPhase.DONE
        n_sv = int(option.initiation_classifier.support_vectors.shape[0])
        sets.append({"option": j, "parent": option.parent_index, "arc": [round(lo, 2), round(hi, 2)],
                     "fit_points": len(xy), "support_vectors": n_sv})
        parent = option
    # As SkillChainer._expand: chaining is over once every start state is covered; else the last option's child
    # starts its gestation.
    if chainer.is_covered():
        chainer.finished = True
        agent.option_set.discard_pending()
    else:
        agent.option_set.create_child(parent)
    # How many sets hold a state: fresh uniform points of the corridors.
    test = free_points(300, torch.Generator().manual_seed(seed + 1))
    obs = torch.cat([test, torch.zeros(len(test), agent.info.obs_dim - 2)], -1)
    count = agent.option_set.initiation_mask(obs)[:, 1:].sum(-1)
    hist = {str(c): round(float((count == c).float().mean()), 3) for c in range(int(count.max()) + 1)}
    return {"sets": sets, "chaining_finished": chainer.finished,
            "sets_holding_a_uniform_state": {"mean": round(float(count.float().mean()), 2), "fraction": hist}}


# ---------------------------------------------------------------------- one configuration
class Setup:
    """An agent, its env and its collector, as the trainer builds them."""

    def __init__(self, name: str, k: int | None, args, frames_per_batch: int = 1, buffer_size: int | None = None,
                 seed: int = 0, marks: dict | None = None) -> None:
        self.name, self.k = name, k
        marks = {} if marks is None else marks
        cfg = OmegaConf.structured(DSCConfig(task=TaskConfig(name=TASK)))
        cfg.seed = seed
        cfg.options.enabled = k is not None
        cfg.method = "dsc" if k is not None else "ddpg"
        if args.buffer_write_interval is not None:
            cfg.agent.buffer_write_interval = args.buffer_write_interval
        if buffer_size is not None:
            cfg.agent.buffer_size = buffer_size
            cfg.policy_over_options.buffer_size = buffer_size
        validate(cfg)
        torch.manual_seed(seed)
        self.cfg = cfg
        self.env = make_env(TASK, seed=seed, max_episode_steps=cfg.task.max_episode_steps)
        marks["env"] = rss_bytes()
        self.agent = DSCAgent(cfg, self.env.task_info)
        marks["agent"] = rss_bytes()
        self.chain = build_chain(self.agent, k, args.overlap, args.points_per_set, args.spread, seed) if k else None
        marks["options"] = rss_bytes()
        # As Trainer: a flat agent has no policy over options to ask and no SMDP transitions to keep.
        self.collector = OptionCollector(self.env, self.agent.option_set, self.agent.policy if k else None,
                                         frames_per_batch=frames_per_batch, gamma=cfg.agent.gamma,
                                         noise=self.agent.noise)
        marks["collector"] = rss_bytes()
        self.steps = 0

    # the trainer's loop, one step, timed by phase
    def step(self, acc: dict | None = None, learn: bool = True) -> TensorDict:
        agent, collector = self.agent, self.collector
        c0, w0 = time.process_time(), time.perf_counter()
        batch = collector.rollout_batch()                     # 1. act with options
        c1, w1 = time.process_time(), time.perf_counter()
        agent.store(batch)                                    # 2. replay, both levels
        c2, w2 = time.process_time(), time.perf_counter()
        if agent.chainer is not None:                         # 3. grow the skill tree (Trainer._chain_or_episode_ends)
            agent.chainer.observe(batch)
            if agent.chainer.events:
                collector.invalidate_masks()
        c3, w3 = time.process_time(), time.perf_counter()
        if learn:
            agent.learn(batch)                                # 4. learn every step
        c4, w4 = time.process_time(), time.perf_counter()
        self.steps += 1
        if acc is not None:
            for phase, dc, dw in (("collect", c1 - c0, w1 - w0), ("store", c2 - c1, w2 - w1),
                                  ("chain", c3 - c2, w3 - w2), ("learn", c4 - c3, w4 - w3)):
                acc["cpu"][phase] += dc
                acc["wall"][phase] += dw
            # Counted after the timed round (count_updates): the counting is the benchmark's, not the training's,
            # and costs about 0.25 ms a step, which the naive loop does not pay.
            acc["inits"].append(batch.get("primitive").get("initiation"))  # [1, T, n_options]
        return batch

    def ready_learners(self) -> set[int]:
        return {k for k, lr in self.agent.learners.items() if lr.ready}

    def count_updates(self, acc: dict, ready_before: set[int]) -> None:
        """Fill ``acc``'s frames, active learned options and DDPG updates from the round's initiation masks.
        Readiness only grows (buffers only grow), so equal sets before and after mean it held all round."""
        ready = self.ready_learners()
        acc["readiness_constant"] = ready == ready_before
        for init in acc.pop("inits"):
            for t in range(init.shape[1]):
                active = init[:, t].any(0).clone()
                active[0] = True
                acc["active_learned"] += int(active[1:].sum())
                updated = tuple(k for k in active.nonzero().squeeze(-1).tolist() if k in ready)
                acc["updated"] += len(updated)
                acc["sets"][updated] += 1
                acc["frames"] += 1

    def buffers_ready(self) -> bool:
        ok = all(len(lr) >= lr.batch_size for lr in self.agent.learners.values())
        return ok and (not self.agent.hierarchical or self.agent.q_learner.ready)

    def prefill(self, min_steps: int, max_steps: int, episode: int = 50) -> dict:
        """Fill every buffer to >= a batch: short episodes from uniform random free states, no learning."""
        uniform = TensorDict({"uniform_start": torch.tensor(True)}, [])
        n = 0
        while n < min_steps or (not self.buffers_ready() and n < max_steps):
            self.collector.reset(uniform)
            for _ in range(episode):
                self.step(learn=False)
                n += self.collector.frames_per_batch
        self.collector.reset()  # back to the task's start state, as in training
        return {"steps": n, "ready": self.buffers_ready(), **self.buffer_sizes()}

    def buffer_sizes(self) -> dict:
        out = {"option_buffers": {str(k): len(lr) for k, lr in self.agent.learners.items()}}
        if self.agent.hierarchical:
            out["smdp_buffer"] = len(self.agent.q_learner)
        return out


class NaiveTorchRLLoop:
    """The issue's reference loop, on the same env: act (TensorDictModule actor + Gaussian noise), one
    ``step_and_maybe_reset``, ``rb.add``, ``rb.sample``, ``DDPGLoss``, backward, two Adam steps, ``SoftUpdate``.
    400-300 networks, batch 64, Table 2 rates; the buffer is pre-filled with ``prefill`` random steps."""

    def __init__(self, prefill: int, seed: int = 0) -> None:
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

        from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic

        torch.manual_seed(seed)
        self.env = make_env(TASK, seed=seed)
        info = self.env.task_info
        self.actor = make_ddpg_actor(info.obs_dim, info.action_dim, (400, 300))
        critic = make_ddpg_critic(info.obs_dim, info.action_dim, (400, 300))
        self.loss = DDPGLoss(self.actor, critic, delay_actor=True, delay_value=True)
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
        self.opt_a = torch.optim.Adam(list(self.loss.actor_network_params.values(True, True)), lr=1e-4)
        self.opt_c = torch.optim.Adam(list(self.loss.value_network_params.values(True, True)), lr=1e-3)
        self.updater = SoftUpdate(self.loss, tau=0.01)
        self.rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000_000), batch_size=64)
        self.td = self.env.reset()
        for _ in range(prefill):
            self.td.set("action", self.env.action_spec.rand())
            out, self.td = self.env.step_and_maybe_reset(self.td)
            self.rb.add(out)

    def step(self, acc: dict | None = None) -> None:
        c0, w0 = time.process_time(), time.perf_counter()
        with torch.no_grad():
            td = self.actor(self.td)
        td.set("action", (td.get("action") + 0.1 * torch.randn_like(td.get("action"))).clamp(-1, 1))
        out, self.td = self.env.step_and_maybe_reset(td)
        self.rb.add(out)
        c1, w1 = time.process_time(), time.perf_counter()
        losses = self.loss(self.rb.sample())
        self.opt_a.zero_grad()
        self.opt_c.zero_grad()
        (losses["loss_value"] + losses["loss_actor"]).backward()
        self.opt_c.step()
        self.opt_a.step()
        self.updater.step()
        c2, w2 = time.process_time(), time.perf_counter()
        if acc is not None:
            for phase, dc, dw in (("collect", c1 - c0, w1 - w0), ("learn", c2 - c1, w2 - w1)):
                acc["cpu"][phase] += dc
                acc["wall"][phase] += dw
            acc["updated"] += 1
            acc["frames"] += 1


def new_acc() -> dict:
    z = {"collect": 0.0, "store": 0.0, "chain": 0.0, "learn": 0.0}
    return {"cpu": dict(z), "wall": dict(z), "active_learned": 0, "updated": 0, "frames": 0, "inits": [],
            "sets": Counter()}


# ---------------------------------------------------------------------- 1. training speed
def bench_training(args) -> tuple[dict, dict]:
    ks = [None, *args.options]
    names = ["flat" if k is None else f"dsc_K{k}" for k in ks]
    t0 = time.perf_counter()
    setups = {n: Setup(n, k, args, seed=args.seed) for n, k in zip(names, ks)}
    build_s = time.perf_counter() - t0
    prefill = {n: s.prefill(args.prefill, args.prefill_max) for n, s in setups.items()}
    naive = NaiveTorchRLLoop(args.prefill, seed=args.seed)
    for s in [*setups.values(), naive]:  # untimed: first calls (allocations, Adam state), from the start state
        for _ in range(args.warmup):
            s.step()
    loops = {**setups, "naive_torchrl_ddpg": naive}
    names = [*names, "naive_torchrl_ddpg"]
    per_round: dict[str, list[dict]] = {n: [] for n in names}
    for _ in range(args.rounds):
        for n, s in loops.items():
            acc = new_acc()
            ready = s.ready_learners() if n in setups else None
            c, w = time.process_time(), time.perf_counter()
            for _ in range(args.steps):
                s.step(acc)
            acc["total_cpu"], acc["total_wall"] = time.process_time() - c, time.perf_counter() - w
            if n in setups:
                s.count_updates(acc, ready)
            per_round[n].append(acc)
    out: dict = {}
    flat_cpu = [args.steps / r["total_cpu"] for r in per_round["flat"]]
    flat_wall = [args.steps / r["total_wall"] for r in per_round["flat"]]
    for n in names:
        rounds = per_round[n]
        cpu = [args.steps / r["total_cpu"] for r in rounds]
        wall = [args.steps / r["total_wall"] for r in rounds]
        frames = sum(r["frames"] for r in rounds)
        entry = {
            "steps_per_s_cpu": med(cpu, 1),
            "steps_per_s_wall": med(wall, 1),
            "per_round_steps_per_s_cpu": [round(x, 1) for x in cpu],
            "per_round_steps_per_s_wall": [round(x, 1) for x in wall],
            "ratio_to_flat_cpu": med([a / b for a, b in zip(cpu, flat_cpu)], 3),
            "ratio_to_flat_wall": med([a / b for a, b in zip(wall, flat_wall)], 3),
            "ratio_of_medians_cpu": round(statistics.median(cpu) / statistics.median(flat_cpu), 3),
            "ms_per_step_cpu": {p: round(1e3 * sum(r["cpu"][p] for r in rounds) / frames, 3) for p in rounds[0]["cpu"]},
            "ms_per_step_wall": {p: round(1e3 * sum(r["wall"][p] for r in rounds) / frames, 3)
                                 for p in rounds[0]["wall"]},
            "mean_active_learned_options_per_step": round(sum(r["active_learned"] for r in rounds) / frames, 2),
            "mean_ddpg_updates_per_step": round(sum(r["updated"] for r in rounds) / frames, 2),
        }
        if n in setups:  # False: an option's buffer filled during a round, so updates are counted at its end
            entry["readiness_constant"] = all(r["readiness_constant"] for r in rounds)
            sets = sum((r["sets"] for r in rounds), Counter())
            entry["updated_sets"] = [{"options": list(key), "share": round(count / frames, 3)}
                                     for key, count in sets.most_common(5)]
        if n in setups:
            entry["dqn_update_per_step"] = bool(setups[n].agent.hierarchical and setups[n].agent.q_learner.ready)
            entry["prefill"] = prefill[n]
        ms = entry["ms_per_step_cpu"]
        entry["ms_per_step_cpu"]["total"] = round(sum(ms.values()), 3)
        entry["ms_per_step_wall"]["total"] = round(sum(entry["ms_per_step_wall"].values()), 3)
        entry["share_of_cpu_time"] = {p: round(v / ms["total"], 3) for p, v in ms.items() if p != "total"}
        if n in setups and setups[n].chain is not None:
            entry["options"] = setups[n].chain
        out[n] = entry
    frequent = {n: [tuple(e["options"]) for e in out[n].get("updated_sets", []) if len(e["options"]) > 1][:2]
                for n in setups}
    clock = "cpu" if torch.get_num_threads() == 1 else "wall"
    result = {"build_s": round(build_s, 1), "configs": out, "learn_parts_clock": clock,
              "learn_parts_ms": learn_parts(setups, args.parts_reps, frequent, clock),
              "product_floor": product_floor(args.parts_reps, clock)}
    if args.profile_steps:
        for n in ("flat", "dsc_K8"):
            if n in setups:
                result[f"profile_loop_step_{n}"] = profile(setups[n].step, args.profile_steps)
    return result, setups


def profile(fn, steps: int, top: int = 20) -> dict:
    """cProfile of ``steps`` calls of ``fn``: the functions with the most own and cumulative time, ms per call."""
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(steps):
        fn()
    prof.disable()
    stats = pstats.Stats(prof, stream=io.StringIO())
    rows = []
    for (file, line, name), (_cc, nc, tt, ct, _callers) in stats.stats.items():
        where = f"{Path(file).parent.name}/{Path(file).name}:{line}" if file != "~" else "builtin"
        rows.append((tt, ct, nc, f"{where}({name})"))
    by_tt = sorted(rows, reverse=True)[:top]
    by_ct = sorted(rows, key=lambda r: r[1], reverse=True)[:top]
    return {
        "calls": steps,
        "note": "cProfile inflates Python-call-heavy code (about 2x here); read it for where time goes, not rates",
        "top_own_ms": [{"fn": f, "own": round(1e3 * tt / steps, 3), "cum": round(1e3 * ct / steps, 3),
                        "calls": round(nc / steps, 1)} for tt, ct, nc, f in by_tt],
        "top_cumulative_ms": [{"fn": f, "cum": round(1e3 * ct / steps, 3), "calls": round(nc / steps, 1)}
                              for tt, ct, nc, f in by_ct],
    }


def learn_parts(setups: dict, reps: int, frequent: dict[str, list[tuple]] | None = None, clock: str = "cpu") -> dict:
    """Milliseconds of the pieces of ``agent.learn``, each alone, interleaved over configurations: medians on the
    CPU clock (``clock="cpu"``, one torch thread) or the wall clock (``"wall"``: with more threads, CPU time adds up
    the threads' time, spin-waits included). ``ddpg_update_{m}_options`` trains the first ``m`` options whose
    buffers hold a batch (the options ``0..m-1`` once all are: consecutive rows of the stacks, views);
    ``ddpg_update_set_{a}_{b}...`` trains a set of two or more options that the timed rounds updated most often
    (``frequent``; a set that is not consecutive gathers its rows)."""
    timer = CLOCKS[clock]
    fns: dict[str, dict] = {}
    for n, s in setups.items():
        a = s.agent
        g = {"buffer_sample": lambda a=a: a.learners[0].buffer.sample(),
             "ddpg_update_global_only": lambda a=a: a.stacked.update({0: a.learners[0].buffer.sample()})}
        if a.hierarchical:
            ready = [k for k in sorted(a.learners) if a.learners[k].ready]
            for m in (2, 3):
                if len(ready) >= m:
                    g[f"ddpg_update_{m}_options"] = lambda a=a, ks=ready[:m]: a.stacked.update(
                        {k: a.learners[k].buffer.sample() for k in ks})
            for ks in (frequent or {}).get(n, []):
                if all(k in ready for k in ks):
                    g["ddpg_update_set_" + "_".join(map(str, ks))] = lambda a=a, ks=ks: a.stacked.update(
                        {k: a.learners[k].buffer.sample() for k in ks})
            g["dqn_update"] = a.q_learner.update
            g["dqn_masks_only"] = lambda a=a: a.q_learner.with_masks(a.q_learner.buffer.sample())
        fns[n] = g
    times = {n: {k: [] for k in g} for n, g in fns.items()}
    for _ in range(reps):
        for n, g in fns.items():
            for k, f in g.items():
                c = timer()
                f()
                times[n][k].append(timer() - c)
    return {n: {k: round(1e3 * statistics.median(v), 3) for k, v in d.items()} for n, d in times.items()}




def _flops_floor_module():
    """``benchmarks/flops_floor.py`` (the product list of one update), wherever this script is imported from."""
    spec = importlib.util.spec_from_file_location("flops_floor", Path(__file__).resolve().parent / "flops_floor.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def product_floor(reps: int, clock: str, hidden=(400, 300), b: int = 64) -> dict:
    """The matrix products of one DDPG update of one option (``flops_floor.products``: the paper's networks, batch
    64), each timed alone at this run's thread count, as one product and in batches (``bmm``) of 2, 4 and 8
    options' products, per option; the best of ``reps``. ``per_option_ms`` sums each product's best time per
    option over those batch sizes: no implementation that runs these products one after another does less, so it
    is a floor under one more option's update (measured, so within this machine's timing noise)."""
    floor_module = _flops_floor_module()
    best = partial(floor_module.best_time, reps=reps, warmup=3, clock=CLOCKS[clock])
    sums = dict.fromkeys(BATCHES, 0.0)
    floor = 0.0
    mflop = 0.0
    for _name, (m, k, n), ta, tb in floor_module.products(list(hidden), b):
        mflop += 2 * m * k * n / 1e6
        per_option = {}
        for g in BATCHES:  # the layouts of StackedDDPG: a forward layer is bias + x @ W^T
            a = torch.randn(g, k, m).transpose(1, 2) if ta else torch.randn(g, m, k)
            w = torch.randn(g, n, k).transpose(1, 2) if tb else torch.randn(g, k, n)
            c = torch.randn(g, 1, n)
            if g == 1:
                a, w, c = a[0], w[0], c[0, 0]
                fn = partial(torch.addmm, c, a, w) if tb else partial(torch.mm, a, w)
            else:
                fn = partial(torch.baddbmm, c, a, w) if tb else partial(torch.bmm, a, w)
            per_option[g] = best(fn) / g
            sums[g] += per_option[g]
        floor += min(per_option.values())
    return {"clock": clock, "threads": torch.get_num_threads(), "mflop_per_update": round(mflop, 1),
            "ms_per_option_by_batch": {str(g): round(1e3 * v, 3) for g, v in sums.items()},
            "per_option_ms": round(1e3 * floor, 3)}


# ---------------------------------------------------------------------- 2. collection speed
def env_loop(env, steps: int, rand_action: bool):
    td = env.reset()
    actions = torch.rand(steps, env.task_info.action_dim) * 2 - 1

    def run():
        nonlocal td
        for i in range(steps):
            if rand_action:
                td = env.rand_action(td)
            else:
                td.set("action", actions[i])
            _, td = env.step_and_maybe_reset(td)

    return run


def env_direct_loop(env, steps: int):
    """The env as the collector steps a single ``TaskEnv``: ``_advance`` and, at an episode's end, ``_reset`` (no
    tensordicts; the simulation, the step count and the reset)."""
    env.reset()
    actions = torch.rand(steps, env.task_info.action_dim) * 2 - 1

    def run():
        for i in range(steps):
            _, _, _, terminated, truncated = env._advance(actions[i])
            if terminated or truncated:
                env._reset(None)

    return run


def bench_collection(args, setups: dict) -> dict:
    steps = args.collect_steps
    runs = {
        "env_step_and_maybe_reset": env_loop(make_env(TASK, seed=args.seed + 7), steps, rand_action=False),
        "env_rand_action": env_loop(make_env(TASK, seed=args.seed + 8), steps, rand_action=True),
        "env_advance_direct": env_direct_loop(make_env(TASK, seed=args.seed + 10), steps),
    }
    for name in ("flat", "dsc_K8"):
        if name not in setups:
            continue
        src = setups[name].agent
        for fpb in (1, 100):
            env = make_env(TASK, seed=args.seed + 11 + fpb)
            col = OptionCollector(env, src.option_set, setups[name].collector.policy, frames_per_batch=fpb, gamma=0.99,
                                  noise=src.noise)
            n_batches = max(1, steps // fpb)

            def run(col=col, n_batches=n_batches):
                for _ in range(n_batches):
                    col.rollout_batch()

            runs[f"{name}_collector_fpb{fpb}"] = run
        if name == "dsc_K8":  # as in Trainer: invalidate_masks() after every batch once chainer.events is non-empty
            env = make_env(TASK, seed=args.seed + 31)
            col = OptionCollector(env, src.option_set, src.policy, frames_per_batch=1, gamma=0.99, noise=src.noise)

            def run_inv(col=col):
                for _ in range(steps):
                    col.rollout_batch()
                    col.invalidate_masks()

            runs["dsc_K8_collector_fpb1_invalidate_masks_each_step"] = run_inv
    for f in runs.values():  # warm-up
        f()
    cpu: dict[str, list[float]] = {k: [] for k in runs}
    wall: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.rounds):
        for k, f in runs.items():
            c, w = time.process_time(), time.perf_counter()
            f()
            cpu[k].append(steps / (time.process_time() - c))
            wall[k].append(steps / (time.perf_counter() - w))
    ref = "env_step_and_maybe_reset"
    out: dict = {}
    for k in runs:
        out[k] = {
            "steps_per_s_cpu": med(cpu[k], 1),
            "steps_per_s_wall": med(wall[k], 1),
            "ratio_to_env_cpu": med([a / b for a, b in zip(cpu[k], cpu[ref])], 3),
            "ratio_to_env_wall": med([a / b for a, b in zip(wall[k], wall[ref])], 3),
            "us_per_step_cpu": round(1e6 / statistics.median(cpu[k]), 1),
        }
    result = {"steps_per_round": steps, "rounds": args.rounds, "reference": ref, "runs": out}
    if args.profile_steps:
        for name in ("flat", "dsc_K8"):
            if name in setups:
                col = setups[name].collector
                result[f"profile_collector_step_{name}"] = profile(col.rollout_batch, 5 * args.profile_steps)
        env = make_env(TASK, seed=args.seed + 9)
        result["profile_env_step"] = profile(env_loop(env, 1, rand_action=False), 5 * args.profile_steps)
    return result


# ---------------------------------------------------------------------- 3. memory (a child process per run)
def storage_bytes(buffer) -> int:
    storage = buffer.storage
    if not getattr(storage, "initialized", False):
        return 0
    data = storage._storage
    return sum(t.numel() * t.element_size() for t in data.values(True, True))


def memory_child(args) -> dict:
    k = None if args.memory_child == "flat" else int(args.memory_child)
    marks = {"imports": rss_bytes()}
    setup = Setup(args.memory_child, k, args, frames_per_batch=100, seed=args.seed, marks=marks)
    # Buffers filling as in training, but the agent does not learn; uniform random starts so that every option's
    # buffer receives transitions (a non-learning agent started at the start state never reaches the far sets).
    setup.collector.set_reset_options(uniform_start=True)
    setup.collector.reset(TensorDict({"uniform_start": torch.tensor(True)}, []))
    c, w = time.process_time(), time.perf_counter()
    n, trace = 0, []
    while n < args.memory_steps:
        setup.step(learn=False)
        n += 100
        if n % max(100, args.memory_steps // 10) == 0:
            trace.append([n, mib(rss_bytes())])
    cpu, wall = time.process_time() - c, time.perf_counter() - w
    agent = setup.agent
    buffers = {str(i): {"transitions": len(lr), "storage_bytes": storage_bytes(lr.buffer),
                        "capacity": lr.buffer.storage.max_size} for i, lr in agent.learners.items()}
    if agent.hierarchical:
        buffers["smdp"] = {"transitions": len(agent.q_learner), "storage_bytes": storage_bytes(agent.q_learner.buffer),
                           "capacity": agent.q_learner.buffer.storage.max_size}
    total = sum(b["storage_bytes"] for b in buffers.values())
    stored = sum(b["transitions"] for b in buffers.values())
    written = sum(b["transitions"] * b["storage_bytes"] // b["capacity"] for b in buffers.values())
    return {
        "config": "flat" if k is None else f"dsc_K{k}",
        "learning": False,
        "steps": n,
        "collect_store_steps_per_s_cpu": round(n / cpu, 1),
        "collect_store_steps_per_s_wall": round(n / wall, 1),
        "rss_mib_after": {key: mib(v) for key, v in marks.items()},
        "rss_after_construction_mib": mib(marks["collector"]),
        "rss_after_run_mib": mib(rss_bytes()),
        "peak_rss_mib_vmhwm": mib(hwm_bytes()),
        "peak_rss_mib_ru_maxrss": mib(peak_rss_bytes()),
        "rss_trace_mib": trace,
        "buffers": buffers,
        "storage_bytes_allocated_total_mib": mib(total),
        "storage_bytes_written_mib": mib(written),
        "transitions_stored_total": stored,
    }


def bench_memory(args) -> dict:
    out = {"note": "learning OFF for these figures: collect + store (+ chainer.observe) only, frames_per_batch=100, "
                   "uniform random start states, buffer capacity 1e6 per option buffer and for the SMDP buffer "
                   "(Table 2). Each configuration runs in its own fresh process (concurrently). LazyTensorStorage "
                   "allocates the full capacity on the first write (torch.empty): pages become resident only when "
                   "written, so RSS grows with the transitions stored (storage_bytes_written), not with "
                   "storage_bytes_allocated. peak_rss_mib_vmhwm is the child's own peak; ru_maxrss also counts "
                   "the parent's RSS at fork (Linux keeps the pre-exec high-water mark)."}
    procs = {}
    for which in args.memory_configs:
        cmd = [sys.executable, __file__, "--memory-child", which, "--memory-steps", str(args.memory_steps),
               "--threads", str(args.threads), "--seed", str(args.seed), "--overlap", str(args.overlap),
               "--spread", str(args.spread), "--points-per-set", str(args.points_per_set)]
        procs[which] = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for which, proc in procs.items():
        stdout, stderr = proc.communicate()
        if proc.returncode != 0:
            out[which] = {"error": stderr[-2000:]}
            continue
        child = json.loads(stdout.strip().splitlines()[-1])
        out[child["config"]] = child
    return out


# ---------------------------------------------------------------------- main
def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=150, help="timed loop steps per configuration per round")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--options", type=int, nargs="+", default=[1, 4, 8, 16], help="numbers of learned options")
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    p.add_argument("--quick", action="store_true", help="a smoke test: few steps, short memory runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overlap", type=float, default=0.4, help="each set's piece of the path widened by this "
                   "fraction of a piece on both sides")
    p.add_argument("--spread", type=float, default=1.2, help="std of the fit points' offset across the corridor")
    p.add_argument("--points-per-set", type=int, default=200, help="points each one-class SVM is fitted on")
    p.add_argument("--prefill", type=int, default=300, help="pre-fill steps at least (untimed)")
    p.add_argument("--prefill-max", type=int, default=20_000)
    p.add_argument("--warmup", type=int, default=20, help="untimed loop steps per configuration before the rounds")
    p.add_argument("--collect-steps", type=int, default=2000, help="collection benchmark steps per run per round")
    p.add_argument("--memory-steps", type=int, default=100_000)
    p.add_argument("--memory-configs", nargs="*", default=["8", "flat"], help="'flat' or a number of options")
    p.add_argument("--profile-steps", type=int, default=100, help="cProfile this many steps of DSC K8 and flat "
                   "(0: no profile)")
    p.add_argument("--parts-reps", type=int, default=40, help="repetitions of each piece of agent.learn")
    p.add_argument("--skip", nargs="*", default=[], choices=["training", "collection", "memory"])
    p.add_argument("--buffer-write-interval", type=int, default=None, help="agent.buffer_write_interval: rows "
                   "each buffer stages between TorchRL extends (default: the config's, 64)")
    p.add_argument("--output", default=None, help="where to write the JSON (default benchmarks/results/"
                   "train_speed.json)")
    p.add_argument("--no-write", action="store_true", help="do not write the JSON file")
    p.add_argument("--memory-child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.quick:
        args.steps, args.rounds, args.warmup = 20, 2, 3
        args.collect_steps, args.memory_steps, args.profile_steps, args.parts_reps = 200, 2000, 10, 5
    return args


def main(argv=None) -> dict:
    args = parse(argv)
    torch.set_num_threads(args.threads)
    if args.memory_child is not None:
        print(json.dumps(memory_child(args)))
        return {}
    import tensordict
    import torchrl

    t_start = time.perf_counter()
    write_interval = args.buffer_write_interval
    if write_interval is None:
        write_interval = DSCConfig().agent.buffer_write_interval
    result: dict = {
        "benchmark": "train_speed",
        "commit": commit(),
        "command": " ".join(["python", "benchmarks/train_speed.py", *map(shlex.quote, sys.argv[1:])]),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "torch": torch.__version__, "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
                    "torch_threads": torch.get_num_threads(), "load_average_start": load()},
        "settings": {"task": TASK, "hidden": [400, 300], "batch_size": 64, "buffer_size": 1_000_000,
                     "updates_per_step": "one DDPG update per option whose initiation set holds s (+ global) and one "
                                         "DQN update of the policy over options (DSC only)",
                     "steps": args.steps, "rounds": args.rounds, "options": args.options, "overlap": args.overlap,
                     "spread": args.spread, "buffer_write_interval": write_interval,
                     "points_per_set": args.points_per_set, "clock": "process_time (CPU) and perf_counter (wall)",
                     "timed_loop": "collector.rollout_batch(); agent.store(batch); agent.chainer.observe(batch) and "
                                   "collector.invalidate_masks() if chainer.events (as Trainer); agent.learn(batch). "
                                   "No evaluation, logging or checkpoints.",
                     "quick": args.quick},
    }
    setups = {}
    if "memory" not in args.skip:  # first, while this process is small (see peak_rss_bytes)
        result["memory"] = bench_memory(args)
        result["machine"]["load_average_after_memory"] = load()
    if "training" not in args.skip:
        result["training"], setups = bench_training(args)
        result["machine"]["load_average_after_training"] = load()
    if "collection" not in args.skip:
        if not setups:
            setups = {"flat": Setup("flat", None, args, seed=args.seed),
                      "dsc_K8": Setup("dsc_K8", 8, args, seed=args.seed)}
        result["collection"] = bench_collection(args, setups)
        result["machine"]["load_average_after_collection"] = load()
    setups.clear()
    result["machine"]["load_average_end"] = load()
    result["acceptance"] = acceptance(result)
    result["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    text = json.dumps(result, indent=1)
    print(text)
    if not args.no_write:
        out = Path(args.output) if args.output else RESULTS / "train_speed.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    return result


def acceptance(result: dict) -> dict:
    """The issue's lines. With one torch thread a ratio is judged on the CPU clock (robust to other processes);
    with more, CPU time adds up the threads, so it is judged on the wall clock (run on an otherwise idle machine)."""
    threads = result.get("machine", {}).get("torch_threads", 1)
    clock = "cpu" if threads == 1 else "wall"
    out: dict = {"judged_on": f"{clock} clock ({threads} torch thread{'s' if threads > 1 else ''})"}
    tr = result.get("training", {}).get("configs", {})
    if "dsc_K8" in tr:
        r = tr["dsc_K8"][f"ratio_to_flat_{clock}"]
        out["dsc_K8_train_ratio_to_flat"] = {"ratio_cpu": tr["dsc_K8"]["ratio_to_flat_cpu"],
                                             "ratio_wall": tr["dsc_K8"]["ratio_to_flat_wall"],
                                             "required": 0.6, "goal": 0.8, "holds": r >= 0.6, "goal_met": r >= 0.8}
        if "flat" in tr:
            f, d = tr["flat"][f"ms_per_step_{clock}"], tr["dsc_K8"][f"ms_per_step_{clock}"]
            out[f"dsc_K8_extra_ms_per_step_over_flat_{clock}"] = {p: round(d[p] - f[p], 3) for p in f}
        training = result["training"]
        parts = training.get("learn_parts_ms", {}).get("dsc_K8", {})
        judged = training.get("learn_parts_clock") == clock
        if parts and judged and "flat" in tr:
            ddpg, dqn = parts["ddpg_update_global_only"], parts["dqn_update"]
            n_upd = tr["dsc_K8"]["mean_ddpg_updates_per_step"]
            flat_total = 1e3 / tr["flat"][f"steps_per_s_{clock}"]
            best = flat_total + (n_upd - 1) * ddpg + dqn
            out["dsc_K8_ratio_if_only_learning_were_added"] = {
                "model": "flat ms/step + (mean DDPG updates - 1) x one DDPG update + one DQN update, "
                         f"i.e. collect/store/chain cost as flat's ({clock} clock)",
                "ms_per_step": round(best, 2), "ratio": round(flat_total / best, 3)}
        floor = training.get("product_floor")
        if floor and floor["clock"] == clock and "naive_torchrl_ddpg" in tr:
            # DSC does all that flat does plus (n - 1) more option updates, each at least its products (u0). So
            # dsc/flat <= F / (F + (n - 1) u0), which grows with flat's step time F; F <= naive / 2 where flat
            # holds its own line. Hence no pair of implementations that run a step's work in sequence meets both
            # lines when this bound is < 0.6.
            n_upd = tr["dsc_K8"]["mean_ddpg_updates_per_step"]
            half_naive = 0.5e3 / tr["naive_torchrl_ddpg"][f"steps_per_s_{clock}"]
            u0 = floor["per_option_ms"]
            bound = half_naive / (half_naive + (n_upd - 1) * u0)
            out["dsc_K8_ratio_bound_with_flat_at_2x_naive"] = {
                "model": "F / (F + (n - 1) u0) with F = naive ms/step / 2 (the most flat may take and hold its "
                         "line), n = mean DDPG updates per DSC K8 step, u0 = product floor of one option's update "
                         f"({clock} clock): the best DSC K8 / flat that an implementation running a step's work one "
                         "piece after another can reach with flat >= 2x naive (with more threads, one that overlaps "
                         "learning with the env's steps is not covered)",
                "F_ms": round(half_naive, 3), "n": n_upd, "u0_ms": u0, "bound": round(bound, 3),
                "rules_out_0.6": bound < 0.6}
            one = training.get("learn_parts_ms", {}).get("flat", {}).get("ddpg_update_global_only")
            if one and judged:
                out["update_16_options_ratio_floor"] = {
                    "model": "16 x u0 / our one-option update (learn_parts flat ddpg_update_global_only): the "
                             "least a 16-option update can cost against this implementation's one-option update, "
                             "however it is batched",
                    "ratio_floor": round(16 * u0 / one, 2), "required_at_most": 3.0, "rules_out_3x": 16 * u0 / one > 3}
    if "flat" in tr and "naive_torchrl_ddpg" in tr:
        ratios = {}
        for c in ("cpu", "wall"):
            flat = tr["flat"][f"per_round_steps_per_s_{c}"]
            naive = tr["naive_torchrl_ddpg"][f"per_round_steps_per_s_{c}"]
            ratios[c] = med([a / b for a, b in zip(flat, naive)], 3)
        out["flat_ddpg_ratio_to_naive_torchrl_loop"] = {"ratio_cpu": ratios["cpu"], "ratio_wall": ratios["wall"],
                                                        "required": 2.0, "holds": ratios[clock] >= 2.0}
    col = result.get("collection", {}).get("runs", {})
    for name in ("dsc_K8_collector_fpb1", "dsc_K8_collector_fpb100", "flat_collector_fpb1", "flat_collector_fpb100"):
        if name in col:
            r = col[name][f"ratio_to_env_{clock}"]
            out[f"{name}_ratio_to_env"] = {"ratio_cpu": r, "ratio_wall": col[name]["ratio_to_env_wall"],
                                           "required": 0.5, "holds": r >= 0.5}
            direct = col.get("env_advance_direct")
            if direct:  # for reading, not a line: the env without TorchRL's step wrapping, as the collector runs it
                out[f"{name}_ratio_to_env"]["ratio_to_env_advance_direct"] = round(
                    col[name][f"steps_per_s_{clock}"] / direct[f"steps_per_s_{clock}"], 3)
    return out

if __name__ == "__main__":
    main()
