"""Issue 12 figures from finished ``lmswarm montecarlo`` output folders (nothing is re-run).

    python benchmarks/bench_issue12.py DIR [DIR ...]
    python benchmarks/bench_issue12.py --scenario scenarios/S.toml DIR   # with the oracle bound

For each folder (its ``runs/run_*.npz``) prints:

* search: the first step from which the swarm RMSE stays below 20 units (median, max; a run
  that never settles counts as n_steps + 1), the first step at which it is below 20 units
  (the first crossing), and the runs above 50 units at step 50;
* accuracy: final RMSE over the runs (mean and root mean square, as montecarlo), its sd,
  and the fraction of agent-runs whose error exceeds 3 times the reported sd sqrt(tr Sigma);
* coverage of the 95% regions over the agent-runs: the Gaussian ellipse the summary reports
  and the particles' highest-posterior-density region (``metrics.hpd_covers``);
* filter health: measurements floored for every particle and re-seeds, summed, and the
  runs in which a re-seed ran;
* reference (runs made with ``filter.reference = "grid"``): the grid posterior's error and
  the filters' excess |m_filter - m_grid| (RMS over agents), median and max, in units and in
  posterior sd.

With ``--scenario`` (the folders' scenario), a floor on the settle step (:func:`oracle`): an
oracle that knows the emitter flies every agent at it (turning at the full rate, then
straight) from the run's own starts and yaws; its first step within range_max and the field
of view (no search can be earlier), its first detection under the run's own world noise
streams, and that plus the steps the run needed from its own first detection to settle (what
the estimator and planner needed once there was something to estimate).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lmswarm.config import Scenario, load_scenario
from lmswarm.estimation.metrics import ellipse_covers, hpd_covers
from lmswarm.experiments.stats import time_to_localize
from lmswarm.model.angles import wrap
from lmswarm.model.dynamics import step
from lmswarm.model.world import World


def settle_step(rmse: np.ndarray, level: float = 20.0) -> int:
    """First step from which ``rmse : (K+1,)`` stays below ``level`` (K + 1 if never):
    :func:`lmswarm.experiments.stats.time_to_localize` with ``inf`` read as K + 1."""
    t = float(time_to_localize(rmse, level))
    return int(t) if np.isfinite(t) else len(rmse)


def oracle(sc: Scenario, run: int, seed: int = 0) -> tuple[int, int]:
    """The oracle's first step in reach (range_max and FOV) and first detection, run ``run``.

    Every agent turns towards the emitter at the full rate, then flies straight at it (the
    shortest way into a far disk for a turn-limited agent); K + 1 when never.
    """
    world = World(sc, seed, run)
    s, r = world.initial_states(), world.r
    reach = detect = sc.scenario.n_steps + 1
    for k in range(1, sc.scenario.n_steps + 1):
        err = wrap(np.arctan2(r[1] - s[:, 1], r[0] - s[:, 0]) - s[:, 2])
        w = sc.dynamics.omega * sc.dynamics.dt
        s = step(s, np.where(err > w / 2, 2, np.where(err < -w / 2, 1, 0)), sc.dynamics)
        dx, dy = r[0] - s[:, 0], r[1] - s[:, 1]
        bear = np.abs(wrap(np.arctan2(dy, dx) - s[:, 2]))
        if np.any((np.hypot(dx, dy) < sc.seeker.range_max) & (bear <= world.model.fov)):
            reach = min(reach, k)
        if any(world.measure(i, k, s[i]).detected for i in range(len(s))):
            return reach, k
    return reach, detect


def first_detection(outcomes: np.ndarray, no_det: int) -> int:
    """First tick any agent detected, from ``outcomes : (K+1, n)`` (K + 1 if none)."""
    det = np.flatnonzero(np.any((outcomes >= 0) & (outcomes != no_det), axis=1))
    return int(det[0]) if det.size else len(outcomes)


def bound_figures(folder: Path, sc: Scenario) -> dict:
    """The oracle floor of the settle step beside the folder's runs (module docstring)."""
    no_det = World(sc, 0).model.NO_DET
    rows = []
    for p in sorted((folder / "runs").glob("run_*.npz")):
        with np.load(p) as d:
            rmse, outcomes, seed, run = d["rmse"], d["outcomes"], int(d["seed"]), int(d["run"])
        reach, det = oracle(sc, run, seed)
        settle, first = settle_step(rmse), first_detection(outcomes, no_det)
        post = max(settle - first, 0)
        rows.append((reach, det, first, settle, post, det + post))
    R = np.array(rows)
    names = ("oracle_reach", "oracle_detect", "run_detect", "run_settle", "post", "floor")
    stats = {"median": np.median, "max": np.max, "min": np.min}
    return {f"{n}_{m}": float(f(R[:, j])) for j, n in enumerate(names) for m, f in stats.items()}


def folder_figures(folder: Path) -> dict:
    runs = sorted((folder / "runs").glob("run_*.npz"))
    settle, cross, at50, final, z, cov_e, cov_h = [], [], [], [], [], [], []
    floored = recoveries = runs_recovered = 0
    ref = []
    for p in runs:
        with np.load(p) as d:
            rmse, est, cov, r = d["rmse"], d["est"][-1], d["cov"][-1], d["target"]
            X, W = d["particles"], d["weights"]
            c = json.loads(str(d["counters_json"]))
        settle.append(settle_step(rmse))
        below = np.flatnonzero(rmse < 20.0)
        cross.append(int(below[0]) if below.size else len(rmse))
        at50.append(rmse[min(50, len(rmse) - 1)])
        final.append(rmse[-1])
        err = np.linalg.norm(est - r[:2], axis=1)
        z.extend(err / np.sqrt(np.trace(cov, axis1=1, axis2=2)))
        cov_e.extend(ellipse_covers(est, cov, r))
        cov_h.extend(hpd_covers(X[i], W[i], r) for i in range(len(X)))
        floored += sum(c.get("floored", []))
        recoveries += sum(c.get("recoveries", []))
        runs_recovered += any(c.get("recoveries", []))
        if "ref_sd" in c:
            ref.append((rmse[-1], c["ref_error"], c["ref_sd"], c["ref_excess"]))
    settle, final, z = np.array(settle), np.array(final), np.array(z)
    out = {
        "runs": len(runs),
        "settle_median": float(np.median(settle)),
        "settle_max": int(settle.max()),
        "cross_median": float(np.median(cross)),
        "cross_max": int(np.max(cross)),
        "above50_at50": int(np.sum(np.array(at50) > 50)),
        "rmse_mean": float(np.mean(final)),  # montecarlo's "RMSE mean"
        "rmse_rms": float(np.sqrt(np.mean(final**2))),  # its rmse_rms
        "rmse_sd": float(np.std(final, ddof=1)) if len(final) > 1 else 0.0,
        "over3sd": float(np.mean(z > 3)),
        "cover_ellipse": float(np.mean(cov_e)),
        "cover_hpd": float(np.mean(cov_h)),
        "agent_runs": len(z),
        "floored": floored,
        "recoveries": recoveries,
        "runs_recovered": runs_recovered,
    }
    if ref:
        R = np.array(ref)
        out.update(
            ref_runs=len(R),
            filter_rmse_median=float(np.median(R[:, 0])),
            ref_error_median=float(np.median(R[:, 1])),
            ref_sd_median=float(np.median(R[:, 2])),
            excess_median=float(np.median(R[:, 3])),
            excess_max=float(R[:, 3].max()),
            excess_sd_median=float(np.median(R[:, 3] / R[:, 2])),
            excess_sd_max=float(np.max(R[:, 3] / R[:, 2])),
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--scenario", type=Path, help="the folders' scenario: print the oracle floor")
    a = ap.parse_args()
    for f in a.folders:
        s = folder_figures(f)
        if a.scenario is not None:
            s.update(bound_figures(f, load_scenario(a.scenario)))
        if a.json:
            print(json.dumps({"folder": str(f), **s}))
            continue
        print(
            f"{f}: {s['runs']} runs | settle <20: median {s['settle_median']:.0f}, max "
            f"{s['settle_max']} (first crossing {s['cross_median']:.0f}, {s['cross_max']})"
            f" | >50 at step 50: {s['above50_at50']} | final RMSE mean {s['rmse_mean']:.2f}, RMS "
            f"{s['rmse_rms']:.2f} (sd {s['rmse_sd']:.2f}) | err > 3 sd: {s['over3sd']:.3f} of "
            f"{s['agent_runs']} agent-runs | 95% coverage: ellipse {s['cover_ellipse']:.3f}, "
            f"HPD {s['cover_hpd']:.3f} | floored {s['floored']}, re-seeds {s['recoveries']} "
            f"in {s['runs_recovered']} runs"
        )
        if a.scenario is not None:
            print(
                "  oracle (median, max over runs): in reach at "
                f"{s['oracle_reach_median']:.0f}, {s['oracle_reach_max']:.0f}; first detection "
                f"{s['oracle_detect_median']:.0f}, {s['oracle_detect_max']:.0f} (the runs': "
                f"{s['run_detect_median']:.0f}, {s['run_detect_max']:.0f}); from it to settle "
                f"{s['post_median']:.0f}, {s['post_max']:.0f} (min {s['post_min']:.0f}); floor "
                "of the settle "
                f"step {s['floor_median']:.0f}, {s['floor_max']:.0f} (the runs': "
                f"{s['run_settle_median']:.0f}, {s['run_settle_max']:.0f})"
            )
        if "ref_runs" in s:
            print(
                f"  reference on {s['ref_runs']} runs: filter RMSE median "
                f"{s['filter_rmse_median']:.2f}, grid error median {s['ref_error_median']:.2f},"
                f" grid sd median {s['ref_sd_median']:.2f}; filter excess over the grid "
                f"median {s['excess_median']:.2f} max {s['excess_max']:.2f} units "
                f"({s['excess_sd_median']:.2f}, {s['excess_sd_max']:.2f} grid sd)"
            )


if __name__ == "__main__":
    main()
