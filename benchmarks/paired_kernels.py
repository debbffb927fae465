"""Paired comparison of the two paths: final RMSE, compiled minus numpy, seed by seed.

Each seed's paper replicate (``simulate(Scenario(), seed)``, 4 agents, 100 steps) runs twice,
once with ``LMSWARM_KERNELS=numpy`` (bit-identical to the landed code) and once with the
compiled kernels (``numba``). The switch (``_jit.MODE``) is process-wide, so it switches
*every* compiled kernel at once: the planner's information and the filter's (the fusion's
likelihood, its ESS and tempering bisection, ``in_range``). The two differ only where the
compiled values (the information within 1e-12 of a float64 evaluation and within float32
precision of the numpy path; the log-likelihoods within 1e-12 relative) change a decision.
Prints one JSON line per seed, then the summary: how many pairs are identical, the mean
difference, its standard error and 95% interval (t distribution), and the 1-minute load.

Usage::

    python benchmarks/paired_kernels.py --seeds 0-99 --jobs 2 > paired.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402


def _run(task: tuple[int, str]) -> tuple[int, str, float, float]:
    from lmswarm import _jit
    from lmswarm.config import Scenario
    from lmswarm.sim.simulator import simulate

    seed, mode = task
    _jit.MODE = mode
    assert _jit.enabled() == (mode == "numba")
    res = simulate(Scenario(), seed=seed)
    return seed, mode, float(res.rmse[-1].mean()), float(res.entropy[-1].mean())


def _seeds(spec: str) -> list[int]:
    lo, _, hi = spec.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", default="0-99", help="first-last (inclusive)")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    seeds = _seeds(a.seeds)
    tasks = [(s, m) for s in seeds for m in ("numpy", "numba")]
    out: dict[int, dict[str, tuple[float, float]]] = {}
    load0 = os.getloadavg()[0]
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        for seed, mode, rmse, ent in ex.map(_run, tasks):
            out.setdefault(seed, {})[mode] = (rmse, ent)
            if len(out[seed]) == 2:
                (r0, e0), (r1, e1) = out[seed]["numpy"], out[seed]["numba"]
                row = {"seed": seed, "rmse_numpy": r0, "rmse_numba": r1, "diff": r1 - r0}
                print(json.dumps(row | {"entropy_diff": e1 - e0}), flush=True)
    d = np.array([out[s]["numba"][0] - out[s]["numpy"][0] for s in seeds])
    n = d.size
    se = float(d.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    t = float(stats.t.ppf(0.975, n - 1)) if n > 1 else float("nan")
    summary = {
        "pairs": n,
        "identical": int(np.sum(d == 0)),
        "within_1e-6": int(np.sum(np.abs(d) <= 1e-6)),
        "mean_diff": float(d.mean()),
        "se": se,
        "ci95": [float(d.mean() - t * se), float(d.mean() + t * se)],
        "largest_abs_diff": float(np.abs(d).max()),
        "mean_rmse_numpy": float(np.mean([out[s]["numpy"][0] for s in seeds])),
        "load1": [load0, os.getloadavg()[0]],
    }
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
