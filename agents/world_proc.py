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
timeout is not waited for again until it reports. Whatever happens the run ends with a
:class:`RunResult` carrying its status and reason (the caller writes it).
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

from agents import protocol as P
from agents import stop
from lmswarm.config import Scenario
from lmswarm.model.world import World
from lmswarm.sim.record import Recorder, RunResult

FIRST_TICK_TIMEOUT_S = 30.0  # the barrier timeout before any tick was timed
TIMEOUT_FLOOR_S = 2.0  # the derived barrier timeout is never shorter
TIMEOUT_FACTOR = 10.0  # ... and is this many median tick durations


def barrier_timeout(durations: list[float], fixed: float | None) -> float:
    """Seconds the barrier waits for the reports of a tick: ``fixed`` if given, else
    max(TIMEOUT_FLOOR_S, TIMEOUT_FACTOR x the median of the last 20 tick durations)."""
    if fixed is not None:
        return fixed
    if not durations:
        return FIRST_TICK_TIMEOUT_S
    return max(TIMEOUT_FLOOR_S, TIMEOUT_FACTOR * float(np.median(durations[-20:])))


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
    ):
        self.s, self.sc, self.seed, self.n, self.swarm = session, sc, seed, n_agents, swarm
        self.world = World(sc, seed, run)
        self.nonce = secrets.token_bytes(P.NONCE_LEN) if key is not None else b""
        self.seal = P.Sealer(key, self.nonce)
        self.events: queue.Queue = queue.Queue()
        self.served = 0
        self.drops = P.Drops()  # malformed or forged messages by key, counted on Zenoh threads
        self.q = session.declare_queryable(P.key(swarm, "seeker", "*"), self._on_query)
        self.subs = [
            session.declare_subscriber(P.key(swarm, "report", "*"), self._on_report),
            session.liveliness().declare_subscriber(
                P.key(swarm, "alive", "agent", "*"), self._on_alive, history=True
            ),
        ]
        self.tick_pub = session.declare_publisher(P.key(swarm, "tick"))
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
            m = self.seal.open(ke, data, (P.Measure,))
        except P.MessageError:
            try:  # a Join is sealed without a nonce: the agent does not know it yet
                m = self.seal.open(ke, data, (P.Join,), nonce=b"")
            except P.MessageError:
                self.drops.add("seeker")
                return
        if isinstance(m, P.Join):
            query.reply(ke, self.seal.seal(ke, P.Welcome(m.challenge, self.nonce), nonce=b""))
            return
        if m.k > self.sc.scenario.n_steps:
            self.drops.add("seeker")
            return
        z = self.world.measure(i, m.k, np.array(m.pose, dtype=float))
        self.served += 1
        reading = P.Reading(m.k, bool(z.detected), float(z.rss), float(z.bear))
        query.reply(ke, self.seal.seal(ke, reading))

    def _on_report(self, sample: zenoh.Sample) -> None:
        self.events.put(("report", str(sample.key_expr), sample.payload.to_bytes()))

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
    ) -> RunResult:
        """Run the mission; returns its result whatever happens (``status``, ``reason``).
        ``sink.tick(run)`` is called at the end of every tick (agents/mcap_sink.py)."""
        run = _Run(self, pace, period, tick_timeout)
        run.sink = sink
        try:
            run.wait_for_agents(wait_s)
            run.ticks(progress)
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


class _Abort(Exception):
    """The run cannot go on (no agents); its results are still written."""


class _Run:
    """The bookkeeping of one run of the world's main loop."""

    def __init__(self, w: WorldProcess, pace: str, period: float, tick_timeout: float | None):
        sc, n = w.sc, w.n
        self.w, self.pace, self.period, self.fixed_timeout = w, pace, period, tick_timeout
        self.K = sc.scenario.n_steps
        self.rec = Recorder.of(sc, n, timeline=True)
        self.t0 = time.perf_counter()
        self.alive: set[int] = set()
        self.ready: set[int] = set()
        self.heard: set[int] = set()  # agents with an authentic message
        self.silent: set[int] = set()  # missed a barrier timeout, not waited for until heard
        self.lost: dict[int, dict] = {}
        self.rejoined: dict[int, list[dict]] = {}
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
        s0 = w.world.initial_states()
        self.positions = {i: (float(s0[i, 0]), float(s0[i, 1])) for i in range(n)}

    def pos(self) -> tuple[tuple[int, float, float], ...]:
        return tuple((i, x, y) for i, (x, y) in sorted(self.positions.items()))

    def _after(self) -> float:
        return round(time.perf_counter() - self.t0, 3)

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
                if not stop.REQUESTED.is_set():  # agents leave first when the run is stopped
                    print(f"lmswarm world: agent {val} lost at tick {self.k}", file=sys.stderr)
        else:
            self._report(ke, val)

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
        self.heard.add(i)
        self.silent.discard(i)
        if isinstance(m, P.Back) or (isinstance(m, P.Hello) and self.k < 0):
            self._present(i)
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
        elif m.particles:
            N = rec.particles.shape[1]
            if len(m.particles) == N * 24 and len(m.weights) == N * 8:
                rec.belief(
                    i,
                    np.frombuffer(m.particles, np.float64).reshape(N, 3),
                    np.frombuffer(m.weights, np.float64),
                )
        rec.counted(i, dict(m.counters))
        self.links[i] = dict(m.links)
        self.positions[i] = (m.state[0], m.state[1])
        if k == self.k:
            self.reported.add(i)

    def _present(self, i: int) -> None:
        """Agent i sent an authenticated Back (or, before the run, a Hello): it is in the
        order from the next tick; recorded as a rejoin if it had been lost."""
        if i in self.alive:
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
            self.durations.append(time.monotonic() - t_tick)
            self._check_chain(k)
            if self.sink is not None:
                self.sink.tick(self)
            if progress is not None:
                progress(k, K)

    def _barrier_tick(self, t_tick: float) -> None:
        end = t_tick + barrier_timeout(self.durations, self.fixed_timeout)
        while not (self.alive & self.order) - self.silent <= self.reported:
            left = end - time.monotonic()
            if left <= 0:
                missing = sorted((self.alive & self.order) - self.silent - self.reported)
                for i in missing:
                    self.silent_ticks[i] += 1
                self.silent |= set(missing)
                print(
                    f"lmswarm world: tick {self.k}: no report from {missing} within "
                    f"{end - t_tick:.1f} s, going on without waiting for them",
                    file=sys.stderr,
                )
                return
            self._next_event(left)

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

    def result(self) -> RunResult:
        w = self.w
        links: dict[str, int] = {}
        for c in self.links.values():
            for name, v in c.items():
                links[name] = links.get(name, 0) + v
        counters = {
            "links": links,
            "lost_agents": {str(i): v for i, v in self.lost.items()},
            "rejoined_agents": {str(i): v for i, v in self.rejoined.items()},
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
            self.status,
            self.reason,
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
    rej = s.get("rejoined_agents")
    if rej:
        out.append(
            "rejoined agents: "
            + ", ".join(
                f"{i} at tick {' '.join(str(e['tick']) for e in v)}" for i, v in rej.items()
            )
        )
    return "\n".join(out) or None
