"""Running cells into the run store: every missing (cell, replicate) simulated and stored
(studies, Monte Carlo and Table 2 all run through :func:`run_cells`)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lmswarm.experiments.store import Store, run_row
from lmswarm.experiments.study.spec import Cell, Study
from lmswarm.experiments.tasks import Progress, run_tasks


def run_replicate(
    cell: Cell,
    seed: int,
    replicate: int,
    plan_information: bool = False,
    keep: str = "",
    root: str = ".",
) -> dict[str, Any]:
    """Simulate one replicate of ``cell`` and return its store row
    (:func:`lmswarm.experiments.store.run_row`). ``keep`` (a path relative to the store's
    folder ``root``; empty: not kept) is where to save the run's arrays (``RunResult.save``);
    the row names it. With ``plan_information`` the row has the plans' information. The row's
    ``cpu_s`` is the simulation's CPU time in this process."""
    from lmswarm.sim.simulator import simulate

    c0 = time.process_time()
    res = simulate(cell.scenario, seed, replicate, netem=cell.netem, score_plans=plan_information)
    cpu_s = time.process_time() - c0  # this process's CPU time, whatever else the machine runs
    if keep:
        path = Path(root) / keep
        path.parent.mkdir(parents=True, exist_ok=True)
        res.save(path)
    return run_row(res, cell.id, cell.factors, plan_information, keep or None) | {"cpu_s": cpu_s}


def _worker(args: tuple[Cell, int, int, bool, str, str]) -> dict[str, Any]:
    from lmswarm.planning.policy import resolve

    resolve(args[0].scenario.planner.method)  # a policy:pkg.module:fn, in a fresh worker too
    return run_replicate(*args)


def _preload(cells: Sequence[Cell]) -> None:
    """What every worker's first replicate would build, built once here before the workers
    start: the simulator's modules, the planner's tables of each seeker model and the
    compiled likelihood (about a second of CPU per worker). Forked workers inherit them;
    workers started otherwise build their own, as before."""
    from lmswarm import _jit
    from lmswarm.experiments.tasks import mp_context

    if mp_context().get_start_method() != "fork":
        return
    from lmswarm.model.seeker import SeekerModel
    from lmswarm.sim import simulator  # noqa: F401  (imported for the workers)

    seen = set()
    if _jit.enabled() and any(c.scenario.planner.method == "coverage" for c in cells):
        from lmswarm.planning.coverage_kernel import warm as warm_coverage

        warm_coverage()
    for c in cells:
        sc = c.scenario
        key = (sc.seeker, sc.quantizer, sc.prior)
        if key in seen:
            continue
        seen.add(key)
        model = SeekerModel(*key)
        if _jit.enabled():
            from lmswarm.model.fusion_kernel import warm

            warm(model)


@dataclass(frozen=True)
class Done:
    """What :func:`run_cells` did: replicates ``run`` now, ``resumed`` (found done), and
    ``other`` rows it did not reuse (another configuration or seed: replaced)."""

    run: int
    resumed: int
    other: int
    resumed_by_cell: dict[str, int] = field(default_factory=dict)


def run_cells(
    out: str | Path,
    cells: Sequence[Cell],
    seed: int,
    replicates: int,
    jobs: int = 1,
    *,
    replace: bool = False,
    keep: Callable[[Cell, int], str] | None = None,
    plan_information: bool = False,
    progress: bool = True,
    label: str = "replicates",
    meta: Mapping[str, str] | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    dask: str | None = None,
    dask_timeout: float | None = None,
) -> Done:
    """Run every missing replicate 0..replicates-1 of every cell into the store in ``out``
    (:class:`lmswarm.experiments.store.Store`), in ``jobs`` local processes or on the Dask
    cluster whose scheduler is at ``dask`` (same rows either way); ``dask_timeout`` seconds to
    reach it (default ``cluster.CONNECT_TIMEOUT_S``).

    The store is claimed for this code first (rows of other lmswarm code are refused, one
    line). Replicate r of every cell runs as ``simulate(cell.scenario, seed, r,
    netem=cell.netem)`` (common random numbers across cells); a stored row is reused only for
    the same cell digest and seed. A cell whose id is stored with another digest is refused,
    or with ``replace`` (a Monte Carlo rerun with another scenario) forgotten and rerun.
    ``keep(cell, r)`` names the file, relative to ``out``, where replicate r's arrays are
    saved (``RunResult.save``); a row whose file is gone is redone. ``meta`` is stored (a
    report's keys), with :func:`provenance` appended to the ``sessions`` list;
    ``on_progress(done, total)`` is called after each replicate stored. Each finished
    replicate is committed by this (the parent) process as it comes back, so an interrupted
    run resumes where it stopped and ends with the rows an uninterrupted run writes.
    """
    out = Path(out)
    with Store(out) as store:
        store.claim()
        forgotten = store.register_cells(((c.id, c.digest, c.factors) for c in cells), replace)
        for k, v in (meta or {}).items():
            store.set_meta(k, v)
        sessions = [*json.loads(store.meta().get("sessions", "[]")), provenance()]
        store.set_meta("sessions", json.dumps(sessions))
        done = store.done_all(seed)
        if keep is not None:  # a row whose arrays are gone is redone
            kept = {(r["cell"], r["replicate"]): r["result"] for r in store.rows()}
            done = {d for d in done if kept.get(d) and (out / kept[d]).exists()}
        ids = {c.id for c in cells}
        other = forgotten + sum(
            1 for r in store.rows() if r["cell"] in ids and (r["cell"], r["replicate"]) not in done
        )
        tasks = [
            (c, seed, r, plan_information, keep(c, r) if keep is not None else "", str(out))
            for r in range(replicates)
            for c in cells
            if (c.id, r) not in done
        ]
        total = len(cells) * replicates
        if other and progress:
            print(
                f"{other} runs in {out} were made with another configuration or seed: not reused",
                file=sys.stderr,
            )
        if progress and total > len(tasks) > 0:
            print(f"resuming: {total - len(tasks)} of {total} {label} done", file=sys.stderr)
        bar = Progress(total, total - len(tasks), label=label, quiet=not progress)

        def done_one(row: dict[str, Any]) -> None:
            store.add(row)  # one committed transaction per replicate
            bar.update()
            if on_progress is not None:
                on_progress(bar.done, total)

        t0 = time.monotonic()
        if jobs > 1 and dask is None and tasks:
            _preload([t[0] for t in tasks])
        run_tasks(_worker, tasks, jobs, done_one, dask=dask, dask_timeout=dask_timeout)
        sessions[-1].update(replicates_run=len(tasks), elapsed_s=round(time.monotonic() - t0, 1))
        store.set_meta("sessions", json.dumps(sessions))
    todo = {c.id: sum(1 for t in tasks if t[0].id == c.id) for c in cells}
    return Done(len(tasks), total - len(tasks), other, {c: replicates - n for c, n in todo.items()})


def run_study(
    study: Study,
    out: str | Path,
    jobs: int = 1,
    progress: bool = True,
    dask: str | None = None,
    dask_timeout: float | None = None,
) -> int:
    """Run every missing (cell, replicate) of ``study`` into ``out/study.sqlite``
    (:func:`run_cells`), in ``jobs`` local processes or on the Dask cluster at ``dask``.
    The store's meta records what the report needs (factors, radius, baseline) and, per
    call, :func:`provenance`. Returns the number of replicates run by this call."""
    meta = {
        "name": study.name,
        "seed": str(study.seed),
        "replicates": str(study.replicates),
        "factors": json.dumps(study.factors()),
        "radius": repr(study.radius),
        "baseline": study.baseline_id() or "",
        "baseline_factors": json.dumps(dict(study.baseline)),
    }
    done = run_cells(
        out,
        study.cells(),
        study.seed,
        study.replicates,
        jobs,
        plan_information=study.plan_information,
        progress=progress,
        meta=meta,
        dask=dask,
        dask_timeout=dask_timeout,
    )
    return done.run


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


def portable(arg: str, root: Path | None = None) -> str:
    """A command-line argument without the paths of the machine that ran it: an absolute path
    (alone or as ``--flag=PATH``) becomes relative to the checkout ``root`` when it lies
    inside, else its last name (``/data/runs/study-loss`` -> ``study-loss``); anything else
    is kept."""
    root = Path(__file__).resolve().parents[3] if root is None else root
    flag, eq, value = arg.partition("=") if arg.startswith("--") else ("", "", arg)
    if not value.startswith("/"):
        return arg
    path = Path(value)
    short = path.relative_to(root).as_posix() if path.is_relative_to(root) else path.name
    return f"{flag}{eq}{short or value}"


def provenance() -> dict[str, Any]:
    """Who ran this: the command line (its paths made :func:`portable`), the code version
    and the UTC start time."""
    prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    argv = ["lmswarm" if prog == "__main__.py" else prog, *sys.argv[1:]]  # python -m lmswarm.cli
    return {
        "command": " ".join(portable(a) for a in argv),
        "code_version": code_version(),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
