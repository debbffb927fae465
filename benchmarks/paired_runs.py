"""Paired comparison of two Monte Carlo folders' final RMSE, run by run (the same seeds).

For a change that reorders floating-point operations (issue 24: e.g. the compiled fusion
against the numpy path), run the same Monte Carlo twice and compare::

    lmswarm montecarlo --runs 100 --jobs 2 --out /tmp/mc-new
    LMSWARM_KERNELS=numpy lmswarm montecarlo --runs 100 --jobs 2 --out /tmp/mc-old
    python benchmarks/paired_runs.py /tmp/mc-new /tmp/mc-old

Prints one JSON object: the pairs, how many are identical and within 1e-6, the mean
difference (new - old) with its standard error and 95 % t interval, the median difference
and the largest, and each folder's CPU seconds per replicate (the store's ``cpu_s``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lmswarm.experiments import stats
from lmswarm.experiments.montecarlo import CELL
from lmswarm.experiments.store import Store


def _runs(out: Path) -> tuple[dict[int, float], list[float]]:
    with Store(out) as st:
        rows = st.rows(CELL)
    rmse = {int(r["replicate"]): float(r["rmse"]) for r in rows}
    return rmse, [float(r["cpu_s"]) for r in rows if r.get("cpu_s") is not None]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("new", type=Path)
    ap.add_argument("old", type=Path)
    a = ap.parse_args()
    (new, cpu_new), (old, cpu_old) = _runs(a.new), _runs(a.old)
    runs = sorted(set(new) & set(old))
    x, y = np.array([new[r] for r in runs]), np.array([old[r] for r in runs])
    p = stats.paired(x, y)
    d = x - y
    out = {
        "pairs": p.n,
        "identical": int(np.sum(d == 0)),
        "within_1e-6": int(np.sum(np.abs(d) <= 1e-6)),
        "mean_diff": round(p.mean, 4),
        "se": round(float(d.std(ddof=1) / np.sqrt(d.size)), 4) if d.size > 1 else None,
        "ci95": [round(p.lo, 4), round(p.hi, 4)],
        "median_diff": round(p.median, 4),
        "largest_abs_diff": round(float(np.abs(d).max()), 4) if d.size else None,
        "rmse_mean": [round(float(x.mean()), 4), round(float(y.mean()), 4)],
        "cpu_s_per_replicate": [
            round(float(np.mean(c)), 3) if c else None for c in (cpu_new, cpu_old)
        ],
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
