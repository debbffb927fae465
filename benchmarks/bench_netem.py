"""Cost of one broadcast through the link emulator, per preset.

Prints one JSON object per line:
{"bench": "netem", "preset": "bursty", "receivers": 3, "us_per_packet": ..., ...}
where a packet is one ``Netem.send`` broadcast from one of 4 agents to the 3 others (64-byte
payload, senders in turn, 10 ms apart), best of ``--reps`` timed repetitions.
"""

from __future__ import annotations

import argparse
import json
import time

from netem import PRESETS, Netem, load_netem


def bench(name: str, packets: int, reps: int, n_agents: int = 4) -> dict:
    cfg = load_netem(name)
    data = bytes(64)
    best = float("inf")
    deliveries = 0
    for rep in range(reps):
        net = Netem(cfg, n_agents, seed=rep)
        t0 = time.perf_counter()
        n = 0
        for k in range(packets):
            n += len(net.send(0.01 * k, k % n_agents, data))
        best = min(best, time.perf_counter() - t0)
        deliveries = n
    return {
        "bench": "netem",
        "preset": name,
        "receivers": n_agents - 1,
        "packets": packets,
        "us_per_packet": round(best / packets * 1e6, 2),
        "deliveries_per_packet": round(deliveries / packets, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--presets", nargs="+", default=list(PRESETS))
    ap.add_argument("--packets", type=int, default=20_000)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    for name in a.presets:
        print(json.dumps(bench(name, a.packets, a.reps)), flush=True)


if __name__ == "__main__":
    main()
