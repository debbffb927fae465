"""``lmswarm watch``: a read-only view of a running swarm in the terminal.

A peer-mode Zenoh session that only subscribes (it declares no publisher, queryable or
liveliness token, so the swarm does not know it is there): the world's clock
``lmswarm/<swarm>/tick``, the agents' instrumentation ``report/*``, their Psi packets
``psi/*`` and the liveliness tokens ``alive/**`` (with history, so tokens declared before the
watch started are seen). Zenoh callbacks only put ``(kind, key, bytes)`` on a queue; the main
thread folds them into a :class:`SwarmView` and renders.

On a terminal the view is redrawn in place about four times a second. Otherwise one block is
printed per tick, when the tick is complete (every agent in its order reported it, or the next
tick arrived), so each block holds that tick's reports. The watch ends with exit code 0 when
the world publishes its stop tick (or after the first block with ``once``), 1 after
``timeout`` seconds without any message, 130 on Ctrl-C or SIGTERM; the session is closed in
every case.
"""

from __future__ import annotations

import contextlib
import math
import queue
import sys
import time
from dataclasses import dataclass, field
from typing import TextIO

import zenoh

from agents import protocol as P
from lmswarm.codec import Codec, PacketError

REFRESH_S = 0.25  # redraw period on a terminal
CLEAR = "\x1b[2J\x1b[H"  # ANSI: clear screen, cursor home


@dataclass
class AgentView:
    """What the watch knows about one agent."""

    alive: bool | None = None  # None: no liveliness sample seen yet
    peers: int | None = None  # peers it saw in its last hello (before the run starts)
    k: int | None = None  # tick of its last report
    pose: tuple[float, float, float] | None = None  # x, y, heading (rad) from its report
    xy: tuple[float, float] | None = None  # position from the world's last tick
    est: tuple[float, float] | None = None
    sd: float | None = None  # sqrt(trace cov)
    plan: tuple[int, ...] = ()
    decision_ms: float | None = None
    links: dict[str, int] = field(default_factory=dict)
    missed_plans: int = 0
    rejected: int = 0
    psi: int = 0  # Psi packets seen on its key
    psi_bytes: int = 0
    psi_bad: int = 0  # ...of which undecodable


class SwarmView:
    """The swarm as seen from the key space; ``feed`` takes one event from the queue."""

    def __init__(self, swarm: str, codec: Codec):
        self.swarm, self.codec = swarm, codec
        self.agents: dict[int, AgentView] = {}
        self.world_alive: bool | None = None
        self.k: int | None = None  # current tick
        self.order: list[int] = []
        self.stopped = False
        self.ticks_seen = 0
        self.bad_messages = 0  # tick or report payloads that did not parse
        self.t0 = time.monotonic()

    def agent(self, i: int) -> AgentView:
        return self.agents.setdefault(i, AgentView())

    def complete(self) -> bool:
        """Every agent in the current tick's order has reported that tick."""
        if self.k is None or not self.order:
            return False
        return all(self.agent(i).k == self.k for i in self.order)

    def feed(self, kind: str, key: str, data: bytes | None) -> None:
        try:
            if kind == "tick":
                self._tick(data)
            elif kind == "report":
                self._report(data)
            elif kind == "psi":
                self._psi(key, data)
            elif kind in ("alive", "gone"):
                self._alive(key, kind == "alive")
        except (ValueError, TypeError, KeyError, IndexError):
            self.bad_messages += 1

    def _tick(self, data: bytes) -> None:
        k, order, positions, stop = P.parse_tick(data)
        self.ticks_seen += 1
        self.k, self.stopped = k, stop
        if not stop:
            self.order = order
        for i, p in positions.items():
            self.agent(i).xy = (float(p[0]), float(p[1]))

    def _report(self, data: bytes) -> None:
        r = P.unpack(data)
        a = self.agent(int(r["i"]))
        if "hello" in r:
            a.peers = int(r["hello"])
            return
        a.k = int(r["k"])
        s = r["state"]
        a.pose = (float(s[0]), float(s[1]), float(s[2]))
        a.xy = (float(s[0]), float(s[1]))
        a.est = (float(r["est"][0]), float(r["est"][1]))
        cov = r["cov"]
        a.sd = math.sqrt(max(float(cov[0]) + float(cov[3]), 0.0))
        a.plan = tuple(int(u) for u in r["plan"])
        a.decision_ms = 1000.0 * float(r["decision_s"])
        c = r["counters"]
        a.links = {str(n): int(v) for n, v in c.get("links", {}).items()}
        a.missed_plans = int(c.get("missed_plans", 0))
        a.rejected = int(c.get("rejected", 0))

    def _psi(self, key: str, data: bytes) -> None:
        i = P.agent_id_from_key(key)
        if i is None:
            return
        a = self.agent(i)
        a.psi += 1
        a.psi_bytes += len(data)
        try:
            psi = self.codec.decode(data)
        except PacketError:
            a.psi_bad += 1
            return
        if psi.sender != i:  # decodable but published on another agent's key
            a.psi_bad += 1

    def _alive(self, key: str, alive: bool) -> None:
        tail = key.rsplit("/", 1)[-1]
        if tail == "world":
            self.world_alive = alive
            return
        i = P.agent_id_from_key(key)
        if i is not None:
            self.agent(i).alive = alive


def _f(v: float | None, fmt: str, width: int) -> str:
    return f"{'-':>{width}}" if v is None else f"{v:{width}{fmt}}"


def _yes(v: bool | None) -> str:
    return "?" if v is None else ("yes" if v else "NO")


HEADER = (
    f"{'agent':>5} {'alive':>5} {'rep':>4} {'x':>8} {'y':>8} {'hdg':>6} "
    f"{'est x':>8} {'est y':>8} {'sd':>7} {'plan':<8} {'dec ms':>7} "
    f"{'dlv/lost/late':>13} {'miss':>4} {'rej':>4} {'psi':>5} {'bytes':>7} {'bad':>4}"
)


def render(v: SwarmView, now: float | None = None) -> str:
    """One block of text: a header line and one row per agent."""
    now = time.monotonic() if now is None else now
    if v.k is None:
        tick = "waiting for the first tick"
    elif v.stopped:
        tick = f"stopped after tick {v.k - 1}"
    else:
        tick = f"tick {v.k}"
    lines = [
        f"lmswarm watch  swarm {v.swarm}  {tick}  world alive {_yes(v.world_alive)}  "
        f"agents {len(v.agents)}  {now - v.t0:.1f} s",
        HEADER,
    ]
    for i in sorted(v.agents):
        a = v.agents[i]
        x, y = a.pose[:2] if a.pose else (a.xy or (None, None))
        hdg = math.degrees(a.pose[2]) % 360.0 if a.pose else None
        ex, ey = a.est or (None, None)
        plan = "".join(str(u) for u in a.plan[:8]) or "-"
        links = a.links
        dll = (
            f"{links.get('delivered', 0)}/{links.get('lost', 0)}/{links.get('late', 0)}"
            if links
            else "-"
        )
        alive = _yes(a.alive)
        lines.append(
            f"{i:>5} {alive:>5} {a.k if a.k is not None else '-':>4} {_f(x, '.1f', 8)} "
            f"{_f(y, '.1f', 8)} {_f(hdg, '.1f', 6)} {_f(ex, '.1f', 8)} {_f(ey, '.1f', 8)} "
            f"{_f(a.sd, '.2f', 7)} {plan:<8} {_f(a.decision_ms, '.1f', 7)} {dll:>13} "
            f"{a.missed_plans:>4} {a.rejected:>4} {a.psi:>5} {a.psi_bytes:>7} {a.psi_bad:>4}"
        )
    if v.bad_messages:
        lines.append(f"unparsable tick/report messages: {v.bad_messages}")
    return "\n".join(lines)


class _Sink:
    """Zenoh callbacks: copy the payload, put it on the queue, return at once."""

    def __init__(self) -> None:
        self.q: queue.SimpleQueue = queue.SimpleQueue()

    def tick(self, sample: zenoh.Sample) -> None:
        self.q.put(("tick", str(sample.key_expr), sample.payload.to_bytes()))

    def report(self, sample: zenoh.Sample) -> None:
        self.q.put(("report", str(sample.key_expr), sample.payload.to_bytes()))

    def psi(self, sample: zenoh.Sample) -> None:
        self.q.put(("psi", str(sample.key_expr), sample.payload.to_bytes()))

    def alive(self, sample: zenoh.Sample) -> None:
        gone = sample.kind == zenoh.SampleKind.DELETE
        self.q.put(("gone" if gone else "alive", str(sample.key_expr), None))


def watch(
    conf: zenoh.Config,
    swarm: str,
    codec: Codec,
    once: bool = False,
    timeout: float | None = None,
    out: TextIO | None = None,
    tty: bool | None = None,
) -> int:
    """Watch ``swarm`` until its stop tick; returns the exit code (see the module doc)."""
    out = sys.stdout if out is None else out
    tty = (out.isatty() and not once) if tty is None else tty
    view = SwarmView(swarm, codec)
    sink = _Sink()
    with zenoh.open(conf) as session:
        subs = [
            session.declare_subscriber(P.key(swarm, "tick"), sink.tick),
            session.declare_subscriber(P.key(swarm, "report", "*"), sink.report),
            session.declare_subscriber(P.key(swarm, "psi", "*"), sink.psi),
            session.liveliness().declare_subscriber(
                P.key(swarm, "alive", "**"), sink.alive, history=True
            ),
        ]
        try:
            return _loop(view, sink.q, once, timeout, out, tty)
        except KeyboardInterrupt:
            if tty:
                out.write("\n")
            print("lmswarm watch: interrupted", file=sys.stderr)
            return 130
        finally:
            for s in subs:
                with contextlib.suppress(Exception):
                    s.undeclare()
            with contextlib.suppress(Exception):
                out.flush()


def _loop(
    view: SwarmView,
    q: queue.SimpleQueue,
    once: bool,
    timeout: float | None,
    out: TextIO,
    tty: bool,
) -> int:
    print(f"lmswarm watch: watching swarm {view.swarm!r}", file=sys.stderr)
    last_msg = time.monotonic()
    next_draw = last_msg
    printed: int | None = None  # last tick printed as a block (not on a terminal)
    world_said = False

    def block() -> None:
        nonlocal printed
        out.write(render(view) + "\n\n")
        out.flush()
        printed = view.k

    while True:
        now = time.monotonic()
        wait = next_draw - now if tty else REFRESH_S
        if timeout is not None:
            wait = min(wait, last_msg + timeout - now)
        events = []
        with contextlib.suppress(queue.Empty):
            events.append(q.get(timeout=max(wait, 0.0)))
            while True:
                events.append(q.get_nowait())
        now = time.monotonic()
        if events:
            last_msg = now
        for kind, key, data in events:
            if kind == "tick" and not tty and view.k is not None and printed != view.k:
                block()  # the next tick (or the stop) ends the current one
                if once:
                    return 0
            view.feed(kind, key, data)
            if view.stopped:
                break
            if not tty and printed != view.k and view.complete():
                block()
                if once:
                    return 0
        if view.world_alive and not world_said:
            world_said = True
            print(f"lmswarm watch: the world of swarm {view.swarm!r} is alive", file=sys.stderr)
        if view.stopped:
            if tty:
                out.write(CLEAR + render(view) + "\n")
            else:
                out.write(f"stop: the world ended the run after tick {view.k - 1}\n")
            out.flush()
            return 0
        if tty and now >= next_draw:
            out.write(CLEAR + render(view) + "\n")
            out.flush()
            next_draw = now + REFRESH_S
        if timeout is not None and now - last_msg >= timeout:
            print(f"lmswarm watch: no message for {timeout:g} s, giving up", file=sys.stderr)
            return 1
