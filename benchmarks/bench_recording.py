"""What recording costs on ``lmswarm simulate`` (the paper run by default): interleaved A/B
rounds of the whole command without and with ``--mcap`` (last tick's particles, and every
tick's), each a fresh process, so the order of the machine's load falls on every arm alike.

Prints one JSON line per arm: {"bench": "recording", "arm": ..., "rounds": R, "wall_s":
median, "cpu_s": median (user + system of the child), "mcap_bytes": size of the file}, and
the medians' differences against the plain run. Also with ``--animate`` when asked.

    python benchmarks/bench_recording.py --rounds 5 [--animate] [-- simulate flags]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds of one child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--animate", action="store_true", help="also an arm with --animate a.gif")
    ap.add_argument("flags", nargs="*", help="simulate flags (after --)")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-recording-"))
    base = [sys.executable, "-m", "lmswarm.cli", "simulate", "--quiet", *a.flags]
    arms = {
        "plain": [],
        "mcap_last": ["--mcap", str(tmp / "last.mcap")],
        "mcap_every": ["--mcap", str(tmp / "every.mcap"), "--mcap-particles", "every"],
    }
    if a.animate:
        arms["animate_gif"] = ["--animate", str(tmp / "a.gif")]
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in arms}
    for _ in range(a.rounds):
        for name, extra in arms.items():  # interleaved: one of each arm per round
            times[name].append(run(base + extra))
    plain_wall = statistics.median(w for w, _ in times["plain"])
    plain_cpu = statistics.median(c for _, c in times["plain"])
    for name, extra in arms.items():
        wall = statistics.median(w for w, _ in times[name])
        cpu = statistics.median(c for _, c in times[name])
        files = [Path(x) for x in extra if x.startswith(str(tmp))]
        row = {
            "bench": "recording",
            "arm": name,
            "rounds": a.rounds,
            "wall_s": round(wall, 3),
            "cpu_s": round(cpu, 3),
            "wall_over_plain_s": round(wall - plain_wall, 3),
            "cpu_over_plain_s": round(cpu - plain_cpu, 3),
            "file_bytes": files[0].stat().st_size if files else None,
            "loadavg_1m": round(os.getloadavg()[0], 2),
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
