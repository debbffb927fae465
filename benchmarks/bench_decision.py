"""Median time of one planning decision: T = 3, 4-agent sequential, the last agent.

Prints one JSON object per line: {"bench": "decision", "particles": N, "median_ms": ...}.
The belief is a realistic mid-run one: the paper scenario simulated for 30 steps first.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from lmswarm.agent import AgentCore
from lmswarm.config import Scenario
from lmswarm.packets import Psi
from lmswarm.simulator import simulate


def bench(N: int, reps: int, warm_steps: int = 30) -> dict:
    sc = Scenario().replace(filter={"particles": N}, scenario={"n_steps": warm_steps})
    res = simulate(sc, seed=1)
    last = res.states[-1]
    ag = AgentCore(3, sc, last[3], seed=1, order=[0, 1, 2, 3])
    ag.pf.X, ag.pf.lw = res.particles[3].copy(), np.log(res.weights[3])
    ag.start_tick(warm_steps, None)
    for j in range(3):
        ag.receive(
            Psi(j, warm_steps, None, tuple(last[j]), tuple(int(a) for a in res.plans[-1, j]))
        )
    times = []
    for _ in range(reps):
        ag._current = {
            j: Psi(j, warm_steps, None, tuple(last[j]), tuple(int(a) for a in res.plans[-1, j]))
            for j in range(3)
        }
        t0 = time.perf_counter()
        ag.decide()
        times.append(time.perf_counter() - t0)
    return {
        "bench": "decision",
        "particles": N,
        "plan_particles": min(N, sc.planner.plan_particles),
        "mi_samples": sc.planner.mi_samples,
        "median_ms": round(float(np.median(times)) * 1e3, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--particles", type=int, nargs="+", default=[200, 1000, 2000])
    ap.add_argument("--reps", type=int, default=30)
    a = ap.parse_args()
    for N in a.particles:
        print(json.dumps(bench(N, a.reps)), flush=True)


if __name__ == "__main__":
    main()
