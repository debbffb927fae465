"""Tick latency of each coordination mode against the swarm's size, on the virtual clock.

Every agent owns its processor: its planning time is measured as the decision's process CPU
time (``timing.compute = "cpu"``, so other load on a shared machine does not inflate it) and
charged from its own start, so agents of one round plan in parallel in virtual time however
few cores run the simulation. Links are perfect and the deadlines
generous (``timing.deadline_s`` per round), so a tick lasts its rounds' critical path: the
chain's N decisions, ``colored``'s (colours) decisions, ``jacobi``'s one.

Geometries: ``paper`` (the paper's starts, then a ring of radius 150: every pair interacts,
so ``colored`` is the chain) and ``grid`` (agents on a square grid 900 apart in an area grown
to hold it; with the interaction radius 2 (range_max + T v dt) = 1380 the interaction graph
starts as the king's graph, 4 colours).

``--neighbours M ...`` runs ``jacobi`` and ``colored`` with each neighbourhood bound
``planner.neighbours`` = M (0: every agent in range, the default; the other modes ignore it
and run once, at 0): each agent then interacts only with its M nearest agents, either way
(:func:`lmswarm.planning.coordination.interaction_graph`).

Prints one JSON object per (geometry, mode, N): tick latency median / p90 / max (ms), rounds
median and max, median planning wall ms, the run's wall s. Modes are interleaved within each
N, so a load change on a shared machine hits them alike.

``--quality RUNS`` instead runs the paper scenario (``--steps`` steps, default timing) RUNS
times per (mode, link, N) of ``--agents``, ``--netem`` and ``--modes`` (``joint`` only where
it fits), in ``--jobs`` processes, and prints per group the mean and standard error of the
final RMSE, the final mean entropy and the information the swarm's plans added (the sum over
ticks of ``plan_information``, :func:`lmswarm.planning.coordination.swarm_information`), with the
paired difference from ``sequential`` and, for a bounded neighbourhood, from the same mode at
``neighbours = 0``; ``--rows FILE`` keeps every run as it ends and
``--summarize FILE`` summarizes such a file (runs split over invocations, ``--first-run``).
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from lmswarm.config import ConfigError, Scenario
from lmswarm.experiments.tasks import run_tasks
from lmswarm.planning.coordination import GEOMETRIC, scenario_graph
from lmswarm.sim.simulator import simulate

SPACING = 900.0


def neighbourhoods(mode: str, ms: list[int]) -> list[int]:
    """The ``planner.neighbours`` values to run ``mode`` at: all of ``ms`` for the modes that
    read the interaction graph, 0 alone for the others (they ignore it)."""
    return list(ms) if mode in GEOMETRIC else [0]


def scenario(n: int, mode: str, geometry: str, steps: int, particles: int, m: int) -> Scenario:
    sc = Scenario().replace(
        scenario={"agents": n, "n_steps": steps},
        planner={"coordination": mode, "plan_particles": min(particles, 200), "neighbours": m},
        filter={"particles": particles},
        timing={"compute": "cpu", "deadline_s": 10.0, "tick_s": 1000.0},
    )
    if geometry == "grid":
        m = math.ceil(math.sqrt(n))
        half = (m - 1) * SPACING / 2
        starts = [[(q % m) * SPACING - half, (q // m) * SPACING - half] for q in range(n)]
        sc = sc.replace(dynamics={"area": max(1000.0, half + 500.0)}, scenario={"starts": starts})
    return sc


def bench(n: int, mode: str, geometry: str, steps: int, particles: int, seed: int, m: int) -> dict:
    t0 = time.perf_counter()
    r = simulate(scenario(n, mode, geometry, steps, particles, m), seed)
    lat = np.array(r.counters["tick_latency_s"]) * 1e3
    rounds = np.array(r.counters["rounds"])
    return {
        "bench": "coordination",
        "geometry": geometry,
        "mode": mode,
        "neighbours": m,
        "agents": n,
        "steps": steps,
        "particles": particles,
        "tick_ms_median": round(float(np.median(lat)), 2),
        "tick_ms_p90": round(float(np.percentile(lat, 90)), 2),
        "tick_ms_max": round(float(lat.max()), 2),
        "rounds_median": float(np.median(rounds)),
        "rounds_max": int(rounds.max()),
        # the most peers an agent of the run conditions on (agent 0's graphs of the states)
        "degree_max": max_degree(r.states, scenario(n, mode, geometry, steps, particles, m)),
        "decision_wall_ms_median": round(float(np.median(r.decision_s) * 1e3), 2),
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def quality_run(task: tuple[str, str, int, int, int, int, int, int]) -> dict:
    mode, netem, n, steps, particles, seed, run, m = task
    sc = Scenario().replace(
        scenario={"agents": n, "n_steps": steps},
        planner={"coordination": mode, "plan_particles": min(particles, 200), "neighbours": m},
        filter={"particles": particles},
        comms={"netem": netem},
    )
    r = simulate(sc, seed, run, score_plans=True)
    return {
        "mode": mode,
        "neighbours": m,
        "netem": netem,
        "agents": n,
        "run": run,
        "steps": steps,
        "particles": particles,
        "rmse": float(r.rmse[-1]),
        "entropy": float(r.entropy[-1].mean()),
        "plan_information": float(np.sum(r.counters["plan_information"])),
        "missed_plans": int(sum(r.counters["missed_plans"])),
        # ticks whose interaction graph (from the run's states) joins every pair: a run with
        # every tick complete is also the colored run of that seed, plan for plan
        "complete_ticks": int(sum(complete_graph(r.states[k], sc) for k in range(steps))),
    }


def complete_graph(states: np.ndarray, sc: Scenario) -> bool:
    """Whether every pair of agents at ``states`` (n, 4) interacts (coordination.py)."""
    adj = scenario_graph(sc, states[:, :2])
    return bool(adj.sum() == adj.shape[0] * (adj.shape[0] - 1))


def max_degree(states: np.ndarray, sc: Scenario) -> int:
    """The largest degree of the interaction graphs of a run's ``states`` (K + 1, n, 4)."""
    return max(int(scenario_graph(sc, s[:, :2]).sum(1).max()) for s in states)


def quality(a: argparse.Namespace) -> None:
    tasks = []
    for n in a.agents:
        for netem in a.netem:
            for mode in a.modes:
                try:  # joint only where its brute force fits
                    Scenario().replace(scenario={"agents": n}, planner={"coordination": mode})
                except ConfigError:
                    continue
                tasks += [
                    (mode, netem, n, a.steps, a.particles, a.seed, run, m)
                    for run in range(a.first_run, a.first_run + a.quality)
                    for m in neighbourhoods(mode, a.neighbours)
                ]
    tasks.sort(key=lambda t: t[6])  # replicate-major: a partial measurement covers every group
    rows: list[dict] = []

    def done(row: dict) -> None:
        rows.append(row)
        if a.rows:  # each run as it finishes, so an interrupted measurement keeps its runs
            with open(a.rows, "a") as f:
                f.write(json.dumps(row) + "\n")

    run_tasks(quality_run, tasks, a.jobs, done)
    summarize(rows)


KEYS = ("rmse", "entropy", "plan_information", "missed_plans", "complete_ticks")


def _mean_se(v: np.ndarray) -> tuple[float, float]:
    se = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else float("nan")
    return round(float(v.mean()), 3), round(se, 3)


def summarize(rows: list[dict]) -> None:
    """One line per (N, link, mode, neighbours): mean and standard error of each of
    :data:`KEYS`, and the paired difference over the runs both have (common random numbers)
    from ``sequential`` (``_minus_seq``) and, at ``neighbours`` > 0, from the same mode at 0
    (``_minus_m0``)."""
    by = {
        (r["agents"], r["netem"], r["mode"], r.get("neighbours", 0), r["run"]): r for r in rows
    }  # last row wins
    groups: dict[tuple, dict[int, dict]] = {}
    for (n, netem, mode, m, run), r in by.items():
        groups.setdefault((n, netem, mode, m), {})[run] = r
    for (n, netem, mode, m), g in sorted(groups.items()):
        out = {"bench": "coordination-quality", "agents": n, "netem": netem, "mode": mode}
        out |= {"neighbours": m, "runs": len(g), "steps": next(iter(g.values())).get("steps")}
        refs = {"seq": groups.get((n, netem, "sequential", 0), {}) if mode != "sequential" else {}}
        refs["m0"] = groups.get((n, netem, mode, 0), {}) if m else {}
        for key in KEYS:
            v = np.array([r.get(key, np.nan) for r in g.values()], dtype=float)
            out[f"{key}_mean"], out[f"{key}_se"] = _mean_se(v)
            out[f"{key}_median"] = round(float(np.median(v)), 3)
            for name, ref in refs.items():
                common = sorted(set(g) & set(ref))
                if len(common) > 1:
                    d = np.array(
                        [g[i].get(key, np.nan) - ref[i].get(key, np.nan) for i in common],
                        dtype=float,
                    )
                    out[f"{key}_minus_{name}"], out[f"{key}_minus_{name}_se"] = _mean_se(d)
        print(json.dumps(out), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[4, 8, 16, 32, 64])
    ap.add_argument(
        "--modes", nargs="+", default=["sequential", "jacobi", "colored", "independent"]
    )
    ap.add_argument("--geometry", nargs="+", choices=["paper", "grid"], default=["paper", "grid"])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--neighbours",
        type=int,
        nargs="+",
        default=[0],
        metavar="M",
        help="planner.neighbours of jacobi and colored (0: every agent in range)",
    )
    ap.add_argument("--quality", type=int, default=0, metavar="RUNS")
    ap.add_argument("--netem", nargs="+", default=["perfect", "lossy-30"])
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--first-run", type=int, default=0, help="with --quality: runs from this")
    ap.add_argument("--summarize", metavar="ROWS", help="summarize a --rows file and exit")
    ap.add_argument("--rows", help="with --quality: append each run's row to this JSONL file")
    a = ap.parse_args()
    if a.summarize:
        with open(a.summarize) as f:
            summarize([json.loads(line) for line in f if line.strip()])
        return
    if a.quality:
        quality(a)
        return
    for geometry in a.geometry:
        for n in a.agents:
            for mode in a.modes:
                for m in neighbourhoods(mode, a.neighbours):
                    row = bench(n, mode, geometry, a.steps, a.particles, a.seed, m)
                    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
