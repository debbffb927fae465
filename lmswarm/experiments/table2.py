"""The paper's comparison in one command: every planning method on the same seeds (Table 2,
Figures 2 and 3). The methods, their order, row labels and the paper's rows are the registry's
(:mod:`lmswarm.planning.methods`).

Table 2 is a study over ``method``: one cell per method in the run store ``OUT/study.sqlite``
(:func:`lmswarm.experiments.study.run.run_cells`), so the whole comparison is resumable run by
run, and run r of every method uses the same seed streams (the same initial yaws and, where the
routes coincide, the same seeker noise). Each method's Monte Carlo outputs (runs.csv,
curves.npz, summary.json, fig3.png, the runs' arrays in ``runs/``) go to ``OUT/<method>/``
(:func:`lmswarm.experiments.montecarlo.write_outputs`).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.config import Scenario
from lmswarm.experiments.montecarlo import cell_rows, montecarlo_cell, write_outputs
from lmswarm.experiments.study.run import run_cells
from lmswarm.planning import methods


def run_table2(
    scenario: Scenario,
    runs: int,
    seed: int,
    jobs: int,
    out: Path,
    names: tuple[str, ...] | None = None,
    quiet: bool = False,
) -> dict[str, dict[str, Any]]:
    """Run (or resume) each method of ``names`` (default: every registered one); returns each
    method's Monte Carlo summary."""
    t0 = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    names = methods.names() if names is None else names
    cells = [montecarlo_cell(scenario.replace(planner={"method": m}), cell=m) for m in names]
    if not quiet:
        print("-- " + ", ".join(methods.labels(list(names)).values()), flush=True)
    done = run_cells(
        out,
        cells,
        seed,
        runs,
        jobs,
        replace=True,
        keep=lambda c, r: f"{c.id}/runs/run_{r:04d}.npz",
        progress=not quiet,
        label="runs",
    )
    wall = time.monotonic() - t0
    summaries = {}
    for c in cells:
        rows = cell_rows(out, c.id, seed, runs)
        resumed = done.resumed_by_cell[c.id]
        summaries[c.id] = write_outputs(c.scenario, rows, out / c.id, seed, wall, resumed)
    write_table(summaries, out / "table2.csv")
    _figures(scenario.dynamics.area, summaries, out)
    return summaries


def format_table(summaries: dict[str, dict[str, Any]]) -> str:
    head = (
        f"{'approach':30s}{'entropy mean':>13s}{'sd':>8s}{'RMSE mean':>11s}{'sd':>9s}"
        f"{'sqrt(CRB)':>11s}{'RMSE/CRB':>10s}{'decision ms':>13s}"
    )
    lines = [head]
    label = methods.labels(list(summaries))
    for m, s in summaries.items():
        lines.append(
            f"{'lmswarm ' + label[m]:30s}{s['entropy_mean']:13.4f}{s['entropy_sd']:8.4f}"
            f"{s['rmse_mean']:11.2f}{s['rmse_sd']:9.2f}{s['crb_sqrt_mean']:11.2f}"
            f"{s['efficiency']:10.2f}{s['decision_ms_median']:13.2f}"
        )
    for m, (e, es, r, rs) in _paper(summaries).items():
        lines.append(f"{'paper ' + label[m]:30s}{e:13.4f}{es:8.4f}{r:11.2f}{rs:9.2f}")
    return "\n".join(lines)


def write_table(summaries: dict[str, dict[str, Any]], path: Path) -> None:
    keys = (
        "runs",
        "entropy_mean",
        "entropy_sd",
        "rmse_mean",
        "rmse_sd",
        "rmse_median",
        "crb_sqrt_mean",
        "efficiency",
        "decision_ms_median",
    )
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["source", "method", *keys])
        for m, s in summaries.items():
            w.writerow(["lmswarm", m, *[s.get(k) for k in keys]])
        for m, (e, es, r, rs) in _paper(summaries).items():
            w.writerow(["paper", m, 100, e, es, r, rs, "", "", "", ""])


def _paper(summaries: dict[str, Any]) -> dict[str, tuple[float, float, float, float]]:
    """The paper's Table 2 rows (100 runs) of the methods of ``summaries`` that have one."""
    rows = methods.paper_table2()
    return {m: rows[m] for m in summaries if m in rows}


def _figures(area: float, summaries: dict[str, dict[str, Any]], out: Path) -> None:
    """fig3.png: entropy and RMSE against step for every method; fig2.png: run 0 of each."""
    from lmswarm.viz.plots import RunMap, fig2_panels, fig3

    curves = {}
    label = methods.labels(list(summaries))
    for m in summaries:
        with np.load(out / m / "curves.npz") as z:
            curves[label[m]] = {"entropy": z["entropy_mean"], "rmse": z["rmse"], "crb": z["crb"]}
    paper = {label[m]: (row[0], row[2]) for m, row in _paper(summaries).items()}
    fig3(curves, out / "fig3.png", paper_rows=paper)
    maps = {label[m]: RunMap.load(out / m / "runs" / "run_0000.npz", area, m) for m in summaries}
    fig2_panels(maps, out / "fig2.png")
