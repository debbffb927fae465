"""Are two source trees' ``simulate`` results the same bit for bit? Array by array, in a table.

For every case (method random, coverage, proposed in each coordination mode, joint with 2
agents, FOV 180) and seed, each tree runs ``simulate(scenario, seed)`` in a fresh
``python -S`` (``PYTHONPATH`` = the tree, as ``bench_replicate.py`` does, so an editable
install of one tree cannot serve the other) and saves every result array but the timings
(``decision_s``, ``fuse_s``, ``wall_s``) to an ``.npz``; then the arrays are compared with
``np.array_equal`` (NaN equal to NaN). Prints one row per case and seed: the arrays that
differ (or ``identical``) and the final RMSE of both. Exit status 1 if any case differs.

Usage::

    python benchmarks/check_identical.py --base ../branch-point --new . --out /tmp/ident

``--out`` keeps the runs; a base run already there is reused (``--fresh`` reruns it), so
checking change after change against one branch point reruns only the new tree.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

#: name -> (scenario file or None, sections for Scenario.replace)
CASES: dict[str, tuple[str | None, dict]] = {
    "random": (None, {"planner": {"method": "random"}}),
    "coverage": (None, {"planner": {"method": "coverage"}}),
    "sequential": (None, {"planner": {"coordination": "sequential"}}),
    "independent": (None, {"planner": {"coordination": "independent"}}),
    "jacobi": (None, {"planner": {"coordination": "jacobi"}}),
    "colored": (None, {"planner": {"coordination": "colored"}}),
    "joint-2": (None, {"planner": {"coordination": "joint"}, "scenario": {"agents": 2}}),
    "fov-180": ("scenarios/fov-180.toml", {}),
}
SKIP = {"decision_s", "fuse_s", "wall_s", "tick_t", "timeline"}

CHILD = r"""
import json, sys
import numpy as np
from lmswarm.config import Scenario
from lmswarm.sim.simulator import simulate
spec = json.loads(sys.argv[1])
sc = Scenario.from_toml(spec["file"]) if spec["file"] else Scenario()
if spec["sections"]:
    sc = sc.replace(**spec["sections"])
res = simulate(sc, seed=spec["seed"])
skip = set(spec["skip"])
arrays = {k: getattr(res, k) for k in res.__dataclass_fields__ if k not in skip}
arrays = {k: v for k, v in arrays.items() if isinstance(v, np.ndarray)}
np.savez(spec["out"], **arrays)
src = sys.modules[simulate.__module__].__file__
print(json.dumps({"src": src}))
"""
SITE = "import json, sysconfig; p = sysconfig.get_paths(); print(json.dumps([p['purelib'], p['platlib']]))"  # noqa: E501


def run(tree: Path, python: str, case: str, seed: int, out: Path) -> None:
    q = subprocess.run([python, "-c", SITE], capture_output=True, text=True, check=True)
    path = os.pathsep.join([str(tree.resolve()), *dict.fromkeys(json.loads(q.stdout))])
    env = dict(os.environ, PYTHONPATH=path)
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[v] = "1"
    file, sections = CASES[case]
    spec = {"file": file, "sections": sections, "seed": seed, "out": str(out), "skip": [*SKIP]}
    p = subprocess.run(
        [python, "-S", "-c", CHILD, json.dumps(spec)],
        env=env,
        capture_output=True,
        text=True,
        cwd=tree,
        check=False,
    )
    if p.returncode:
        raise SystemExit(f"{tree} {case} seed {seed} failed:\n{p.stderr}")
    src = Path(json.loads(p.stdout.strip().splitlines()[-1])["src"]).resolve()
    if tree.resolve() not in src.parents:
        raise SystemExit(f"the child ran the simulator of {src}, not of {tree}")


def compare(a: Path, b: Path) -> tuple[list[str], float, float]:
    A, B = np.load(a), np.load(b)
    diff = [k for k in sorted(set(A) | set(B)) if k not in A or k not in B]
    for k in sorted(set(A) & set(B)):
        x, y = A[k], B[k]
        same = x.shape == y.shape and x.dtype == y.dtype
        if same:
            same = np.array_equal(x, y, equal_nan=x.dtype.kind in "fc")
        if not same:
            diff.append(k)
    return diff, float(np.nanmean(A["rmse"][-1])), float(np.nanmean(B["rmse"][-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True)
    ap.add_argument("--new", type=Path, default=Path("."))
    ap.add_argument("--base-python", default=sys.executable)
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--fresh", action="store_true", help="rerun the base's cases too")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    work = []
    for case in a.cases:
        for seed in a.seeds:
            fb, fn = a.out / f"base-{case}-{seed}.npz", a.out / f"new-{case}-{seed}.npz"
            if a.fresh or not fb.exists():
                work.append((a.base, a.base_python, case, seed, fb))
            work.append((a.new, a.python, case, seed, fn))
    with ThreadPoolExecutor(a.jobs) as ex:
        list(ex.map(lambda w: run(*w), work))
    print("| case | seed | arrays that differ | final RMSE base | new |")
    print("|---|---|---|---|---|")
    bad = 0
    for case in a.cases:
        for seed in a.seeds:
            diff, rb, rn = compare(
                a.out / f"base-{case}-{seed}.npz", a.out / f"new-{case}-{seed}.npz"
            )
            bad += bool(diff)
            print(f"| {case} | {seed} | {', '.join(diff) or 'identical'} | {rb:.6f} | {rn:.6f} |")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
