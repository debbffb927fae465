"""The swarm on a real link between two Linux network namespaces: partitions and rate caps.

Two namespaces, side A (the world and agents 0 .. n/2 - 1) and side B (the other agents), are
joined by one veth pair (``shared``: both planes on it) or by two (``split``: the control plane
on one pair, the radio plane, Psi packets and their catch-up, on the other). What is done to a
link is done with the kernel alone: ``ip link set DEV down`` / ``up`` (a partition: the veth's
peer loses its carrier too) and a ``tbf`` qdisc (rate, queue) on side B's end of a pair
(kernel netem is not available on these machines). Everything the testbed makes is deleted
when it closes, whatever happened (a context manager); the processes it starts are its own
and are killed by their pids.

The world writes each tick's number as it starts to a file (``--tick-log``), so a fault is
applied at a given tick, not at a guessed time.

Run from the command line, it re-runs the rows of issue 20's table and prints one JSON line per
row (``--rows``), e.g. ``python benchmarks/netns_radio.py --rows down5 tbf20k``.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.commands import CLI
from agents.keys import write_key_file


class NetnsError(RuntimeError):
    """Namespaces cannot be made here (not root, no ``ip``/``tc``, or not permitted)."""


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {r.stderr.strip()}")


def namespaces_permitted() -> str | None:
    """None if network namespaces can be made here, else why not (one line)."""
    import shutil

    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN)"
    if not (shutil.which("ip") and shutil.which("tc")):
        return "the ip and tc tools are missing"
    name = f"lmsprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True, check=False)
    if r.returncode != 0:
        return f"ip netns add is not permitted here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True, check=False)
    return None


_SIDES = itertools.count()


def tag_of_this_process() -> str:
    """The prefix of this process's namespace and veth names (``lmr<pid>x``; each Sides adds
    a digit): unique among the processes running (a study driver and a test at once never
    share a name), and at most 15 characters with the veth suffix (Linux's IFNAMSIZ)."""
    return f"lmr{os.getpid()}x"


@dataclass
class Link:
    """One veth pair between the sides: ``dev`` is its name in both namespaces, ``a`` and
    ``b`` the addresses of side A's and side B's end."""

    dev: str
    a: str
    b: str


@dataclass
class Sides:
    """Two namespaces joined by one veth pair (``split`` False) or two (control and radio).

    ``links["control"]`` carries the control plane; ``links["radio"]`` the radio plane (the
    same Link when not split)."""

    split: bool = False
    net: int = field(default_factory=lambda: os.getpid() % 200 + 20)
    tag: str = field(default_factory=lambda: tag_of_this_process() + str(next(_SIDES) % 10))
    links: dict[str, Link] = field(default_factory=dict)
    made: list[str] = field(default_factory=list)

    @property
    def names(self) -> tuple[str, str]:
        return f"{self.tag}A", f"{self.tag}B"

    def __enter__(self) -> Sides:
        try:
            for ns in self.names:
                _ip("netns", "add", ns)
                self.made.append(ns)
                _ip("-n", ns, "link", "set", "lo", "up")
            planes = ("control", "radio") if self.split else ("control",)
            for j, plane in enumerate(planes):
                dev = f"eth{j}"
                va, vb = f"{self.tag}{j}a", f"{self.tag}{j}b"
                _ip("link", "add", va, "type", "veth", "peer", "name", vb)
                link = Link(dev, f"10.{self.net}.{j + 1}.1", f"10.{self.net}.{j + 1}.2")
                for v, ns, addr in ((va, self.names[0], link.a), (vb, self.names[1], link.b)):
                    _ip("link", "set", v, "netns", ns)
                    _ip("-n", ns, "link", "set", v, "name", dev)
                    _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
                    _ip("-n", ns, "link", "set", dev, "up")
                self.links[plane] = link
            self.links.setdefault("radio", self.links["control"])
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, check=False)
        self.made = []

    # -- what is done to a link --------------------------------------------------------------
    def set_link(self, plane: str, up: bool) -> None:
        """Take ``plane``'s veth pair down (both ends lose their carrier) or up again."""
        _ip("-n", self.names[0], "link", "set", self.links[plane].dev, "up" if up else "down")

    def tbf(
        self, plane: str, rate: str, latency: str = "50ms", both: bool = False, burst: str = "4kb"
    ) -> None:
        """A tbf rate cap with a queue of ``latency`` on side B's end of ``plane``'s pair (what
        side B sends), and with ``both`` on side A's too (what side A sends to B)."""
        dev = self.links[plane].dev
        for ns in self.names if both else self.names[1:]:
            r = subprocess.run(
                ["ip", "netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev, "root"]
                + ["tbf", "rate", rate, "burst", burst, "latency", latency],
                capture_output=True,
                text=True,
                check=False,
            )
            if r.returncode != 0:
                raise NetnsError(f"tc tbf: {r.stderr.strip()}")

    def counters(self, plane: str) -> dict[str, int]:
        """Bytes and packets side B sent and received on ``plane``'s veth (the kernel's)."""
        dev = self.links[plane].dev
        out = {}
        for name in ("tx_bytes", "tx_packets", "rx_bytes", "rx_packets"):
            r = subprocess.run(
                ["ip", "netns", "exec", self.names[1], "cat"]
                + [f"/sys/class/net/{dev}/statistics/{name}"],
                capture_output=True,
                text=True,
                check=True,
            )
            out[name] = int(r.stdout)
        return out

    # -- the swarm's wiring ------------------------------------------------------------------
    def side(self, i: int, n: int) -> int:
        """0 for the agents on the world's side (the first half), 1 for the others."""
        return 0 if i < n // 2 else 1

    def addr(self, plane: str, i: int, n: int) -> str:
        link = self.links[plane]
        return (link.a, link.b)[self.side(i, n)]

    def commands(
        self,
        n: int,
        swarm: str,
        args: list[str],
        key_file: Path,
        out: Path,
        tick_log: Path,
        radio: str = "tcp",
        world_opts: tuple[str, ...] = (),
    ) -> list[list[str]]:
        """The world's command and each agent's, wrapped in ``ip netns exec``. ``radio``:
        ``none`` (one plane on the control endpoints, as before), ``tcp``, ``udp`` (unicast)
        or ``multicast`` (one group on side A's and side B's radio veth)."""
        world_ep = f"tcp/{self.links['control'].a}:7447"
        ctl = [f"tcp/{self.addr('control', i, n)}:{7450 + i}" for i in range(n)]
        rad_scheme = "udp" if radio in ("udp", "multicast") else "tcp"
        rad = [f"{rad_scheme}/{self.addr('radio', i, n)}:{7470 + i}" for i in range(n)]
        kf = ["--key-file", str(key_file)]
        world = [*CLI, "world", *args, "--swarm", swarm, "--listen", world_ep, *kf]
        world += ["--out", str(out), "--tick-log", str(tick_log), *world_opts]
        cmds = [self.wrap(0, world)]
        for i in range(n):
            c = [*CLI, "agent", "--id", str(i), *args, "--swarm", swarm, *kf]
            c += ["--listen", ctl[i], "--connect", world_ep]
            c += [a for e in ctl[:i] for a in ("--connect", e)]
            if radio == "multicast":
                dev = self.links["radio"].dev
                c += ["--radio-listen", f"udp/224.0.0.224:7490#iface={dev}"]
            elif radio != "none":
                c += ["--radio-listen", rad[i]]
                c += [a for e in rad[:i] for a in ("--radio-connect", e)]
            cmds.append(self.wrap(self.side(i, n), c))
        return cmds

    def wrap(self, side: int, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.names[side], *argv]


def read_tick(path: Path) -> int:
    """The last tick the world started (-1 before the first)."""
    try:
        lines = path.read_text().split()
    except OSError:
        return -1
    return int(lines[-1]) if lines else -1


@dataclass
class Fault:
    """What to do at tick ``at``: ``down`` the ``plane``'s link for ``seconds``."""

    at: int
    seconds: float
    plane: str = "control"


def run_swarm(
    sides: Sides,
    n: int,
    args: list[str],
    radio: str = "tcp",
    faults: tuple[Fault, ...] = (),
    timeout: float = 240.0,
    world_opts: tuple[str, ...] = (),
    keep: Path | None = None,
    logs: Path | None = None,
) -> dict:
    """Run the world and ``n`` agents across ``sides``, applying ``faults``; returns the
    world's summary.json with ``exit``, ``stderr`` (the world's), ``fault_log`` (when each
    fault went and came back: tick and time) and ``link`` (side B's kernel counters on each
    plane's veth over the run). ``logs``: a folder for each agent's stderr (else dropped)."""
    with tempfile.TemporaryDirectory(prefix="netns_radio_") as tmp:
        tmp_p = Path(tmp)
        kf, out, tick_log = tmp_p / "swarm.key", tmp_p / "out", tmp_p / "ticks"
        write_key_file(kf)
        cmds = sides.commands(n, "radio", args, kf, out, tick_log, radio, world_opts)
        before = {p: sides.counters(p) for p in ("control", "radio")}
        procs: list[subprocess.Popen] = []
        err: list[str] = []
        log: list[dict] = []
        try:
            procs.append(
                subprocess.Popen(cmds[0], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            )
            reader = threading.Thread(target=lambda: err.append(procs[0].stderr.read()))
            reader.start()
            for i, c in enumerate(cmds[1:]):
                with contextlib.ExitStack() as files:
                    log_f = (
                        files.enter_context((logs / f"agent{i}.log").open("w"))
                        if logs is not None
                        else subprocess.DEVNULL
                    )
                    procs.append(subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=log_f))
            end = time.monotonic() + timeout
            pending = sorted(faults, key=lambda f: f.at)
            while procs[0].poll() is None:
                if time.monotonic() > end:
                    raise TimeoutError(f"the world did not end within {timeout:g} s")
                if pending and read_tick(tick_log) >= pending[0].at:
                    f = pending.pop(0)
                    sides.set_link(f.plane, False)
                    t_down = time.monotonic()
                    log.append({"plane": f.plane, "down_tick": read_tick(tick_log)})
                    while time.monotonic() - t_down < f.seconds and procs[0].poll() is None:
                        time.sleep(0.02)
                    sides.set_link(f.plane, True)
                    log[-1] |= {"up_tick": read_tick(tick_log), "down_s": f.seconds}
                time.sleep(0.02)
            stdout = procs[0].stdout.read()
            reader.join(timeout=5)
            procs[0].stdout.close()
            procs[0].stderr.close()
            for p in procs[1:]:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=20)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
            with contextlib.suppress(NetnsError):
                for f in faults:
                    sides.set_link(f.plane, True)
        after = {p: sides.counters(p) for p in ("control", "radio")}
        summary = out / "summary.json"
        s = json.loads(summary.read_text()) if summary.exists() else {}
        if (out / "result.npz").exists():  # when the world published each tick
            with np.load(out / "result.npz") as z:
                s["tick_t"] = [float(t) for t in z["tick_t"]] if "tick_t" in z else []
            if keep is not None:
                shutil.copy(out / "result.npz", keep)
    planes = ("control", "radio") if sides.split else ("control",)
    s |= {
        "exit": procs[0].returncode,
        "stdout": stdout,
        "stderr": "".join(err),
        "fault_log": log,
        "link": {p: {k: after[p][k] - before[p][k] for k in after[p]} for p in planes},
    }
    return s


ROWS = {
    # issue 20's table: what was done to the link(s) between the namespaces
    "clean": dict(split=False),
    "down5": dict(split=False, faults=(Fault(25, 5.0),)),
    "down3": dict(split=False, faults=(Fault(42, 3.0),)),
    "down10": dict(split=False, faults=(Fault(34, 10.0),)),
    # both planes on one 20 kbit/s link: a 5 s control lease (a 1 s lease expired when tbf's
    # queue dropped keep-alives in a burst: agents 2 and 3 were lost before the start)
    "tbf20k": dict(split=False, tbf=("20kbit", "50ms"), lease=5.0),
    "tbf20k-500ms": dict(split=False, tbf=("20kbit", "500ms"), lease=5.0),
    "tbf200k": dict(split=False, tbf=("200kbit", "50ms")),
    # the radio plane on its own link
    "radio-down5": dict(split=True, faults=(Fault(25, 5.0, "radio"),)),
    "radio-tbf20k": dict(split=True, tbf=("20kbit", "50ms")),
    "radio-udp-tbf20k": dict(split=True, tbf=("20kbit", "50ms"), radio="udp"),
    "radio-tcp": dict(split=True, radio="tcp"),
    "radio-udp": dict(split=True, radio="udp"),
    "radio-mcast": dict(split=True, radio="multicast"),
}


def row(name: str, n: int = 4, steps: int = 100, seed: int = 0) -> dict:
    spec = ROWS[name]
    args = ["--agents", str(n), "--steps", str(steps), "--seed", str(seed)]
    if "lease" in spec:  # the world's and the agents' control plane lease
        args += ["--lease", str(spec["lease"])]
    load = [round(os.getloadavg()[0], 2)]
    with Sides(split=spec["split"]) as sides:
        if "tbf" in spec:
            sides.tbf("radio", *spec["tbf"])
        radio = spec.get("radio", "tcp" if spec["split"] else "none")
        s = run_swarm(sides, n, args, radio, spec.get("faults", ()))
    load.append(round(os.getloadavg()[0], 2))
    keep = ("status", "reason", "exit", "rmse", "finished_agents", "lost_agents")
    keep += ("rejoined_agents", "absent_agents", "wall_s", "planes", "fault_log", "link")
    keep += ("unfinished_agents", "cloud_wait", "missed_plans")
    out = {"row": name, **{k: s.get(k) for k in keep}, "printed": s["stdout"]}
    finished = s.get("finished_agents", list(range(n)) if s.get("status") == "completed" else [])
    out["finished"] = finished  # the summary names them only when some did not finish
    return out | {"tick_ms": tick_ms(s), "load_1min": load}


def tick_ms(s: dict) -> dict:
    """Median tick time (ms): over the whole run, and for runs with an absence, over the
    ticks during it (the healthy side's pace) and outside it."""
    t = np.asarray(s.get("tick_t") or [], dtype=float)
    d = np.diff(t) * 1e3
    out = {"all": round(float(np.nanmedian(d)), 1) if d.size else None}
    spans = [e for v in (s.get("absent_agents") or {}).values() for e in v]
    if spans and d.size:
        lo = min(e["from_tick"] for e in spans)
        hi = max(len(d) if e["to_tick"] is None else e["to_tick"] for e in spans)
        inside = d[lo : max(hi - 1, lo + 1)]
        outside = np.concatenate([d[: max(lo - 1, 0)], d[hi + 1 :]])
        out["during_absence"] = round(float(np.nanmedian(inside)), 1) if inside.size else None
        out["outside"] = round(float(np.nanmedian(outside)), 1) if outside.size else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    why = namespaces_permitted()
    if why:
        sys.exit(f"netns_radio: {why}")
    for name in a.rows:
        print(json.dumps(row(name, steps=a.steps, seed=a.seed)), flush=True)


if __name__ == "__main__":
    main()
