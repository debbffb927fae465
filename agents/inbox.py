"""Hand-over from Zenoh callback threads to an agent's main loop, waking it only when needed.

Every Psi packet reaches every agent, so with N agents each packet used to wake N - 1 main
threads at once, on a machine that may have 2 cores: the one agent whose plan waits for that
packet queued behind the others' wake-ups (measured: about 1 ms per hop at 8 agents). Here
the main thread names the senders whose packets can end its current wait (``wanted``); a
packet from any other sender is only queued, and handled at the next wake-up with the arrival
time its callback stamped, so what netem decides and when packets are due is unchanged. Any
other kind of item (a tick) always wakes the main thread.
"""

from __future__ import annotations

import collections
import threading
from typing import Any


class Inbox:
    """Items ``(kind, payload)`` from callback threads; ``sender`` tags Psi items."""

    def __init__(self) -> None:
        self._items: collections.deque[tuple[str, Any, int | None]] = collections.deque()
        self._cond = threading.Condition(threading.Lock())
        self._wanted: set[int] | None = None  # None: every item wakes the main thread
        self._woken = False

    def put(self, kind: str, payload: Any, sender: int | None = None) -> None:
        """From any thread; never blocks for long."""
        with self._cond:
            self._items.append((kind, payload, sender))
            wanted = self._wanted
            if wanted is None or sender is None:
                wake = True
            elif sender in wanted:
                wanted.discard(sender)
                wake = not wanted  # the last sender the main thread waits for
            else:
                wake = False
            if wake:
                self._woken = True
                self._cond.notify()

    def drain(self) -> list[tuple[str, Any]]:
        """Every queued item, oldest first, without waiting."""
        with self._cond:
            items = [(k, p) for k, p, _ in self._items]
            self._items.clear()
            return items

    def wait(self, timeout: float, wanted: set[int] | None = None) -> None:
        """Block until an item that can end the wait arrives, or ``timeout`` seconds pass.

        ``wanted``: the senders whose Psi ends the wait once all have arrived (None: any item
        ends it; empty: only a non-Psi item does). Items queued since the last :meth:`drain`
        count, so nothing that already arrived is slept through.
        """
        with self._cond:
            self._woken = False
            want = None if wanted is None else set(wanted)
            for _, _, sender in self._items:
                if sender is None or want is None:
                    return
                want.discard(sender)
            if want is not None and not want and wanted:
                return  # every wanted sender is already queued
            self._wanted = want
            try:
                self._cond.wait_for(lambda: self._woken, timeout=max(timeout, 0.0))
            finally:
                self._wanted = None
