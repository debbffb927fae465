"""The terminal continuation (``planner.tail``) against the paper's planner, from finished
``lmswarm montecarlo`` folders of the same seed (nothing is re-run; docs/notes/estimation.md, 7).

    python benchmarks/bench_tail.py BASE DIR [DIR ...]

Prints one JSON object per folder, over the runs it shares with BASE (common random
numbers: run r of a seed flies the same world noise streams): the mean final swarm RMSE and
its standard error, its median, the paired difference DIR - BASE (mean, standard error, runs
better), the settle step (first step from which the RMSE stays below 20 units) and the
first crossing below 20 (median, max), and the *ring*: the runs in which some agent spends
at least half of steps 51..100 between 400 and 650 units from the emitter (where, under the
silent reading, a measurement straddles the detection edge at range_max), with the median
final posterior sd sqrt(tr Sigma) (mean over agents) of the runs with and without one.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from bench_issue12 import settle_step

RING = (400.0, 650.0)  # units from the emitter
HELD = 0.5  # share of steps 51..100 one agent spends on the ring


def load(folder: Path) -> dict[int, dict]:
    """Per run: final RMSE, settle, first crossing, ring held, final sd."""
    out = {}
    for p in sorted((folder / "runs").glob("run_*.npz")):
        with np.load(p) as z:
            rm = z["rmse"]
            below = rm < 20.0
            half = z["states"][len(rm) // 2 + 1 :, :, :2]
            d = np.linalg.norm(half - z["target"][:2], axis=-1)  # (K/2, n)
            ring = ((d > RING[0]) & (d < RING[1])).mean(axis=0).max()
            sd = np.sqrt(np.trace(z["cov"][-1], axis1=1, axis2=2)).mean()
            out[int(z["run"])] = {
                "rmse": float(rm[-1]),
                "settle": settle_step(rm),
                "cross": int(np.argmax(below)) if below.any() else len(rm),
                "held": bool(ring >= HELD),
                "sd": float(sd),
            }
    return out


def compare(base: dict[int, dict], runs: dict[int, dict]) -> dict:
    common = sorted(set(base) & set(runs))
    n = len(common)

    def col(D: dict, k: str) -> np.ndarray:
        return np.array([D[r][k] for r in common], dtype=float)

    a, b = col(base, "rmse"), col(runs, "rmse")
    held, sd = col(runs, "held").astype(bool), col(runs, "sd")
    se = (lambda x: float(x.std(ddof=1) / np.sqrt(n))) if n > 1 else (lambda x: float("nan"))
    return {
        "runs": n,
        "rmse_mean": round(float(b.mean()), 3),
        "rmse_se": round(se(b), 3),
        "rmse_median": round(float(np.median(b)), 3),
        "diff_mean": round(float((b - a).mean()), 3),
        "diff_se": round(se(b - a), 3),
        "better": int((b < a).sum()),
        "settle": [float(np.median(col(runs, "settle"))), int(col(runs, "settle").max())],
        "cross": [float(np.median(col(runs, "cross"))), int(col(runs, "cross").max())],
        "ring_held": int(held.sum()),
        "sd_median_held": round(float(np.median(sd[held])), 2) if held.any() else None,
        "sd_median_not": round(float(np.median(sd[~held])), 2) if (~held).any() else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("base", type=Path, help="the paper planner's folder (planner.tail = 0)")
    ap.add_argument("dirs", type=Path, nargs="+")
    a = ap.parse_args()
    base = load(a.base)
    for d in [a.base, *a.dirs]:
        print(json.dumps({"folder": str(d), **compare(base, load(d))}), flush=True)


if __name__ == "__main__":
    main()
