"""The one builder of the command lines that start the world and the agents, and their
loopback wiring: each child listens on its own TCP port on 127.0.0.1 and connects to the world
and to every agent before it, so the peers form a full mesh without gossip."""

from __future__ import annotations

import socket
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

CLI = (sys.executable, "-m", "lmswarm.cli")


def free_ports(n: int) -> list[int]:
    """``n`` distinct free TCP ports on 127.0.0.1 (bound, read back, released)."""
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


@dataclass(frozen=True, slots=True)
class Wiring:
    """The world's endpoint and each agent's; agent i connects to the world and agents < i."""

    world: str
    agents: tuple[str, ...]

    def connect(self, i: int) -> list[str]:
        return [self.world, *self.agents[:i]]


def loopback(n: int, scheme: str = "tcp") -> Wiring:
    """Endpoints on 127.0.0.1 (``scheme`` ``tls`` for the hardened profile)."""
    ports = free_ports(n + 1)
    eps = [f"{scheme}/127.0.0.1:{p}" for p in ports]
    return Wiring(eps[0], tuple(eps[1:]))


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
        *_flags(options),
    ]
