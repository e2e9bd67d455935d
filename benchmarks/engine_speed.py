"""Training speed of flat DDPG and of DSC with K learned options on Point-Maze, this tree against another commit's.

One measurement (``--run flat`` or ``--run dsc8``) builds the trainer's pieces from the package on ``PYTHONPATH``
(``DSCAgent``, ``OptionCollector``) and times the trainer's per-step work (``collector.rollout_batch()``,
``agent.store``, ``chainer.observe``, ``agent.learn``: no evaluation, logging or checkpoints) over ``--steps`` steps
after ``--warmup`` steps, on this process's CPU clock, at ``--threads`` torch threads; it prints one JSON line. For
DSC the K options are made as the chainer makes them: each gets positive states along the U-maze path (the last one
also around the start, so chaining is over) and ends its gestation through ``SkillChainer._end_gestation``, then is
set done. Every buffer is filled to a batch first (50-step episodes from uniform starts, no learning); the timed
steps start from the task's start state.

``--compare OLD_TREE`` runs the measurements of both trees in fresh processes, the two trees' processes of a round
side by side (so both see the same machine load), for ``--rounds`` rounds, and writes the medians and their ratios
to ``benchmarks/results/engine_speed.json`` with the commits and the command. The other tree needs only the same
public pieces (``git worktree add /tmp/old <commit>``).

Usage::

    python benchmarks/engine_speed.py --compare /tmp/old --rounds 5
    python benchmarks/engine_speed.py --run dsc8 --steps 300
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()
CONFIGS = {"flat": 0, "dsc8": 8}
#: the U-maze path from the start to the goal (free cell centres)
PATH = [(0.0, 0.0), (4.0, 0.0), (8.0, 0.0), (8.0, 4.0), (8.0, 8.0), (4.0, 8.0), (0.0, 8.0)]


def path_points(lo: float, hi: float, n: int, g, torch):
    """``n`` points at arc length uniform in ``[lo, hi]`` along :data:`PATH`, offset across the corridor."""
    s = lo + torch.rand(n, generator=g) * (hi - lo)
    off = (torch.randn(n, generator=g) * 1.2).clamp(-1.8, 1.8)
    out, s0 = torch.empty(n, 2), 0.0
    for (ax, ay), (bx, by) in zip(PATH[:-1], PATH[1:]):
        a, b = torch.tensor([ax, ay]), torch.tensor([bx, by])
        seg = b - a
        on = (s >= s0) & (s <= s0 + 4.0)
        normal = torch.stack([-seg[1], seg[0]]) / 4.0
        out[on] = a + ((s[on] - s0) / 4.0).unsqueeze(-1) * seg + off[on].unsqueeze(-1) * normal
        s0 += 4.0
    return out


def measure(config: str, steps: int, warmup: int, threads: int, seed: int = 0) -> dict:
    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
    import torch
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    import torchrl_dsc
    from torchrl_dsc.agent import DSCAgent
    from torchrl_dsc.collectors import OptionCollector
    from torchrl_dsc.config import DSCConfig, TaskConfig
    from torchrl_dsc.envs import make_env
    from torchrl_dsc.modules import OptionPhase

    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    k = CONFIGS[config]
    cfg = OmegaConf.structured(DSCConfig(task=TaskConfig(name="point_maze")))
    cfg.options.enabled = k > 0
    env = make_env("point_maze", seed=seed)
    agent = DSCAgent(cfg, env.task_info)
    obs_dim = env.task_info.obs_dim
    if k:
        g = torch.Generator().manual_seed(seed)
        chainer, option_set = agent.chainer, agent.option_set
        option_set.discard_pending()
        parent, d = None, 24.0 / k
        for j in range(1, k + 1):
            option = option_set.create_child(parent)
            xy = path_points(max(0.0, 24.0 - (j + 0.4) * d), min(24.0, 24.0 - (j - 1.4) * d), 200, g, torch)
            if j == k:
                xy = torch.cat([xy, (torch.rand(20, 2, generator=g) * 2 - 1) * 0.5])
            states = torch.cat([xy, torch.zeros(len(xy), obs_dim - 2)], -1)
            option.add_examples(positives=states)
            option.add_triggers(states[:5], torch.zeros(5, dtype=torch.long))
            chainer._end_gestation(option)  # the chainer's own join: classifier, networks, learner, Q output
            option.phase = OptionPhase.DONE
            parent = option
        chainer.finished = True
        option_set.discard_pending()
    collector = OptionCollector(env, agent.option_set, agent.policy if k else None, frames_per_batch=1,
                                gamma=cfg.agent.gamma, noise=agent.noise)

    def step(learn: bool = True) -> None:
        batch = collector.rollout_batch()
        agent.store(batch)
        if agent.chainer is not None:
            seen = len(agent.chainer.events)
            agent.chainer.observe(batch)
            if len(agent.chainer.events) != seen:
                collector.invalidate_masks()
        if learn:
            agent.learn(batch)

    # the options' replay buffers: DSCAgent.buffers since 0.2, each learner's own buffer before
    buffers = (list(agent.buffers.values()) if hasattr(agent, "buffers")
               else [learner.buffer for learner in agent.learners.values()])
    prefill = 0
    while prefill < 20_000 and not (all(len(b) >= cfg.agent.batch_size for b in buffers)
                                   and (not k or agent.q_learner.ready)):
        collector.reset(TensorDict({"uniform_start": torch.tensor(True)}, []))
        for _ in range(50):
            step(learn=False)
        prefill += 50
    collector.reset()
    for _ in range(warmup):
        step()
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(steps):
        step()
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return {"config": config, "options": len(agent.option_set) - 1, "steps": steps, "prefill_steps": prefill,
            "steps_per_s_cpu": round(steps / cpu, 2), "steps_per_s_wall": round(steps / wall, 2),
            "package": str(Path(torchrl_dsc.__file__).resolve().parents[1])}


def commit(tree: Path) -> str:
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=tree)
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                           cwd=tree).stdout.strip()
    return out.stdout.strip() + ("-dirty" if dirty else "")


def compare(old: Path, args) -> dict:
    trees = {"old": old.resolve(), "new": HERE.parents[1]}
    runs: dict = {tree: {c: [] for c in args.configs} for tree in trees}
    for r in range(args.rounds):
        for config in args.configs:
            procs = {}
            for tree, path in trees.items():
                cmd = [sys.executable, str(HERE), "--run", config, "--steps", str(args.steps), "--warmup",
                       str(args.warmup), "--threads", str(args.threads)]
                env = dict(os.environ, PYTHONPATH=str(path), RL_LOGGING_LEVEL="WARNING")
                procs[tree] = subprocess.Popen(cmd, cwd=path, env=env, stdout=subprocess.PIPE, text=True)
            for tree, proc in procs.items():
                out, _ = proc.communicate()
                if proc.returncode:
                    raise RuntimeError(f"{tree} {config} exited {proc.returncode}")
                runs[tree][config].append(json.loads(out.strip().splitlines()[-1]))
            print(f"round {r}: {config}", {t: runs[t][config][-1]["steps_per_s_cpu"] for t in trees}, flush=True)
    figures = {}
    for config in args.configs:
        med = {t: statistics.median(x["steps_per_s_cpu"] for x in runs[t][config]) for t in trees}
        pairs = [n["steps_per_s_cpu"] / o["steps_per_s_cpu"] for o, n in zip(runs["old"][config], runs["new"][config])]
        figures[config] = {"steps_per_s_cpu_median": {t: round(v, 2) for t, v in med.items()},
                           "new_over_old_of_medians": round(med["new"] / med["old"], 3),
                           "new_over_old_median_of_rounds": round(statistics.median(pairs), 3),
                           "rounds": {t: [x["steps_per_s_cpu"] for x in runs[t][config]] for t in trees},
                           "options": runs["new"][config][0]["options"]}
    return {"benchmark": "engine_speed", "command": shlex.join(["python", *sys.argv]),
            "commits": {t: commit(p) for t, p in trees.items()}, "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
            "settings": {"task": "point_maze", "steps": args.steps, "warmup": args.warmup, "threads": args.threads,
                         "clock": "process CPU time", "rounds": args.rounds,
                         "pairing": "each round runs the two trees' processes side by side"},
            "figures": figures}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", choices=sorted(CONFIGS))
    p.add_argument("--compare", type=Path, help="the other tree (e.g. a git worktree of the baseline commit)")
    p.add_argument("--configs", nargs="+", default=list(CONFIGS))
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--warmup", type=int, default=30)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=HERE.parent / "results" / "engine_speed.json")
    args = p.parse_args(argv)
    if args.run:
        print(json.dumps(measure(args.run, args.steps, args.warmup, args.threads)))
    elif args.compare:
        result = compare(args.compare, args)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        print(json.dumps(result["figures"], indent=1))
    else:
        p.error("give --run or --compare")


if __name__ == "__main__":
    main()
