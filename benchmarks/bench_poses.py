"""CPU time a call of the planner's pose glue, in a paper replicate, on this tree and a base.

Each measurement is a fresh interpreter (``python -S``, ``PYTHONPATH`` = the tree, as
``bench_replicate.py`` runs one) that wraps the functions below with a timer on the thread's
CPU clock (``time.thread_time_ns``, so a loaded machine's other work is not counted), runs a
2-step warm-up and then ``simulate(Scenario(), seed)``, and prints per function its calls
and its microseconds a call:

* inclusive: ``dynamics.rollout`` (every caller), ``dynamics.step``, ``dynamics.feasible``,
  ``turn_circle_fits``, ``horizon.candidate_plans``, ``AgentCore.fixed_poses``,
  ``search.macro_plans``;
* less what they call: ``methods.plan_information`` less the objective and the detection
  search (the decision's pose glue: candidate_plans, fixed_poses, best_response's own, the
  tie-break with the belief's mean), ``horizon.best_response`` less the objective.

A timer costs the parent about half a microsecond of its own. The two trees alternate (A B
A B ...) for every seed and repeat; per tree the medians over seeds and repeats are printed
(calls, microseconds a call, milliseconds a replicate), base first.

``--micro`` then times each function alone on fixed inputs (the paper's horizon of 3: the
27 candidates, 3 peers' plans, the 25 macro-actions of 20 steps), the best of 7 x 500 calls
in a fresh process per tree and repeat.

Usage, with the base checked out beside this tree::

    python benchmarks/bench_poses.py --base ../base --seeds 0 1 --reps 2 --micro
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from pathlib import Path

from bench_replicate import run as run_child  # this folder's: the fresh-process child

CHILD = r"""
import json, sys, time
from lmswarm.config import Scenario
from lmswarm.core import agent
from lmswarm.model import dynamics
from lmswarm.planning import horizon, methods, search
from lmswarm.sim.simulator import simulate

clock = time.thread_time_ns
T = {}  # name -> [calls, ns]

def timed(name, f):
    T.setdefault(name, [0, 0])
    def g(*a, **k):
        t0 = clock()
        try:
            return f(*a, **k)
        finally:
            rec = T[name]
            rec[0] += 1
            rec[1] += clock() - t0
    return g

r = timed("rollout", dynamics.rollout)
for mod in (dynamics, horizon, search, agent):
    if hasattr(mod, "rollout"):
        mod.rollout = r
st = timed("step", dynamics.step)
dynamics.step = agent.step = st
dynamics.feasible = horizon.feasible = timed("feasible", dynamics.feasible)
dynamics.turn_circle_fits = timed("turn_circle_fits", dynamics.turn_circle_fits)
horizon.candidate_plans = timed("candidate_plans", horizon.candidate_plans)
agent.AgentCore.fixed_poses = timed("fixed_poses", agent.AgentCore.fixed_poses)
search.macro_plans = timed("macro_plans", search.macro_plans)
methods.plan_information = timed("plan_information", methods.plan_information)
methods._plan_search = timed("_plan_search", methods._plan_search)
horizon.best_response = timed("best_response", horizon.best_response)
io = horizon.information_objective
horizon.information_objective = lambda *a: timed("objective", io(*a))

seed = int(sys.argv[1])
sc = Scenario()
simulate(sc.replace(scenario={"n_steps": 2}), seed=seed)
for v in T.values():
    v[:] = [0, 0]
simulate(sc, seed=seed)
ns = {k: v[1] for k, v in T.items()}
own = {
    "plan_information": ns["plan_information"] - ns["objective"] - ns["_plan_search"],
    "best_response": ns["best_response"] - ns["objective"],
}
out = {}
for k, (n, t) in T.items():
    t = own.get(k, t)
    out[k] = {"calls": n, "us": round(t / n / 1e3, 2) if n else None, "ms": round(t / 1e6, 2)}
print(json.dumps({"funcs": out, "src": sys.modules[simulate.__module__].__file__}))
"""
MICRO = r"""
import json, sys, time
import numpy as np
from lmswarm.config import Scenario
from lmswarm.model import dynamics
from lmswarm.planning import horizon, search
from lmswarm.sim.simulator import simulate

simulate(Scenario().replace(scenario={"n_steps": 2}), seed=0)  # imports, kernels loaded
cfg = Scenario().dynamics
s = np.array([100.0, -200.0, 0.3, 150.0])
A = dynamics.all_sequences(3)
S, P = np.array([[0.0, 50.0, 1.0, 180.0]] * 3), np.array([[0, 1, 2]] * 3)
states = dynamics.rollout(s, A, cfg)
calls = {
    "rollout 27 x 3": lambda: dynamics.rollout(s, A, cfg),
    "rollout 3 x 3": lambda: dynamics.rollout(S, P, cfg),
    "candidate_plans": lambda: horizon.candidate_plans(s, 3, cfg),
    "step": lambda: dynamics.step(s, 1, cfg),
    "macro_plans 25 x 20": lambda: search.macro_plans(s, 20, cfg),
    "feasible 27 x 3": lambda: dynamics.feasible(states, cfg),
}
out = {}
for k, f in calls.items():
    best = float("inf")
    for _ in range(7):
        t0 = time.thread_time_ns()
        for _ in range(500):
            f()
        best = min(best, (time.thread_time_ns() - t0) / 500 / 1e3)
    out[k] = round(best, 2)
print(json.dumps({"funcs": out, "src": sys.modules[simulate.__module__].__file__}))
"""
NAMES = (
    "rollout",
    "step",
    "feasible",
    "turn_circle_fits",
    "candidate_plans",
    "fixed_poses",
    "macro_plans",
    "plan_information",
    "best_response",
)


def run(tree: Path, python: str, seed: int, code: str = CHILD) -> dict:
    """The per-function figures ``code`` prints on ``tree`` (:func:`bench_replicate.run`'s
    fresh ``python -S`` child)."""
    return run_child(tree, python, seed, code)["funcs"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--base", type=Path, required=True, help="the base source tree")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1])
    ap.add_argument("--reps", type=int, default=2, help="measurements per tree and seed")
    ap.add_argument("--micro", action="store_true", help="also each function alone on fixed inputs")
    a = ap.parse_args()
    here = Path(__file__).resolve().parents[1]
    trees = {"base": a.base, "this": here}
    rows: dict[str, list[dict]] = {k: [] for k in trees}
    for s in a.seeds:
        for r in range(a.reps):
            for name in ("base", "this") if r % 2 == 0 else ("this", "base"):
                rows[name].append(run(trees[name], sys.executable, s))
    load = round(os.getloadavg()[0], 2)
    head = ("calls", "calls", "base us", "this us", "base ms", "this ms")
    print(f"{'function':18s} " + " ".join(f"{h:>8s}" for h in head))
    for f in NAMES:
        med = {}
        for k in trees:
            us = [x[f]["us"] for x in rows[k] if x[f]["us"] is not None]
            ms = [x[f]["ms"] for x in rows[k]]
            calls = statistics.median(x[f]["calls"] for x in rows[k])
            med[k] = (calls, statistics.median(us) if us else float("nan"), statistics.median(ms))
        print(
            f"{f:18s} {med['base'][0]:8.0f} {med['this'][0]:8.0f}"
            f" {med['base'][1]:8.2f} {med['this'][1]:8.2f}"
            f" {med['base'][2]:8.2f} {med['this'][2]:8.2f}"
        )
    print(json.dumps({"seeds": a.seeds, "reps": a.reps, "load1": load}))
    if a.micro:  # the best of 7 x 500 calls, per tree the median of reps processes
        mic: dict[str, list[dict]] = {k: [] for k in trees}
        for r in range(a.reps):
            for name in ("base", "this") if r % 2 == 0 else ("this", "base"):
                mic[name].append(run(trees[name], sys.executable, 0, MICRO))
        print(f"{'alone, us a call':22s} {'base':>8s} {'this':>8s}")
        for f in mic["base"][0]:
            b, n = (statistics.median(x[f] for x in mic[k]) for k in ("base", "this"))
            print(f"{f:22s} {b:8.2f} {n:8.2f}")
        print(json.dumps({"micro_reps": a.reps, "load1": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
