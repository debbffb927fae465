"""Encode + decode time of one Psi packet, and its size, for the paper scenario.

Prints one JSON object per line: {"bench": "codec", "window": m, "key": bool, "bytes": ...,
"us_per_packet": ...}; then what refusing a flood packet costs, per check
({"bench": "codec_refuse", "check": ..., "us_per_packet": ...}: the byte peek of the Zenoh
callback, a strict decode refused by the tick window before the MAC, and one refused by the
MAC), and sealing + opening the swarm's other messages ({"bench": "message", ...}).
"""

from __future__ import annotations

import contextlib
import json
import time

from agents import protocol as P
from lmswarm.wire.codec import Codec, PacketError, peek
from lmswarm.wire.packets import Psi


def bench(m: int, key: bytes | None, reps: int = 20000) -> dict:
    c = Codec(16, key)
    window = tuple((57 - j, 17 * j % 257, (300.5, -20.25, 1.0)) for j in range(1, m + 1))
    psi = Psi(3, 57, 123, (312.25, -455.5, 1.25, 143.0), (0, 2, 1), seq=57, window=window)
    t0 = time.perf_counter()
    for _ in range(reps):
        c.decode(c.encode(psi))
    us = (time.perf_counter() - t0) / reps * 1e6
    return {
        "bench": "codec",
        "window": m,
        "key": key is not None,
        "bytes": len(c.encode(psi)),
        "us_per_packet": round(us, 2),
    }


def _us(f, reps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(reps):
        f()
    return round((time.perf_counter() - t0) / reps * 1e6, 2)


def refusals(reps: int = 20000) -> list[dict]:
    c = Codec(16, b"swarm key", context=b"lmswarm/1\0nonce\0lmswarm/s/psi\0")
    forged = Codec(16, b"not the key").encode(Psi(3, 57, 123, (1.0, 2.0, 0.5, 9.0), (0, 2, 1)))

    def refused(ticks):
        def f():
            with contextlib.suppress(PacketError):
                c.decode(forged, ticks)

        return f

    rows = [("peek", lambda: peek(forged)), ("window", refused((100, 110)))]
    rows.append(("mac", refused((50, 60))))
    return [{"bench": "codec_refuse", "check": n, "us_per_packet": _us(f, reps)} for n, f in rows]


def messages(reps: int = 5000) -> list[dict]:
    s = P.Sealer(b"swarm key 0123456789", b"n" * P.NONCE_LEN)
    tick = P.Tick(57, (0, 1, 2, 3), tuple((i, 1.0, 2.0) for i in range(4)), False, s.nonce)
    rep = P.Report(
        1,
        57,
        (1.0, 2.0, 0.5, 9.0),
        5,
        (0, 2, 1),
        0.01,
        (0.0, 0.0),
        (1.0,) * 6,
        (1.0, 2.0),
        (1.0, 0.0, 0.0, 1.0),
        (("sent", 9),) * 8,
        (("fused", 9),) * 16,
    )
    out = []
    for m in (tick, rep):
        for key in (None, s.key):
            t = P.Sealer(key, s.nonce)
            ke = "lmswarm/s/x"
            us = _us(lambda t=t, m=m, ke=ke: t.open(ke, t.seal(ke, m), (type(m),)), reps)
            out.append(
                {
                    "bench": "message",
                    "kind": type(m).__name__,
                    "key": key is not None,
                    "bytes": len(t.seal(ke, m)),
                    "us_seal_and_open": us,
                }
            )
    return out


def main() -> None:
    for m in (0, 4):
        for key in (None, b"swarm key"):
            print(json.dumps(bench(m, key)), flush=True)
    for row in refusals() + messages():
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
