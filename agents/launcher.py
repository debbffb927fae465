"""``lmswarm swarm``: the world and N agent processes on loopback, and their clean lifecycle.

Each child listens on its own TCP port on 127.0.0.1 and connects to the world and to every
agent before it, so the peers form a full mesh without gossip. Ctrl-C or SIGTERM stops every
child (SIGTERM, then SIGKILL after a grace period); children also get SIGTERM if the
launcher dies (PR_SET_PDEATHSIG). A child that exits abnormally is reported; the run goes on
if it was an agent (the world drops it) and the launcher exits non-zero at the end.
"""

from __future__ import annotations

import ctypes
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

_PR_SET_PDEATHSIG = 1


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


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class Children:
    """The launched processes; stops them all, whatever happens."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen] = {}

    def spawn(self, name: str, argv: list[str]) -> None:
        # preexec_fn only calls prctl, and the launcher starts no threads of its own
        self.procs[name] = subprocess.Popen(
            argv,
            preexec_fn=_die_with_parent,  # noqa: PLW1509
            stdin=subprocess.DEVNULL,
        )

    def stop(self, grace: float = 3.0) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        end = time.monotonic() + grace
        for p in self.procs.values():
            try:
                p.wait(timeout=max(end - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def run_swarm(
    passthrough: list[str],
    n_agents: int,
    swarm: str,
    out: Path,
    pace: str,
    period: float,
    plot: bool,
    quiet: bool,
    wait_s: float = 30.0,
) -> int:
    """Spawn and supervise the world and agents; returns the exit code."""
    ports = free_ports(n_agents + 1)
    world_ep = f"tcp/127.0.0.1:{ports[0]}"
    if not quiet:
        print(
            f"lmswarm swarm: world at {world_ep} (lmswarm watch --swarm {swarm} "
            f"--connect {world_ep})",
            flush=True,
        )
    agent_eps = [f"tcp/127.0.0.1:{p}" for p in ports[1:]]
    cli = [sys.executable, "-m", "lmswarm.cli"]
    kids = Children()
    got: list[int] = []

    def on_signal(signum, _frame) -> None:
        got.append(signum)
        raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    failed: list[str] = []
    try:
        world = [
            *cli,
            "world",
            *passthrough,
            "--swarm",
            swarm,
            "--listen",
            world_ep,
            "--pace",
            pace,
            "--period",
            str(period),
            "--out",
            str(out),
            "--wait",
            str(wait_s),
        ]
        if plot:
            world.append("--plot")
        if quiet:
            world.append("--quiet")
        kids.spawn("world", world)
        for i in range(n_agents):
            kids.spawn(
                f"agent {i}",
                [
                    *cli,
                    "agent",
                    "--id",
                    str(i),
                    *passthrough,
                    "--swarm",
                    swarm,
                    "--listen",
                    agent_eps[i],
                    "--connect",
                    world_ep,
                    *[arg for e in agent_eps[:i] for arg in ("--connect", e)],
                ],
            )
        reported: set[str] = set()
        while True:
            wrc = kids.procs["world"].poll()
            for name, p in kids.procs.items():
                rc = p.poll()
                if name != "world" and rc not in (None, 0) and name not in reported:
                    reported.add(name)
                    failed.append(name)
                    print(f"lmswarm swarm: {name} exited with code {rc}", file=sys.stderr)
            if wrc is not None:
                if wrc != 0:
                    print(f"lmswarm swarm: the world exited with code {wrc}", file=sys.stderr)
                    return 1
                break
            time.sleep(0.05)
        # the world is done: agents got its stop tick and leave by themselves
        end = time.monotonic() + 5.0
        for name, p in kids.procs.items():
            try:
                rc = p.wait(timeout=max(end - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                continue
            if rc not in (0, None) and name not in reported:
                failed.append(name)
        return 1 if failed else 0
    except KeyboardInterrupt:
        print("\nlmswarm swarm: interrupted, stopping the swarm", file=sys.stderr)
        return 130
    finally:
        kids.stop()
        for s, h in old.items():
            signal.signal(s, h)
