"""What this process's Zenoh sessions put on the wire, per plane, as the transport sees it.

Zenoh 1.10's Python wheel has no transport statistics, so this reads the kernel's: for every
TCP socket of this process (``/proc/self/fd`` -> socket inode -> ``/proc/self/net/tcp{,6}``)
its ``TCP_INFO`` (Linux): ``tcpi_bytes_sent`` (bytes of TCP payload, i.e. Zenoh's frames,
retransmissions included), ``tcpi_bytes_received`` and ``tcpi_segs_out``. A socket belongs
to the plane whose listen port is its local port or whose connect port is its remote port
(the members connect only to the endpoints they are given: no gossip autoconnect). A closed
socket keeps its last sample, so a link that went down and came back is counted whole.

UDP sockets have no such counters in the kernel; a UDP plane reports its messages and payload
only (the application's count), and its wire bytes are measured outside the process (the
testbed reads its veth's counters: ``benchmarks/netns_radio.py``).
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

# offsets in struct tcp_info (linux/tcp.h)
_BYTES_RECEIVED, _SEGS_OUT, _BYTES_SENT = 128, 136, 200
_INFO_LEN = 232


def port_of(endpoint: str) -> int | None:
    """``tcp/10.0.0.1:7447`` -> 7447 (None when there is none, or for ``udp/`` multicast)."""
    try:
        return int(endpoint.split("#", maxsplit=1)[0].rsplit(":", 1)[1])
    except (IndexError, ValueError):
        return None


def process_sockets() -> Iterator[tuple[int, int]]:
    """``(fd, inode)`` of every socket this process holds, read from ``/proc/self/fd``
    (nothing where it cannot be read); an fd closed while it is read is skipped."""
    with contextlib.suppress(OSError):
        for fd in os.listdir("/proc/self/fd"):
            try:
                target = os.readlink(f"/proc/self/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                yield int(fd), int(target[8:-1])


def _tcp_ports() -> dict[int, tuple[int, int, str]]:
    """Socket inode -> (local port, remote port, state) of this namespace's TCP sockets."""
    out: dict[int, tuple[int, int, str]] = {}
    for name in ("tcp", "tcp6"):
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/self/net/{name}").read_text().splitlines()[1:]:
                f = line.split()
                out[int(f[9])] = (
                    int(f[1].rsplit(":", 1)[1], 16),
                    int(f[2].rsplit(":", 1)[1], 16),
                    f[3],
                )
    return out


class WireCounter:
    """Per-plane TCP counters of this process; ``planes`` maps a plane name to its
    (listen ports, connect ports)."""

    def __init__(self, planes: Mapping[str, tuple[Iterable[int], Iterable[int]]]):
        self.planes = {p: (set(lp), set(cp)) for p, (lp, cp) in planes.items()}
        self.last: dict[int, tuple[str, int, int, int]] = {}  # inode -> plane, sent, recv, segs

    def _plane(self, lport: int, rport: int) -> str | None:
        for p, (listen, connect) in self.planes.items():
            if lport in listen or rport in connect:
                return p
        return None

    def sample(self) -> dict[str, dict[str, int]]:
        """Totals so far per plane: ``bytes_sent``, ``bytes_received``, ``segments_sent``."""
        ports = _tcp_ports()
        for fd, inode in process_sockets():
            if inode not in ports or ports[inode][2] == "0A":  # not TCP, or listening
                continue
            plane = self._plane(*ports[inode][:2])
            if plane is None:
                continue
            try:
                with socket.socket(fileno=os.dup(fd)) as s:
                    info = s.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, _INFO_LEN)
            except OSError:
                continue
            if len(info) < _BYTES_SENT + 8:
                continue
            (sent,) = struct.unpack_from("=Q", info, _BYTES_SENT)
            (recv,) = struct.unpack_from("=Q", info, _BYTES_RECEIVED)
            (segs,) = struct.unpack_from("=I", info, _SEGS_OUT)
            self.last[inode] = (plane, sent, recv, segs)
        out = {
            p: dict.fromkeys(("bytes_sent", "bytes_received", "segments_sent"), 0)
            for p in self.planes
        }
        for plane, sent, recv, segs in self.last.values():
            c = out[plane]
            c["bytes_sent"] += sent
            c["bytes_received"] += recv
            c["segments_sent"] += segs
        return out
