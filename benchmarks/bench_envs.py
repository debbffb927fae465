"""The environment's overhead: env steps per second against ``simulate``'s ticks per second.

For each ``--agents`` n (paper scenario otherwise: 200 particles, the proposed planner, T = 3,
``--netem`` links), interleaved ``--repeats`` times so a load change hits every figure alike:

* ``simulate``: one run of ``--steps`` K steps, ticks/s = (K + 1) / CPU s;
* ``env-expert``: the environment with every agent flying ``infos[a]["expert_action"]``
  (the look-ahead tick is the next state: one planned tick and one copy of the simulation per
  step), steps/s = K / CPU s of reset and the K steps (the last step runs the report tick too);
* ``env-policy``: every agent flying another allowed action than its expert's whenever it has
  one (the look-ahead tick for the observations, then the tick again with the actions).

Prints one JSON object per line, with the 1-minute load average: {"bench": "envs", "agents":
n, "mode": ..., "per_s": ...}; ``--clock cpu`` (default; a shared machine) or ``wall``. BLAS
runs one thread, as ``lmswarm`` runs do.
"""

from __future__ import annotations

import argparse
import json
import os
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from lmswarm.config import Scenario  # noqa: E402
from lmswarm.envs import parallel_env  # noqa: E402
from lmswarm.sim.simulator import simulate  # noqa: E402

CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def _episode(sc: Scenario, seed: int, deviate: bool) -> None:
    env = parallel_env(sc, seed=seed)
    _, infos = env.reset(seed=seed)
    while env.agents:
        actions = {}
        for a in env.agents:
            e = infos[a]["expert_action"]
            other = [int(j) for j in np.flatnonzero(infos[a]["action_mask"]) if j != e]
            actions[a] = other[0] if deviate and other else e
        _, _, _, _, infos = env.step(actions)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--netem", default="perfect")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="cpu")
    a = ap.parse_args()
    clock = CLOCKS[a.clock]
    for n in a.agents:
        sc = Scenario().replace(
            scenario={"agents": n, "n_steps": a.steps}, comms={"netem": a.netem}
        )
        runs = {
            "simulate": (lambda sc=sc, r=0: simulate(sc, r), a.steps + 1),
            "env-expert": (lambda sc=sc, r=0: _episode(sc, r, False), a.steps),
            "env-policy": (lambda sc=sc, r=0: _episode(sc, r, True), a.steps),
        }
        times: dict[str, list[float]] = {m: [] for m in runs}
        for rep in range(a.repeats):
            for mode, (fn, count) in runs.items():
                t0 = clock()
                fn(r=rep)
                times[mode].append(count / (clock() - t0))
        for mode, per_s in times.items():
            line = {
                "bench": "envs",
                "agents": n,
                "steps": a.steps,
                "netem": a.netem,
                "mode": mode,
                "clock": a.clock,
                "per_s": round(float(np.median(per_s)), 3),
                "all": [round(v, 3) for v in per_s],
                "load1": round(os.getloadavg()[0], 2),
            }
            print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
