"""Monte Carlo over seeded runs: parallel, resumable, tidy outputs. A Monte Carlo is a one-cell
study: its runs go through the one run store (:mod:`lmswarm.experiments.store`, in
``OUT/study.sqlite``).

Run r with seed s uses the streams ``SeedSequence(s, spawn_key=(r, ...))``, so its result does
not depend on ``jobs`` or on which runs were done before an interruption. Each finished run is
committed at once to the store, and its arrays are saved (atomically) to
``OUT/runs/run_XXXX.npz``; a later call with the same scenario digest (every value and the
netem link model's contents), seed and output folder skips the runs already there; runs of
another scenario or seed are replaced, and runs made by other lmswarm code are refused, not
reused (:meth:`lmswarm.experiments.store.Store.claim`).
"""

from __future__ import annotations

import contextlib
import csv
import importlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.config import Scenario
from lmswarm.experiments.store import CURVE_NAMES, Store, decode_curves, summarize
from lmswarm.experiments.study.run import run_cells
from lmswarm.experiments.study.spec import Cell
from lmswarm.experiments.tasks import write_json
from lmswarm.planning import methods

CURVES = ("rmse", "entropy_mean", "crb")
CELL = "montecarlo"  # the store's one cell


def _keep(_cell, r: int) -> str:
    return f"runs/run_{r:04d}.npz"


def montecarlo_cell(scenario: Scenario, cell: str = CELL) -> Cell:
    """The one cell of a Monte Carlo of ``scenario`` (its link model read once, here)."""
    from netem import load_netem

    net = load_netem(scenario.comms.netem)
    return Cell(cell, {"method": scenario.planner.method}, scenario, net)


def run_montecarlo(
    scenario: Scenario,
    runs: int,
    seed: int,
    jobs: int,
    out: Path,
    quiet: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) ``runs`` seeded missions into ``out``; returns the summary dict.
    ``on_progress(done, runs)`` is called after each run stored."""
    t0 = time.monotonic()
    out = Path(out)
    cell = montecarlo_cell(scenario)
    progress = on_progress
    if jobs > 1:
        tail = _TailImports(jobs, on_progress)
        progress = tail
    done = run_cells(
        out,
        [cell],
        seed,
        runs,
        jobs,
        replace=True,
        keep=_keep,
        progress=not quiet,
        label="runs",
        on_progress=progress,
    )
    wall = time.monotonic() - t0
    return write_outputs(scenario, cell_rows(out, CELL, seed, runs), out, seed, wall, done.resumed)


#: what the outputs import (the plot's matplotlib, the Parquet export's pyarrow): about a
#: second of this process's CPU, spent while a worker is idle at the end of the runs
TAIL_MODULES = ("lmswarm.viz.plots", "pyarrow", "pyarrow.parquet")


class _TailImports:
    """An ``on_progress`` that imports :data:`TAIL_MODULES` once fewer runs are left than
    there are worker processes (a core is idle from then on: the imports overlap the last
    runs instead of following them), then calls ``then(done, total)``."""

    def __init__(self, jobs: int, then: Callable[[int, int], None] | None = None):
        self.jobs, self.then, self.done = jobs, then, False

    def __call__(self, done: int, total: int) -> None:
        if not self.done and 0 < total - done < self.jobs:
            self.done = True
            for name in TAIL_MODULES:
                with contextlib.suppress(ImportError):  # pyarrow: the optional [data] extra
                    importlib.import_module(name)
        if self.then is not None:
            self.then(done, total)


def cell_rows(out: Path, cell: str, seed: int, runs: int) -> list[dict[str, Any]]:
    """The store rows of runs 0..runs-1 of ``cell`` with ``seed``, by run."""
    with Store(out) as store:
        rows = store.rows(cell)
    return [r for r in rows if r["seed"] == seed and r["replicate"] < runs]


def write_outputs(
    scenario: Scenario,
    rows: list[dict[str, Any]],
    out: Path,
    seed: int,
    wall_s: float,
    resumed: int = 0,
) -> dict[str, Any]:
    """Write runs.csv, curves.npz, summary.json and fig3.png of a cell's store rows; return
    the summary (:func:`lmswarm.experiments.store.summarize`).

    ``wall_s`` is this invocation's wall time; ``resumed`` runs were found already done.
    """
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        **summarize(rows),
        "wall_s": wall_s,
        "resumed": resumed,
        "seed": seed,
        "method": scenario.planner.method,
        "coordination": scenario.planner.coordination,
        "particles": scenario.filter.particles,
        "scenario_digest": scenario.digest(),
    }
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "rmse", "entropy", "crb_sqrt", "efficiency", "decision_ms", "wall_s"])
        for r in rows:
            v = {k: _real(r, k) for k in _CSV}
            w.writerow(
                [
                    r["replicate"],
                    f"{v['rmse']:.6g}",
                    f"{v['entropy']:.6g}",
                    f"{v['crb_sqrt']:.6g}",
                    f"{v['efficiency']:.4g}",
                    f"{v['decision_ms']:.4g}",
                    f"{v['wall_s']:.4g}",
                ]
            )
    decoded = [decode_curves(r["curves"]) for r in rows]
    curves = {
        k: np.stack([c[name] for c in decoded]) for k, name in zip(CURVES, CURVE_NAMES, strict=True)
    }
    runs = np.array([r["replicate"] for r in rows])
    # mypy matches **curves against savez_compressed's allow_pickle: bool (the keys are CURVES)
    np.savez_compressed(out / "curves.npz", runs=runs, **curves)  # type: ignore[arg-type]
    write_json(out / "summary.json", summary)
    from lmswarm.viz.plots import fig3

    method = scenario.planner.method
    row = methods.get(method).paper  # the paper's Table 2 row, if it has one
    paper = {method: (row[0], row[2])} if row is not None else None
    fig3(
        {method: {"entropy": curves["entropy_mean"], "rmse": curves["rmse"], "crb": curves["crb"]}},
        out / "fig3.png",
        paper_rows=paper,
    )
    return summary


_CSV = ("rmse", "entropy", "crb_sqrt", "efficiency", "decision_ms", "wall_s")


def _real(row: dict[str, Any], name: str) -> float:
    """A REAL column of a store row; NULL (a non-finite value) reads as inf for sqrt(CRB)
    (no finite bound), else NaN."""
    v = row[name]
    if v is None:
        return float("inf") if name == "crb_sqrt" else float("nan")
    return float(v)
