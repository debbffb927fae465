"""Wall time of the paper scenario's Monte Carlo (proposed method) on this machine.

Prints one JSON object: {"bench": "montecarlo", "runs": R, "jobs": J, "wall_s": ..., ...}.
Runs in a fresh temporary folder, so nothing is resumed.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from lmswarm.config import Scenario  # noqa: E402
from lmswarm.experiments.montecarlo import run_montecarlo  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--particles", type=int, default=None)
    ap.add_argument("--out", help="keep the outputs in this (fresh) folder")
    a = ap.parse_args()
    sc = Scenario()
    if a.particles:
        sc = sc.replace(filter={"particles": a.particles})
    with tempfile.TemporaryDirectory() as d:
        out = Path(a.out) if a.out else Path(d)
        if any(out.glob("runs/run_*.npz")):
            raise SystemExit(f"{out} already holds runs; a benchmark needs a fresh folder")
        t0 = time.monotonic()
        s = run_montecarlo(sc, a.runs, 0, a.jobs, out, quiet=True)
        wall = time.monotonic() - t0
    print(
        json.dumps(
            {
                "bench": "montecarlo",
                "runs": a.runs,
                "jobs": a.jobs,
                "particles": sc.filter.particles,
                "wall_s": round(wall, 1),
                "rmse_mean": round(s["rmse_mean"], 3),
                "decision_ms_median": round(s["decision_ms_median"], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
