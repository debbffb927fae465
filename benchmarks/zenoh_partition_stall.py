"""A Zenoh 1.10 stall behind a partition, with bare sessions (no lmswarm code but the config).

Side A of two network namespaces (benchmarks/netns_radio.py) holds a publisher W (ticks every
50 ms, a queryable) and peers a0, a1; side B peers b2, b3, each connected explicitly to those
before it (gossip autoconnect off, lease 1 s, wait_before_close 250 ms, as the swarm's members).
Every peer holds a liveliness token, queries W every 50 ms and puts a 38-byte packet that the
others subscribe to. The veth pair goes down for ``--down`` seconds: a0, on W's side, should
keep receiving W's ticks. Prints a0's count every 0.5 s, one JSON line at the end.

Measured here (2026-12), ``--fix none``: a0 received nothing from W from about 0.5 s after the
link went down until it came back up. gdb on a0 and W during the stall: both of Zenoh's RX
worker threads (``rx-0``, ``rx-1``: ``ZRuntime::RX`` has two) were in ``close()`` under
``drop_glue::<LinkUnicastTcp>`` in ``TransportLinkUnicastUniversal::start_rx``: the lease of the
links to b2 and b3 had expired, and Zenoh's TCP sockets have SO_LINGER on (10 s, a constant of
the wheel), so closing one with unacknowledged data blocks until the link is back or 10 s pass.
``--fix linger`` (``agents.linger``: SO_LINGER off on every TCP socket) and ``--fix rx`` (eight RX
workers, ``ZENOH_RUNTIME``) each removed the stall: a0 got about 20 ticks/s throughout.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

PEER = r"""
import sys, time, zenoh
from agents.zconf import make_config
from agents import linger
fix, role, listen, rest = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
DROP = zenoh.CongestionControl.DROP
if fix == "linger":
    linger.for_this_process()
with zenoh.open(make_config([listen], rest, autoconnect=False)) as s:
    tok = s.liveliness().declare_token(f"alive/{role}")
    ls = s.liveliness().declare_subscriber("alive/**", lambda x: None, history=True)
    t0 = time.monotonic()
    if role == "W":
        pub = s.declare_publisher("t", express=True, congestion_control=DROP)
        qb = s.declare_queryable("q/*", lambda q: q.reply(q.key_expr, b"r" * 40))
        while time.monotonic() - t0 < 11:
            pub.put(b"tick"); time.sleep(0.05)
    else:
        got = []
        sub = s.declare_subscriber("t", lambda x: got.append(1))
        ps = s.declare_subscriber("psi/*", lambda x: None)
        pp = s.declare_publisher(f"psi/{role}", congestion_control=DROP, express=True)
        nxt = 0.0
        while time.monotonic() - t0 < 11:
            s.get(f"q/{role}", lambda r: None, timeout=0.5, congestion_control=DROP)
            pp.put(b"x" * 38)
            time.sleep(0.05)
            if role == "a0" and time.monotonic() - t0 > nxt:
                print(round(time.monotonic() - t0, 2), len(got), flush=True)
                nxt += 0.5
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--down", type=float, default=5.0)
    ap.add_argument(
        "--fix",
        choices=["none", "linger", "rx"],
        default="none",
        help="linger: SO_LINGER off on every TCP socket (agents.linger); rx: Zenoh's RX runtime "
        "with 8 worker threads instead of 2 (ZENOH_RUNTIME)",
    )
    a = ap.parse_args()
    sys.path.insert(0, os.path.dirname(__file__))
    from netns_radio import Sides, namespaces_permitted

    why = namespaces_permitted()
    if why:
        sys.exit(f"zenoh_partition_stall: {why}")
    with Sides() as s:
        A, B = s.names
        a_, b_ = s.links["control"].a, s.links["control"].b
        W, A0, A1 = f"tcp/{a_}:7447", f"tcp/{a_}:7450", f"tcp/{a_}:7451"
        B2, B3 = f"tcp/{b_}:7452", f"tcp/{b_}:7453"
        py = [sys.executable, "-c", PEER, a.fix]
        env = dict(os.environ)
        if a.fix == "rx":
            env["ZENOH_RUNTIME"] = "(rx: (worker_threads: 8))"
        wiring = [
            (A, "W", [W]),
            (A, "a0", [A0, W]),
            (A, "a1", [A1, W, A0]),
            (B, "b2", [B2, W, A0, A1]),
            (B, "b3", [B3, W, A0, A1, B2]),
        ]
        procs = []
        try:
            for ns, role, eps in wiring:
                out = subprocess.PIPE if role == "a0" else subprocess.DEVNULL
                procs.append(
                    subprocess.Popen(
                        ["ip", "netns", "exec", ns, *py, role, *eps], stdout=out, text=True, env=env
                    )
                )
                time.sleep(0.2)
            time.sleep(2.5)
            t_down = time.monotonic()
            s.set_link("control", False)
            time.sleep(a.down)
            s.set_link("control", True)
            t_up = time.monotonic()
            lines = procs[1].communicate(timeout=30)[0].split("\n")
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                p.wait()
    counts = [tuple(float(v) for v in x.split()) for x in lines if x.strip()]
    print("\n".join(f"a0 t={t:.2f} s ticks={int(c)}" for t, c in counts))
    print(json.dumps({"down_s": a.down, "down_for_s": round(t_up - t_down, 2), "a0": counts}))


if __name__ == "__main__":
    main()
