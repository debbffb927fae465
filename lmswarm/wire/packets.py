"""The Psi packet of eq. 13: what an agent broadcasts each tick.

``Psi = {quantized measurement z_k, state s_k, plan U_k}``. The measurement was taken at
``state`` (its x, y and heading), so a receiver can evaluate its likelihood. Its bytes
(msgpack, versioned, CRC or HMAC tag) are :mod:`lmswarm.wire.codec`'s, laid out in
``docs/wire.md``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Psi:
    """One agent's broadcast for one tick.

    sender : agent id; tick : k; outcome : quantized measurement at s_k (``None`` when the
    agent took none this tick, e.g. at k = 0); state : s_k = (x, y, phi, gamma);
    plan : the action indices it will fly from s_k (empty on the final report);
    seq : the sender's packet counter; window : the sender's earlier measurements
    ``(tick, outcome, (x, y, phi))`` repeated so that receivers recover lost ones.
    """

    sender: int
    tick: int
    outcome: int | None
    state: tuple[float, float, float, float]
    plan: tuple[int, ...] = ()
    seq: int = 0
    window: tuple[tuple[int, int, tuple[float, float, float]], ...] = ()
