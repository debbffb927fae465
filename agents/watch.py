"""``lmswarm watch``: a read-only view of a running swarm in the terminal.

A peer-mode Zenoh session that only subscribes (it declares no publisher, queryable or
liveliness token, so the swarm does not know it is there): the world's clock
``lmswarm/<swarm>/tick``, the agents' instrumentation ``report/*``, their Psi packets
``psi/*`` and the liveliness tokens ``alive/**`` (with history, so tokens declared before the
watch started are seen). Zenoh callbacks only put ``(kind, key, bytes)`` on a queue; the main
thread folds them into a :class:`SwarmView` and renders. Connecting to the world is enough:
Zenoh's gossip then links the watch to every agent, since each agent listens. The swarm name
must match the run's (``lmswarm swarm`` prints the name it generated).

With the swarm key (``--key-file``, as for ``world`` and ``agent``) the watch shows only what
it authenticated: the run's nonce comes from the first tick whose tag verifies under the nonce
it names, and from then on ticks (newer than the last), reports and Psi packets are checked
as the members check them; anything else is counted (``rejected``), as are the messages that
came before the first authentic tick (``unverified``: no nonce to check them with yet).
With ``--insecure`` messages are decoded strictly but not authenticated: it shows what is on
the wire.

On a terminal the view is redrawn in place about four times a second. Otherwise one block is
printed per tick, when the tick is complete (every agent in its order reported it, or
``GRACE_S`` after the next tick arrived: a report can trail the world's next tick on the way
here), so each block holds that tick's reports. The watch ends with exit code 0 when
the world publishes its stop tick (or after the first block with ``once``), 1 after
``timeout`` seconds without any message, 130 on Ctrl-C or SIGTERM; the session is closed in
every case.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import sys
import time
from dataclasses import dataclass, field
from typing import TextIO

import zenoh

from agents import protocol as P
from agents.keys import CHILD
from lmswarm.wire.codec import Codec, PacketError

REFRESH_S = 0.25  # redraw period on a terminal
GRACE_S = 0.25  # how long a tick's late reports may trail the next tick
CLEAR = "\x1b[2J\x1b[H"  # ANSI: clear screen, cursor home


@dataclass(frozen=True, slots=True)
class Report:
    """One agent's report of one tick, as shown."""

    k: int
    pose: tuple[float, float, float]  # x, y, heading (rad)
    est: tuple[float, float]
    sd: float  # sqrt(trace cov)
    plan: tuple[int, ...]
    decision_ms: float
    links: dict[str, int]
    missed_plans: int
    rejected: int
    msg: P.Report | None = None  # the whole authenticated report (the live Foxglove view)


@dataclass
class AgentView:
    """What the watch knows about one agent.

    Reports and Psi counts are kept per tick until that tick has been shown (``fold``): the
    world's next tick can overtake an agent's report on the way to the watch, and a block for
    tick k shows exactly what was known about ticks up to k.
    """

    alive: bool | None = None  # None: no liveliness sample seen yet
    peers: int | None = None  # peers it saw in its last hello (before the run starts)
    xy: tuple[float, float] | None = None  # position from the world's last tick message
    last: Report | None = None  # latest folded report
    pending: dict[int, Report] = field(default_factory=dict)
    psi_base: tuple[int, int, int] = (0, 0, 0)  # folded Psi packets, bytes, undecodable
    psi_pending: dict[int, list[int]] = field(default_factory=dict)

    def add_psi(self, k: int, size: int, bad: bool) -> None:
        c = self.psi_pending.setdefault(k, [0, 0, 0])
        c[0] += 1
        c[1] += size
        c[2] += int(bad)

    def report_at(self, k: float) -> Report | None:
        """The latest report of a tick <= k."""
        best = self.last
        for t, r in self.pending.items():
            if t <= k and (best is None or t > best.k):
                best = r
        return best

    def psi_at(self, k: float) -> tuple[int, int, int]:
        n, b, bad = self.psi_base
        for t, c in self.psi_pending.items():
            if t <= k:
                n, b, bad = n + c[0], b + c[1], bad + c[2]
        return n, b, bad

    def fold(self, k: float) -> None:
        """Forget the per-tick detail of ticks <= k (keeping the totals)."""
        self.last = self.report_at(k)
        self.psi_base = self.psi_at(k)
        self.pending = {t: r for t, r in self.pending.items() if t > k}
        self.psi_pending = {t: c for t, c in self.psi_pending.items() if t > k}


class SwarmView:
    """The swarm as seen from the key space; ``feed`` takes one event from the queue."""

    def __init__(self, swarm: str, codec: Codec, key: bytes | None = None):
        self.swarm, self.codec, self.key = swarm, codec, key
        self.seal = P.Sealer(key)
        self.nonce: bytes | None = None  # the run's, from the first authentic tick (keyed)
        self.rejected = 0  # keyed: messages that failed to decode or authenticate
        self.unverified = 0  # keyed: messages before the first authentic tick
        self.agents: dict[int, AgentView] = {}
        self.world_alive: bool | None = None
        self.k: int | None = None  # latest tick (the stop tick at the end)
        self.ticks: dict[int, tuple[list[int], float]] = {}  # unshown tick -> order, arrival
        self.stopped = False
        self.t_stop: float | None = None
        self.bad_messages = 0  # tick or report payloads that did not parse
        self.t0 = time.monotonic()

    def agent(self, i: int) -> AgentView:
        return self.agents.setdefault(i, AgentView())

    def complete(self, k: int) -> bool:
        """Every agent in tick k's order has reported tick k."""
        order = self.ticks[k][0] if k in self.ticks else []
        return bool(order) and all(
            (r := self.agent(i).report_at(k)) is not None and r.k == k for i in order
        )

    def overtaken_at(self, k: int) -> float | None:
        """When a later tick (or the stop) arrived, or None."""
        later = [t for kk, (_, t) in self.ticks.items() if kk > k]
        if self.t_stop is not None:
            later.append(self.t_stop)
        return min(later) if later else None

    def due(self, now: float, grace: float) -> list[int]:
        """The oldest unshown ticks that are complete, or were overtaken ``grace`` s ago."""
        out = []
        for k in sorted(self.ticks):
            t = self.overtaken_at(k)
            if not (self.complete(k) or (t is not None and now - t >= grace)):
                break
            out.append(k)
        return out

    def shown(self, k: int) -> None:
        """Tick k was shown: drop it and fold the detail of ticks <= k."""
        self.ticks.pop(k, None)
        for a in self.agents.values():
            a.fold(k)

    def feed(self, kind: str, key: str, data: bytes | None, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        try:
            if kind == "tick":
                self._tick(key, data, now)
            elif kind == "report":
                self._report(key, data)
            elif kind == "psi":
                self._psi(key, data)
            elif kind in ("alive", "gone"):
                self._alive(key, kind == "alive")
        except _Unverified:
            self.unverified += 1
        except P.MessageError:
            if self.key is None:
                self.bad_messages += 1
            else:
                self.rejected += 1

    def _open(self, key: str, data: bytes, kinds: tuple[type[P.Message], ...]) -> P.Message:
        """The message, authenticated with the key (once the nonce is known), or as read."""
        if self.key is None:
            return self.seal.read(data, kinds)
        if self.nonce is None:
            raise _Unverified
        return self.seal.open(key, data, kinds)

    def _tick(self, key: str, data: bytes, now: float) -> None:
        if self.key is not None and self.nonce is None:  # the first authentic tick: the nonce
            named = self.seal.read(data, (P.Tick,)).nonce
            self.seal.open(key, data, (P.Tick,), nonce=named)
            self.nonce = self.seal.nonce = named
            self.codec = P.psi_codec(self.codec.L, self.key, self.swarm, named)
        t = self._open(key, data, (P.Tick,))
        newer = self.k is None or t.k > self.k
        if self.key is not None and (t.nonce != self.nonce or not newer):
            raise P.MessageError("another run's tick, or a replay")
        self.k = t.k
        if t.stop:
            self.stopped, self.t_stop = True, now
        else:
            self.ticks[t.k] = (list(t.order), now)
        for i, x, y in t.positions:
            self.agent(i).xy = (x, y)

    def _report(self, key: str, data: bytes) -> None:
        r = self._open(key, data, (P.Hello, P.Report, P.Back))
        if r.i != P.agent_id_from_key(key):
            raise P.MessageError("a report on another agent's key")
        a = self.agent(r.i)
        if isinstance(r, P.Back):
            return
        if isinstance(r, P.Hello):
            a.peers = r.peers
            return
        s, cov, c = r.state, r.cov, dict(r.counters)
        rep = Report(
            k=r.k,
            pose=(s[0], s[1], s[2]),
            est=(r.est[0], r.est[1]),
            sd=math.sqrt(max(cov[0] + cov[3], 0.0)),
            plan=r.plan,
            decision_ms=1000.0 * r.decision_s,
            links=dict(r.links),
            missed_plans=c.get("missed_plans", 0),
            rejected=c.get("rejected", 0),
            msg=r,
        )
        a.pending[rep.k] = rep

    def _psi(self, key: str, data: bytes) -> None:
        i = P.agent_id_from_key(key)
        if i is None:
            return
        if self.key is not None and self.nonce is None:
            raise _Unverified
        try:
            psi = self.codec.decode(data, verify=self.key is not None)
        except PacketError:
            psi = None
        bad = psi is None or psi.sender != i  # undecodable, or on another agent's key
        k = psi.tick if psi is not None else (self.k or 0)
        self.agent(i).add_psi(k, len(data), bad)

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


def render(v: SwarmView, k: int | None = None, now: float | None = None) -> str:
    """One block of text for tick ``k`` (default: everything known): header, one row per agent."""
    now = time.monotonic() if now is None else now
    upto = math.inf if k is None else k
    if k is not None:
        tick = f"tick {k}"
    elif v.k is None:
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
        r = a.report_at(upto)
        n, nbytes, bad = a.psi_at(upto)
        if r is not None:
            (x, y, phi), (ex, ey) = r.pose, r.est
            hdg, sd, dec, rk = math.degrees(phi) % 360.0, r.sd, r.decision_ms, str(r.k)
            plan = "".join(str(u) for u in r.plan[:8]) or "-"
            ln = r.links
            dll = f"{ln.get('delivered', 0)}/{ln.get('lost', 0)}/{ln.get('late', 0)}"
            miss, rej = str(r.missed_plans), str(r.rejected)
        else:
            x, y = a.xy or (None, None)
            ex = ey = hdg = sd = dec = None
            rk = plan = dll = miss = rej = "-"
        lines.append(
            f"{i:>5} {_yes(a.alive):>5} {rk:>4} {_f(x, '.1f', 8)} {_f(y, '.1f', 8)} "
            f"{_f(hdg, '.1f', 6)} {_f(ex, '.1f', 8)} {_f(ey, '.1f', 8)} {_f(sd, '.2f', 7)} "
            f"{plan:<8} {_f(dec, '.1f', 7)} {dll:>13} {miss:>4} {rej:>4} {n:>5} {nbytes:>7} "
            f"{bad:>4}"
        )
    if v.bad_messages:
        lines.append(f"unparsable tick/report messages: {v.bad_messages}")
    if v.rejected or v.unverified:
        lines.append(
            f"not shown: {v.rejected} tick/report messages rejected (malformed or not "
            f"authentic), {v.unverified} before the first authentic tick"
        )
    return "\n".join(lines)


class _Unverified(Exception):
    """A message that came before the run's nonce was known (keyed watch)."""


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
    key: bytes | None = None,
    live=None,
) -> int:
    """Watch ``swarm`` until its stop tick; returns the exit code (see the module doc).
    ``key`` None reads without authenticating (``--insecure``); ``live`` (agents/foxglove_live.py)
    gets every event too and serves what it authenticates over the Foxglove WebSocket."""
    out = sys.stdout if out is None else out
    tty = (out.isatty() and not once) if tty is None else tty
    view = SwarmView(swarm, codec, key)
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
            return _loop(view, sink.q, once, timeout, out, tty, live)
        except KeyboardInterrupt:
            if tty:
                out.write("\n")
            if not os.environ.get(CHILD):  # a launcher's child: the launcher says it
                print("lmswarm watch: interrupted", file=sys.stderr)
            return 130
        finally:
            for s in subs:
                with contextlib.suppress(Exception):
                    s.undeclare()
            with contextlib.suppress(Exception):
                out.flush()
            if live is not None:
                live.close()


def _loop(
    view: SwarmView,
    q: queue.SimpleQueue,
    once: bool,
    timeout: float | None,
    out: TextIO,
    tty: bool,
    live=None,
) -> int:
    print(f"lmswarm watch: watching swarm {view.swarm!r}", file=sys.stderr)
    last_msg = time.monotonic()
    next_draw = last_msg
    world_said = False
    while True:
        now = time.monotonic()
        wait = max(next_draw - now, 0.0) if tty else GRACE_S / 2
        if timeout is not None:
            wait = min(wait, max(last_msg + timeout - now, 0.0))
        got = False
        with contextlib.suppress(queue.Empty):
            ev = q.get(timeout=wait)
            while True:
                got = True
                view.feed(*ev)
                if live is not None:
                    live.feed(ev)
                ev = q.get_nowait()
        now = time.monotonic()
        if live is not None:
            live.publish(now)
        if got:
            last_msg = now
        if view.world_alive and not world_said:
            world_said = True
            print(f"lmswarm watch: the world of swarm {view.swarm!r} is alive", file=sys.stderr)
        if tty:
            for k in list(view.ticks):
                view.shown(k)
            done = view.t_stop is not None and now - view.t_stop >= GRACE_S  # last reports in
            if now >= next_draw or done:
                out.write(CLEAR + render(view, now=now) + "\n")
                out.flush()
                next_draw = now + REFRESH_S
            if done:
                return 0
        else:
            for k in view.due(now, GRACE_S):
                out.write(render(view, k, now) + "\n\n")
                out.flush()
                view.shown(k)
                if once:
                    return 0
            if view.stopped and not view.ticks:
                out.write(f"stop: the world ended the run after tick {view.k - 1}\n")
                out.flush()
                return 0
        if timeout is not None and now - last_msg >= timeout:
            print(f"lmswarm watch: no message for {timeout:g} s, giving up", file=sys.stderr)
            return 1
