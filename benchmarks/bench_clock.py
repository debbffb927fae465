"""What one clock read costs: the decision timer's ``time.process_time`` against the others.

The agent core reads ``time.perf_counter`` and ``time.process_time`` around every planning
step (800 reads per paper replicate). A process-wide CPU clock sums every thread of the
process, so it could cost more with more threads and under load: this prints, per clock,
the CPU time of one read (measured on the reading thread's own CPU clock, so other
processes' load is not counted) and its wall time (which is: a read that enters the kernel is
where the scheduler may switch a loaded process out, and a wall-clock profiler then charges
the switch to the read), with ``--threads`` busy Python threads running beside it. Prints
one JSON line per clock and thread count, with the 1-minute load average.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time

CLOCKS = ("process_time", "thread_time", "perf_counter", "monotonic")


def cost(name: str, n: int) -> tuple[float, float]:
    """CPU and wall nanoseconds per read of ``time.<name>``, over ``n`` reads."""
    f = getattr(time, name)
    c0, w0 = time.thread_time(), time.perf_counter()
    for _ in range(n):
        f()
    c1, w1 = time.thread_time(), time.perf_counter()
    return (c1 - c0) / n * 1e9, (w1 - w0) / n * 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, nargs="*", default=[0, 4])
    ap.add_argument("--reads", type=int, default=100_000)
    a = ap.parse_args()
    for k in a.threads:
        stop = threading.Event()

        def spin(stop=stop) -> None:
            while not stop.is_set():
                sum(range(1000))

        busy = [threading.Thread(target=spin, daemon=True) for _ in range(k)]
        for t in busy:
            t.start()
        try:
            for name in CLOCKS:
                cpu, wall = cost(name, a.reads)
                row = {"clock": name, "threads": k, "cpu_ns": round(cpu), "wall_ns": round(wall)}
                print(json.dumps(row | {"load1": round(os.getloadavg()[0], 2)}), flush=True)
        finally:
            stop.set()
            for t in busy:
                t.join()


if __name__ == "__main__":
    main()
