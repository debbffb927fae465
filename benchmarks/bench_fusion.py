"""CPU time of the particle filter's fusions alone, replayed, on one or more source trees.

A paper replicate (``simulate(Scenario(), seed)``: 4 agents, 100 steps, 200 particles) is run
once with ``ParticleFilter.update`` recorded: each agent's filter as it was before its first
update (a deep copy, its random stream included) and the batches it fused, in order. The
fusions are then replayed ``--reps`` times on copies of those filters, each replay timed on
the thread's CPU clock, so the figure is the filter's own work (the likelihood kernels and
the numpy and Python around them) without the planner's. A replay draws what the run drew
(the filter's stream is its own), and its final clouds must equal the run's bit for bit; the
script checks that and prints a digest of every replayed state (the clouds, weights and
log-likelihoods after every update), so two trees whose digests agree fused the same floats.

``--trees A B`` runs each seed on each tree in a fresh ``python -S`` (``PYTHONPATH`` = the
tree, as ``bench_replicate.py`` runs them), alternating the order seed by seed, and prints
per tree the median replay per seed, the sums and their ratio, with the 1-minute load::

    python benchmarks/bench_fusion.py --trees ../base . --seeds 0 1 2 3 --reps 5

``--cprofile N`` (one tree, in-process) prints the N functions of largest own time of one
replay under cProfile, for the detail.
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import hashlib
import json
import os
import pstats
import statistics
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def record(seed: int):
    """The filters of one replicate before their first update, their batches, their ends."""
    from lmswarm.config import Scenario
    from lmswarm.estimation.filter import ParticleFilter
    from lmswarm.sim.simulator import simulate

    sc = Scenario()
    simulate(sc.replace(scenario={"n_steps": 2}), seed=seed)  # imports, tables, caches
    first: dict[int, ParticleFilter] = {}
    batches: dict[int, list] = {}
    live: dict[int, ParticleFilter] = {}
    update = ParticleFilter.update

    def recorded(self, poses, outcomes):
        key = id(self)
        if key not in first:
            first[key] = copy.deepcopy(self, {id(self.model): self.model})
            batches[key], live[key] = [], self
        batches[key].append((copy.deepcopy(poses), copy.deepcopy(outcomes)))
        return update(self, poses, outcomes)

    ParticleFilter.update = recorded
    try:
        simulate(sc, seed=seed)
    finally:
        ParticleFilter.update = update
    return [(first[k], batches[k], live[k]) for k in first]


def replay(runs, digest: bool = False) -> tuple[float, str]:
    """Thread CPU seconds of every recorded fusion replayed on copies; the states' digest."""
    h = hashlib.sha256()
    cpu = 0.0
    for f0, batches, live in runs:
        f = copy.deepcopy(f0, {id(f0.model): f0.model})
        c0 = time.thread_time()
        if digest:
            for poses, outcomes in batches:
                f.update(poses, outcomes)
                cpu += time.thread_time() - c0
                for a in (f.X, f.lw, f.ll):
                    h.update(a.tobytes())
                c0 = time.thread_time()
        else:
            for poses, outcomes in batches:
                f.update(poses, outcomes)
            cpu += time.thread_time() - c0
        for a, b in ((f.X, live.X), (f.lw, live.lw), (f.ll, live.ll)):
            if a.tobytes() != b.tobytes():
                raise SystemExit("the replay's final cloud is not the run's")
    return cpu, h.hexdigest()[:16]


def measure(seed: int, reps: int, cprofile: int = 0) -> dict:
    runs = record(seed)
    n_updates = sum(len(b) for _, b, _ in runs)
    _, dig = replay(runs, digest=True)
    if cprofile:
        pr = cProfile.Profile()
        pr.enable()
        replay(runs)
        pr.disable()
        pstats.Stats(pr, stream=sys.stderr).sort_stats("tottime").print_stats(cprofile)
    cpu = [replay(runs)[0] for _ in range(reps)]
    return {
        "seed": seed,
        "updates": n_updates,
        "cpu_s": round(statistics.median(cpu), 4),
        "min_s": round(min(cpu), 4),
        "digest": dig,
        "load1": round(os.getloadavg()[0], 2),
    }


def _child(tree: Path, seed: int, reps: int) -> dict:
    paths = sysconfig.get_paths()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), paths["purelib"]]))
    out = subprocess.run(
        [sys.executable, "-S", __file__, "--seeds", str(seed), "--reps", str(reps)],
        env=env,
        cwd=tree,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare(trees: list[Path], seeds: list[int], reps: int) -> None:
    got: dict[str, dict[int, dict]] = {str(t): {} for t in trees}
    for i, s in enumerate(seeds):
        for t in trees if i % 2 == 0 else trees[::-1]:
            row = _child(t, s, reps)
            got[str(t)][s] = row
            print(json.dumps(row | {"tree": str(t)}), flush=True)
    tot = {t: sum(r["cpu_s"] for r in rows.values()) for t, rows in got.items()}
    same = all(len({got[str(t)][s]["digest"] for t in trees}) == 1 for s in seeds)
    base = tot[str(trees[0])]
    for t in trees:
        row = {"tree": str(t), "fusion_cpu_s": round(tot[str(t)], 4)}
        print(json.dumps(row | {"ratio": round(tot[str(t)] / base, 3)}))
    print(json.dumps({"digests_equal": same, "load1": round(os.getloadavg()[0], 2)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--reps", type=int, default=5, help="replays per seed (the median is kept)")
    ap.add_argument("--cprofile", type=int, default=0, metavar="N")
    ap.add_argument("--trees", type=Path, nargs="*", help="source trees to compare in turn")
    a = ap.parse_args()
    if a.trees:
        compare([t.resolve() for t in a.trees], a.seeds, a.reps)
        return
    for s in a.seeds:
        print(json.dumps(measure(s, a.reps, a.cprofile)), flush=True)


if __name__ == "__main__":
    main()
