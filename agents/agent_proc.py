"""One agent process: the sans-IO agent core behind Zenoh, netem on its incoming links.

Start: wait for the world's liveliness token (at most ``connect_timeout``), join (a fresh
challenge to the world's seeker, answered with the run's nonce), then say hello until the
first tick. Per tick published by the world: ask the world's seeker for the measurement at
s_k, wait (on the wall clock, at most until t + (q + 1) * deadline_s for order position q) for
the tick's Psi of the agents before it, plan and publish its own Psi, wait for the rest of the
tick's packets (at most until t + (n + 1) * deadline_s), fuse, fly, and report to the world on
the instrumentation key; after the last tick's Report, its final cloud goes to the world in
acknowledged pieces (``Cloud`` queries on ``seeker/<i>``, one at a time). When several ticks
are waiting (after a stall, or a realtime period shorter than the tick's work) only the newest
is handled, the others are counted skipped.
A tick that leaves this agent out of the order (it was dropped) is answered with an
authenticated Back, which is what puts it back; the first tick it handles after a gap starts
with a catch-up query to the peers' ``history`` queryables for the packets of the ticks it
missed (each agent serves its own last packets there). The replies come in through the
inbox like live packets, never blocking a tick; a peer that has not answered (its route may
not be back after the stall) is asked again every CATCHUP_RETRY_S, one whose replies a
query's timeout cut off is asked at once for the rest, for at most CATCHUP_GIVE_UP_S
(the books: :mod:`agents.catchup`).

Every received message is strictly decoded and, with a swarm key, authenticated before it
changes anything. A Psi packet passes, in order: its key (a member's, not this agent's), the
tick window around the world's latest tick (before the MAC), the MAC bound to the run, the
sender named by its key, and the (sender, tick) slot (a second authentic copy is a replay);
only then does it enter this receiver's netem link from its sender, and only then can it be
fused. Each refusal has its own counter.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import queue
import secrets
import sys
import threading
import time
from collections.abc import Sequence

import numpy as np
import zenoh

from agents import linger, stop
from agents import protocol as P
from agents.catchup import Gaps
from agents.wire import WireCounter
from lmswarm.config import Scenario
from lmswarm.core.agent import AgentCore
from lmswarm.model.seeker import Measurement
from lmswarm.model.streams import link_seed
from lmswarm.model.world import World
from lmswarm.wire.codec import FutureTick, PacketError, StaleTick, peek
from netem import Netem, NetemConfig

STALE_TICKS = 8  # Psi packets more than this many ticks before the world's are dropped
FUTURE_TICKS = 2  # ... and more than this many after it
SEEKER_TIMEOUT_S = 2.0  # a tick's measurement not answered by then is missed (counted)
CATCHUP_REPLY_S = 5.0  # how long one catch-up query accepts replies
CLOUD_RESEND_S = 0.2  # a Cloud piece not acknowledged is sent again at most this often
# a partition cuts this agent off from the world: its token goes and comes back when the link
# heals, so the agent waits this long (or --connect-timeout if longer) before it gives up
WORLD_GRACE_S = 30.0
# puts never wait on a link; queries and replies keep Zenoh's blocking mode, bounded by
# wait_before_close (agents.zconf): with DROP, seeker queries were lost under a flood of a
# stranger's packets and the run's result changed (tests/test_chaos.py's flood test)
DROP = zenoh.CongestionControl.DROP


class _Refused(Exception):
    """A Psi packet refused on arrival; ``counter`` names what it is counted as."""

    def __init__(self, counter: str):
        self.counter = counter


class AgentError(RuntimeError):
    """The agent cannot go on (no world, or the world left): one line, exit code 1."""


class AgentProcess:
    """Glue between an :class:`AgentCore` and a Zenoh session."""

    def __init__(
        self,
        session: zenoh.Session,
        sc: Scenario,
        seed: int,
        agent_id: int,
        n_agents: int,
        swarm: str,
        netem_cfg: NetemConfig,
        key: bytes | None = None,
        run: int = 0,
        radio: zenoh.Session | None = None,
        wire: WireCounter | None = None,
        multicast: bool = False,
        lease_s: float = 1.0,
    ):
        self.s, self.sc, self.id, self.swarm, self.key = session, sc, agent_id, swarm, key
        # the radio plane (Psi packets and their catch-up) on a session of its own, or on the
        # control plane's (the harness: ticks, seeker, reports, liveliness)
        self.r = radio if radio is not None else session
        self.split = radio is not None
        # the catch-up (history queries and replies): on the radio plane, but on the control
        # plane when the radio plane is UDP multicast: over Zenoh 1.10's multicast transport
        # between namespaces data crossed, but no peer's token and no peer's query reply did
        # (so no token or queryable is declared on it either)
        self.multicast = self.split and multicast
        self.h = session if self.multicast else self.r
        self.wire, self.lease_s = wire, lease_s  # lease_s: the control plane's Zenoh lease
        # what this agent puts on each plane, as the application counts it: messages, bytes
        self.sent_app = {p: [0, 0] for p in ("radio", "control")}
        self.psi_bytes = 0
        s0 = World(sc, seed, run).initial_states()
        self.n = n_agents
        self.core = AgentCore(
            agent_id, sc, s0[agent_id], seed, list(range(n_agents)), run, dict(enumerate(s0))
        )
        self.seal = P.Sealer(key)
        self.nonce: bytes | None = None  # the run's, once joined
        self.net = Netem(netem_cfg, n_agents, link_seed(seed, run))
        self.inbox: queue.Queue = queue.Queue()  # (kind, t, key, payload) from Zenoh callbacks
        self.due: list = []  # heap of (t_arrival, n, sender, data) after netem
        self.count = itertools.count()
        self.positions = np.zeros((n_agents, 2))
        self.tick_seen: dict[int, set[int]] = {}  # tick -> senders whose packet was delivered
        self._z_cache: dict[int, bytes] = {}  # prefetched seeker answers by tick
        self.arrived: set[tuple[int, int]] = set()  # authentic (sender, tick) slots taken
        self.k_world = -1  # the world's latest authentic tick
        self.k_mine = False  # ... and whether this agent was in its order
        self.counts = dict.fromkeys(
            ("rejected", "foreign", "replayed", "future", "stale", "skipped_ticks"), 0
        )
        self.counts["seeker_timeouts"] = 0
        self.counts["measured"] = 0  # own measurements (fused as they are taken)
        for name in ("caught_up", "catchup_rejected"):
            self.counts[name] = 0
        self.had: set[tuple[int, int]] = set()  # every (sender, tick) admitted (not pruned)
        self.gaps = Gaps(agent_id, n_agents)  # the open catch-up gaps, by peer
        self.k_done = -1  # the last tick this agent handled
        self.sent: dict[int, bytes] = {}  # own Psi packets by tick, served on history/<id>
        self._sent_lock = threading.Lock()  # the queryable's thread reads them
        for why in ("late", "lost", "absent"):
            self.counts["missed_plans_" + why] = 0
        self.pre = dict.fromkeys(("rejected", "foreign", "future", "stale"), 0)  # in _on_psi
        self.drops = P.Drops()  # tick and seeker messages dropped
        self.world_seen = False
        self.world_gone_at: float | None = None  # when the world's token went (it may return)
        self.grace_s = 10.0  # how long the world may be gone before this agent gives up
        self.t0 = time.monotonic()
        self._final(None, [])
        # Psi on the air: dropped on congestion, sent at once (no batching), and on a radio
        # plane of its own best effort (Zenoh may then use a best-effort link such as UDP);
        # on the shared session with the QoS it always had (reliable), so that mode is as before
        self.pub = self.r.declare_publisher(
            P.key(swarm, "psi", agent_id),
            congestion_control=DROP,
            priority=zenoh.Priority.DATA_HIGH,
            express=True,
            **({"reliability": zenoh.Reliability.BEST_EFFORT} if self.split else {}),
        )
        self.rep = session.declare_publisher(
            P.key(swarm, "report", agent_id), congestion_control=DROP
        )
        self.peers: set[int] = set()
        self.radio_peers: set[int] = set()  # peers whose radio token this agent sees
        self.subs = [
            self.r.declare_subscriber(self._sub_key("psi", "*"), self._on_psi),
            session.declare_subscriber(P.key(swarm, "tick"), self._on_tick),
            session.liveliness().declare_subscriber(
                P.key(swarm, "alive", "agent", "*"), self._on_alive, history=True
            ),
            session.liveliness().declare_subscriber(
                P.key(swarm, "alive", "world"), self._on_world, history=True
            ),
        ]
        self.history = self.h.declare_queryable(P.key(swarm, "history", agent_id), self._on_history)
        self.token = session.liveliness().declare_token(P.key(swarm, "alive", "agent", agent_id))
        self.radio_token = None
        if self.split:
            self._on_the_air()

    def _on_the_air(self) -> None:
        """Who is on the radio plane (the start waits until every peer is): a radio token
        and, before the run, a plain put on the same key (the only presence over multicast:
        no token is declared there, see ``self.h``)."""
        ke = P.key(self.swarm, "alive", "radio", "*")
        if not self.multicast:
            self.radio_token = self.r.liveliness().declare_token(
                P.key(self.swarm, "alive", "radio", self.id)
            )
            self.subs.append(
                self.r.liveliness().declare_subscriber(ke, self._on_radio_alive, history=True)
            )
        self.subs.append(
            self.r.declare_subscriber(self._sub_key("alive", "radio", "*"), self._on_radio_hi)
        )

    def _sub_key(self, *parts: object) -> str:
        """The key expression this agent subscribes ``key(swarm, *parts)`` with on the radio
        plane: over multicast in a spelling of its own (`protocol.spelled`: Zenoh's
        declarations loop in a multicast group among subscribers of one resource)."""
        if self.multicast:
            return P.spelled(self.swarm, *parts, way=self.id)
        return P.key(self.swarm, *parts)

    # Zenoh callbacks: never block, never raise; hand over to the main loop
    def _on_psi(self, sample: zenoh.Sample) -> None:
        """Drop what a few byte reads refuse (another key, not a packet, a tick out of the
        window) here, before it queues behind or ahead of real packets; the rest is checked
        in full, MAC included, by the main loop (:meth:`_admit`)."""
        t = time.monotonic() - self.t0
        ke = str(sample.key_expr)
        sender = P.agent_id_from_key(ke, self.n)
        if sender == self.id:  # our own packets come back from the session
            return
        c = self.pre  # written by this callback only (one at a time per subscriber)
        if sender is None or ke != P.key(self.swarm, "psi", sender):  # a spelling's extra keys
            c["foreign"] += 1
            return
        data = sample.payload.to_bytes()
        head = peek(data)
        k0 = max(self.k_world, 0)
        if head is None:
            c["rejected"] += 1
        elif head[0] != sender:
            c["foreign"] += 1
        elif head[1] > k0 + FUTURE_TICKS:
            c["future"] += 1
        elif head[1] < k0 - STALE_TICKS:
            c["stale"] += 1
        else:
            self.inbox.put(("psi", t, ke, data))

    def _on_tick(self, sample: zenoh.Sample) -> None:
        self.inbox.put(("tick", 0.0, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        j = P.agent_id_from_key(str(sample.key_expr), self.n)
        if j is not None and j != self.id:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.peers.discard(j)
            else:
                self.peers.add(j)

    def _on_radio_alive(self, sample: zenoh.Sample) -> None:
        j = P.agent_id_from_key(str(sample.key_expr), self.n)
        if j is not None and j != self.id:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.radio_peers.discard(j)
            else:
                self.radio_peers.add(j)

    def _on_radio_hi(self, sample: zenoh.Sample) -> None:
        ke = str(sample.key_expr)
        j = P.agent_id_from_key(ke, self.n)
        if j is not None and j != self.id and ke == P.key(self.swarm, "alive", "radio", j):
            self.radio_peers.add(j)

    def _seen_peers(self) -> int:
        """Peers this agent sees on both planes (the world starts when all see all)."""
        return len(self.peers & self.radio_peers) if self.split else len(self.peers)

    def _on_world(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            if self.world_seen:
                self.world_gone_at = time.monotonic()
        else:
            self.world_seen = True
            self.world_gone_at = None

    @property
    def world_gone(self) -> bool:
        """The world's token has been gone for longer than the grace period (after a stall
        of this process the token disappears, then comes back when the session recovers)."""
        t = self.world_gone_at
        return t is not None and time.monotonic() - t > self.grace_s

    # -- start -------------------------------------------------------------------------------
    def _wait_world(self, timeout: float, endpoints: Sequence[str]) -> None:
        end = time.monotonic() + timeout
        while not self.world_seen:
            stop.check()
            if time.monotonic() >= end:
                where = ", ".join(endpoints) or "the configured endpoints"
                raise AgentError(
                    f"no world of swarm {self.swarm!r} reachable at {where} after {timeout:g} s"
                )
            time.sleep(0.02)

    def _join(self, timeout: float) -> None:
        """Learn the run's nonce from the world, with a fresh challenge (so no reply from
        another run or a recording can pass)."""
        challenge = secrets.token_bytes(P.NONCE_LEN)
        ke = P.key(self.swarm, "seeker", self.id)
        payload = self.seal.seal(ke, P.Join(challenge), nonce=b"")
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for reply in self.s.get(ke, payload=payload, timeout=1.0):
                if reply.ok is None:
                    continue
                try:
                    m = self.seal.open(ke, reply.ok.payload.to_bytes(), (P.Welcome,), nonce=b"")
                except P.MessageError:
                    self.drops.add("seeker")
                    continue
                if m.challenge == challenge:
                    self.nonce = self.seal.nonce = m.nonce
                    self.core.codec = P.psi_codec(self.core.model.L, self.key, self.swarm, m.nonce)
                    return
                self.drops.add("seeker")
            if self.world_gone:
                break
            time.sleep(0.05)
        raise AgentError(f"the world of swarm {self.swarm!r} did not answer the join")

    # -- packet path ---------------------------------------------------------------------------
    def _now(self) -> float:
        return time.monotonic() - self.t0

    def _admit(self, t: float, ke: str, data: bytes) -> None:
        """A Psi off Zenoh: checked, authenticated and given a slot, then into netem."""
        sender = P.agent_id_from_key(ke, self.n)
        if sender == self.id:  # our own packets come back from the session
            return
        try:
            psi = self._authentic(sender, data)
        except _Refused as r:
            self.counts[r.counter] += 1
            return
        self.arrived.add((psi.sender, psi.tick))
        self.had.add((psi.sender, psi.tick))
        for d in self.net.send(t, psi.sender, data, [self.id], self.positions):
            heapq.heappush(self.due, (d.t_arrival, next(self.count), psi.sender, d.data))

    def _authentic(self, sender: int | None, data: bytes):
        """The Psi in ``data`` from ``sender`` (the key's) if it may take a slot, else _Refused
        naming the counter: foreign key or sender, tick out of the window (before the MAC),
        not authentic, or a slot already taken."""
        if sender is None:
            raise _Refused("foreign")
        k0 = max(self.k_world, 0)
        try:
            psi = self.core.codec.decode(data, ticks=(k0 - STALE_TICKS, k0 + FUTURE_TICKS))
        except FutureTick:
            raise _Refused("future") from None
        except StaleTick:
            raise _Refused("stale") from None
        except PacketError:
            raise _Refused("rejected") from None
        if psi.sender != sender:
            raise _Refused("foreign")
        if (sender, psi.tick) in self.arrived:
            raise _Refused("replayed")
        return psi

    def _deliver_due(self) -> None:
        now = self._now()
        while self.due and self.due[0][0] <= now:
            _, _, sender, data = heapq.heappop(self.due)
            psi = self.core.receive_bytes(data)  # netem may have corrupted it
            if psi is not None and psi.sender == sender:
                self.tick_seen.setdefault(psi.tick, set()).add(sender)
                if psi.tick < self.core.k:
                    self.net.mark_late(sender, self.id)

    def _read_tick(self, ke: str, data: bytes) -> P.Tick | None:
        """An authentic tick of this run, newer than any before, or None (counted)."""
        try:
            m = self.seal.open(ke, data, (P.Tick,))
        except P.MessageError:
            self.drops.add("tick")
            return None
        # newer: a later tick, or the same tick again with this agent put in its order (the
        # world's last tick waits for an agent back from a partition and publishes it again)
        mine = self.id in m.order
        if m.nonce != self.nonce or (m.k, mine) <= (self.k_world, self.k_mine):
            self.drops.add("tick")  # another run's, or a replay of this run's
            return None
        self.k_world, self.k_mine = m.k, mine
        return m

    def _handle(self, item) -> P.Tick | None:
        kind, t, ke, data = item
        if kind == "psi":
            self._admit(t, ke, data)
            return None
        if kind == "history":
            self._caught_up(ke, data)
            return None
        if kind == "asked":
            self._asked(ke)
            return None
        if kind == "got":
            self._got(data)
            return None
        if kind == "cloud_end":
            self.cloud_asking = False
            return None
        return self._read_tick(ke, data)

    def _latest(self, tick: P.Tick) -> P.Tick:
        """The newest tick waiting, handling every packet queued meanwhile; the older ticks
        that had this agent in their order are counted skipped."""
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return tick
            newer = self._handle(item)
            if newer is not None:
                if self.id in tick.order and not tick.stop:
                    self.counts["skipped_ticks"] += 1
                tick = newer

    def _pump(self, until: float, done) -> P.Tick | None:
        """Process arrivals until ``done()`` or the wall time ``until``; returns a tick message
        if one arrives meanwhile (the caller handles it)."""
        while True:
            stop.check()
            self._deliver_due()
            self._ask_gaps()
            if done():
                return None
            now = self._now()
            wait = min(until - now, (self.due[0][0] - now) if self.due else 0.05, 0.05)
            if now >= until:
                return None
            try:
                item = self.inbox.get(timeout=max(wait, 0.0005))
            except queue.Empty:
                continue
            tick = self._handle(item)
            if tick is not None:
                return tick

    # -- main loop -----------------------------------------------------------------------------
    def run(self, connect_timeout: float = 10.0, endpoints: Sequence[str] = ()) -> int:
        # the world's token may go for a lease and more on a slow link before it is back
        self.grace_s = max(connect_timeout, WORLD_GRACE_S, 3 * self.lease_s)
        self._wait_world(connect_timeout, endpoints)
        self._join(connect_timeout)
        pending: P.Tick | None = None
        started = False
        next_hello, hello_s = 0.0, 0.1
        while True:
            stop.check()
            if self.world_gone:
                raise AgentError(
                    f"the world left before the end of the run (gone for {self.grace_s:g} s)"
                )
            if pending is None:
                self._ask_gaps()
                self._send_cloud()
                try:
                    item = self.inbox.get(timeout=0.1)
                except queue.Empty:
                    item = None
                if not started and time.monotonic() >= next_hello:
                    hello = P.Hello(self.id, self._seen_peers())  # how many peers it sees
                    # on the air (read by _on_radio_hi): over multicast, where no token is
                    # declared; elsewhere the radio token says it, and ten puts a second to
                    # every peer were most of what a capped radio carried before the start
                    if self.split and self.multicast:
                        self.r.put(P.key(self.swarm, "alive", "radio", self.id), b"")
                    self._put_control(hello)
                    # 0.1 s, doubling up to 1 s: a prompt start on loopback, and on a slow
                    # shared link (20 kbit/s) ten Hellos a second from every agent were more
                    # than the link carried before the start
                    next_hello = time.monotonic() + hello_s
                    hello_s = min(2 * hello_s, 1.0)
                if item is None or (pending := self._handle(item)) is None:
                    continue
            tick = self._latest(pending)
            pending = None
            if tick.stop:
                return 0
            for i, x, y in tick.positions:
                if i < self.n:
                    self.positions[i] = (x, y)
            if self.id not in tick.order:
                self._back(tick.k)
                continue
            started = True
            pending = self._tick(tick.k, list(tick.order))

    def _query_payload(self, k: int) -> bytes:
        s = self.core.s
        m = P.Measure(k, (float(s[0]), float(s[1]), float(s[2])))
        return self.seal.seal(P.key(self.swarm, "seeker", self.id), m)

    def _prefetch(self, k: int) -> None:
        """Ask the world now for the measurement at tick k from the pose just reached, so the
        answer is in hand when tick k starts (the world's draw depends only on agent, tick
        and pose, so asking early changes nothing)."""

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None and k not in self._z_cache:
                self._z_cache[k] = reply.ok.payload.to_bytes()

        self.s.get(
            P.key(self.swarm, "seeker", self.id),
            on_reply,
            payload=self._query_payload(k),
            timeout=SEEKER_TIMEOUT_S,
        )

    def _reading(self, k: int, data: bytes | None) -> Measurement | None:
        if data is None:
            return None
        try:
            m = self.seal.open(P.key(self.swarm, "seeker", self.id), data, (P.Reading,))
        except P.MessageError:
            self.drops.add("seeker")
            return None
        if m.k != k:
            self.drops.add("seeker")
            return None
        return Measurement(m.detected, m.rss, m.bear)

    def _measure(self, k: int) -> Measurement | None:
        """z_k from the world's seeker, or None (counted) if it does not answer in time."""
        if k == 0:
            return None
        z = self._reading(k, self._z_cache.pop(k, None))
        end = time.monotonic() + 0.05
        while z is None and time.monotonic() < end:  # the prefetch may still be in flight
            time.sleep(0.0002)
            z = self._reading(k, self._z_cache.pop(k, None))
        end = time.monotonic() + SEEKER_TIMEOUT_S
        while z is None and time.monotonic() < end and not self.world_gone:
            left = max(end - time.monotonic(), 0.01)
            for reply in self.s.get(
                P.key(self.swarm, "seeker", self.id),
                payload=self._query_payload(k),
                timeout=min(left, 0.5),
            ):
                if reply.ok is not None and z is None:
                    z = self._reading(k, reply.ok.payload.to_bytes())
        self._z_cache.clear()
        if z is None:
            self.counts["seeker_timeouts"] += 1
        return z

    def _tick(self, k: int, order: list[int]) -> P.Tick | None:
        sc, core = self.sc, self.core
        t_start = self._now()
        if 0 <= self.k_done < k - 1:  # back from a stall: what the peers sent meanwhile
            self._catch_up(self.k_done, k - 1)
        self.k_done = k
        core.order = order
        z = self._measure(k)
        if z is not None:
            self.counts["measured"] += 1
        t_meas = self._now()
        core.start_tick(k, z)
        K = sc.scenario.n_steps
        dl = sc.timing.deadline_s
        seen = self.tick_seen.setdefault(k, set())
        # whom this agent waits for before planning (or reporting, on the final tick), and its
        # round, are the core's schedule (planner.coordination; the report waits for the agents
        # before it in order, as in the simulator, so the batches are the same)
        earlier = core.waits_for()
        rnd = core.round()
        nxt = self._pump(t_start + (rnd + 1) * dl, lambda: earlier <= seen)
        t_ready = self._now()
        had = set(seen)  # the earlier plans in hand when planning
        psi, data = core.decide() if k < K else core.report()
        self._send(k, data)
        t_sent = self._now()
        others = set(order) - {self.id}  # the end of the tick: every peer's packet of tick k
        if nxt is None:
            nxt = self._pump(t_start + (len(order) + 1) * dl, lambda: others <= seen)
        t_all = self._now()
        if k < K:  # why earlier plans were missing: late, sender lost, or never came
            for j in earlier - had:
                why = "late" if j in seen else ("lost" if j not in self.peers else "absent")
                self.counts["missed_plans_" + why] += 1
        core.end_tick()
        if k < K:
            self._prefetch(k + 1)
        for t in [t for t in self.tick_seen if t < k - 2]:
            del self.tick_seen[t]
        self.arrived = {s for s in self.arrived if s[1] >= k - STALE_TICKS}
        self._report(k, psi, (t_start, t_meas, t_ready, t_sent, t_all))
        return nxt

    def _report(self, k: int, psi, marks: tuple[float, ...]) -> None:
        core, K = self.core, self.sc.scenario.n_steps
        mean, cov = core.estimate()
        c = self.counts
        counters = {
            **core.counters(),
            **c,
            **{name: c[name] + v for name, v in self.pre.items()},  # in the callback too
            "rejected": c["rejected"] + self.pre["rejected"] + core.rejected,  # + after netem
            "dropped_tick": self.drops.counts.get("tick", 0),
            "dropped_seeker": self.drops.counts.get("seeker", 0),
            **self.plane_counters(),
        }
        X, W = (core.belief.particles() if k == K else None) or (None, None)  # None: no cloud
        rep = P.Report(
            i=self.id,
            k=k,
            state=tuple(float(v) for v in psi.state),
            outcome=-1 if psi.outcome is None else int(psi.outcome),
            plan=tuple(int(a) for a in psi.plan),
            decision_s=float(core.decision_time) if k < K else 0.0,
            fuse_s=tuple(float(v) for v in core.fuse_time),
            # wall-clock milestones of this tick, CLOCK_MONOTONIC seconds (one clock for every
            # process on a host): tick message handled, measurement back, earlier plans in,
            # own packet sent, all packets in, report sent
            timing=tuple(self.t0 + t for t in (*marks, self._now())),
            est=tuple(float(v) for v in mean),
            cov=tuple(float(v) for v in np.ravel(cov)),
            links=tuple(self.net.totals().items()),
            counters=tuple((name, int(v)) for name, v in counters.items()),
            # the final cloud follows in Cloud pieces, each acknowledged (:meth:`_send_cloud`)
        )
        if k == K:
            cloud = (
                []
                if X is None
                else P.cloud_pieces(
                    np.asarray(X, np.float64).tobytes(), np.asarray(W, np.float64).tobytes()
                )
            )
            self._final(rep, cloud)
        self._put_control(rep)

    def _put_control(self, m) -> None:
        """A sealed Hello, Report or Back on this agent's report key (counted)."""
        data = self.seal.seal(P.key(self.swarm, "report", self.id), m)
        self._count("control", len(data))
        self.rep.put(data)

    def _count(self, plane: str, nbytes: int) -> None:
        c = self.sent_app[plane]
        c[0] += 1
        c[1] += nbytes

    def plane_counters(self) -> dict[str, int]:
        """``app_<plane>_messages`` / ``_bytes`` (what this agent sent, as it counts it),
        ``psi_bytes`` (its Psi payload) and, for TCP planes, ``wire_<plane>_bytes_sent``,
        ``_bytes_received`` and ``_segments_sent`` (the kernel's, :mod:`agents.wire`)."""
        out = {"psi_bytes": self.psi_bytes}
        for plane, (msgs, nbytes) in self.sent_app.items():
            out[f"app_{plane}_messages"], out[f"app_{plane}_bytes"] = msgs, nbytes
        if self.wire is not None:
            for plane, c in self.wire.sample().items():
                for name, v in c.items():
                    out[f"wire_{plane}_{name}"] = v
        return out

    # -- the final belief: Cloud pieces, stop-and-wait ----------------------------------------
    def _final(self, report: P.Report | None, cloud: list[tuple[bytes, bytes]]) -> None:
        """The final Report (None before it) and its cloud's pieces, sent after it, each a
        query on seeker/<id> that the world answers with Got (stop-and-wait)."""
        self.final_report, self.cloud = report, cloud
        self.cloud_next = 0  # the piece to send (len(cloud): all acknowledged)
        self.cloud_asking = False  # a piece's query is out
        self.cloud_sent_at = 0.0

    def _cloud_wait_s(self) -> float:
        """How long one piece's query waits for the world's Got: a slow link may hold a
        message back for up to a lease without being dead."""
        return max(SEEKER_TIMEOUT_S, 2 * self.lease_s)

    def _send_cloud(self) -> None:
        """Send the next piece of the final cloud if none is out (a piece whose query ended
        without a Got is sent again, at most every CLOUD_RESEND_S)."""
        if self.final_report is None or self.cloud_asking or self.cloud_next >= len(self.cloud):
            return
        now = time.monotonic()
        if now - self.cloud_sent_at < CLOUD_RESEND_S:
            return
        j = self.cloud_next
        X, W = self.cloud[j]
        ke = P.key(self.swarm, "seeker", self.id)
        payload = self.seal.seal(ke, P.Cloud(self.id, j, len(self.cloud), X, W))

        def on_reply(reply: zenoh.Reply) -> None:  # a Zenoh thread: hand over, never raise
            if reply.ok is not None:
                self.inbox.put(("got", 0.0, ke, reply.ok.payload.to_bytes()))

        self.cloud_asking, self.cloud_sent_at = True, now
        self._count("control", len(payload))
        self.s.get(
            ke,
            zenoh.handlers.Callback(on_reply, lambda: self.inbox.put(("cloud_end", 0.0, ke, b""))),
            payload=payload,
            timeout=self._cloud_wait_s(),
        )

    def _got(self, data: bytes) -> None:
        """The world's Got: the piece is in (the next goes when this query ends); if the world
        has no final Report of this agent, it is sent again."""
        ke = P.key(self.swarm, "seeker", self.id)
        try:
            m = self.seal.open(ke, data, (P.Got,))
        except P.MessageError:
            self.drops.add("seeker")
            return
        if m.i != self.id:
            self.drops.add("seeker")
            return
        if m.piece == self.cloud_next:
            self.cloud_next += 1
            self.cloud_sent_at = 0.0  # the next piece goes at once
            if not m.report and self.cloud_next == len(self.cloud) and self.final_report:
                self._put_control(self.final_report)  # lost (the world's Got of the last piece)

    def _back(self, k: int) -> None:
        """Tell the world, authenticated, that this agent is up and saw tick k without itself
        in the order (its liveliness token alone does not bring it back)."""
        self._put_control(P.Back(self.id, k))

    # -- catch-up: each agent serves its own recent packets; a rejoined agent asks for them ---
    def _send(self, k: int, data: bytes) -> None:
        """Publish this tick's packet and keep it for catch-up queries (the last
        CATCHUP_TICKS ticks)."""
        self.pub.put(data)
        self._count("radio", len(data))
        self.psi_bytes += len(data)
        with self._sent_lock:
            self.sent[k] = data
            self.sent.pop(k - P.CATCHUP_TICKS, None)

    def _on_history(self, query: zenoh.Query) -> None:
        """A peer's Catchup: one reply per kept packet in its tick range (Zenoh thread)."""
        try:
            ke = str(query.key_expr)
            data = query.payload.to_bytes() if query.payload is not None else b""
            m = self.seal.open(ke, data, (P.Catchup,))
            if m.i == self.id or m.i >= self.n or m.k_to < m.k_from:
                raise P.MessageError("not a peer's catch-up")
            with self._sent_lock:
                kept = [self.sent[t] for t in sorted(self.sent) if m.k_from <= t <= m.k_to]
            mine = P.key(self.swarm, "history", self.id)
            for packet in kept[: P.CATCHUP_TICKS]:
                query.reply(mine, packet)  # blocking, bounded by wait_before_close: with
                # DROP a burst of replies lost some on an idle loopback link
                self._count("radio", len(packet))  # (a Zenoh thread: counts may lag)
        except Exception:  # a query that cannot be answered is dropped, never a crash
            self.drops.add("history")

    def _catch_up(self, k_from: int, k_to: int) -> None:
        """Ticks k_from..k_to missed: ask every peer for its packets of them
        (:class:`agents.catchup.Gaps` keeps the books). :meth:`_caught_up` admits the
        replies, :meth:`_asked` goes on when a query ends, :meth:`_ask_gaps` asks again."""
        self.gaps.open(k_from, k_to, time.monotonic())
        self._ask_gaps()

    def _ask_gaps(self) -> None:
        """Send the catch-up queries that are due (non-blocking: replies and each query's
        end come through the inbox)."""
        for j, lo, hi in self.gaps.due(time.monotonic()):
            self._ask(j, lo, hi)

    def _ask(self, j: int, k_from: int, k_to: int) -> None:
        """One Catchup query to peer j's history queryable: its replies (at most
        CATCHUP_TICKS; more are counted ``catchup_rejected``), then its end, to the inbox."""
        ke = P.key(self.swarm, "history", j)
        n = itertools.count()

        def on_reply(reply: zenoh.Reply) -> None:  # a Zenoh thread: hand over, never raise
            if reply.ok is None:
                return
            if next(n) >= P.CATCHUP_TICKS:
                self.inbox.put(("history", 0.0, "", b""))  # refused (no such key)
            else:
                self.inbox.put(
                    ("history", 0.0, str(reply.ok.key_expr), reply.ok.payload.to_bytes())
                )

        self._count("radio", 0)
        self.h.get(
            ke,
            zenoh.handlers.Callback(on_reply, lambda: self.inbox.put(("asked", 0.0, ke, b""))),
            payload=self.seal.seal(ke, P.Catchup(self.id, k_from, k_to)),
            timeout=CATCHUP_REPLY_S,
            consolidation=zenoh.ConsolidationMode.NONE,  # every reply, not one per key
        )

    def _caught_up(self, ke: str, data: bytes) -> None:
        """A catch-up reply, admitted as a Psi of its key's agent: strictly decoded and
        authenticated (tick within the range asked of that agent), its sender the key's; a
        (sender, tick) already admitted (live or caught up) is skipped. Counted: ``caught_up``
        (handed to the core, fused at its next fusion) and ``catchup_rejected``. Replies skip
        netem: they are retransmissions of what the stall kept this agent from receiving."""
        j = P.agent_id_from_key(ke, self.n)
        g = self.gaps.get(j)
        if g is None:
            self.counts["catchup_rejected"] += 1
            return
        try:
            psi = self.core.codec.decode(data, ticks=(g.lo, g.hi))
        except PacketError:
            self.counts["catchup_rejected"] += 1
            return
        if psi.sender != j:
            self.counts["catchup_rejected"] += 1
            return
        self.gaps.served(j, psi.tick)
        if (j, psi.tick) not in self.had:
            self.had.add((j, psi.tick))
            self.core.receive(psi)
            self.counts["caught_up"] += 1

    def _asked(self, ke: str) -> None:
        """A catch-up query ended (all replies in, or its timeout): :meth:`Gaps.ended`."""
        self.gaps.ended(P.agent_id_from_key(ke, self.n), time.monotonic())

    def close(self) -> None:
        for d in (self.token, self.radio_token, self.history, *self.subs):
            if d is None:
                continue
            with contextlib.suppress(Exception):
                d.undeclare()


def main(
    sc: Scenario,
    seed: int,
    agent_id: int,
    n_agents: int,
    swarm: str,
    conf: zenoh.Config,
    netem_cfg: NetemConfig,
    key: bytes | None = None,
    connect_timeout: float = 10.0,
    endpoints: Sequence[str] = (),
    radio_conf: zenoh.Config | None = None,
    wire: WireCounter | None = None,
    radio_multicast: bool = False,
    lease_s: float = 1.0,
) -> int:
    """Run agent ``agent_id`` to the world's stop tick; returns the exit code. ``radio_conf``
    opens the radio plane's session of its own (else it shares ``conf``'s); with
    ``radio_multicast`` it is a UDP multicast group (nothing but subscribers declared on it).
    ``lease_s``: the control plane's Zenoh lease (``conf`` has it), for the waits it bounds."""
    name = f"lmswarm agent {agent_id}"
    linger.for_this_process()  # no TCP link's close may block Zenoh's RX threads
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        msg = str(e).split(" at /")[0]
        print(f"{name}: cannot open the Zenoh session: {msg}", file=sys.stderr)
        return 2
    with session, contextlib.ExitStack() as stack:
        radio = None
        if radio_conf is not None:
            try:
                radio = stack.enter_context(zenoh.open(radio_conf))
            except zenoh.ZError as e:
                msg = str(e).split(" at /")[0]
                print(f"{name}: cannot open the radio plane's session: {msg}", file=sys.stderr)
                return 2
        proc = AgentProcess(
            session,
            sc,
            seed,
            agent_id,
            n_agents,
            swarm,
            netem_cfg,
            key,
            radio=radio,
            wire=wire,
            multicast=radio_multicast,
            lease_s=lease_s,
        )
        try:
            return proc.run(connect_timeout, endpoints)
        except KeyboardInterrupt:
            return 130
        except AgentError as e:
            print(f"{name}: {e}", file=sys.stderr)
            return 1
        finally:
            proc.close()
