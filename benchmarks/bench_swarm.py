"""Tick time of the real swarm over Zenoh against its planning time, per coordination mode and
number of agents.

For each N: the world and N agent processes on 127.0.0.1, wired as ``lmswarm swarm`` wires
them (each agent listens on its own port and connects to the world and to every agent before
it), barrier pacing, perfect links, plus an observer session connected to the world that
timestamps the arrivals of ``lmswarm/<swarm>/tick``. The run is started by hand rather than
through ``lmswarm swarm`` because the launcher picks the world's port itself and does not
print it. Tick k lasts from the arrival of tick k to that of tick k + 1 (k < K: the planning
ticks). A tick runs in coordination rounds (``--coordination``,
:mod:`lmswarm.planning.coordination`; the schedules recomputed from the run's states,
:func:`agents.timeline.run_schedules`): the planning on its critical path is the sum over rounds of
the decision time of the agent that ends the round (:func:`agents.timeline.path_parts`; sequential:
the SUM of the agents' decision times, jacobi: the slowest one), read from ``result.npz``
``decision_s`` (K, n); overhead = median tick - median planning on the critical path. The filter
updates are on that path too (``fuse_s``): comm_overhead = median over ticks of (tick - the
critical agents' fusion and planning - the end-of-tick fusions, run in parallel on the cores), i.e.
Zenoh, codec, netem, the seeker queries, reporting, the hops and process scheduling.

Runs are interleaved: for each N, each repeat, each mode (and auth setting) in turn, so a load
change on a shared machine hits the modes alike. Prints one JSON object per run:
{"bench": "swarm_tick", "coordination": MODE, "agents": N, "median_tick_ms": ...,
"planning_path_ms": ..., "rounds": ..., "round_ms": ..., "overhead_ms": ..., "path_ms": {...}}
and at the end a markdown table of the medians over repeats per (mode, N).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from agents import protocol as P
from agents.commands import agent_cmd, loopback, world_cmd
from agents.keys import write_key_file
from agents.timeline import critical_path, path_parts, schedules_of
from agents.zconf import make_config
from lmswarm.config import COORDINATION, Scenario


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def bench(
    n: int,
    steps: int,
    particles: int,
    seed: int,
    timeout: float,
    method: str = "proposed",
    insecure: bool = False,
    coordination: str = "sequential",
) -> dict:
    swarm = f"bench{n}"
    wiring = loopback(n)
    common = ["--agents", str(n), "--steps", str(steps), "--particles", str(particles)]
    common += ["--seed", str(seed), "--method", method, "--coordination", coordination]
    arrivals: dict[int, float] = {}
    world_up = threading.Event()

    def on_tick(sample: zenoh.Sample) -> None:  # only timestamps: never blocks
        t = time.perf_counter()
        arrivals.setdefault(P.Sealer(None).read(sample.payload.to_bytes(), (P.Tick,)).k, t)

    def on_alive(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            world_up.set()

    with tempfile.TemporaryDirectory(prefix="bench_swarm_") as tmp:
        out = Path(tmp) / "out"
        log = Path(tmp) / "world.log"
        auth: dict = {"insecure": True}
        if not insecure:
            auth = {"key_file": Path(tmp) / "swarm.key"}
            write_key_file(auth["key_file"])
        procs: list[subprocess.Popen] = []
        try:
            world = world_cmd(
                wiring, swarm, common, pace="barrier", out=out, quiet=True, wait=timeout, **auth
            )
            with log.open("w") as lf:
                procs.append(
                    subprocess.Popen(
                        world, stdin=subprocess.DEVNULL, stdout=lf, stderr=subprocess.STDOUT
                    )
                )
            with zenoh.open(make_config(connect=[wiring.world])) as obs:
                subs = [
                    obs.declare_subscriber(P.key(swarm, "tick"), on_tick),
                    obs.liveliness().declare_subscriber(
                        P.key(swarm, "alive", "world"), on_alive, history=True
                    ),
                ]
                if not world_up.wait(timeout):
                    raise RuntimeError(f"the world never came up: {log.read_text()}")
                for i in range(n):
                    argv = agent_cmd(wiring, i, swarm, common, **auth)
                    procs.append(
                        subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
                    )
                rc = procs[0].wait(timeout=2 * timeout + 10 * steps)
                for s in subs:
                    s.undeclare()
            if rc != 0:
                raise RuntimeError(f"the world exited with code {rc}: {log.read_text()}")
            with np.load(out / "result.npz") as z:
                decision_s = z["decision_s"]  # (K, n)
                fuse_s = z["fuse_s"][:steps]  # (K, n, 2): before planning, at tick end
                tick_t, timeline, states = z["tick_t"], z["timeline"], z["states"]
            summary = json.loads((out / "summary.json").read_text())
        finally:
            _stop(procs)
    timed = [k for k in range(steps) if {k, k + 1} <= arrivals.keys()]
    if not timed:
        raise RuntimeError("the observer timed no tick")
    ticks = np.array([arrivals[k + 1] - arrivals[k] for k in timed])
    median_tick = float(np.median(ticks))
    sc = Scenario().replace(scenario={"agents": n}, planner={"coordination": coordination})
    schedules = schedules_of(sc, states[:steps])
    parts = path_parts(tick_t, timeline, decision_s, fuse_s, schedules)  # ticks 0..K-2
    planning = float(np.median(parts["planning_path"]))
    # the tick's compute on the critical path: the critical agents' fusion + planning, round
    # by round, then the end-of-tick fusions, which run in parallel on the machine's cores
    end = fuse_s[: steps - 1, :, 1]
    cores = os.cpu_count() or 1
    compute = parts["planning_path"] + parts["fusion_path"]
    compute += np.maximum(end.max(axis=1), end.sum(axis=1) / cores)
    comm = [ticks[q] - compute[k] for q, k in enumerate(timed) if k < steps - 1]
    path = critical_path(tick_t, timeline, decision_s, fuse_s, schedules)
    return {
        "bench": "swarm_tick",
        "coordination": coordination,
        "agents": n,
        "method": method,
        "authenticated": not insecure,
        "steps": steps,
        "particles": particles,
        "ticks_timed": len(ticks),
        "median_tick_ms": round(median_tick * 1e3, 2),
        "planning_path_ms": round(planning * 1e3, 2),
        "rounds": path["rounds"],
        "round_ms": path["round_mean"],
        "median_planning_sum_ms": round(float(np.median(decision_s.sum(axis=1))) * 1e3, 2),
        "median_max_decision_ms": round(float(np.median(decision_s.max(axis=1))) * 1e3, 2),
        "overhead_ms": round((median_tick - planning) * 1e3, 2),
        "median_fusion_ms": round(float(np.median(compute - parts["planning_path"])) * 1e3, 2),
        "comm_overhead_ms": round(float(np.median(comm)) * 1e3, 2),
        "wall_s": summary.get("wall_s"),
        "path_ms": path,
    }


def table(rows: list[dict]) -> str:
    """Markdown table of the medians over repeats per (mode, N): tick, planning on the
    critical path, rounds, time per round, overhead."""
    groups: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["coordination"], r["agents"]), []).append(r)
    out = [
        "| mode | agents | runs | median tick (ms) | planning on the critical path (ms) "
        "| rounds | ms per round | overhead (ms) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (mode, n), g in groups.items():

        def med(key: str, g: list[dict] = g) -> float:
            return float(np.median([r[key] for r in g]))

        out.append(
            f"| {mode} | {n} | {len(g)} | {med('median_tick_ms'):.1f} "
            f"| {med('planning_path_ms'):.1f} | {med('rounds'):g} | {med('round_ms'):.1f} "
            f"| {med('overhead_ms'):.1f} |"
        )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--agents", type=int, nargs="+", default=[4, 8, 16])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--method",
        default="proposed",
        help="planner; 'random' plans in microseconds, so the tick is all overhead and fusion",
    )
    ap.add_argument(
        "--timeout", type=float, default=120.0, help="seconds for the processes to come up"
    )
    ap.add_argument(
        "--auth",
        choices=("on", "off", "both"),
        default="on",
        help="authenticated run (default), --insecure, or both interleaved (off, on per N)",
    )
    ap.add_argument("--repeat", type=int, default=1, help="runs per (mode, N, auth)")
    ap.add_argument(
        "--coordination",
        nargs="+",
        choices=COORDINATION,
        default=["sequential"],
        metavar="MODE",
        help="planner.coordination, one or several (interleaved per N and repeat)",
    )
    a = ap.parse_args()
    auths = {"on": [False], "off": [True], "both": [True, False]}[a.auth]
    rows = []
    for n in a.agents:
        for _ in range(a.repeat):
            for mode in a.coordination:
                for insecure in auths:
                    r = bench(n, a.steps, a.particles, a.seed, a.timeout, a.method, insecure, mode)
                    rows.append(r)
                    print(json.dumps(r), flush=True)
    print(table(rows))


if __name__ == "__main__":
    main()
