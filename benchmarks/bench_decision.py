"""Median time of one planning decision: T = 3, 4-agent sequential, the last agent.

Prints one JSON object per line. ``--particles`` lines: {"bench": "decision", "particles": N,
"median_ms": ...} on the paper scenario (K = 4) simulated for 30 steps first. ``--bits``
lines: {"bench": "decision", "bits": K, "particles": 200, "median_ms": ...,
"run_median_ms": ...}, the first figure on a belief warmed up for 30 steps *at that K* (the
cost depends on how wide the cloud stays, so a belief from another K would mislead), the
second the median over every decision of a full run (``--run-steps``, 100 by default) at K.
``--tail`` lines: {"bench": "decision", "tail": m, "median_ms": ...}, the decision with
``planner.tail = m`` on the belief and peers' plans the paper's planner (tail 0) flew to.
``--clock cpu`` times both figures in process CPU time (for a shared machine, where wall time
measures the other users): ``median_ms`` by the benchmark's clock, ``run_median_ms`` from the
agents' own CPU-time record of each decision (``AgentCore.decision_cpu``; with the wall clock,
their wall-time record). BLAS runs one thread, as in ``lmswarm`` runs (``lmswarm.cli``): a
second OpenBLAS thread on a shared 2-core machine made the K = 6 figure vary 2x between
invocations. Every line carries the 1-minute load average when it was printed.

``--kernels numpy|numba`` sets the planner's path (``LMSWARM_KERNELS``; every line says
which ran: ``"kernels": "numba"`` or ``"numpy"``); ``--interleave`` runs every figure on both
paths alternately (numpy, numba, numpy, ...), so a change of load falls on both alike.
``--compile`` times, in fresh interpreters, the compiled kernels' first call (numba's import
and compilation, or loading them from its disk cache): one line with an empty cache, one with
the cache it left (``{"bench": "compile", "cache": "empty" | "warm", "cpu_s", "wall_s"}``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from lmswarm import _jit  # noqa: E402
from lmswarm.config import Scenario  # noqa: E402
from lmswarm.core.agent import AgentCore, Outgoing  # noqa: E402
from lmswarm.estimation.filter import ParticleFilter  # noqa: E402
from lmswarm.model.seeker import SeekerModel  # noqa: E402
from lmswarm.sim.simulator import simulate  # noqa: E402
from lmswarm.wire.packets import Psi  # noqa: E402

CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def _decision_ms(
    sc: Scenario, reps: int, warm_steps: int, clock=time.perf_counter, warm: Scenario | None = None
) -> float:
    """Median wall time of the last agent's decision on the belief after ``warm_steps`` (flown
    by ``warm``, default ``sc``)."""
    res = simulate((warm or sc).replace(scenario={"n_steps": warm_steps}), seed=1)
    last = res.states[-1]
    model, rng = SeekerModel(sc.seeker, sc.quantizer, sc.prior), np.random.default_rng(1)
    belief = ParticleFilter.from_cloud(
        model, sc.filter, sc.prior, sc.dynamics.area, rng, res.particles[3], res.weights[3]
    )
    ag = AgentCore(3, sc, last[3], seed=1, order=[0, 1, 2, 3], belief=belief)
    ag.start_tick(warm_steps, None)

    def packets() -> dict[int, Psi]:
        return {
            j: Psi(j, warm_steps, None, tuple(last[j]), tuple(int(a) for a in res.plans[-1, j]))
            for j in range(3)
        }

    for psi in packets().values():
        ag.receive(psi)
    times = []
    for _ in range(reps):
        t0 = clock()
        ag.propose()  # decide's planning step; repeatable on one tick
        times.append(clock() - t0)
    return round(float(np.median(times)) * 1e3, 2)


@contextlib.contextmanager
def _decision_cpu():
    """Collect every agent's CPU-time record of its decisions (``decision_cpu``) meanwhile."""
    out: list[float] = []
    decide = AgentCore.decide

    def recorded(self: AgentCore, *args, **kwargs) -> Outgoing:
        psi = decide(self, *args, **kwargs)
        out.append(self.decision_cpu)
        return psi

    AgentCore.decide = recorded
    try:
        yield out
    finally:
        AgentCore.decide = decide


def bench(N: int, reps: int, clock=time.perf_counter, warm_steps: int = 30) -> dict:
    sc = Scenario().replace(filter={"particles": N})
    return {
        "bench": "decision",
        "particles": N,
        "plan_particles": min(N, sc.planner.plan_particles),
        "mi_samples": sc.planner.mi_samples,
        "median_ms": _decision_ms(sc, reps, warm_steps, clock),
    }


def bench_tail(m: int, reps: int, clock=time.perf_counter, warm_steps: int = 30) -> dict:
    """The decision with ``planner.tail = m``, on the belief the paper's planner flew to."""
    sc = Scenario().replace(planner={"tail": m})
    return {
        "bench": "decision",
        "tail": m,
        "median_ms": _decision_ms(sc, reps, warm_steps, clock, Scenario()),
    }


def bench_bits(
    K: int, reps: int, run_steps: int, clock=time.perf_counter, warm_steps: int = 30
) -> dict:
    sc = Scenario().replace(filter={"particles": 200}, quantizer={"bits": K})
    out = {
        "bench": "decision",
        "bits": K,
        "particles": 200,
        "median_ms": _decision_ms(sc, reps, warm_steps, clock),
    }
    if run_steps:
        with _decision_cpu() as cpu:
            res = simulate(sc.replace(scenario={"n_steps": run_steps}), seed=2)
        run = cpu if clock is time.process_time else res.decision_s
        out["run_median_ms"] = round(float(np.median(run)) * 1e3, 2)
        out["run_steps"] = run_steps
    return out


#: the compiled kernels' first call in a fresh interpreter: one planning decision's
#: rb_information on a small belief, timed around the call only (imports done before)
COMPILE_CHILD = r"""
import json, os, time
import numpy as np
from lmswarm import _jit
from lmswarm.config import Scenario
from lmswarm.model.dynamics import all_sequences, rollout
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning.information import rb_information
assert _jit.enabled()
sc = Scenario()
model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
rng = np.random.default_rng(0)
X = np.column_stack([rng.uniform(0, 600, (200, 2)), rng.uniform(20, 25, 200)])
W = np.full(200, 1 / 200)
A = all_sequences(3)
P = rollout(np.array([300.0, 300.0, 0.0, 200.0]), A, sc.dynamics)[..., :3]
args = (model, X, W, P[0, :1], A, P, 16, rng)
c0, w0 = time.process_time(), time.perf_counter()
rb_information(*args)
c1, w1 = time.process_time(), time.perf_counter()
rb_information(*args)
c2 = time.process_time()
print(json.dumps({"cpu_s": c1 - c0, "wall_s": w1 - w0, "second_call_cpu_s": c2 - c1}))
"""


def bench_compile() -> list[dict]:
    """The first call's CPU and wall time with an empty numba cache, then with the one it left."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="lmswarm-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, LMSWARM_KERNELS="numba")
        for label in ("empty", "warm"):
            p = subprocess.run(
                [sys.executable, "-c", COMPILE_CHILD],
                env=env,
                capture_output=True,
                text=True,
                check=False,
            )
            if p.returncode:
                raise SystemExit(p.stderr.strip().splitlines()[-1])
            row = json.loads(p.stdout.splitlines()[-1])
            rows.append(
                {"bench": "compile", "cache": label} | {k: round(v, 4) for k, v in row.items()}
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--particles", type=int, nargs="*", default=None)
    ap.add_argument("--bits", type=int, nargs="*", default=None)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--run-steps", type=int, default=100, help="0 skips the full run")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="wall")
    ap.add_argument("--tail", type=int, nargs="*", default=None, help="planner.tail values")
    ap.add_argument("--kernels", choices=["numpy", "numba"], default=None)
    ap.add_argument("--interleave", action="store_true", help="both paths, alternately")
    ap.add_argument("--compile", action="store_true", help="the kernels' first-call time")
    a = ap.parse_args()
    clock = CLOCKS[a.clock]
    if a.compile:
        for row in bench_compile():
            print(json.dumps(row | {"load1": os.getloadavg()[0]}), flush=True)
        if a.particles is None and a.bits is None and a.tail is None:
            return
    if a.particles is None and a.bits is None and a.tail is None:
        a.particles = [200, 1000, 2000]
    modes = ["numpy", "numba"] if a.interleave else [a.kernels or _jit.MODE]

    def emit(row: dict) -> None:
        row |= {"kernels": "numba" if _jit.enabled() else "numpy", "clock": a.clock}
        print(json.dumps(row | {"load1": os.getloadavg()[0]}), flush=True)

    jobs = [(bench, (N, a.reps, clock)) for N in a.particles or []]
    jobs += [(bench_tail, (m, a.reps, clock)) for m in a.tail or []]
    jobs += [(bench_bits, (K, a.reps, a.run_steps, clock)) for K in a.bits or []]
    for fn, args in jobs:
        for mode in modes:
            _jit.MODE = mode
            emit(fn(*args))


if __name__ == "__main__":
    main()
