"""The one builder of the command lines that start the world and the agents, and their
loopback wiring: each child listens on its own TCP port on 127.0.0.1 and connects to the world
and to every agent before it, so the peers form a full mesh without gossip."""

from __future__ import annotations

import secrets
import socket
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

CLI = (sys.executable, "-m", "lmswarm.cli")


EPHEMERAL = "/proc/sys/net/ipv4/ip_local_port_range"


def _listen_range() -> range:
    """Ports for the children to listen on: outside the kernel's ephemeral range, from which
    every outgoing connection takes its local port (a port read back from ``bind(0)`` is in
    that range, and a Zenoh session connecting elsewhere could take it before the child
    listens on it: "Address already in use")."""
    try:
        lo, hi = (int(v) for v in Path(EPHEMERAL).read_text().split())
    except (OSError, ValueError):
        lo, hi = 32768, 60999  # Linux's default
    return range(10000, lo) if lo - 10000 >= 2000 else range(hi + 1, 65536)


def free_ports(n: int) -> list[int]:
    """``n`` distinct free TCP ports on 127.0.0.1, outside the ephemeral range (each bound to
    check, then released)."""
    pool = _listen_range()
    ports: list[int] = []
    while len(ports) < n:
        p = pool[secrets.randbelow(len(pool))]
        if p in ports:
            continue
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                continue
        ports.append(p)
    return ports


@dataclass(frozen=True, slots=True)
class Wiring:
    """The world's endpoint and each agent's; agent i connects to the world and agents < i.
    ``radio``: each agent's radio plane endpoint (agent i connects to agents < i), one
    multicast group for all when ``multicast``, none when the radio plane is shared."""

    world: str
    agents: tuple[str, ...]
    radio: tuple[str, ...] = ()
    multicast: bool = False

    def connect(self, i: int) -> list[str]:
        return [self.world, *self.agents[:i]]

    def radio_flags(self, i: int) -> list[str]:
        """Agent i's ``--radio-listen`` / ``--radio-connect`` flags."""
        if not self.radio:
            return []
        if self.multicast:
            return ["--radio-listen", self.radio[0]]
        conn = [a for e in self.radio[:i] for a in ("--radio-connect", e)]
        return ["--radio-listen", self.radio[i], *conn]


def loopback(n: int, scheme: str = "tcp", radio: str = "shared") -> Wiring:
    """Endpoints on 127.0.0.1 (``scheme`` ``tls`` for the hardened profile); ``radio``
    ``tcp`` or ``udp`` gives each agent a radio plane endpoint of its own (``tcp`` is TLS in
    the hardened profile), ``multicast`` one UDP multicast group on ``lo`` for all, ``shared``
    none."""
    ports = free_ports(2 * n + 1)
    eps = [f"{scheme}/127.0.0.1:{p}" for p in ports[: n + 1]]
    if radio == "multicast":
        rad: tuple[str, ...] = (f"udp/224.0.0.224:{ports[n + 1]}#iface=lo",)
    elif radio in ("tcp", "udp"):
        rad_scheme = "tls" if radio == "tcp" and scheme == "tls" else radio  # hardened: TLS
        rad = tuple(f"{rad_scheme}/127.0.0.1:{p}" for p in ports[n + 1 :])
    else:
        rad = ()
    return Wiring(eps[0], tuple(eps[1:]), rad, radio == "multicast")


def _flags(options: Mapping[str, object]) -> list[str]:
    """``{"tick_timeout": 2, "quiet": True, "out": None}`` -> ``--tick-timeout 2 --quiet``."""
    out: list[str] = []
    for name, v in options.items():
        flag = "--" + name.replace("_", "-")
        if v is None or v is False:
            continue
        out += [flag] if v is True else [flag, str(v)]
    return out


def world_cmd(wiring: Wiring, swarm: str, args: Sequence[str] = (), **options: object) -> list[str]:
    """``lmswarm world``: scenario ``args`` (the passthrough), then ``options`` as flags."""
    return [*CLI, "world", *args, "--swarm", swarm, "--listen", wiring.world, *_flags(options)]


def agent_cmd(
    wiring: Wiring, i: int, swarm: str, args: Sequence[str] = (), **options: object
) -> list[str]:
    """``lmswarm agent`` number ``i``, wired by ``wiring``."""
    conn = [a for e in wiring.connect(i) for a in ("--connect", e)]
    return [
        *CLI,
        "agent",
        "--id",
        str(i),
        *args,
        "--swarm",
        swarm,
        "--listen",
        wiring.agents[i],
        *conn,
        *wiring.radio_flags(i),
        *_flags(options),
    ]


def watch_cmd(wiring: Wiring, swarm: str, **options: object) -> list[str]:
    """``lmswarm watch`` of the run wired by ``wiring`` (it connects to the world and finds
    the agents), ``options`` as flags (``foxglove``, ``scenario``, ``agents``, ...)."""
    return [*CLI, "watch", "--swarm", swarm, "--connect", wiring.world, *_flags(options)]
