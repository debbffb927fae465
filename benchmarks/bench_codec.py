"""Encode + decode time of one Psi packet, and its size, for the paper scenario.

Prints one JSON object per line: {"bench": "codec", "window": m, "key": bool, "bytes": ...,
"us_per_packet": ...}.
"""

from __future__ import annotations

import json
import time

from lmswarm.codec import Codec
from lmswarm.packets import Psi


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


def main() -> None:
    for m in (0, 4):
        for key in (None, b"swarm key"):
            print(json.dumps(bench(m, key)), flush=True)


if __name__ == "__main__":
    main()
