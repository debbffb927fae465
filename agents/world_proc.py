"""The world process: ground truth, the seeker service, the clock, and the run's record.

It answers each agent's Join with the run's nonce and serves its measurements through a
queryable (drawn from the world's stream for that agent and tick, so arrival order does not
matter), waits until every agent is alive and sees all its peers, then publishes ticks:
``barrier`` pacing starts tick k+1 when every live agent has reported tick k (or at the
barrier timeout, derived from the observed tick time unless given), ``realtime`` every
``period`` seconds (late ticks are counted). An agent whose liveliness token disappears is
dropped from the coordination order from the next tick on; one that comes back is put back
when it says so in an authenticated Back (its returning token is only a hint: tokens cannot be
authenticated), and both are recorded with their tick and time; an agent that misses the barrier
timeout is not waited for again until it reports. After the last tick the world takes the
final clouds, in acknowledged pieces (``Cloud`` queries on ``seeker/<i>``, answered ``Got``),
while they keep coming. Whatever happens the run ends with a :class:`RunResult` carrying its
status and reason (the caller writes it); a run that completed without some agents' final
Reports or clouds names them in its reason.
"""

from __future__ import annotations

import contextlib
import queue
import secrets
import sys
import time
from collections.abc import Callable

import numpy as np
import zenoh

from agents import linger, stop
from agents import protocol as P
from lmswarm.config import Scenario
from lmswarm.model.world import World
from lmswarm.sim.record import Recorder, RunResult

DROP = zenoh.CongestionControl.DROP  # the world's ticks never wait on a link
FIRST_TICK_TIMEOUT_S = 30.0  # the barrier timeout before any tick was timed
TIMEOUT_FLOOR_S = 2.0  # the derived barrier timeout is never shorter
TIMEOUT_FACTOR = 10.0  # ... and is this many median tick durations
LEASE_FACTOR = 2.0  # ... and never shorter than this many control-plane leases (--lease)
REPUBLISH_S = 0.5  # with no agent present, the tick is published again this often


def barrier_timeout(durations: list[float], fixed: float | None, lease_s: float = 1.0) -> float:
    """Seconds the barrier waits for the reports of a tick: ``fixed`` if given, else
    max(floor, TIMEOUT_FACTOR x the median of the last 20 tick durations), the floor
    max(TIMEOUT_FLOOR_S, LEASE_FACTOR x the control plane's lease): a link on which a peer may
    be silent for a lease without being gone may hold a report back as long (30 s, or the
    floor if longer, before any tick was timed)."""
    if fixed is not None:
        return fixed
    floor = max(TIMEOUT_FLOOR_S, LEASE_FACTOR * lease_s)
    if not durations:
        return max(FIRST_TICK_TIMEOUT_S, floor)
    return max(floor, TIMEOUT_FACTOR * float(np.median(durations[-20:])))


class WorldProcess:
    def __init__(
        self,
        session: zenoh.Session,
        sc: Scenario,
        seed: int,
        n_agents: int,
        swarm: str,
        key: bytes | None = None,
        run: int = 0,
        wire=None,
    ):
        self.s, self.sc, self.seed, self.n, self.swarm = session, sc, seed, n_agents, swarm
        self.wire = wire  # agents.wire.WireCounter of the world's control plane, or None
        self.world = World(sc, seed, run)
        self.nonce = secrets.token_bytes(P.NONCE_LEN) if key is not None else b""
        self.seal = P.Sealer(key, self.nonce)
        self.events: queue.Queue = queue.Queue()
        self.served = 0
        self.final_reports: set[int] = set()  # agents whose final Report is in (Zenoh threads read)
        self.drops = P.Drops()  # malformed or forged messages by key, counted on Zenoh threads
        self.q = session.declare_queryable(P.key(swarm, "seeker", "*"), self._on_query)
        self.subs = [
            session.declare_subscriber(P.key(swarm, "report", "*"), self._on_report),
            # lmswarm swarm's launcher: an agent's process exited (agents.launcher.ExitNotice)
            session.declare_subscriber(P.key(swarm, "exit"), self._on_exit),
            session.liveliness().declare_subscriber(
                P.key(swarm, "alive", "agent", "*"), self._on_alive, history=True
            ),
        ]
        # the clock: never waits on a congested or unreachable agent's link (an agent that
        # misses a tick is waited for until the barrier timeout, then the present ones go on)
        self.tick_pub = session.declare_publisher(
            P.key(swarm, "tick"),
            congestion_control=DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            express=True,
        )
        self.token = session.liveliness().declare_token(P.key(swarm, "alive", "world"))

    # -- callbacks (Zenoh threads): never raise, never block ----------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        try:
            self._answer(query)
        except Exception:  # a query that cannot be answered is dropped, never a crash
            self.drops.add("seeker")

    def _answer(self, query: zenoh.Query) -> None:
        ke = str(query.key_expr)
        i = P.agent_id_from_key(ke, self.n)
        data = query.payload.to_bytes() if query.payload is not None else b""
        if i is None:
            self.drops.add("seeker")
            return
        try:
            m = self.seal.open(ke, data, (P.Measure, P.Cloud))
        except P.MessageError:
            try:  # a Join is sealed without a nonce: the agent does not know it yet
                m = self.seal.open(ke, data, (P.Join,), nonce=b"")
            except P.MessageError:
                self.drops.add("seeker")
                return
        if isinstance(m, P.Join):
            welcome = self.seal.seal(ke, P.Welcome(m.challenge, self.nonce), nonce=b"")
            query.reply(ke, welcome)
            return
        if isinstance(m, P.Cloud):  # a piece of agent i's final belief: acknowledged
            if m.i != i:
                self.drops.add("seeker")
                return
            self.events.put(("cloud", ke, m))
            query.reply(ke, self.seal.seal(ke, P.Got(i, m.piece, i in self.final_reports)))
            return
        if m.k > self.sc.scenario.n_steps:
            self.drops.add("seeker")
            return
        z = self.world.measure(i, m.k, np.array(m.pose, dtype=float))
        self.served += 1
        reading = P.Reading(m.k, bool(z.detected), float(z.rss), float(z.bear))
        # replies keep Zenoh's blocking congestion control (with DROP, replies were lost on an
        # idle loopback link in our tests): bounded by wait_before_close (agents.zconf)
        query.reply(ke, self.seal.seal(ke, reading))

    def _on_report(self, sample: zenoh.Sample) -> None:
        ke, data = str(sample.key_expr), sample.payload.to_bytes()
        self.events.put(("report", ke, data))
        i = P.agent_id_from_key(ke, self.n)
        if i is not None and i not in self.final_reports:  # for the Got of its Cloud pieces
            with contextlib.suppress(P.MessageError):  # the main loop counts a bad one
                m = self.seal.open(ke, data, (P.Report,))
                if m.i == i and m.k == self.sc.scenario.n_steps:
                    self.final_reports.add(i)

    def _on_exit(self, sample: zenoh.Sample) -> None:
        self.events.put(("exit", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        i = P.agent_id_from_key(str(sample.key_expr), self.n)
        if i is None:
            self.drops.add("alive")
            return
        gone = sample.kind == zenoh.SampleKind.DELETE
        self.events.put(("gone" if gone else "alive", str(sample.key_expr), i))

    # -- the run -------------------------------------------------------------------------
    def run(
        self,
        pace: str = "barrier",
        period: float = 1.0,
        wait_s: float = 30.0,
        tick_timeout: float | None = None,
        progress: Callable[[int, int], None] | None = None,
        sink=None,
        lease_s: float = 1.0,
    ) -> RunResult:
        """Run the mission; returns its result whatever happens (``status``, ``reason``).
        ``sink.tick(run)`` is called at the end of every tick (agents/mcap_sink.py)."""
        run = _Run(self, pace, period, tick_timeout, absent_s=wait_s, lease_s=lease_s)
        run.sink = sink
        try:
            run.wait_for_agents(wait_s)
            run.ticks(progress)
            run._wait_clouds()
        except _Abort as e:
            run.status, run.reason = "aborted", str(e)
        except KeyboardInterrupt:
            run.status, run.reason = "interrupted", f"interrupted at tick {run.k}"
        finally:
            with contextlib.suppress(Exception):  # agents leave on the stop tick
                self._publish(P.Tick(self.sc.scenario.n_steps + 1, (), run.pos(), True, self.nonce))
        return run.result()

    def _publish(self, m: P.Tick) -> None:
        self.tick_pub.put(self.seal.seal(P.key(self.swarm, "tick"), m))

    def close(self) -> None:
        for d in (self.token, self.q, *self.subs):
            with contextlib.suppress(Exception):
                d.undeclare()


class SessionError(Exception):
    """The world's Zenoh session could not be opened (its message is one line for the CLI)."""


def run_world(
    conf: zenoh.Config,
    sc: Scenario,
    seed: int,
    n: int,
    swarm: str,
    key: bytes | None,
    *,
    wire=None,
    pace: str = "barrier",
    period: float = 1.0,
    wait_s: float = 30.0,
    tick_timeout: float | None = None,
    lease_s: float = 1.0,
    progress: Callable[[int, int], None] | None = None,
    sink_of: Callable[[WorldProcess], object] | None = None,
) -> tuple[RunResult, object]:
    """Open the world's session on ``conf``, run the mission and close everything; returns
    its result and the sink ``sink_of(world)`` made (a live recording, or None). Raises
    :class:`SessionError` when the session cannot be opened."""
    sink = None
    linger.for_this_process()  # no TCP link's close may block Zenoh's RX threads
    try:
        with zenoh.open(conf) as session:
            w = WorldProcess(session, sc, seed, n, swarm, key, wire=wire)
            sink = sink_of(w) if sink_of is not None else None
            try:
                res = w.run(
                    pace,
                    period,
                    wait_s,
                    tick_timeout,
                    progress=progress,
                    sink=sink,
                    lease_s=lease_s,
                )
            finally:
                w.close()
    except zenoh.ZError as e:
        raise SessionError(str(e).split(" at /")[0].strip()) from None
    return res, sink


class _Abort(Exception):
    """The run cannot go on (no agents); its results are still written."""


class _Run:
    """The bookkeeping of one run of the world's main loop."""

    def __init__(
        self,
        w: WorldProcess,
        pace: str,
        period: float,
        tick_timeout: float | None,
        absent_s: float = 30.0,
        lease_s: float = 1.0,
    ):
        sc, n = w.sc, w.n
        self.w, self.pace, self.period, self.fixed_timeout = w, pace, period, tick_timeout
        self.absent_s = absent_s  # how long the world waits with no agent present
        self.lease_s = lease_s  # the control plane's Zenoh lease (the barrier's floor)
        self.K = sc.scenario.n_steps
        self.rec = Recorder.of(sc, n, timeline=True)
        self.t0 = time.perf_counter()
        self.alive: set[int] = set()
        self.ready: set[int] = set()
        self.heard: set[int] = set()  # agents with an authentic message
        self.silent: set[int] = set()  # missed a barrier timeout, not waited for until heard
        self.lost: dict[int, dict] = {}
        self.rejoined: dict[int, list[dict]] = {}
        # agents whose process exited, as lmswarm swarm's launcher says (authenticated): never
        # waited for again; {i: {"tick", "after_s", "code"}}
        self.exited: dict[int, dict] = {}
        # the last tick's wait for absent agents: {"for", "waited_s", "ended"} when it waited
        self.last_wait: dict = {}
        # when each agent was out of the run (lost, or silent past a barrier timeout) and back:
        # [{"why", "from_tick", "from_s", "to_tick", "to_s"}], to_* None while still out
        self.absent: dict[int, list[dict]] = {}
        self.silent_ticks = [0] * n
        self.links: dict[int, dict[str, int]] = {}
        self.late_ticks = 0
        self.hints = 0  # liveliness tokens of lost agents (not enough to bring one back)
        self.durations: list[float] = []
        self.chain_said = False
        self.k = -1
        self.order: set[int] = set()
        self.reported: set[int] = set()
        self.status, self.reason = "completed", ""
        self.sink = None  # a live recording of every tick (agents/mcap_sink.py), or None
        # the final beliefs, in Cloud pieces after the final Reports: {i: {piece: Cloud}},
        # the agents whose cloud is whole, pieces received (duplicates included), and the
        # wait for them at the end: {"waited_s", "missing"}
        self.clouds: dict[int, dict[int, P.Cloud]] = {}
        self.beliefs: set[int] = set()
        self.cloud_pieces = 0
        self.cloud_wait: dict = {}
        s0 = w.world.initial_states()
        self.positions = {i: (float(s0[i, 0]), float(s0[i, 1])) for i in range(n)}

    def pos(self) -> tuple[tuple[int, float, float], ...]:
        return tuple((i, x, y) for i, (x, y) in sorted(self.positions.items()))

    def _after(self) -> float:
        return round(time.perf_counter() - self.t0, 3)

    def _cut(self, i: int, why: str) -> None:
        """Agent i is out of the run from this tick (``lost``: its token went; ``silent``: no
        report within a barrier timeout); recorded unless it is out already."""
        spans = self.absent.setdefault(i, [])
        if not spans or spans[-1]["to_tick"] is not None:
            spans.append(
                {"why": why, "from_tick": self.k, "from_s": self._after(), "to_tick": None}
                | {"to_s": None}
            )

    def _in_again(self, i: int) -> None:
        """Agent i is heard again: its open absence, if any, ends at this tick."""
        spans = self.absent.get(i)
        if spans and spans[-1]["to_tick"] is None:
            spans[-1] |= {"to_tick": self.k, "to_s": self._after()}

    # -- events --------------------------------------------------------------------------------
    def handle(self, ev) -> None:
        kind, ke, val = ev
        if kind == "alive":
            if val in self.lost:  # a token is only a hint: the agent's Back brings it back
                self.hints += 1
            else:
                self.alive.add(val)
        elif kind == "gone":
            if val in self.alive:
                self.alive.discard(val)
                self.lost[val] = {"tick": self.k, "after_s": self._after()}
                self._cut(val, "lost")
                if not stop.REQUESTED.is_set():  # agents leave first when the run is stopped
                    print(f"lmswarm world: agent {val} lost at tick {self.k}", file=sys.stderr)
        elif kind == "exit":
            self._exited(ke, val)
        elif kind == "cloud":
            self._cloud(val)
        else:
            self._report(ke, val)

    def _exited(self, ke: str, data: bytes) -> None:
        """The launcher's authenticated word that agent i's process exited: it is out of the
        run for good (dropped if still present) and no wait waits for it."""
        w = self.w
        try:
            m = w.seal.open(ke, data, (P.Exited,))
            if m.i >= w.n:
                raise P.MessageError("no such agent")
        except P.MessageError:
            w.drops.add("exit")
            return
        if m.i in self.exited:
            return
        self.exited[m.i] = {"tick": self.k, "after_s": self._after(), "code": m.code}
        if m.i in self.alive:
            self.alive.discard(m.i)
            self.lost[m.i] = {"tick": self.k, "after_s": self._after()}
        self._cut(m.i, "exited")
        if not stop.REQUESTED.is_set():
            print(
                f"lmswarm world: agent {m.i} exited (code {m.code}, the launcher says) at "
                f"tick {self.k}; not waited for",
                file=sys.stderr,
            )

    def _report(self, ke: str, data: bytes) -> None:
        w, rec = self.w, self.rec
        i = P.agent_id_from_key(ke, w.n)
        try:
            if i is None:
                raise P.MessageError("no such agent")
            m = w.seal.open(ke, data, (P.Hello, P.Report, P.Back))
            if m.i != i or (isinstance(m, P.Report) and m.k > self.K):
                raise P.MessageError("agent or tick out of range")
            if isinstance(m, P.Back) and not self.k - 1 <= m.k <= self.k:
                raise P.MessageError("a Back for another tick (late, or replayed)")
        except P.MessageError:
            w.drops.add("report")
            return
        self._heard(i, m)
        if isinstance(m, P.Back):
            return
        if isinstance(m, P.Hello):
            if m.peers >= w.n - 1:
                self.ready.add(i)
            return
        k = m.k
        rec.measured(k, i, m.state, m.outcome)
        rec.estimated(k, i, m.est, m.cov, m.fuse_s)
        rec.timeline[k, i] = m.timing
        if k < self.K:
            rec.planned(k, i, m.plan, m.decision_s)
        else:
            N = rec.particles.shape[1]
            if m.particles and len(m.particles) == N * 24 and len(m.weights) == N * 8:
                rec.belief(  # a whole cloud in the Report (agents before Cloud pieces)
                    i,
                    np.frombuffer(m.particles, np.float64).reshape(N, 3),
                    np.frombuffer(m.weights, np.float64),
                )
                self.beliefs.add(i)
        rec.counted(i, dict(m.counters))
        self.links[i] = dict(m.links)
        self.positions[i] = (m.state[0], m.state[1])
        if k == self.k:
            self.reported.add(i)

    def _cloud(self, m: P.Cloud) -> None:
        """A piece of agent m.i's final cloud (authenticated by the world's queryable): kept
        if it fits this run's cloud size; the whole cloud is recorded once every piece is in."""
        self.cloud_pieces += 1
        N = self.rec.particles.shape[1]
        pieces = -(-N // P.CLOUD_PIECE)
        n = min(P.CLOUD_PIECE, N - m.piece * P.CLOUD_PIECE)
        ok = m.pieces == pieces and m.piece < pieces
        if not ok or len(m.particles) != 24 * n or len(m.weights) != 8 * n:
            self.w.drops.add("cloud")
            return
        if m.i in self.beliefs:
            return
        got = self.clouds.setdefault(m.i, {})
        got[m.piece] = m
        if len(got) == pieces:
            parts = [got[j] for j in range(pieces)]
            X = np.frombuffer(b"".join(c.particles for c in parts), np.float64).reshape(N, 3)
            W = np.frombuffer(b"".join(c.weights for c in parts), np.float64)
            self.rec.belief(m.i, X, W)
            self.beliefs.add(m.i)
            del self.clouds[m.i]

    def _wait_clouds(self) -> None:
        """After the last tick: the final clouds of the agents whose final Report is in,
        waited for while pieces keep coming (each agent sends one at a time), until none came
        for the barrier timeout (derived from the tick and the lease, as the barrier's). Who
        never sent a whole cloud is recorded (``cloud_wait``)."""
        if self.rec.particles.shape[1] <= 1:  # a Gaussian belief keeps no cloud
            return
        t0 = last = time.monotonic()
        idle = barrier_timeout(self.durations, self.fixed_timeout, self.lease_s)
        seen = self.cloud_pieces
        while True:
            want = self.w.final_reports - self.beliefs - set(self.exited)
            now = time.monotonic()
            if not want or now - last > idle:
                break
            if self.cloud_pieces != seen:
                seen, last = self.cloud_pieces, now
            self._next_event(0.1)
        self.cloud_wait = {"waited_s": round(time.monotonic() - t0, 2)}
        self.cloud_wait["missing"] = sorted(want)
        if want:
            print(
                f"lmswarm world: no whole final cloud from agents {sorted(want)} within "
                f"{idle:.1f} s of their last piece; their final estimates are in, their "
                "particles are not",
                file=sys.stderr,
            )

    def _heard(self, i: int, m: P.Hello | P.Report | P.Back) -> None:
        """An authentic message of agent i: it is not silent any more; a Back (or a Hello
        before the run) makes it present; a report of a present agent ends its absence."""
        self.heard.add(i)
        self.silent.discard(i)
        if isinstance(m, P.Back) or (isinstance(m, P.Hello) and self.k < 0):
            self._present(i)
        if i in self.alive:
            self._in_again(i)

    def _present(self, i: int) -> None:
        """Agent i sent an authenticated Back (or, before the run, a Hello): it is in the
        order from the next tick; recorded as a rejoin if it had been lost."""
        if i in self.alive or i in self.exited:
            return
        if i in self.lost:
            self.rejoined.setdefault(i, []).append({"tick": self.k, "after_s": self._after()})
            print(f"lmswarm world: agent {i} rejoined at tick {self.k}", file=sys.stderr)
        self.alive.add(i)

    def _next_event(self, timeout: float) -> None:
        stop.check()
        with contextlib.suppress(queue.Empty):
            self.handle(self.w.events.get(timeout=min(max(timeout, 0.0), 0.1)))

    # -- phases --------------------------------------------------------------------------------
    def wait_for_agents(self, wait_s: float) -> None:
        """Until every agent is alive and sees all its peers, or _Abort after ``wait_s``."""
        n = self.w.n
        deadline = time.monotonic() + wait_s
        while not (len(self.ready) == n and len(self.alive) == n):
            left = deadline - time.monotonic()
            if left <= 0:
                raise _Abort(
                    f"agents never appeared: {len(self.alive)} of {n} alive, "
                    f"{len(self.ready)} ready after {wait_s:g} s"
                )
            self._next_event(min(left, 0.1))

    def ticks(self, progress: Callable[[int, int], None] | None) -> None:
        w, K = self.w, self.K
        for k in range(K + 1):
            self.k, self.reported = k, set()
            order = tuple(sorted(self.alive))
            if not order:
                raise _Abort(f"every agent was lost by tick {k}")
            self.order = set(order)  # an agent back in the middle of a tick joins the next
            t_tick = time.monotonic()
            self.rec.tick_t[k] = t_tick
            w._publish(P.Tick(k, order, self.pos(), False, w.nonce))
            if self.pace == "realtime" and k < K:
                self._realtime_tick(t_tick)
            else:  # the last tick waits for the final reports (the beliefs) in either pace
                self._barrier_tick(t_tick)
            if k == K:
                self._wait_absent()
            self.durations.append(time.monotonic() - t_tick)
            if w.wire is not None:  # a socket keeps its last sample when it closes
                w.wire.sample()
            self._check_chain(k)
            if self.sink is not None:
                self.sink.tick(self)
            if progress is not None:
                progress(k, K)

    def _barrier_tick(self, t_tick: float) -> None:
        """Until every present agent of the tick's order (alive, not silent) reported it, or
        the barrier timeout: then the missing ones are silent (cut off: recorded) and the
        present ones go on. With no agent present the world never races ahead: it waits
        (:meth:`_wait_present`)."""
        end = t_tick + barrier_timeout(self.durations, self.fixed_timeout, self.lease_s)
        while True:
            waited = (self.alive & self.order) - self.silent
            if not waited:
                self._wait_present()
                return
            if waited <= self.reported:
                return
            left = end - time.monotonic()
            if left <= 0:
                missing = sorted(waited - self.reported)
                for i in missing:
                    self.silent_ticks[i] += 1
                    self._cut(i, "silent")
                self.silent |= set(missing)
                print(
                    f"lmswarm world: tick {self.k}: no report from {missing} within "
                    f"{end - t_tick:.1f} s, going on without waiting for them",
                    file=sys.stderr,
                )
                if self.reported:
                    return
            else:
                self._next_event(left)

    def _wait_present(self) -> None:
        """No agent of the tick's order is present: wait (the tick published again every
        REPUBLISH_S, for the agents that missed it behind a cut link) until one reports this
        tick or an absent one is back for the next, or _Abort after ``absent_s``."""
        if self.reported:
            return
        w = self.w
        t0 = time.monotonic()
        said = False
        next_pub = t0 + REPUBLISH_S
        while not self.reported and not (self.alive - self.silent - self.order):
            now = time.monotonic()
            if len(self.exited) == w.n:
                raise _Abort(f"every agent's process exited by tick {self.k}")
            if now - t0 > self.absent_s:
                raise _Abort(
                    f"no agent present for {self.absent_s:g} s at tick {self.k} "
                    "(every agent lost or cut off)"
                )
            if not said:
                said = True
                print(
                    f"lmswarm world: tick {self.k}: no agent present, waiting up to "
                    f"{self.absent_s:g} s for one",
                    file=sys.stderr,
                )
            if now >= next_pub:
                next_pub = now + REPUBLISH_S
                w._publish(P.Tick(self.k, tuple(sorted(self.order)), self.pos(), False, w.nonce))
            self._next_event(min(next_pub - now, 0.1))

    def _absent_now(self) -> set[int]:
        """Agents out of the run now: lost, or silent past a barrier timeout."""
        return {i for i, v in self.absent.items() if v[-1]["to_tick"] is None} | self.silent

    def _wait_absent(self) -> None:
        """The last tick: agents cut off earlier (a partition) are waited for up to
        ``absent_s``, the tick published again every REPUBLISH_S so that they see it when
        their link heals; one that is back (its Back, :meth:`_present`) is put in the tick's
        order and the tick published with it, so it reports its final belief too."""
        w = self.w
        # the agents waited for: absent now, until each reports the tick (one that is back
        # is no longer absent, but its final belief is still to come) or the wait ends
        waiting = self._absent_now() - self.reported - set(self.exited)
        if not waiting:
            return
        t0 = time.monotonic()
        print(
            f"lmswarm world: the last tick waits up to {self.absent_s:g} s for the absent "
            f"agents {sorted(waiting)}",
            file=sys.stderr,
        )
        next_pub = 0.0
        while waiting - self.reported - set(self.exited) and time.monotonic() - t0 < self.absent_s:
            back = (self.alive - self.silent) - self.order
            now = time.monotonic()
            if back or now >= next_pub:
                self.order |= back
                next_pub = now + REPUBLISH_S
                w._publish(P.Tick(self.k, tuple(sorted(self.order)), self.pos(), False, w.nonce))
            self._next_event(min(next_pub - now, 0.1))
        left = waiting - self.reported - set(self.exited)
        self.last_wait = {
            "for": sorted(waiting),
            "waited_s": round(time.monotonic() - t0, 2),
            # timeout: an agent never came back: killed, or cut off for longer (started by
            # hand, the world cannot tell which; lmswarm swarm's launcher says who exited)
            "ended": "timeout" if left else "reported" if waiting <= self.reported else "exited",
            "not_back": sorted(left),
        }

    def _realtime_tick(self, t_tick: float) -> None:
        end = t_tick + self.period
        while (left := end - time.monotonic()) > 0:
            self._next_event(left)
        if not self.alive & self.order <= self.reported:
            self.late_ticks += 1

    def _check_chain(self, k: int) -> None:
        """Say once if the realtime period is shorter than the tick's measured chain (tick
        published to the last report of it, over the ticks reported so far)."""
        if self.pace != "realtime" or self.chain_said:
            return
        rec = self.rec
        last = np.nanmax(
            np.where(
                np.isfinite(rec.timeline[: k + 1, :, 5]), rec.timeline[: k + 1, :, 5], -np.inf
            ),
            axis=1,
        )
        chain = last - rec.tick_t[: k + 1]
        done = np.flatnonzero(np.isfinite(chain) & (chain > 0))
        if not done.size:
            return
        t = int(done[np.argmax(chain[done])])
        if chain[t] > self.period:
            self.chain_said = True
            plan = float(np.sum(rec.decision_s[min(t, self.K - 1)]))
            print(
                f"lmswarm world: the period {self.period:g} s is shorter than the tick's chain "
                f"measured at tick {t}: {chain[t]:.3f} s from the tick to its last report, "
                f"{plan:.3f} s of it planning; ticks run late and agents skip ticks",
                file=sys.stderr,
            )

    def _planes(self) -> dict:
        """What the planes carried: per plane, the agents' messages and bytes as they count
        them (``app``), the TCP payload and segments their sockets sent (``wire``, the
        kernel's; the world's own sockets in ``world_wire``; absent for UDP), per tick and
        agent too, and the Psi payload beside them (sums over the agents' last reports)."""
        tot: dict[str, int] = {}
        for c in self.rec.agent_counters.values():
            for name, v in c.items():
                if name.startswith(("app_", "wire_")) or name == "psi_bytes":
                    tot[name] = tot.get(name, 0) + int(v)
        names = {n.split("_")[1] for n in tot if n.startswith(("wire_", "app_"))}
        planes = sorted(names | {"control", "radio"})
        ticks = self.k + 1 if self.k >= 0 else 0
        per = max(ticks * max(len(self.rec.agent_counters), 1), 1)
        out: dict = {"ticks": ticks, "agents": len(self.rec.agent_counters)}
        out["psi_bytes"] = tot.get("psi_bytes", 0)
        out["psi_bytes_per_agent_tick"] = round(out["psi_bytes"] / per, 1)
        for plane in planes:
            d: dict = {"counted_on_wire": f"wire_{plane}_bytes_sent" in tot}
            if plane != "shared":
                d["app_messages"] = tot.get(f"app_{plane}_messages", 0)
                d["app_bytes"] = tot.get(f"app_{plane}_bytes", 0)
            if f"wire_{plane}_bytes_sent" in tot:
                d["wire_bytes_sent"] = tot[f"wire_{plane}_bytes_sent"]
                d["wire_segments_sent"] = tot[f"wire_{plane}_segments_sent"]
                d["wire_bytes_per_agent_tick"] = round(d["wire_bytes_sent"] / per, 1)
            out[plane] = d
        if self.w.wire is not None:
            out["world_wire"] = next(iter(self.w.wire.sample().values()))
        return out

    def result(self) -> RunResult:
        w = self.w
        links: dict[str, int] = {}
        for c in self.links.values():
            for name, v in c.items():
                links[name] = links.get(name, 0) + v
        status, reason = self.status, self.reason
        finished = np.isfinite(self.rec.est[-1]).all(axis=-1)
        if status == "completed" and not finished.any():
            status, reason = "aborted", "no agent finished the run (none reported the last tick)"
        # agents in the run to its end (not exited) whose final Report never came, and
        # finishers whose final cloud never came whole: said in the reason, never a silent
        # "completed" with missing finishers
        unfinished = [i for i in range(w.n) if not finished[i] and i not in self.exited]
        no_cloud = self.cloud_wait.get("missing", [])
        if status == "completed" and (unfinished or no_cloud):
            why = []
            if unfinished:
                why.append(
                    f"no final report from agents {unfinished}: the metrics are over "
                    f"{[int(i) for i in np.flatnonzero(finished)]} only"
                )
            if no_cloud:
                why.append(f"no whole final cloud (particles) from agents {no_cloud}")
            reason = "; ".join(why)
        counters = {
            "links": links,
            "planes": self._planes(),
            "absent_agents": {str(i): v for i, v in sorted(self.absent.items())},
            "lost_agents": {str(i): v for i, v in self.lost.items()},
            "rejoined_agents": {str(i): v for i, v in self.rejoined.items()},
            "exited_agents": {str(i): v for i, v in sorted(self.exited.items())},
            "last_tick_wait": self.last_wait,
            "unfinished_agents": unfinished,
            "cloud_wait": self.cloud_wait,
            "cloud_pieces": self.cloud_pieces,
            "silent_ticks": self.silent_ticks,
            "late_ticks": self.late_ticks,
            "token_hints": self.hints,
            "seeker_queries": w.served,
            "world_dropped": dict(w.drops.counts),
            "authenticated": w.seal.key is not None,
        }
        return self.rec.result(
            w.world,
            w.seed,
            0,
            w.sc,
            time.perf_counter() - self.t0,
            counters,
            status,
            reason,
        )


def format_run_counters(s: dict) -> str | None:
    """Lines for the counters the runtime adds to a summary (refused traffic per agent,
    skipped and late ticks, stalls, rejoins), or None when all are zero."""
    out = []
    for label, name in (
        ("foreign packets", "foreign"),
        ("replayed packets", "replayed"),
        ("future-tick packets", "future"),
        ("stale-tick packets", "stale"),
        ("dropped tick messages", "dropped_tick"),
        ("missed plans that came late", "missed_plans_late"),
        ("missed plans of lost agents", "missed_plans_lost"),
        ("missed plans never received", "missed_plans_absent"),
        ("skipped ticks", "skipped_ticks"),
        ("packets caught up on rejoin", "caught_up"),
        ("catch-up replies rejected", "catchup_rejected"),
        ("seeker timeouts", "seeker_timeouts"),
        ("ticks without a report", "silent_ticks"),
    ):
        v = s.get(name)
        if v and any(v):
            out.append(f"{label} per agent: " + " ".join("-" if x is None else str(x) for x in v))
    if s.get("late_ticks"):
        out.append(f"late ticks: {s['late_ticks']}")
    if s.get("token_hints"):
        out.append(f"liveliness tokens of lost agents (hints, not presence): {s['token_hints']}")
    if s.get("world_dropped"):
        out.append(
            "dropped by the world: "
            + ", ".join(f"{k} {v}" for k, v in sorted(s["world_dropped"].items()))
        )
    line = format_planes(s.get("planes"))
    if line:
        out.append(line)
    absent = s.get("absent_agents")
    if absent:
        out.append("absent agents: " + "; ".join(format_absent(i, v) for i, v in absent.items()))
    ex = s.get("exited_agents")
    if ex:
        out.append(
            "exited agents (the launcher's word, not waited for): "
            + ", ".join(f"{i} at tick {e['tick']} (code {e['code']})" for i, e in ex.items())
        )
    cw = s.get("cloud_wait") or {}
    if cw.get("missing"):
        out.append(
            f"no whole final cloud from agents {cw['missing']} (waited {cw['waited_s']:.1f} s): "
            "their final estimates are in the metrics, their particles are not in result.npz"
        )
    if s.get("unfinished_agents"):
        out.append(
            f"no final report from agents {s['unfinished_agents']}: they are not in the metrics"
        )
    lw = s.get("last_tick_wait")
    if lw and lw.get("ended") == "timeout":
        out.append(
            f"the last tick waited {lw['waited_s']:.1f} s for agents {lw['not_back']}, who never "
            "came back: killed or cut off, the world cannot tell which for agents started by "
            "hand (lmswarm swarm's launcher says when one exits)"
        )
    rej = s.get("rejoined_agents")
    if rej:
        out.append(
            "rejoined agents: "
            + ", ".join(
                f"{i} at tick {' '.join(str(e['tick']) for e in v)}" for i, v in rej.items()
            )
        )
    return "\n".join(out) or None


def format_absent(i: str, spans: list[dict]) -> str:
    """``2 from tick 25 (lost, 2.7 s) to tick 31 (8.1 s)`` for each absence of agent i."""
    parts = []
    for e in spans:
        back = "the end" if e["to_tick"] is None else f"tick {e['to_tick']} ({e['to_s']:.1f} s)"
        parts.append(f"from tick {e['from_tick']} ({e['why']}, {e['from_s']:.1f} s) to {back}")
    return f"{i} " + ", ".join(parts)


def format_planes(pl: dict | None) -> str | None:
    """One line: per agent and tick, what each plane put on the wire (TCP payload, the
    kernel's count) and sent (the application's count), with the Psi payload beside."""
    if not pl or not pl.get("ticks"):
        return None
    per = max(pl["ticks"] * max(pl.get("agents", 1), 1), 1)
    parts = []
    for plane in ("shared", "control", "radio"):
        d = pl.get(plane)
        if not d:
            continue
        if "wire_bytes_per_agent_tick" in d:
            wire = f"{d['wire_bytes_per_agent_tick']:g} B of TCP payload"
        elif pl.get("shared"):
            wire = "on the shared session"
        else:
            wire = "not counted on the wire (UDP)"
        app = ""
        if "app_bytes" in d:
            app = f", sent {d['app_bytes'] / per:.1f} B in {d['app_messages'] / per:.2f} messages"
        parts.append(f"{plane} {wire}{app}")
    return (
        "per agent and tick: "
        + "; ".join(parts)
        + f"; Psi payload {pl['psi_bytes_per_agent_tick']:g} B"
    )
