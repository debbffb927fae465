"""Monte Carlo over seeded runs: parallel, resumable, tidy outputs.

Run r of a study with seed s uses the streams ``SeedSequence(s, spawn_key=(r, ...))``, so its
result does not depend on ``jobs`` or on which runs were done before an interruption. Each
finished run is written at once (atomically) to ``OUT/runs/run_XXXX.npz``; a later call with
the same scenario digest (every value and the netem link model's contents), seed and output
folder skips the runs already there; runs made by other lmswarm code are refused, not reused.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.config import ConfigError, Scenario
from lmswarm.experiments.tasks import Progress, run_tasks, write_json
from lmswarm.planning import methods
from lmswarm.sim.simulator import simulate

CURVES = ("rmse", "entropy_mean", "crb")
CODE = "CODE"  # in OUT/runs: the code digest of the lmswarm that made the runs


@dataclass
class RunRow:
    """The final-step metrics of one run and its per-step curves."""

    run: int
    rmse: float
    entropy: float
    crb_sqrt: float
    decision_ms: float
    wall_s: float
    curves: dict[str, np.ndarray]
    counters: dict[str, Any] = field(default_factory=dict)


def _row_from_npz(path: Path) -> RunRow:
    with np.load(path) as z:
        ent = z["entropy"].mean(axis=1)
        return RunRow(
            run=int(z["run"]),
            rmse=float(z["rmse"][-1]),
            entropy=float(ent[-1]),
            crb_sqrt=float(z["crb"][-1]),
            decision_ms=float(np.median(z["decision_s"]) * 1e3),
            wall_s=float(z["wall_s"]),
            curves={"rmse": z["rmse"].copy(), "entropy_mean": ent, "crb": z["crb"].copy()},
            counters=json.loads(str(z["counters_json"])) if "counters_json" in z else {},
        )


def _worker(args: tuple[Scenario, int, int, str]) -> tuple[int, str]:
    scenario, seed, run, path = args
    from lmswarm.planning.policy import resolve

    resolve(scenario.planner.method)  # a policy:pkg.module:fn, in a fresh worker too
    res = simulate(scenario, seed, run)
    res.save(path)
    return run, path


def _done_runs(folder: Path, digest: str, seed: int) -> tuple[dict[int, Path], int]:
    """The runs in ``folder`` made with this scenario digest and seed, and how many others."""
    done, other = {}, 0
    for p in sorted(folder.glob("run_*.npz")):
        try:
            with np.load(p) as z:
                if str(z["digest"]) == digest and int(z["seed"]) == seed:
                    done[int(z["run"])] = p
                else:
                    other += 1
        except (OSError, ValueError, KeyError, EOFError):
            p.unlink(missing_ok=True)  # a torn file from a crash: redo that run
    return done, other


def _claim(folder: Path) -> None:
    """Refuse a folder whose runs another lmswarm code made (their numbers may differ); else
    record this code's digest in ``folder/CODE``."""
    from lmswarm.experiments.cluster import code_digest

    code, mark = code_digest(), folder / CODE
    old = mark.read_text().strip() if mark.exists() else code
    if old != code and any(folder.glob("run_*.npz")):
        raise ConfigError(
            f"{folder} holds runs of other lmswarm code ({old}, this is {code}): "
            "remove them or choose another --out"
        )
    mark.write_text(code + "\n")


def run_montecarlo(
    scenario: Scenario,
    runs: int,
    seed: int,
    jobs: int,
    out: Path,
    quiet: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) ``runs`` seeded missions into ``out``; returns the summary dict."""
    t0 = time.monotonic()
    folder = out / "runs"
    folder.mkdir(parents=True, exist_ok=True)
    _claim(folder)
    digest = scenario.digest()
    done, other = _done_runs(folder, digest, seed)
    todo = [r for r in range(runs) if r not in done]
    if other and not quiet:
        print(
            f"{other} runs in {folder} were made with another scenario or seed: not reused",
            file=sys.stderr,
        )
    if done and not quiet:
        print(f"resuming: {len(done)} of {runs} runs already in {folder}", file=sys.stderr)
    bar = Progress(runs, runs - len(todo), quiet=quiet)
    tasks = [(scenario, seed, r, str(folder / f"run_{r:04d}.npz")) for r in todo]

    def done_one(_result) -> None:
        bar.update()
        if on_progress:
            on_progress(bar.done, runs)

    run_tasks(_worker, tasks, jobs, done_one)
    rows = [
        _row_from_npz(p) for r, p in sorted(_done_runs(folder, digest, seed)[0].items()) if r < runs
    ]
    wall = time.monotonic() - t0
    return write_outputs(scenario, rows, out, seed, wall, resumed=runs - len(todo))


def summarize(rows: list[RunRow]) -> dict[str, Any]:
    rm = np.array([r.rmse for r in rows])
    en = np.array([r.entropy for r in rows])
    cr = np.array([r.crb_sqrt for r in rows])
    fin = np.isfinite(cr)
    crb_rms = float(np.sqrt(np.mean(cr[fin] ** 2))) if fin.any() else float("inf")

    def sd(a: np.ndarray) -> float:
        return float(np.std(a, ddof=1)) if a.size > 1 else 0.0

    return {
        "runs": len(rows),
        "rmse_mean": float(rm.mean()),
        "rmse_sd": sd(rm),
        "rmse_rms": float(np.sqrt(np.mean(rm**2))),
        "rmse_median": float(np.median(rm)),
        "entropy_mean": float(en.mean()),
        "entropy_sd": sd(en),
        "crb_sqrt_mean": float(cr[fin].mean()) if fin.any() else float("inf"),
        "efficiency": float(np.sqrt(np.mean(rm**2)) / crb_rms) if fin.any() else float("nan"),
        "decision_ms_median": float(np.median([r.decision_ms for r in rows])),
        **_comm_summary(rows),
    }


def _comm_summary(rows: list[RunRow]) -> dict[str, Any]:
    """Link counters summed over runs; missed plans and measurements per agent and run."""
    have = [r.counters for r in rows if "links" in r.counters]
    if not have:
        return {}
    links: dict[str, int] = {}
    for c in have:
        for k, v in c["links"].items():
            links[k] = links.get(k, 0) + int(v)

    def per_agent(key: str) -> list[float]:
        return [float(v) for v in np.mean([c[key] for c in have], axis=0)]

    return {
        "links": links,
        "missed_plans_per_run": per_agent("missed_plans"),
        "missed_measurements_per_run": per_agent("missed_measurements"),
        "recovered_per_run": per_agent("recovered"),
        "rejected_per_run": per_agent("rejected"),
    }


def write_outputs(
    scenario: Scenario, rows: list[RunRow], out: Path, seed: int, wall_s: float, resumed: int = 0
) -> dict[str, Any]:
    """Write runs.csv, curves.npz, summary.json and fig3.png; return the summary.

    ``wall_s`` is this invocation's wall time; ``resumed`` runs were found already done.
    """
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
            eff = r.rmse / r.crb_sqrt if np.isfinite(r.crb_sqrt) else float("nan")
            w.writerow(
                [
                    r.run,
                    f"{r.rmse:.6g}",
                    f"{r.entropy:.6g}",
                    f"{r.crb_sqrt:.6g}",
                    f"{eff:.4g}",
                    f"{r.decision_ms:.4g}",
                    f"{r.wall_s:.4g}",
                ]
            )
    curves = {k: np.stack([r.curves[k] for r in rows]) for k in CURVES}
    np.savez_compressed(out / "curves.npz", runs=np.array([r.run for r in rows]), **curves)
    write_json(out / "summary.json", summary)
    try:
        from lmswarm.viz.plots import fig3

        method = scenario.planner.method
        row = methods.get(method).paper  # the paper's Table 2 row, if it has one
        paper = {method: (row[0], row[2])} if row is not None else None
        fig3(
            {
                method: {
                    "entropy": curves["entropy_mean"],
                    "rmse": curves["rmse"],
                    "crb": curves["crb"],
                }
            },
            out / "fig3.png",
            paper_rows=paper,
        )
    except ImportError:  # plots are optional at this layer
        pass
    return summary
