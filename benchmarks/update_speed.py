"""One DDPG update of K options: StackedDDPG against TorchRL's DDPGLoss and the other ways to batch.

Prints one JSON object (milliseconds; the minimum over interleaved repetitions, which resists a busy
machine; medians too):

* ``methods`` (paper sizes) and ``methods_small`` (32-32): one update of K = 1, 4, 8, 16 options, all
  active, by ``optionlearner_loop`` (a Python loop of :class:`~torchrl_dsc.objectives.OptionLearner`:
  TorchRL's ``DDPGLoss`` + Adam + ``SoftUpdate``), ``vmap_autograd`` (``torch.func.stack_module_state``
  + ``torch.vmap`` of a ``functional_call`` loss, autograd, one Adam over the stacked tensors),
  ``bmm_autograd`` (the stacked weights through ``torch.baddbmm``, autograd) and ``stacked``
  (:class:`StackedDDPG`: ``baddbmm`` forward, hand-written backward, fused Adam); the ratios
  ``stacked K16 / stacked K1`` and ``stacked K16 / optionlearner K1``.
* ``subsets``: 8 options of which only some learn (DSC: those whose initiation set holds the state).
* ``td3``: one TD3 update of K = 1 and 4 options, a loop of TorchRL ``TD3Loss`` learners against
  :class:`~torchrl_dsc.objectives.stacked.StackedTD3`.
* ``loop``: per-iteration time of the naive TorchRL DDPG loop (act, one env step, ``rb.add``,
  ``rb.sample``, ``DDPGLoss``, backward, two optimizer steps, a soft update) against the same loop with
  ``StackedDDPG.update`` (``stacked``), and with ``StackedDDPG.act`` for acting too (``stacked_fast_act``).

Usage: ``python benchmarks/update_speed.py [--hidden 400 300] [--batch 64] [--threads 2] [--quick]``
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import os
import statistics
import sys
import time

import torch
from tensordict import TensorDict
from torch.func import functional_call, stack_module_state

from torchrl_dsc.modules.networks import make_ddpg_actor, make_ddpg_critic
from torchrl_dsc.objectives.stacked import StackedDDPG

#: the timer: wall clock, or this process's CPU time (``--clock cpu``, meaningful with one thread)
CLOCK = time.perf_counter
OBS, ACT = 6, 2  # point maze
KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
        ("next", "terminated"))


def batch(*shape: int) -> TensorDict:
    return TensorDict(
        {
            "observation": torch.randn(*shape, OBS),
            "action": torch.rand(*shape, ACT) * 2 - 1,
            "next": {
                "observation": torch.randn(*shape, OBS),
                "reward": -torch.ones(*shape, 1),
                "done": torch.rand(*shape, 1) < 0.05,
                "terminated": torch.rand(*shape, 1) < 0.05,
            },
        },
        list(shape),
    )


def bench(fns: dict, reps: int, warmup: int = 3) -> dict:
    """Time every function ``reps`` times, interleaved; ms, min and median."""
    for f in fns.values():
        for _ in range(warmup):
            f()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(reps):
        for k, f in fns.items():
            t = CLOCK()
            f()
            times[k].append(CLOCK() - t)
    return {
        k: {"min": round(min(v) * 1e3, 3), "median": round(statistics.median(v) * 1e3, 3)}
        for k, v in times.items()
    }


# ---------------------------------------------------------------------- competitors
def option_learners(k: int, hidden):
    from torchrl_dsc.envs import GoalTest
    from torchrl_dsc.modules import Option
    from torchrl_dsc.objectives import OptionLearner

    goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
    learners = []
    for i in range(k):
        option = Option(i, obs_dim=OBS, action_dim=ACT, goal_test=goal, classifier_indices=(0, 1),
                        is_global=True, hidden=hidden)
        learners.append(OptionLearner(option, batch_size=64, buffer_size=1000))
    return learners


class VmapDDPG:
    """All K options through ``torch.vmap`` of a functional DDPG loss; autograd; Adam on stacked tensors."""

    def __init__(self, k: int, hidden, gamma=0.99, tau=0.01):
        actors = [make_ddpg_actor(OBS, ACT, hidden).module for _ in range(k)]
        critics = [make_ddpg_critic(OBS, ACT, hidden).module for _ in range(k)]
        self.pa, _ = stack_module_state(actors)
        self.pc, _ = stack_module_state(critics)
        self.ta = {n: p.detach().clone() for n, p in self.pa.items()}
        self.tc = {n: p.detach().clone() for n, p in self.pc.items()}
        self.actor = copy.deepcopy(actors[0]).to("meta")
        self.critic = copy.deepcopy(critics[0]).to("meta")
        self.opt_a = torch.optim.Adam(self.pa.values(), lr=1e-4)
        self.opt_c = torch.optim.Adam(self.pc.values(), lr=1e-3)
        self.gamma, self.tau = gamma, tau

    def _loss(self, pa, pc, ta, tc, s, a, r, s2, term):
        with torch.no_grad():
            mu2 = functional_call(self.actor, ta, (s2,))
            q2 = functional_call(self.critic, tc, (torch.cat([s2, mu2], -1),))
            y = r + self.gamma * (~term).float() * q2
        lv = (functional_call(self.critic, pc, (torch.cat([s, a], -1),)) - y).square().mean()
        mu = functional_call(self.actor, pa, (s,))
        pcd = {n: p.detach() for n, p in pc.items()}
        la = -functional_call(self.critic, pcd, (torch.cat([s, mu], -1),)).mean()
        return lv, la

    def update(self, td):
        nxt = td["next"]
        lv, la = torch.vmap(self._loss)(self.pa, self.pc, self.ta, self.tc, td["observation"], td["action"],
                                        nxt["reward"], nxt["observation"], nxt["terminated"])
        self.opt_a.zero_grad()
        self.opt_c.zero_grad()
        (lv.sum() + la.sum()).backward()
        self.opt_c.step()
        self.opt_a.step()
        with torch.no_grad():
            targets = [*self.ta.values(), *self.tc.values()]
            torch._foreach_lerp_(targets, [*self.pa.values(), *self.pc.values()], self.tau)


class BmmAutogradDDPG:
    """Stacked ``[K, out, in]`` weights through ``torch.baddbmm``; autograd; Adam on stacked tensors."""

    def __init__(self, k: int, hidden, gamma=0.99, tau=0.01):
        def stack(make):
            nets = [make(OBS, ACT, hidden).module for _ in range(k)]
            layers = [[m for m in net.modules() if isinstance(m, torch.nn.Linear)] for net in nets]
            return [torch.stack([getattr(ls[j], a).detach() for ls in layers]).requires_grad_()
                    for j in range(len(layers[0])) for a in ("weight", "bias")]

        self.pa, self.pc = stack(make_ddpg_actor), stack(make_ddpg_critic)
        self.ta = [p.detach().clone() for p in self.pa]
        self.tc = [p.detach().clone() for p in self.pc]
        self.opt_a = torch.optim.Adam(self.pa, lr=1e-4)
        self.opt_c = torch.optim.Adam(self.pc, lr=1e-3)
        self.gamma, self.tau = gamma, tau

    @staticmethod
    def _mlp(ws, x, tanh):
        n = len(ws) // 2
        for i in range(n):
            x = torch.baddbmm(ws[2 * i + 1].unsqueeze(1), x, ws[2 * i].transpose(1, 2))
            if i < n - 1:
                x = torch.relu(x)
        return torch.tanh(x) if tanh else x

    def update(self, td):
        nxt = td["next"]
        s, a, s2 = td["observation"], td["action"], nxt["observation"]
        with torch.no_grad():
            q2 = self._mlp(self.tc, torch.cat([s2, self._mlp(self.ta, s2, True)], -1), False)
            y = nxt["reward"] + self.gamma * (~nxt["terminated"]).float() * q2
        lv = (self._mlp(self.pc, torch.cat([s, a], -1), False) - y).square().mean((1, 2))
        pcd = [p.detach() for p in self.pc]
        la = -self._mlp(pcd, torch.cat([s, self._mlp(self.pa, s, True)], -1), False).mean((1, 2))
        self.opt_a.zero_grad()
        self.opt_c.zero_grad()
        (lv.sum() + la.sum()).backward()
        self.opt_c.step()
        self.opt_a.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.ta + self.tc, self.pa + self.pc, self.tau)


def stacked(k: int, hidden) -> StackedDDPG:
    return StackedDDPG([make_ddpg_actor(OBS, ACT, hidden) for _ in range(k)],
                       [make_ddpg_critic(OBS, ACT, hidden) for _ in range(k)])


# ---------------------------------------------------------------------- sections
def methods(hidden, b: int, ks, reps: int) -> dict:
    out: dict = {}
    for k in ks:
        td = batch(k, b)
        parts = [td[i] for i in range(k)]
        learners = option_learners(k, hidden)
        vm, bm, st = VmapDDPG(k, hidden), BmmAutogradDDPG(k, hidden), stacked(k, hidden)

        def loop(learners=learners, parts=parts):
            for learner, part in zip(learners, parts):
                learner.update(batch=part)

        fns = {
            "optionlearner_loop": loop,
            "vmap_autograd": lambda vm=vm, td=td: vm.update(td),
            "bmm_autograd": lambda bm=bm, td=td: bm.update(td),
            "stacked": lambda st=st, td=td: st.update(td),
        }
        out[f"K{k}"] = bench(fns, reps if k <= 4 else max(5, reps // 3))
    res = {name: {k: out[k][name]["min"] for k in out} for name in out[f"K{ks[0]}"]}
    res["median"] = {name: {k: out[k][name]["median"] for k in out} for name in out[f"K{ks[0]}"]}
    if "K16" in out and "K1" in out:
        k16, k1 = out["K16"], out["K1"]
        res["ratio_stacked_K16_over_stacked_K1"] = round(k16["stacked"]["min"] / k1["stacked"]["min"], 2)
        res["ratio_stacked_K16_over_optionlearner_K1"] = round(
            k16["stacked"]["min"] / k1["optionlearner_loop"]["min"], 2
        )
    if "K1" in out:
        res["speedup_stacked_over_optionlearner"] = {
            k: round(out[k]["optionlearner_loop"]["min"] / out[k]["stacked"]["min"], 2) for k in out
        }
    return res


def subsets(hidden, b: int, reps: int) -> dict:
    k = 8
    st = stacked(k, hidden)
    learners = option_learners(k, hidden)
    cases = {"[0]": [0], "[0,1]": [0, 1], "[0,5]": [0, 5], "[0,3,6]": [0, 3, 6], "all8": list(range(8))}
    fns = {}
    for name, active in cases.items():
        tds = batch(len(active), b)
        parts = [tds[i] for i in range(len(active))]
        fns[f"stacked {name}"] = lambda st=st, tds=tds, active=active: st.update(tds, active)

        def loop(active=active, parts=parts):
            for i, part in zip(active, parts):
                learners[i].update(batch=part)

        fns[f"optionlearner_loop {name}"] = loop
    r = bench(fns, max(5, reps // 2))
    return {name: r[name]["min"] for name in r}


def td3(hidden, b: int, ks, reps: int) -> dict:
    """One TD3 update of K options: a loop of OptionLearner(algorithm="td3") (TorchRL's TD3Loss, two Adams,
    SoftUpdate) against StackedTD3; each figure averages two updates (the actor learns at every other one)."""
    from torchrl_dsc.envs import GoalTest
    from torchrl_dsc.modules import Option
    from torchrl_dsc.objectives.option_learner import OptionLearner
    from torchrl_dsc.objectives.stacked import StackedTD3

    goal = GoalTest(indices=(0, 1), center=(0.0, 8.0), radius=0.6)
    res: dict = {}
    for k in ks:
        options = [Option(0, obs_dim=OBS, action_dim=ACT, goal_test=goal, classifier_indices=(0, 1), is_global=True,
                          hidden=hidden) for _ in range(k)]
        learners = [OptionLearner(o, algorithm="td3", batch_size=b, buffer_size=10) for o in options]
        learner = StackedTD3([copy.deepcopy(o.actor) for o in options], [copy.deepcopy(o.critic) for o in options])
        data = batch(k, b)
        rows = [data[i] for i in range(k)]

        def loop(learners=learners, rows=rows):
            for _ in range(2):
                for lrn, td in zip(learners, rows):
                    lrn.update(td.clone())

        def fused(learner=learner, data=data):
            for _ in range(2):
                learner.update(data)

        r = bench({"optionlearner_td3_loop": loop, "stacked_td3": fused}, reps if k <= 4 else max(5, reps // 3))
        res[f"K{k}"] = {name: {s: round(v / 2, 3) for s, v in t.items()} for name, t in r.items()}
        res[f"K{k}"]["speedup"] = round(r["optionlearner_td3_loop"]["min"] / r["stacked_td3"]["min"], 2)
    return res


def make_loop_env():
    try:
        from torchrl_dsc.envs import make_env

        env = make_env("point_maze", seed=0)
        return env, "point_maze"
    except Exception as err:  # the env may be missing while it is being built: a random-vector env
        print(f"make_env('point_maze') failed ({err!r}); using a random-vector env", file=sys.stderr)
        return None, "random_vector"


def loops(hidden, b: int, iters: int, reps: int) -> dict:
    """The naive TorchRL DDPG loop against the same loop with StackedDDPG, per iteration (ms)."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

    env, env_name = make_loop_env()

    def stepper():
        if env is None:
            def step(td):
                out = td.clone()
                out["next"] = TensorDict({"observation": torch.randn(OBS), "reward": -torch.ones(1),
                                          "done": torch.zeros(1, dtype=torch.bool),
                                          "terminated": torch.zeros(1, dtype=torch.bool)}, [])
                return out, TensorDict({"observation": out["next", "observation"]}, [])
            return step, TensorDict({"observation": torch.randn(OBS)}, [])
        def step(td):
            out, nxt = env.step_and_maybe_reset(td)
            return out.select(*KEYS), nxt
        return step, env.reset()

    def filled_buffer():
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100_000), batch_size=b)
        rb.extend(batch(2000))
        return rb

    # naive TorchRL loop
    actor, critic = make_ddpg_actor(OBS, ACT, hidden), make_ddpg_critic(OBS, ACT, hidden)
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    opt_a = torch.optim.Adam(list(loss.actor_network_params.values(True, True)), lr=1e-4)
    opt_c = torch.optim.Adam(list(loss.value_network_params.values(True, True)), lr=1e-3)
    updater = SoftUpdate(loss, tau=0.01)
    rb_naive = filled_buffer()
    step_naive, state_naive = stepper()

    # ours
    learner = stacked(1, hidden)
    rb_ours = filled_buffer()
    step_ours, state_ours = stepper()
    # ours, acting with StackedDDPG.act (no TensorDictModule call)
    learner_fast = stacked(1, hidden)
    rb_fast = filled_buffer()
    step_fast, state_fast = stepper()

    def act(module, td):
        with torch.no_grad():
            td = module(td.select("observation"))
        td["action"] = (td["action"] + 0.1 * torch.randn(ACT)).clamp(-1, 1)
        return td

    def naive():
        nonlocal state_naive
        for _ in range(iters):
            tr, state_naive = step_naive(act(actor, state_naive))
            rb_naive.add(tr)
            out = loss(rb_naive.sample())
            opt_a.zero_grad()
            opt_c.zero_grad()
            (out["loss_value"] + out["loss_actor"]).backward()
            opt_c.step()
            opt_a.step()
            updater.step()

    def ours():
        nonlocal state_ours
        for _ in range(iters):
            tr, state_ours = step_ours(act(learner.actors[0], state_ours))
            rb_ours.add(tr)
            learner.update(rb_ours.sample())

    def ours_fast_act():
        nonlocal state_fast
        for _ in range(iters):
            td = state_fast.select("observation")
            td["action"] = (learner_fast.act(td["observation"]) + 0.1 * torch.randn(ACT)).clamp(-1, 1)
            tr, state_fast = step_fast(td)
            rb_fast.add(tr)
            learner_fast.update(rb_fast.sample())

    fns = {"naive_torchrl": naive, "stacked": ours, "stacked_fast_act": ours_fast_act}
    r = bench(fns, reps, warmup=1)
    res = {"env": env_name, "iterations_per_rep": iters}
    res.update({f"{name}_ms_per_iter": round(r[name]["min"] / iters, 3) for name in r})
    for name in ("stacked", "stacked_fast_act"):
        res[f"speedup_{name}_over_naive"] = round(r["naive_torchrl"]["min"] / r[name]["min"], 2)
        res[f"median_speedup_{name}"] = round(r["naive_torchrl"]["median"] / r[name]["median"], 2)
    return res


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[400, 300])
    parser.add_argument("--small", type=int, nargs="+", default=[32, 32], help="an overhead-bound size")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="cpu: process CPU time, robust to a busy machine with --threads 1")
    parser.add_argument("--reps", type=int, default=30)
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 4, 8, 16])
    parser.add_argument("--quick", action="store_true", help="few repetitions (a smoke test)")
    args = parser.parse_args(argv)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # keep stdout pure JSON
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    reps = 3 if args.quick else args.reps
    hidden, small = tuple(args.hidden), tuple(args.small)
    result = {
        "setup": {"hidden": hidden, "small": small, "batch": args.batch, "threads": torch.get_num_threads(),
                  "clock": args.clock, "torch": torch.__version__, "cpus": os.cpu_count(),
                  "loadavg_before": os.getloadavg()},
        "methods": methods(hidden, args.batch, args.ks, reps),
        "methods_small": methods(small, args.batch, args.ks, reps),
        "subsets": subsets(hidden, args.batch, reps),
        "td3": td3(hidden, args.batch, [1, 4] if not args.quick else [1], reps),
        "loop": loops(hidden, args.batch, iters=10 if not args.quick else 2, reps=max(5, reps // 2)),
    }
    result["setup"]["loadavg_after"] = os.getloadavg()
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
