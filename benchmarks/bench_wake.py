"""The machine's wake-up latency: UDP round trips on 127.0.0.1 between two processes, back to
back and after the sender has computed for a while (the other core idle meanwhile).

Each Psi hop of the real swarm wakes processes that have been idle while another agent planned
(tens of ms), so this is the floor under the per-hop cost that ``bench_swarm.py`` reports.
Prints one JSON object per line: {"bench": "wake", "gap_ms": ..., "rtt_median_ms": ...,
"rtt_p90_ms": ...}.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time

import numpy as np


def rtts(gap_s: float, n: int) -> np.ndarray:
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    pid = os.fork()
    if pid == 0:  # the echo process: blocks in recvfrom between pings, as an idle agent does
        while True:
            d, _ = b.recvfrom(64)
            if d == b"q":
                os._exit(0)
            b.sendto(d, a.getsockname())
    out = np.empty(n)
    try:
        for i in range(n):
            t_end = time.perf_counter() + gap_s
            while time.perf_counter() < t_end:  # compute, like a planning agent
                pass
            t0 = time.perf_counter()
            a.sendto(b"x", b.getsockname())
            a.recvfrom(64)
            out[i] = time.perf_counter() - t0
    finally:
        a.sendto(b"q", b.getsockname())
        os.waitpid(pid, 0)
        a.close()
        b.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--gaps-ms", type=float, nargs="+", default=[0.0, 1.0, 25.0])
    ap.add_argument("--n", type=int, default=200)
    a = ap.parse_args()
    for g in a.gaps_ms:
        r = rtts(g / 1e3, a.n) * 1e3
        print(
            json.dumps(
                {
                    "bench": "wake",
                    "gap_ms": g,
                    "rtt_median_ms": round(float(np.median(r)), 3),
                    "rtt_p90_ms": round(float(np.percentile(r, 90)), 3),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
