"""Catch-up on rejoin, sans-IO: which peers a rejoined agent asks for which ticks, and when.

After a gap in the ticks it handled, an agent asks every peer's ``history`` queryable for the
peer's packets of the missed ticks (the agent process does the asking and admits the
replies; this module only keeps the books). Per peer one :class:`Gap` and one query at a
time. A peer that has not answered (its route may not be back after the stall) is asked
again after CATCHUP_RETRY_S; one whose reply stream a query's timeout cut off is asked at
once for the rest after the last tick it served; a gap still open CATCHUP_GIVE_UP_S after it
opened is given up (the peer gone, or with nothing to serve). Times are monotonic seconds,
passed in by the caller.
"""

from __future__ import annotations

from dataclasses import dataclass

CATCHUP_RETRY_S = 1.0  # a peer that did not answer a catch-up query is asked again after
CATCHUP_GIVE_UP_S = 15.0  # ... until this long after the gap opened


@dataclass(slots=True)
class Gap:
    """The ticks lo..hi still to catch up on from one peer."""

    lo: int
    hi: int
    t_open: float  # when it opened
    ask_at: float = 0.0  # the next query not before
    in_flight: bool = False  # a query is out (one at a time)
    got: int = 0  # authentic replies to the query in flight
    last: int = -1  # the latest tick served
    served: bool = False  # some of the gap came in


class Gaps:
    """The open gaps of agent ``me`` in a swarm of ``n``, by peer (``j in gaps``)."""

    def __init__(self, me: int, n: int):
        self.me, self.n = me, n
        self._open: dict[int, Gap] = {}

    def __contains__(self, j: object) -> bool:
        return j in self._open

    def __len__(self) -> int:
        return len(self._open)

    def get(self, j: int | None) -> Gap | None:
        """Peer j's open gap, or None (no gap, or not a peer)."""
        return None if j is None or j == self.me else self._open.get(j)

    def open(self, k_from: int, k_to: int, now: float) -> None:
        """Ticks k_from..k_to missed: a gap with every peer (a peer's open gap is widened to
        one range, from the oldest tick missed)."""
        k_from = max(k_from, 0)
        for j in range(self.n):
            if j == self.me:
                continue
            g = self._open.get(j)
            if g is not None:
                g.lo, g.hi = min(g.lo, k_from), max(g.hi, k_to)
            else:
                self._open[j] = Gap(k_from, k_to, now)

    def due(self, now: float) -> list[tuple[int, int, int]]:
        """The queries to send now, ``(peer, lo, hi)``: each peer with an open gap, no query
        in flight and its time come (marked in flight). Gaps past CATCHUP_GIVE_UP_S close."""
        out = []
        for j, g in list(self._open.items()):
            if g.in_flight or now < g.ask_at:
                continue
            if now - g.t_open > CATCHUP_GIVE_UP_S:
                del self._open[j]
                continue
            g.in_flight, g.got = True, 0
            out.append((j, g.lo, g.hi))
        return out

    def served(self, j: int, tick: int) -> None:
        """An authentic reply from peer j for ``tick`` (within its gap)."""
        g = self._open[j]
        g.got += 1
        g.last = max(g.last, tick)

    def ended(self, j: int | None, now: float) -> None:
        """Peer j's query ended (all replies in, or its timeout). No authentic reply: ask
        again after CATCHUP_RETRY_S, unless the peer already served part of the gap (then it
        is closed). Replies: the rest after the last tick served, at once; closed when none
        is left."""
        g = self.get(j)
        if g is None:
            return
        g.in_flight = False
        if g.got == 0:
            if g.served:
                del self._open[j]
            else:
                g.ask_at = now + CATCHUP_RETRY_S
            return
        g.served, g.lo = True, g.last + 1
        if g.lo > g.hi:
            del self._open[j]
