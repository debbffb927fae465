"""``lmswarm swarm``: the world and N agent processes on loopback (with ``--foxglove``, a
``watch --foxglove`` child serving the live view, started first), and their clean lifecycle.

The children are wired and started by :mod:`agents.commands`. Unless ``--insecure``, the run
has a swarm key (fresh and random unless given), handed to the children in their environment
only. Ctrl-C or SIGTERM stops every child (SIGTERM, then SIGKILL after a grace period; the
world writes what it has); children ignore SIGINT (the launcher decides), and get SIGTERM if
the launcher dies (PR_SET_PDEATHSIG). A child that exits abnormally is reported; the run goes
on if it was an agent (the world drops it, and :class:`ExitNotice` tells it not to wait for
it) and the launcher exits non-zero at the end.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agents import certs, keys
from agents.commands import agent_cmd, free_ports, loopback, watch_cmd, world_cmd
from lmswarm.experiments.tasks import die_with_parent

__all__ = ["Children", "free_ports", "run_swarm"]


def _die_with_parent() -> None:  # runs in the child between fork and exec
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the launcher's to handle
    # a SIGTERM before the child installed its handler (still importing, on a busy machine)
    # waits until agents.stop.install() unblocks it, so the world always writes its results
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    die_with_parent(signal.SIGTERM)


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (Linux ``/proc``)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"


class Children:
    """The launched processes; stops them all, whatever happens."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = env

    def spawn(self, name: str, argv: list[str], stdout: int | None = None) -> None:
        # preexec_fn only sets a signal disposition and calls prctl, and the launcher starts
        # no threads of its own
        self.procs[name] = subprocess.Popen(
            argv,
            preexec_fn=_die_with_parent,  # noqa: PLW1509
            stdin=subprocess.DEVNULL,
            stdout=stdout,
            env=self.env,
        )

    def stop(self, grace: float = 3.0, world_grace: float = 15.0) -> None:
        """SIGTERM every child; SIGKILL the agents still there after ``grace`` s, the world
        after ``world_grace`` s (it writes its results first)."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        for name, p in sorted(self.procs.items(), key=lambda kv: kv[0] == "world"):
            end = t0 + (world_grace if name == "world" else grace)
            try:
                p.wait(timeout=max(end - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def exit_code(rc: int) -> int:
    """A child's return code as an exit status: ``-SIG`` (killed by a signal) is 128 + SIG."""
    return min(128 - rc if rc < 0 else rc, 255)


class ExitNotice:
    """Tells the world, over the control plane, that an agent's process exited, so that it
    stops waiting for it (a lost liveliness token looks the same for a killed agent and for
    one cut off by a partition). The session opens at the first exit only (a run where no
    agent dies has no extra member); it connects to the world, learns the run's nonce from an
    authentic tick, and puts a sealed :class:`agents.protocol.Exited` per exited agent on
    ``exit`` every REPEAT_S (the world takes each once) until the world is done. With
    ``hardened`` it is the ``launcher`` member (its certificate, the access rules)."""

    REPEAT_S = 0.5

    def __init__(self, world: str, swarm: str, key: bytes | None, n: int, tls_dir: str | None):
        self.world, self.swarm, self.key, self.n, self.tls_dir = world, swarm, key, n, tls_dir
        self.codes: dict[int, int] = {}
        self.nonce: bytes | None = None
        self.session = None
        self.pub = None
        self.next_put = 0.0
        self.failed = False

    def exited(self, i: int, rc: int) -> None:
        self.codes.setdefault(i, exit_code(rc))
        if self.session is None and not self.failed:
            self._open()

    def _open(self) -> None:
        import zenoh

        from agents import protocol as P
        from agents.zconf import harden, make_config

        try:
            conf = make_config(connect=[self.world], autoconnect=False)
            if self.tls_dir is not None:
                harden(conf, "launcher", self.n, self.swarm, self.tls_dir)
            self.session = zenoh.open(conf)
        except (certs.CertError, zenoh.ZError) as e:
            self.failed = True
            print(f"lmswarm swarm: cannot tell the world an agent exited: {e}", file=sys.stderr)
            return
        ke = P.key(self.swarm, "tick")
        sealer = P.Sealer(self.key)

        def on_tick(sample) -> None:  # a Zenoh thread: never raise
            data = sample.payload.to_bytes()
            try:
                nonce = sealer.read(data, (P.Tick,)).nonce
                sealer.open(ke, data, (P.Tick,), nonce=nonce)  # authentic, of this run
            except P.MessageError:
                return
            self.nonce = nonce

        self.sub = self.session.declare_subscriber(ke, on_tick)
        self.pub = self.session.declare_publisher(P.key(self.swarm, "exit"))

    def poll(self) -> None:
        """Put the notices that are due (called from the launcher's loop)."""
        from agents import protocol as P

        if self.pub is None or self.nonce is None or time.monotonic() < self.next_put:
            return
        self.next_put = time.monotonic() + self.REPEAT_S
        ke = P.key(self.swarm, "exit")
        sealer = P.Sealer(self.key, self.nonce)
        for i, code in sorted(self.codes.items()):
            self.pub.put(sealer.seal(ke, P.Exited(i, code)))

    def close(self) -> None:
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None


def hardened_dir(n_agents: int) -> Path:
    """A private folder (mode 700, removed at exit) with a fresh CA's certificates for the
    world, ``n_agents`` agents and the observer; the CA's key is gone once they are signed."""
    folder = Path(tempfile.mkdtemp(prefix="lmswarm-tls-"))
    atexit.register(shutil.rmtree, folder, True)
    return certs.generate(folder, certs.roles(n_agents))


def _watch_auth(key: bytes | None, key_file: str | None, hardened: bool, tls: str | None) -> str:
    """The authentication flags of the watch command the launcher suggests."""
    if key is None:
        return "--insecure"
    if key_file is None:
        why = "the run's key is in memory only; lmswarm swarm --key-file FILE lets the watch verify"
        return f"--insecure: {why}" if not hardened else f"--key-file FILE --hardened: {why}"
    return f"--key-file {key_file}" + (f" --hardened --tls-dir {tls}" if hardened else "")


def _serving(host: str, port: int, proc: subprocess.Popen, timeout: float) -> bool:
    """Whether something accepts TCP connections at host:port within ``timeout`` s (False
    at once if ``proc``, the server, exits)."""
    addr = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        try:
            with socket.create_connection((addr, port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def _start_view(
    kids: Children,
    wiring,
    swarm: str,
    size_view: tuple[int, tuple[str, int]],
    scenario_toml: str,
    auth: list[str],
) -> None:
    """``lmswarm swarm --foxglove``: a watch child of the ``n_agents`` swarm serving the live
    view at (host, port), on the run's scenario (in a private folder removed at exit) and
    key; the world starts once it serves (or after 20 s), so a viewer that connects at once
    sees the run from its first tick."""
    n_agents, (host, port) = size_view
    folder = Path(tempfile.mkdtemp(prefix="lmswarm-view-"))
    atexit.register(shutil.rmtree, folder, True)
    scenario = folder / "scenario.toml"
    scenario.write_text(scenario_toml)
    address = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    argv = watch_cmd(wiring, swarm, scenario=scenario, agents=n_agents, foxglove=address)
    kids.spawn("watch", argv + auth, stdout=subprocess.DEVNULL)  # no terminal view
    if not _serving(host, port, kids.procs["watch"], 20.0):
        print("lmswarm swarm: the live view is not serving; the run goes on", file=sys.stderr)


def _supervise(kids: Children, notice: ExitNotice, reported: set[str], failed: list[str]) -> int:
    """Poll the children until the world exits; returns 0 when it ended well, else the
    launcher's exit code. An agent that exits with an error is reported once (named in
    ``failed``) and the world told to stop waiting for it; a live view that dies is reported
    and the run goes on."""
    while True:
        wrc = kids.procs["world"].poll()
        for name, p in kids.procs.items():
            rc = p.poll()
            if name != "world" and rc not in (None, 0) and name not in reported:
                reported.add(name)
                print(f"lmswarm swarm: {name} exited with code {rc}", file=sys.stderr)
                if name.startswith("agent "):
                    failed.append(name)
                    if wrc is None:  # the world stops waiting for it
                        notice.exited(int(name.split()[1]), rc)
        if wrc is not None:
            if wrc != 0:
                print(f"lmswarm swarm: the world exited with code {wrc}", file=sys.stderr)
                return 130 if wrc == 130 else 1
            return 0
        notice.poll()
        time.sleep(0.05)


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
    key: bytes | None = None,
    tick_timeout: float | None = None,
    hardened: bool = False,
    tls_dir: str | None = None,
    key_file: str | None = None,
    mcap: str | None = None,
    radio: str = "shared",
    view: tuple[str, int] | None = None,
    scenario_toml: str = "",
    lease_s: float = 1.0,
) -> int:
    """Spawn and supervise the world and agents; returns the exit code. ``key`` None runs
    unauthenticated (the children get ``--insecure``). ``hardened`` wires them over TLS with
    the certificates in ``tls_dir``, or fresh ones of a per-run CA (:func:`hardened_dir`).
    ``view`` (host, port) serves the run live to Foxglove from a watch child on the
    scenario ``scenario_toml``, stopped with the others. ``lease_s``: the control plane's
    Zenoh lease of the world and every agent (``--lease``)."""
    wiring = loopback(n_agents, "tls" if hardened else "tcp", radio)
    if hardened and tls_dir is None:
        try:
            tls_dir = str(hardened_dir(n_agents))
        except certs.CertError as e:
            print(f"lmswarm swarm: {e}", file=sys.stderr)
            return 2
    if not quiet:
        print(
            f"lmswarm swarm: world at {wiring.world} (lmswarm watch --swarm {swarm} "
            f"--connect {wiring.world} {_watch_auth(key, key_file, hardened, tls_dir)})",
            flush=True,
        )
    kids = Children(keys.child_env(key))
    insecure = key is None

    def on_signal(signum, _frame) -> None:
        raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    failed: list[str] = []
    notice = ExitNotice(wiring.world, swarm, key, n_agents, tls_dir if hardened else None)
    try:
        if view is not None:
            auth = ["--insecure"] if insecure else []
            auth += ["--hardened", "--tls-dir", str(tls_dir)] if hardened else []
            _start_view(kids, wiring, swarm, (n_agents, view), scenario_toml, auth)
        kids.spawn(
            "world",
            world_cmd(
                wiring,
                swarm,
                passthrough,
                pace=pace,
                period=period,
                out=out,
                wait=wait_s,
                tick_timeout=tick_timeout,
                plot=plot,
                quiet=quiet,
                insecure=insecure,
                hardened=hardened,
                tls_dir=tls_dir if hardened else None,
                mcap=mcap,  # the world records the run live (agents/mcap_sink.py)
                lease=lease_s,
            ),
        )
        for i in range(n_agents):
            kids.spawn(
                f"agent {i}",
                agent_cmd(
                    wiring,
                    i,
                    swarm,
                    passthrough,
                    insecure=insecure,
                    hardened=hardened,
                    tls_dir=tls_dir if hardened else None,
                    lease=lease_s,
                ),
            )
        reported: set[str] = set()
        wrc = _supervise(kids, notice, reported, failed)
        if wrc != 0:
            return wrc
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
        print(
            f"\nlmswarm swarm: interrupted; the world writes what it has to {out}", file=sys.stderr
        )
        return 130
    finally:
        notice.close()
        kids.stop()
        for s, h in old.items():
            signal.signal(s, h)
