"""Where a paper replicate's CPU time goes, by function group: planning, fusion, search, other.

One ``simulate(Scenario(), seed)`` run (4 agents, 100 steps, 200 particles) with the agent
core's planning step (``AgentCore.propose``), its fusion (``AgentCore._fuse``) and the
detection search (``methods._plan_search``, inside planning) wrapped in thread CPU-time
counters, so the shares are CPU time whatever the machine's load (a wall-clock profile on a
shared machine charges other processes' time slices to whichever call was preempted).
"planning" excludes the search; "other" is the rest of the run (world, network, records).
``--cprofile N`` also prints the N functions of largest own time under cProfile (wall clock,
for the detail only). Runs on this tree and on the trees before the package split (it looks
for the old module names), so the same script profiles both sides. Prints one JSON line
per seed.

``--trees A B ...`` profiles each seed on each source tree in turn (the order alternating
seed by seed), each run in a fresh ``python -S`` with ``PYTHONPATH`` = the tree and this
interpreter's site-packages (as ``bench_replicate.py`` runs them), then prints per tree the
mean CPU seconds per replicate of each group and its share::

    python benchmarks/profile_replicate.py --seeds 0 1 2 3 --trees ../base .
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from lmswarm.config import Scenario  # noqa: E402

try:  # the layered packages
    from lmswarm.core import agent as agent_mod
    from lmswarm.planning import methods
    from lmswarm.sim.simulator import simulate
except ImportError:  # before the package split
    from lmswarm.simulator import simulate  # type: ignore[no-redef]

    from lmswarm import agent as agent_mod  # type: ignore[no-redef]
    from lmswarm import methods  # type: ignore[no-redef]

clock = time.thread_time


def _timed(fn, acc: dict, key: str, cnt: dict | None = None):
    """``fn`` with its thread CPU time added to ``acc[key]`` (and its calls to ``cnt[key]``)."""

    def wrapped(*a, **k):
        c0 = clock()
        try:
            return fn(*a, **k)
        finally:
            acc[key] += clock() - c0
            if cnt is not None:
                cnt[key] += 1

    return wrapped


def profile(seed: int, cprofile: int = 0) -> dict:
    sc = Scenario()
    simulate(sc.replace(scenario={"n_steps": 2}), seed=seed)  # imports, tables, caches
    acc = {"planning": 0.0, "fusion": 0.0, "search": 0.0}
    Core = agent_mod.AgentCore
    saved = (Core.propose, Core._fuse, methods._plan_search)
    Core.propose = _timed(Core.propose, acc, "planning")
    Core._fuse = _timed(Core._fuse, acc, "fusion")
    methods._plan_search = _timed(methods._plan_search, acc, "search")
    pr = cProfile.Profile() if cprofile else None
    try:
        c0 = clock()
        if pr:
            pr.enable()
        simulate(sc, seed=seed)
        if pr:
            pr.disable()
        total = clock() - c0
    finally:
        Core.propose, Core._fuse, methods._plan_search = saved
    acc["planning"] -= acc["search"]
    acc["other"] = total - acc["planning"] - acc["fusion"] - acc["search"]
    row = {"seed": seed, "cpu_s": round(total, 3)}
    row |= {k: round(v, 3) for k, v in acc.items()}
    row |= {f"{k}_share": round(v / total, 3) for k, v in acc.items()}
    row["load1"] = os.getloadavg()[0]
    if pr:
        pstats.Stats(pr).sort_stats("tottime").print_stats(cprofile)
    return row


GROUPS = ("planning", "fusion", "search", "other")


def _child(tree: Path, seed: int) -> dict:
    paths = sysconfig.get_paths()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), paths["purelib"]]))
    out = subprocess.run(
        [sys.executable, "-S", __file__, "--seeds", str(seed)],
        env=env,
        cwd=tree,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare(trees: list[Path], seeds: list[int]) -> None:
    """Each seed on each tree, alternating; then the mean per tree and group."""
    got: dict[str, list[dict]] = {str(t): [] for t in trees}
    for i, s in enumerate(seeds):
        for t in trees if i % 2 == 0 else trees[::-1]:
            row = _child(t, s) | {"tree": str(t)}
            got[str(t)].append(row)
            print(json.dumps(row), flush=True)
    for t, rows in got.items():
        total = sum(r["cpu_s"] for r in rows) / len(rows)
        mean = {g: sum(r[g] for r in rows) / len(rows) for g in GROUPS}
        load = [round(r["load1"], 1) for r in rows]
        row = {"tree": t, "cpu_s": round(total, 3), "load1": [min(load), max(load)]}
        row |= {g: f"{mean[g]:.3f} ({mean[g] / total:.0%})" for g in GROUPS}
        print(json.dumps(row))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--cprofile", type=int, default=0, metavar="N")
    ap.add_argument("--trees", type=Path, nargs="*", help="source trees to profile in turn")
    a = ap.parse_args()
    if a.trees:
        compare([t.resolve() for t in a.trees], a.seeds)
        return
    for s in a.seeds:
        print(json.dumps(profile(s, a.cprofile)), flush=True)


if __name__ == "__main__":
    main()
