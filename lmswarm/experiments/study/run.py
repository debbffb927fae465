"""Running a study: every missing (cell, replicate) simulated into the study's store."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.experiments.store import Store, encode_curves
from lmswarm.experiments.study.spec import Cell, Study
from lmswarm.experiments.tasks import Progress, run_tasks


def run_replicate(
    cell: Cell, seed: int, replicate: int, plan_information: bool = False
) -> dict[str, Any]:
    """Simulate one replicate of ``cell`` and return its store row (see
    :mod:`lmswarm.experiments.store`).

    ``bytes_per_agent_step`` is the payload bytes the agents offer to their radios (one count
    per broadcast, before loss, without ``overhead_bytes``) divided by agents x (K+1) ticks
    (every agent sends one packet in each of the K+1 ticks). With ``plan_information``
    (``study.plan_information``) the row has the information the swarm's plans added, summed
    over the ticks (nats; each tick's plans together on agent 0's belief, on its own stream:
    :func:`lmswarm.planning.coordination.swarm_information`), else NULL.
    """
    from lmswarm.sim.simulator import simulate

    res = simulate(cell.scenario, seed, replicate, netem=cell.netem, score_plans=plan_information)
    n = res.entropy.shape[1]
    ticks = res.entropy.shape[0]
    ent = res.entropy.mean(axis=1)
    rm, cr = float(res.rmse[-1]), float(res.crb[-1])
    c = res.counters
    return {
        "cell": cell.id,
        "replicate": int(replicate),
        "seed": int(seed),
        "factors_json": json.dumps(cell.factors, sort_keys=True),
        "rmse": rm,
        "entropy": float(ent[-1]),
        "crb_sqrt": cr,
        "efficiency": rm / cr if np.isfinite(cr) and cr > 0 else None,
        "bytes_per_agent_step": res.counters["bytes_sent"] / (n * ticks),
        "missed_plans": float(np.mean(c["missed_plans"])),
        "missed_measurements": float(np.mean(c["missed_measurements"])),
        "links_json": json.dumps(c["links"], sort_keys=True),
        "plan_information": float(np.sum(c["plan_information"])) if plan_information else None,
        "wall_s": float(res.wall_s),
        "curves": encode_curves(res.rmse, ent, res.crb),
    }


def _worker(args: tuple[Cell, int, int, bool]) -> dict[str, Any]:
    from lmswarm.planning.policy import resolve

    resolve(args[0].scenario.planner.method)  # a policy:pkg.module:fn, in a fresh worker too
    return run_replicate(*args)


def run_study(
    study: Study,
    out: str | Path,
    jobs: int = 1,
    progress: bool = True,
    dask: str | None = None,
    dask_timeout: float | None = None,
) -> int:
    """Run every missing (cell, replicate) of ``study`` into ``out/study.sqlite``, in ``jobs``
    local processes or on the Dask cluster whose scheduler is at ``dask`` (same rows either way);
    ``dask_timeout`` seconds to reach it (default ``cluster.CONNECT_TIMEOUT_S``).

    Each finished replicate is committed by this (the parent) process as it comes back, so an
    interrupted run resumes where it stopped and ends with the rows an uninterrupted run
    writes. The store's meta records what the report needs (factors, radius, baseline) and,
    per call, :func:`provenance`. Returns the number of replicates run by this call.
    """
    out = Path(out)
    cells = study.cells()
    with Store(out) as store:
        store.register_cells((c.id, c.digest, c.factors) for c in cells)
        store.set_meta("name", study.name)
        store.set_meta("seed", str(study.seed))
        store.set_meta("replicates", str(study.replicates))
        store.set_meta("factors", json.dumps(study.factors()))
        store.set_meta("radius", repr(study.radius))
        store.set_meta("baseline", study.baseline_id() or "")
        store.set_meta("baseline_factors", json.dumps(dict(study.baseline)))
        sessions = [*json.loads(store.meta().get("sessions", "[]")), provenance()]
        store.set_meta("sessions", json.dumps(sessions))
        done = store.done_all()
        tasks = [
            (c, study.seed, r, study.plan_information)
            for r in range(study.replicates)
            for c in cells
            if (c.id, r) not in done
        ]
        total = len(cells) * study.replicates
        if progress and total > len(tasks) > 0:
            print(f"resuming: {total - len(tasks)} of {total} replicates done", file=sys.stderr)
        bar = Progress(total, total - len(tasks), label="replicates", quiet=not progress)

        def done_one(row: dict[str, Any]) -> None:
            store.add(row)  # one committed transaction per replicate
            bar.update()

        t0 = time.monotonic()
        run_tasks(_worker, tasks, jobs, done_one, dask=dask, dask_timeout=dask_timeout)
        sessions[-1].update(replicates_run=len(tasks), elapsed_s=round(time.monotonic() - t0, 1))
        store.set_meta("sessions", json.dumps(sessions))
    return len(tasks)


def code_version() -> str:
    """The git commit of this checkout (``-dirty`` with uncommitted changes), or ``unknown``."""
    root = Path(__file__).resolve().parents[3]

    def git(*args: str) -> str:
        cmd = ["git", "-C", str(root), *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=10, check=True).stdout

    try:
        head = git("rev-parse", "--short=12", "HEAD").strip()
        dirty = git("status", "--porcelain", "--untracked-files=no").strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def provenance() -> dict[str, Any]:
    """Who ran this: the command line, the code version and the UTC start time."""
    prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    argv = ["lmswarm" if prog == "__main__.py" else prog, *sys.argv[1:]]  # python -m lmswarm.cli
    return {
        "command": " ".join(argv),
        "code_version": code_version(),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
