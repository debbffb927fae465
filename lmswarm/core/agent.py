"""The agent core: a sans-IO state machine that knows nothing of processes, sockets or clocks.

Per tick k the driver (simulator or process) calls, in order,

1. ``start_tick(k, z)`` - the agent is at s_k and hands in its own seeker reading z_k
   (``None`` at k = 0); it is quantized here, as every fused measurement is (eq. 20);
2. ``receive(psi)`` - any number of peers' packets, in any order, duplicates allowed; each
   (sender, tick) is fused once, late ones too (the emitter is static);
3. ``decide()`` - fuse what has arrived but this tick's packets of the peers it does not wait
   for, plan, and return this tick's Psi packet (eq. 13) with its wire bytes
   (:class:`Outgoing`, encoded once by the core's ``codec``); ``report()`` instead on the
   final tick K (measurement and state, no plan);
4. ``end_tick()`` - fuse the rest, and fly the first planned action (eq. 2).

What is fused when does not depend on the order or the moment packets arrive, given the set
that arrived by the end of the tick: a tick's packets of the peers the schedule does not wait
for are held to ``end_tick`` even when they came before ``decide`` (a race between processes),
and every batch is fused in the canonical order (tick, sender). So a swarm of processes and
the simulator fuse the same batches in the same order under perfect links, bit for bit.

The order is enforced (:class:`Phase`; the model is h11's connection state machine):

    IDLE --start_tick(k<K)--> PLANNING --decide--> SENT --end_tick--> BETWEEN (k < K)
    IDLE, BETWEEN --start_tick(K)--> REPORTING --report--> SENT --end_tick--> DONE

Any other call raises :class:`UsageError` naming the phase and the call; ticks increase (the
first may be any of 0..K, e.g. for an agent that joins late); ``receive`` is allowed in every
phase (packets arrive whenever they arrive), ``waits_for``/``round`` from ``start_tick`` to
``end_tick``, and ``propose`` (the planning step alone, repeatable) in PLANNING.

Planning is the method's (:mod:`lmswarm.planning.methods`, ``planner.method``): the core is the
planner's :class:`lmswarm.planning.methods.Context` (state, belief, schedule, peers' plans).

Coordination (``planner.coordination``, :mod:`lmswarm.planning.coordination`): after ``start_tick``
the core knows its round and which peers' plans of this tick it waits for
(:meth:`AgentCore.waits_for`, :meth:`AgentCore.round`); a driver delivers those packets (or
reaches the round's deadline) before ``decide``. ``sequential`` plans given the plans of the
agents before this one in ``order``; ``colored`` given those of its interacting neighbours of
earlier colours; ``jacobi`` given every interacting peer's plan predicted from its latest
packet of an earlier tick; ``independent`` given none; ``joint`` solves the whole swarm's plan
from every agent's known state and flies its own part. On the final tick (the report) the
schedule is the chain of ``order``: each agent's report waits for those of the agents before
it, so every driver fuses the same batches (the simulator delivers them in that order).
"""

from __future__ import annotations

import enum
import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from lmswarm.config import Scenario
from lmswarm.estimation.metrics import HEALTH
from lmswarm.model import streams
from lmswarm.model.dynamics import rollout_poses, step
from lmswarm.model.seeker import Measurement, SeekerModel
from lmswarm.planning import coordination, information, methods
from lmswarm.planning.methods import Belief
from lmswarm.wire.codec import Codec, PacketError
from lmswarm.wire.packets import Psi


class Phase(enum.Enum):
    """Where an :class:`AgentCore` is in its tick."""

    IDLE = "idle"  # built, no tick started: start_tick
    PLANNING = "planning"  # tick k < K started: decide
    REPORTING = "reporting"  # the final tick K started: report
    SENT = "sent"  # this tick's packet made: end_tick
    BETWEEN = "between"  # tick k < K ended: start_tick(k' > k)
    DONE = "done"  # the final tick ended


class UsageError(RuntimeError):
    """A call the core's phase does not allow (a driver's bug, not a network event)."""


class Outgoing(NamedTuple):
    """This tick's packet and its wire form (``codec.encode(psi)``, made once)."""

    psi: Psi
    data: bytes


class AgentCore:
    """One agent: belief, state, planner. ``order`` is the swarm's coordination order of ids.

    ``belief`` (default: the method's, :attr:`lmswarm.planning.methods.Method.belief`, on the
    agent's filter stream) starts the agent from a given belief, e.g. a benchmark's warmed-up cloud.
    """

    def __init__(
        self,
        agent_id: int,
        scenario: Scenario,
        s0: np.ndarray,
        seed: int,
        order: Sequence[int],
        run: int = 0,
        initial_states: dict[int, np.ndarray] | None = None,
        *,
        belief: Belief | None = None,
    ):
        self.id = int(agent_id)
        self.sc = scenario
        self.order = [int(i) for i in order]
        self.model = SeekerModel(scenario.seeker, scenario.quantizer, scenario.prior)
        information.warm_kernels(self.model)  # the first decision costs what the others do
        self.seed, self.run = int(seed), int(run)
        self.method = methods.get(scenario.planner.method)
        if belief is None:
            fl_rng = streams.generator(seed, run, streams.AGENT, self.id, streams.FILTER)
            belief = self.method.belief.build(scenario, self.model, fl_rng)
        self.belief: Belief = belief
        self.phase = Phase.IDLE
        self.K = scenario.scenario.n_steps  # the final (report) tick
        self.rng_plan = streams.generator(seed, run, streams.AGENT, self.id, streams.PLANNER)
        self.s = np.asarray(s0, dtype=float).copy()
        self.k = -1
        self.outcome: int | None = None
        self.plan: tuple[int, ...] = ()
        self.plan_value = float("nan")  # the planner's value of its plan, nats (NaN: none)
        self.decision_time = 0.0  # wall time of the last planning step, s
        self.decision_cpu = 0.0  # process CPU time of the last planning step, s
        self.fuse_time = [0.0, 0.0]  # wall time fusing before planning and at the tick's end
        self._action: int | None = None
        self._seen: set[tuple[int, int]] = set()
        # (tick, sender, pose, o, tick of the packet that carried it: its own or a later one's
        # redundancy window)
        self._pending: list[tuple[int, int, np.ndarray, int, int]] = []
        self._current: dict[int, Psi] = {}  # peers' packets of this tick
        self._last: dict[int, Psi] = {}  # latest packet of each peer
        self._initial = {int(j): np.asarray(v, float) for j, v in (initial_states or {}).items()}
        self._packets_seen: set[tuple[int, int]] = set()
        self._history: list[tuple[int, int, tuple[float, float, float]]] = []
        self.codec = Codec(self.model.L, scenario.comms.key_bytes)
        self.window = scenario.comms.window
        self.seq = 0
        self.fused = 0
        self.duplicates = 0  # packets seen before (duplicated or replayed)
        self.rejected = 0  # packets that failed to decode or authenticate
        self.recovered = 0  # measurements fused from peers' redundancy windows
        self.missed_plans = 0  # earlier agents' plans not in hand when this agent planned
        self.searches = 0  # decisions taken by the search objective (no information in reach)
        self.schedule = coordination.schedule("independent", self.order)  # set per tick
        self._older: dict[int, Psi] = {}  # each peer's packet before its latest

    # -- phases ------------------------------------------------------------------------------
    def _expect(self, call: str, *allowed: Phase) -> None:
        if self.phase not in allowed:
            raise UsageError(
                f"AgentCore.{call} in phase {self.phase.name} (tick {self.k}); allowed in "
                + ", ".join(p.name for p in allowed)
            )

    # -- events ------------------------------------------------------------------------------
    def start_tick(self, k: int, z: Measurement | None) -> None:
        """Tick k begins at s_k with this agent's reading z_k (None: none, e.g. at k = 0)."""
        self._expect("start_tick()", Phase.IDLE, Phase.BETWEEN)
        k = int(k)
        if not (self.k < k <= self.K):
            raise UsageError(
                f"AgentCore.start_tick({k}) after tick {self.k}: ticks increase, up to K = {self.K}"
            )
        self.k = k
        self.phase = Phase.PLANNING if k < self.K else Phase.REPORTING
        self._current = {}
        self.plan = ()
        self.schedule = self._schedule()
        if z is None:
            self.outcome = None
        else:
            self.outcome = self.model.quantize(z, float(self.s[2]))
            self._seen.add((self.id, self.k))
            self._pending.append((self.k, self.id, self.s[:3].copy(), self.outcome, self.k))
            x, y, phi = float(self.s[0]), float(self.s[1]), float(self.s[2])
            self._history.append((self.k, self.outcome, (x, y, phi)))

    def receive_bytes(self, data: bytes) -> Psi | None:
        """A packet off the wire: decoded strictly; a bad one is counted and dropped (None)."""
        try:
            psi = self.codec.decode(data)
        except PacketError:
            self.rejected += 1
            return None
        self.receive(psi)
        return psi

    def receive(self, psi: Psi) -> None:
        if psi.sender == self.id:
            return
        if (psi.sender, psi.tick) in self._packets_seen:
            self.duplicates += 1
            return
        self._packets_seen.add((psi.sender, psi.tick))
        # each (sender, tick) measurement is fused once, from its packet or a later window
        if psi.outcome is not None and (psi.sender, psi.tick) not in self._seen:
            self._seen.add((psi.sender, psi.tick))
            pose = np.asarray(psi.state[:3], dtype=float)
            self._pending.append((psi.tick, psi.sender, pose, int(psi.outcome), psi.tick))
        for t, o, wpose in psi.window:
            if (psi.sender, t) not in self._seen:
                self._seen.add((psi.sender, t))
                wp = np.asarray(wpose, dtype=float)
                self._pending.append((t, psi.sender, wp, int(o), psi.tick))
                self.recovered += 1
        last = self._last.get(psi.sender)
        if last is None or psi.tick > last.tick:
            self._last[psi.sender] = psi
            if last is not None:
                self._older[psi.sender] = last
        if psi.tick == self.k:
            self._current[psi.sender] = psi

    def decide(self, action: int | None = None) -> Outgoing:
        """Fuse, plan from s_k (the method's planner) and return this tick's packet; the first
        action is flown at end_tick. Phase PLANNING (a tick k < K).

        ``action`` (an index into U, eq. 2) is an external driver's choice, e.g. a learned
        policy's: the planner does not run, the plan sent and flown is ``(action,)`` (peers
        predict it continued straight, as a random agent's). ``None``: the method plans."""
        self._expect("decide()", Phase.PLANNING)
        t0 = time.perf_counter()
        self._fuse(before_plan=True)
        self.fuse_time = [time.perf_counter() - t0, 0.0]
        if action is None:
            self.plan = self.propose()
        else:
            if int(action) not in (0, 1, 2):
                raise ValueError(f"action must be 0, 1 or 2 (straight, -w, +w), not {action!r}")
            self.plan = (int(action),)
            self.plan_value = float("nan")
            self.decision_time = self.decision_cpu = 0.0
        self._action = self.plan[0]
        return self._send()

    def propose(self) -> tuple[int, ...]:
        """The plan this agent would fly if it decided now, on what it has fused (phase
        PLANNING; no fusion, no packet, no phase change: ``decide`` is fuse + propose + send).
        Sets ``decision_time``/``decision_cpu`` and the plan's counters; benchmarks call it
        repeatedly on one belief."""
        self._expect("propose()", Phase.PLANNING)
        t0, c0 = time.perf_counter(), time.process_time()
        plan = self.method.plan(self)
        self.decision_time = time.perf_counter() - t0
        self.decision_cpu = time.process_time() - c0
        self.plan_value = plan.value
        self.searches += plan.searched
        return plan.actions

    def report(self) -> Outgoing:
        """Final-tick packet: the last measurement and state, no plan. Phase REPORTING."""
        self._expect("report()", Phase.REPORTING)
        t0 = time.perf_counter()
        self._fuse(before_plan=True)
        self.fuse_time = [time.perf_counter() - t0, 0.0]
        self.plan = ()
        self._action = None
        return self._send()

    def end_tick(self) -> None:
        """Fuse what arrived since the packet, and fly the first planned action. Phase SENT."""
        self._expect("end_tick()", Phase.SENT)
        t0 = time.perf_counter()
        self._fuse()
        self.fuse_time[1] = time.perf_counter() - t0
        if self._action is not None:
            self.s = step(self.s, self._action, self.sc.dynamics)
            self._action = None
        self.phase = Phase.DONE if self.k == self.K else Phase.BETWEEN

    # -- coordination ------------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        """This agent's counters, by the names of :data:`lmswarm.sim.record.PER_AGENT`, with its
        belief's contradiction counters (:data:`lmswarm.estimation.metrics.HEALTH`; zeros for the
        IEKF)."""
        health = self.belief.counters()
        return {
            "fused": self.fused,
            "missed_plans": self.missed_plans,
            "recovered": self.recovered,
            "rejected": self.rejected,
            "duplicates": self.duplicates,
            **{name: int(health.get(name, 0)) for name in HEALTH},
        }

    def waits_for(self) -> set[int]:
        """Peers whose packet of this tick to have in hand before ``decide`` or, on the final
        tick, ``report`` (the agents before this one in ``order``)."""
        self._expect("waits_for()", Phase.PLANNING, Phase.REPORTING, Phase.SENT)
        return self.schedule.waits_for(self.id)

    def round(self) -> int:
        """This agent's round in this tick: it plans (or reports) by
        ``t_k + (round + 1) * deadline_s``."""
        self._expect("round()", Phase.PLANNING, Phase.REPORTING, Phase.SENT)
        return self.schedule.round_of(self.id)

    def _schedule(self) -> coordination.Schedule:
        mode = self.sc.planner.coordination
        if self.k == self.K:  # the report: the chain of order, as the simulator delivers it
            return coordination.schedule("sequential", self.order)
        if mode not in coordination.GEOMETRIC:
            return coordination.schedule(mode, self.order)
        known = {j for j in self.order if j == self.id or j in self._last or j in self._initial}
        pos = {j: self.state_of(j)[:2] for j in known}
        return coordination.tick_schedule(self.sc, self.order, pos)

    def latest(self) -> dict[int, Psi]:
        """Each peer's latest packet in hand (highest tick), by sender id: a copy."""
        return dict(self._last)

    # -- estimates -----------------------------------------------------------------------------
    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Weighted mean position ``(2,)`` and covariance ``(2, 2)`` of this agent's belief
        (from one normalization of the weights where the belief has ``mean_cov``, as
        :class:`~lmswarm.estimation.filter.ParticleFilter` has: the same values)."""
        both = getattr(self.belief, "mean_cov", None)
        return both() if both is not None else (self.belief.mean(), self.belief.cov())

    # -- the planner's context (lmswarm.planning.methods.Context)
    # ---------------------------------------
    def planning_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """The belief for planning: its cloud ``X (N, 3)``, ``W (N,)`` if N <= plan_particles,
        else plan_particles equally weighted draws on the planning stream."""
        n = self.sc.planner.plan_particles
        cloud = self.belief.particles()
        if cloud is not None and n >= cloud[0].shape[0]:
            return cloud
        return self.belief.sample(n, self.rng_plan), np.full(n, 1.0 / n)

    def initial_states(self) -> np.ndarray:
        """Every agent's initial state ``(n, 4)`` (ids 0..n-1; this agent's current state for
        an id not given)."""
        n = max(self._initial) + 1 if self._initial else self.id + 1
        return np.array([self._initial.get(j, self.s) for j in range(n)])

    # -- internals -----------------------------------------------------------------------------
    def _send(self) -> Outgoing:
        window = (
            tuple(h for h in self._history if h[0] < self.k)[-self.window :] if self.window else ()
        )
        self.seq += 1
        psi = Psi(
            self.id,
            self.k,
            self.outcome,
            (float(self.s[0]), float(self.s[1]), float(self.s[2]), float(self.s[3])),
            self.plan,
            seq=self.seq - 1,
            window=window,
        )
        self.phase = Phase.SENT
        return Outgoing(psi, self.codec.encode(psi))

    def _fuse(self, before_plan: bool = False) -> None:
        """Fuse the pending measurements in one batch, in the canonical order (tick, sender),
        so the same set of arrivals gives the same floats whatever order the network delivered
        them in. ``before_plan`` (``decide``/``report``): this tick's packets (and their
        windows) from peers the schedule does not wait for stay pending until ``end_tick``:
        whether one came before this agent planned is a race (a one-round tick's packets are
        sent at once), and a batch split otherwise differs in the last bits (eq. 19 fused
        in two batches is not the same floats as in one; tempering and rejuvenation too)."""
        if not self._pending:
            return
        now, later = self._pending, []
        if before_plan:
            keep = self.schedule.waits_for(self.id) | {self.id}
            now = [e for e in self._pending if e[4] != self.k or e[1] in keep]
            later = [e for e in self._pending if e[4] == self.k and e[1] not in keep]
        self._pending = later
        if not now:
            return
        batch = sorted(now, key=lambda e: (e[0], e[1]))
        poses = np.array([e[2] for e in batch])
        outcomes = np.array([e[3] for e in batch], dtype=np.int64)
        self.belief.update(poses, outcomes)  # eq. 19 over every measurement that arrived
        self.fused += outcomes.size

    def fixed_poses(self, steps: int | None = None, count: bool = True) -> np.ndarray:
        """Poses of the plans this agent plans given this tick (eq. 14): the schedule's
        ``conditions_on``, e.g. the agents before this one for ``sequential``.

        A plan waited for that has not arrived, and every plan under ``jacobi``, is predicted
        (``comms.predict``) from the agent's latest packet of an earlier tick: ``shift`` flies
        that packet's plan on from where the agent should be now, padded with straight
        flight; ``straight`` flies straight from there; ``none`` leaves the agent out.
        ``steps`` (default the horizon T) extends every plan with straight flight; ``count``
        adds the plans waited for and missing to ``missed_plans``.
        """
        T = self.sc.planner.horizon if steps is None else steps
        waits = self.schedule.waits_for(self.id)
        S: list[np.ndarray] = []  # the peers' states (m, 4) and plans (m, T), rolled out at once
        plans: list[tuple[int, ...]] = []
        for j in self.schedule.conditions_on(self.id):
            psi = self._current.get(j) if j in waits else None
            if psi is not None and psi.plan:
                s, plan = np.asarray(psi.state, dtype=float), (tuple(psi.plan) + (0,) * T)[:T]
            else:
                if j in waits and count:
                    self.missed_plans += 1
                mode = self.sc.comms.predict
                last = self._last.get(j)
                if last is not None and last.tick >= self.k:  # predicted: an earlier tick's
                    last = self._older.get(j)
                    last = last if last is not None and last.tick < self.k else None
                if mode == "none" or (last is None and j not in self._initial):
                    continue
                s = self.state_of(j, last)
                lag = self.k - last.tick if last is not None else 0
                rest = last.plan[lag:] if (last is not None and mode == "shift") else ()
                plan = (tuple(rest) + (0,) * T)[:T]
            S.append(s)
            plans.append(plan)
        if not S:
            return np.empty((0, 3))
        return rollout_poses(np.array(S), np.array(plans), self.sc.dynamics)

    def state_of(self, j: int, psi: Psi | None = None) -> np.ndarray:
        """Agent j's state at this tick: its own, its packet's (``psi``, by default the newest
        in hand), or predicted along its plan."""
        if j == self.id:
            return self.s
        psi = psi or self._current.get(j) or self._last.get(j)
        if psi is None:  # never heard from: straight on from its initial state
            psi = Psi(j, 0, None, tuple(self._initial[j]))
        s = np.asarray(psi.state, dtype=float)
        for t in range(self.k - psi.tick):
            s = step(s, psi.plan[t] if t < len(psi.plan) else 0, self.sc.dynamics)
        return s
