"""No Zenoh TCP link may block this process when it closes: SO_LINGER off on every TCP socket.

Why (issue 20, measured with ``benchmarks/zenoh_partition_stall.py`` and gdb): Zenoh 1.10 sets
``SO_LINGER`` on = 10 s on each TCP link (a compile-time constant of the wheel,
``TCP_LINGER_TIMEOUT``; no config key or environment variable changes it). When a peer is cut
off, its link's lease expires and Zenoh drops the link on the RX task that read it; the
socket still holds data the peer never acknowledged, so the ``close()`` of that drop blocks in
the kernel until the data is delivered (the link is back) or 10 s pass. Zenoh's RX runtime has
two worker threads (``ZRuntime::RX``); two peers behind the partition (agents 2 and 3) block
both, and nothing more is received from anyone, the world's ticks from the peer next door
included, until the link comes back. The stacks: ``rx-0`` and ``rx-1`` both in ``__close``
under ``drop_glue::<LinkUnicastTcp>`` in ``TransportLinkUnicastUniversal::start_rx``.

With ``SO_LINGER`` off, ``close()`` returns at once and the kernel sends what it still holds
in the background, as it does for any TCP socket by default (what is unsent behind a cut link
is lost either way: Zenoh has closed the session). :class:`LingerOff` sets it on every TCP
socket of this process as it appears (a daemon thread looks every ``period_s``;
:func:`for_this_process` starts one for the process's life); the window is a link made and
closed with unacknowledged data within one period, which a partition does not make (no link
can be made across it).
"""

from __future__ import annotations

import os
import socket
import struct
import threading

from agents.wire import process_sockets

PERIOD_S = 0.05  # how often new sockets are looked for
_OFF = struct.pack("ii", 0, 0)


def clear_linger(seen: set[int] | None = None) -> int:
    """Turn SO_LINGER off on this process's TCP sockets not in ``seen`` (the inodes of the
    sockets done: those changed and those not TCP; it is updated); returns how many had it on."""
    seen = set() if seen is None else seen
    changed = 0
    for fd, inode in process_sockets():
        if inode in seen:
            continue
        try:
            dup = os.dup(fd)
        except OSError:
            continue
        try:
            s = socket.socket(fileno=dup)
        except (OSError, ValueError):
            os.close(dup)
            seen.add(inode)
            continue
        try:
            with s:
                if s.type != socket.SOCK_STREAM or s.family not in (
                    socket.AF_INET,
                    socket.AF_INET6,
                ):
                    seen.add(inode)
                    continue
                on, _ = struct.unpack("ii", s.getsockopt(socket.SOL_SOCKET, socket.SO_LINGER, 8))
                if on:
                    # before this copy is closed: if Zenoh closed its fd meanwhile, this is
                    # the last close and it must not linger either
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, _OFF)
                    changed += 1
                    seen.add(inode)  # (one without it yet is looked at again: Zenoh
                    # sets it once the link is connected)
        except OSError:
            continue
    return changed


class LingerOff:
    """A daemon thread turning SO_LINGER off on every new TCP socket of this process; a
    context manager (stopped on exit). ``changed`` counts the sockets it changed."""

    def __init__(self, period_s: float = PERIOD_S):
        self.period_s = period_s
        self.changed = 0
        self._seen: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="linger-off", daemon=True)

    def __enter__(self) -> LingerOff:
        self.sweep()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)

    def sweep(self) -> int:
        n = clear_linger(self._seen)
        self.changed += n
        return n

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sweep()


_PROCESS: list[LingerOff] = []  # the process's, once started
_PROCESS_LOCK = threading.Lock()


def for_this_process() -> LingerOff:
    """Start (once) the process's :class:`LingerOff`; it runs until the process exits (a daemon
    thread). Call it before the first Zenoh session opens."""
    with _PROCESS_LOCK:
        if not _PROCESS:
            _PROCESS.append(LingerOff().__enter__())
        return _PROCESS[0]
