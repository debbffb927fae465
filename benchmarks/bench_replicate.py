"""CPU time of one paper replicate on two source trees, side by side: this one and a base.

A replicate is ``simulate(Scenario(), seed)``: 4 agents, 100 steps, 200 particles, the
proposed method. Each measurement is a fresh interpreter that imports one tree, runs a
2-step warm-up (imports, the planner's tables) and times the full run on its own CPU-time
clock (``time.process_time``, one BLAS thread), so a loaded machine's other work is not
counted. The two trees alternate (A B A B ...) for every seed and repeat, so a change of
load during the benchmark falls on both alike. Prints one JSON line per measurement, then
per seed the median CPU seconds of each tree and their ratio, then the overall ratio (the
sum over seeds of the medians), with the 1-minute load average.

Usage, with the base checked out beside this tree (``git worktree add ../base f37e200``)::

    python benchmarks/bench_replicate.py --base ../base --seeds 0 1 2 3 --reps 2

Each child runs ``python -S`` with ``PYTHONPATH`` = its tree and the interpreter's
site-packages: without ``site`` no ``.pth`` file runs, so an editable install of either
tree cannot hand the child its modules (it would: an editable finder serves
``lmswarm.<subpackage>`` from the installed tree even when ``lmswarm`` itself comes from
``PYTHONPATH``); the child checks that the simulator it runs is its tree's.
``--base-python`` runs the base under another interpreter.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import os, sys, json, time
from lmswarm.config import Scenario
try:
    from lmswarm.sim.simulator import simulate
except ImportError:  # before the package split
    from lmswarm.simulator import simulate
seed = int(sys.argv[1])
sc = Scenario()
simulate(sc.replace(scenario={"n_steps": 2}), seed=seed)
c0 = time.process_time()
res = simulate(sc, seed=seed)
cpu = time.process_time() - c0
src = sys.modules[simulate.__module__].__file__
print(json.dumps({"cpu_s": cpu, "rmse": float(res.rmse[-1].mean()), "src": src}))
"""
SITE = "import json, sysconfig; p = sysconfig.get_paths(); print(json.dumps([p['purelib'], p['platlib']]))"  # noqa: E501


def run(tree: Path, python: str, seed: int, code: str = CHILD) -> dict:
    """The JSON row ``code`` (by default :data:`CHILD`) prints for ``seed``, run in a fresh
    ``python -S`` on ``tree`` (the module docstring says why), its ``src`` checked and removed."""
    q = subprocess.run([python, "-c", SITE], capture_output=True, text=True, check=True)
    site = json.loads(q.stdout)
    path = os.pathsep.join([str(tree.resolve()), *dict.fromkeys(site)])
    env = dict(os.environ, PYTHONPATH=path)
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[v] = "1"
    out = subprocess.run(
        [python, "-S", "-c", code, str(seed)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=tree,
    )
    row = json.loads(out.stdout.strip().splitlines()[-1])
    src = Path(row.pop("src")).resolve()
    if tree.resolve() not in src.parents:
        raise SystemExit(f"the child ran the simulator of {src}, not of {tree}")
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--base", type=Path, required=True, help="the base source tree")
    ap.add_argument("--base-python", default=sys.executable)
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3])
    ap.add_argument("--reps", type=int, default=2, help="measurements per tree and seed")
    a = ap.parse_args()
    here = Path(__file__).resolve().parents[1]
    trees = {"base": (a.base, a.base_python), "this": (here, sys.executable)}
    cpu: dict[str, dict[int, list[float]]] = {k: {s: [] for s in a.seeds} for k in trees}
    for s in a.seeds:
        for r in range(a.reps):
            order = ("base", "this") if r % 2 == 0 else ("this", "base")
            for name in order:
                row = run(*trees[name], s)
                cpu[name][s].append(row["cpu_s"])
                row |= {"tree": name, "seed": s, "load1": round(os.getloadavg()[0], 2)}
                print(json.dumps(row), flush=True)
    tot = {k: 0.0 for k in trees}
    for s in a.seeds:
        med = {k: statistics.median(cpu[k][s]) for k in trees}
        for k in trees:
            tot[k] += med[k]
        print(
            json.dumps(
                {
                    "seed": s,
                    "base_cpu_s": round(med["base"], 3),
                    "this_cpu_s": round(med["this"], 3),
                    "ratio": round(med["this"] / med["base"], 3),
                }
            )
        )
    print(
        json.dumps(
            {
                "seeds": a.seeds,
                "reps": a.reps,
                "base_cpu_s": round(tot["base"], 3),
                "this_cpu_s": round(tot["this"], 3),
                "ratio": round(tot["this"] / tot["base"], 3),
                "load1": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
