"""Key expressions and payloads of the swarm over Zenoh (all payloads msgpack).

``lmswarm/<swarm>/psi/<i>``        Psi packets of agent i (the documented codec layout)
``lmswarm/<swarm>/seeker/<i>``     the world's queryable: [tick, x, y, phi] -> [detected, rss, bear]
``lmswarm/<swarm>/tick``           the world's clock: [k, order, positions, stop]
``lmswarm/<swarm>/report/<i>``     instrumentation, never impaired: see :func:`report`
``lmswarm/<swarm>/alive/agent/<i>``, ``lmswarm/<swarm>/alive/world``   liveliness tokens
"""

from __future__ import annotations

from typing import Any

import msgpack


def key(swarm: str, *parts: object) -> str:
    return "/".join(["lmswarm", swarm, *(str(p) for p in parts)])


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def unpack(data: bytes) -> Any:
    return msgpack.unpackb(data, raw=False, strict_map_key=False)


def tick_msg(
    k: int, order: list[int], positions: dict[int, tuple[float, float]], stop: bool = False
) -> bytes:
    return pack([k, order, {str(i): list(p) for i, p in positions.items()}, stop])


def parse_tick(data: bytes) -> tuple[int, list[int], dict[int, tuple[float, float]], bool]:
    k, order, pos, stop = unpack(data)
    return int(k), [int(i) for i in order], {int(i): tuple(p) for i, p in pos.items()}, bool(stop)


def agent_id_from_key(k: str) -> int | None:
    """The trailing agent id of a key expression, or None."""
    tail = str(k).rsplit("/", 1)[-1]
    return int(tail) if tail.isdigit() else None
