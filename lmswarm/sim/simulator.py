"""In-process swarm simulation: a world and N agent cores on one virtual clock, their packets
carried as bytes through the netem link model (``comms.netem``; ``perfect`` links deliver
everything at once).

:class:`Simulation` is the tick driver: iterate it (``for tick in sim``) or call
:meth:`Simulation.step` to run one tick at a time, and read the agents' beliefs, plans and the
tick's packets between ticks; :meth:`Simulation.result` is the run's :class:`RunResult`.
:func:`simulate` runs a Simulation to the end. An external driver (e.g. a learning
environment) may fly its own action for an agent in a tick (``step(actions={i: a})``) and
read what a policy observes: poses, beliefs, last measurements, peers' packets with their age,
the planner's own choice (:meth:`Simulation.expert_actions`) and the planner's safe actions
(:meth:`Simulation.safe_mask`). With no override the run is the same, bit for bit, however
much it is inspected.

Tick k = 0..n_steps: every agent measures at s_k (from k = 1), then the agents decide in
coordination order, each receiving the packets of the agents before it first (eq. 13); the
remaining packets of the tick are delivered, every agent fuses, metrics are recorded, and
the agents fly their first actions. The last tick only exchanges measurements, so a run of
n_steps steps has n_steps decisions and n_steps measurements per agent.
"""

from __future__ import annotations

import copy
import heapq
import itertools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from lmswarm.config import Scenario
from lmswarm.core.agent import AgentCore
from lmswarm.estimation.metrics import belief_entropy, swarm_rmse
from lmswarm.model import streams
from lmswarm.model.streams import link_seed
from lmswarm.model.world import World
from lmswarm.planning.coordination import swarm_information
from lmswarm.planning.horizon import candidate_plans
from lmswarm.sim.record import Recorder, RunResult
from lmswarm.wire.packets import Psi
from netem import Netem, NetemConfig, load_netem


@dataclass(frozen=True, slots=True)
class Sent:
    """A packet put on the air: ``sender``'s ``psi`` of tick ``psi.tick`` at virtual time
    ``t`` (s), ``nbytes`` on the wire."""

    t: float
    sender: int
    psi: Psi
    nbytes: int


@dataclass(frozen=True, slots=True)
class Delivered:
    """A copy handed to ``receiver``'s core at ``t`` (s; it arrived at ``t_arrival <= t``).
    ``psi`` is the decoded packet, None when the core rejected it (corrupted or forged);
    ``late``: it arrived after the end of the tick it was sent in."""

    t: float
    t_arrival: float
    sender: int
    receiver: int
    tick: int
    psi: Psi | None
    late: bool


@dataclass(frozen=True, slots=True)
class Tick:
    """What happened in tick ``k``: the packets sent (in send order) and the copies handed
    to the cores (in hand-over order; late ones of earlier ticks too)."""

    k: int
    sent: tuple[Sent, ...]
    delivered: tuple[Delivered, ...]


class BeliefView(NamedTuple):
    """An agent's belief now: position ``mean (2,)``, ``cov (2, 2)``, ``entropy`` (nats, as
    recorded) and ``cloud`` = (X (N, 3), W (N,)), or None for a belief with no cloud (IEKF)."""

    mean: np.ndarray
    cov: np.ndarray
    entropy: float
    cloud: tuple[np.ndarray, np.ndarray] | None


class PeerPacket(NamedTuple):
    """A peer's latest packet in an agent's hands and its ``age`` in ticks (next tick minus
    the packet's tick: 1 for a packet of the tick just run)."""

    psi: Psi
    age: int


class Simulation:
    """One seeded mission, run tick by tick; same (scenario, seed, run) gives identical
    results (arguments as :func:`simulate`).

    Packets travel as bytes through the netem link model (``netem``, default the scenario's
    ``comms.netem``) on a virtual clock: tick k starts at k * tick_s; the agent in position q
    of the coordination order plans once the tick's packets of the agents before it have
    arrived, or at its deadline t_k + (q + 1) * deadline_s, whichever is first; it sends its
    packet after its planning time (``timing.compute``); whatever arrives by the end of the
    tick is fused then, later arrivals in the tick they arrive. ``perfect`` links deliver
    everything at once, so the run equals lockstep perfect communication
    (:class:`lmswarm.sim.testing.Lockstep`).

    Coordination runs in rounds that each agent's core schedules (:meth:`AgentCore.round`,
    :meth:`AgentCore.waits_for`, :mod:`lmswarm.planning.coordination`); for ``sequential`` the
    round is the position q above. Each agent owns its processor: its planning time counts
    from its own t_plan, so agents of one round plan in parallel in virtual time however many
    cores run the simulation. ``counters`` gets ``tick_latency_s`` (K,) (the tick's last plan
    sent, from the tick start) and ``rounds`` (K,); with ``score_plans``, ``plan_information``
    (K,): the information of all the tick's plans together, I(R; Z^1..Z^n) in nats, on agent
    0's belief at the end of the tick (:func:`lmswarm.planning.coordination.swarm_information`,
    its own random stream), one yardstick for every coordination mode.

    State between ticks: ``k`` is the next tick to run (0..K; K + 1 when done), ``agents``
    the n cores (read-only to a driver), ``world``, ``net`` the link model, ``record`` the
    :class:`Recorder` (rows 0..k-1 filled), ``last`` the :class:`Tick` just run (None before
    the first).
    """

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        run: int = 0,
        progress: Callable[[int, int], None] | None = None,
        netem: NetemConfig | None = None,
        score_plans: bool = False,
        observe: Callable[[int, list[AgentCore]], None] | None = None,
    ):
        self._t_start = time.perf_counter()
        sc = self.scenario = scenario
        self.seed, self.run = int(seed), int(run)
        self.world = World(sc, seed, run)
        s0 = self.world.initial_states()
        self.n, self.K = len(s0), sc.scenario.n_steps
        self.order = list(range(self.n))
        init = {i: s0[i] for i in range(self.n)}
        self.agents = [AgentCore(i, sc, s0[i], seed, self.order, run, init) for i in range(self.n)]
        cfg = netem if netem is not None else load_netem(sc.comms.netem)
        self.net = Netem(cfg, self.n, link_seed(seed, run))
        self.record = Recorder.of(sc, self.n)
        self.k = 0
        self.last: Tick | None = None
        self._progress = progress
        self._observe = observe  # observe(k, agents) after tick k: read-only (a recording)
        self._score_plans = bool(score_plans)
        self._inbox: list[list] = [[] for _ in range(self.n)]  # heaps of (t, n, sender, tick, b)
        self._counter = itertools.count()
        self._bytes_sent = 0  # Psi bytes put on the air, one count per broadcast
        self._tick_latency = np.zeros(self.K)  # virtual s from tick start to its last plan sent
        self._rounds = np.zeros(self.K, dtype=np.int64)  # coordination rounds of each tick
        self._plan_information = np.full(self.K, np.nan)
        self._score_rng = streams.generator(seed, run, streams.SCORE)
        # each agent's processor is busy until its last send: a chain whose rounds' deadlines
        # outlast the tick (16 rounds of 0.1 s in a 1 s tick) plans or reports when it is free
        self._t_free = np.full(self.n, -np.inf)
        self._sent: list[Sent] = []
        self._delivered: list[Delivered] = []
        self._result: RunResult | None = None
        # the packets of this tick decoded once for every receiver (their codecs are equal:
        # one scenario's L and key), bytes -> Psi; a packet that fails is decoded by each
        c0 = self.agents[0].codec
        self._one_codec = all(
            (a.codec.L, a.codec.key, a.codec.context) == (c0.L, c0.key, c0.context)
            for a in self.agents
        )
        self._decoded: dict[bytes, Psi] = {}

    # -- driving -------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Whether every tick 0..K has run."""
        return self.k > self.K

    def __iter__(self) -> Simulation:
        return self

    def __next__(self) -> Tick:
        if self.done:
            raise StopIteration
        return self.step()

    def step(self, actions: Mapping[int, int] | None = None) -> Tick:
        """Run tick ``k`` and return what happened in it.

        ``actions`` {agent id: action index (0 straight, 1 -w, 2 +w)}: those agents fly that
        action at the end of this tick instead of their planner's (their planner does not
        run; the plan they send is ``(a,)``, see :meth:`AgentCore.decide`). Only for a
        decision tick k < K (tick K is the report).
        """
        if self.done:
            raise RuntimeError(f"Simulation.step(): the run is over (ticks 0..{self.K} ran)")
        k, K, tm, rec = self.k, self.K, self.scenario.timing, self.record
        actions = self._checked(actions)
        world, agents, order = self.world, self.agents, self.order
        self._sent, self._delivered, self._decoded = [], [], {}
        t0 = k * tm.tick_s
        for i, ag in enumerate(agents):
            ag.start_tick(k, world.measure(i, k, ag.s) if k >= 1 else None)
            rec.measured(k, i, ag.s, ag.outcome)
        t_last = self._exchange(k, t0, actions)
        for i in order:  # the rest of the tick's packets
            self._deliver_rest(i, k, t0 + tm.tick_s)
            agents[i].end_tick()
            rec.estimated(k, i, *agents[i].estimate(), agents[i].fuse_time)
        if k < K:
            self._tick_latency[k] = t_last - t0
            self._rounds[k] = agents[0].schedule.n_rounds
            cloud = agents[0].belief.particles() if self._score_plans else None
            if cloud is not None:  # I(R; every plan of tick k) on agent 0's belief after it
                X, W = cloud  # (a Gaussian belief has no cloud: its ticks stay NaN)
                args = (X, W, rec.states[k], rec.plans[k], self.scenario.dynamics)
                self._plan_information[k] = swarm_information(world.model, *args, self._score_rng)
        if self._observe is not None:
            self._observe(k, agents)
        if self._progress is not None:
            self._progress(k, K)
        self.k += 1
        self.last = Tick(k, tuple(self._sent), tuple(self._delivered))
        return self.last

    def run_to_end(self) -> RunResult:
        """Run the remaining ticks; the run's :meth:`result`."""
        for _ in self:
            pass
        return self.result()

    def result(self) -> RunResult:
        """The run's :class:`RunResult` (what :func:`simulate` returns), once every tick ran;
        made once (the final beliefs, counters and the ``filter.reference`` are read then)."""
        if not self.done:
            raise RuntimeError(
                f"Simulation.result() before the end: tick {self.k} of 0..{self.K} is next "
                "(iterate the simulation, or call run_to_end())"
            )
        if self._result is None:
            self._result = self._finish()
        return self._result

    # -- what a driver may read between ticks --------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """Every agent's state now, ``(n, 4)`` = [x, y, phi, fuel gamma] (s_k of the next tick)."""
        return np.array([ag.s for ag in self.agents])

    def belief(self, i: int) -> BeliefView:
        """Agent i's belief now (after the last tick's fusion)."""
        ag = self.agents[i]
        mean, cov = ag.estimate()
        return BeliefView(mean, cov, float(belief_entropy(cov)), ag.belief.particles())

    def last_measurement(self, i: int) -> tuple[int, np.ndarray] | None:
        """Agent i's quantized measurement of the last tick, as recorded: (outcome index of
        the quantizer, eq. 20; the pose (3,) it was taken at), or None (none: tick 0)."""
        k = self.k - 1
        if k < 1 or self.record.outcomes[k, i] < 0:
            return None
        return int(self.record.outcomes[k, i]), self.record.states[k, i, :3].copy()

    def peers(self, i: int) -> dict[int, PeerPacket]:
        """The latest packet agent i holds from each peer, with its age, by peer id."""
        return {j: PeerPacket(p, self.k - p.tick) for j, p in self.agents[i].latest().items()}

    def plans(self) -> np.ndarray:
        """The plans of the last decision tick, ``(n, T)`` int, -1 padded (as recorded; all
        -1 before the first tick)."""
        if self.k == 0:
            return np.full_like(self.record.plans[0], -1)
        return self.record.plans[min(self.k, self.K) - 1].copy()

    @property
    def rmse(self) -> np.ndarray:
        """Swarm RMSE of ticks 0..k-1, ``(k,)``, equal to the run's ``rmse[:k]``."""
        return swarm_rmse(self.record.est[: self.k], self.world.r)

    @property
    def entropy(self) -> np.ndarray:
        """Each agent's position entropy of ticks 0..k-1, ``(k, n)`` nats, equal to the
        run's ``entropy[:k]`` (the summary's entropy is the last row's mean)."""
        return belief_entropy(self.record.cov[: self.k])

    def safe_mask(self) -> np.ndarray:
        """``(n, 3)`` bool: the actions of the next tick that start one of the receding-horizon
        planner's candidate plans from each agent's state (:func:`candidate_plans`: every
        planned position inside the area, fuel >= 0, a turn circle fitting at the end; with
        its fallbacks, so a row is never all False)."""
        T, dyn = self.scenario.planner.horizon, self.scenario.dynamics
        mask = np.zeros((self.n, 3), dtype=bool)
        for i, ag in enumerate(self.agents):
            mask[i, np.unique(candidate_plans(ag.s, T, dyn)[0][:, 0])] = True
        return mask

    def expert_plans(self) -> np.ndarray:
        """``(n, T)`` int, -1 padded: the plans every agent's own method would send in the
        next tick with no action overridden. The tick is run on a copy of the simulation
        (its world draws, links and planning streams copied), so this costs one tick and
        changes nothing in this one. Only before a decision tick (k < K)."""
        if self.k >= self.K:
            raise RuntimeError(f"Simulation.expert_plans(): tick {self.k} makes no decision")
        twin = self._copy()
        twin.step()
        return twin.record.plans[self.k].copy()

    def expert_actions(self) -> np.ndarray:
        """``(n,)`` int: the first action of :meth:`expert_plans`, what each agent's planner
        would fly in the next tick."""
        return self.expert_plans()[:, 0].astype(np.int64)

    # -- the tick's exchange (a subclass may carry packets otherwise) ---------------------------
    def _exchange(self, k: int, t0: float, actions: Mapping[int, int]) -> float:
        """Every agent decides (k < K) or reports (k = K) and sends; returns the virtual time
        the tick's last plan was sent."""
        tm, rec, agents, order = self.scenario.timing, self.record, self.agents, self.order
        first: dict[tuple[int, int], float] = {}  # first arrival of this tick's packet j -> i
        positions = rec.states[k, :, :2]
        # the rounds of coordinate descent (eq. 14), as each core schedules them: an agent
        # plans once the packets it waits for have arrived, or at its round's deadline; every
        # agent owns its processor (it sends after its own planning time from its own t_plan)
        rounds = {i: agents[i].round() for i in order}
        turn = sorted(order, key=lambda i: (rounds[i], order.index(i)))
        t_last = t0
        inbox, counter, t_free = self._inbox, self._counter, self._t_free
        for i in turn:  # on the report tick (k = K) the core schedules the chain of order
            ag = agents[i]
            if k < self.K:
                arr = [first.get((j, i), np.inf) for j in ag.waits_for()]
                t_plan = min(t0 + (rounds[i] + 1) * tm.deadline_s, max([t0, *arr]))
                t_plan = max(t_plan, t_free[i])
                self._deliver(i, t_plan)
                psi, data = ag.decide(actions.get(i))
                rec.planned(k, i, psi.plan, ag.decision_time)
                if tm.compute == "measured":
                    c = ag.decision_time
                else:
                    c = ag.decision_cpu if tm.compute == "cpu" else tm.compute_s
                t_send = t_plan + c
                t_last = max(t_last, t_send)
            else:
                t_send = max(t0, t_free[i])
                self._deliver(i, t_send)
                psi, data = ag.report()
            t_free[i] = t_send
            others = [j for j in order if j != i]
            self._put(t_send, i, psi, data)
            for d in self.net.send(t_send, i, data, others, positions):
                heapq.heappush(inbox[d.receiver], (d.t_arrival, next(counter), i, k, d.data))
                key = (i, d.receiver)
                first[key] = min(first.get(key, np.inf), d.t_arrival)
        return t_last

    def _deliver_rest(self, i: int, k: int, t_end: float) -> None:
        """Hand agent i what has arrived by the end of tick k (``t_end``)."""
        self._deliver(i, t_end)

    def _deliver(self, i: int, t: float) -> None:
        """Hand agent i every copy in its inbox that arrived by ``t``."""
        box, tick_s = self._inbox[i], self.scenario.timing.tick_s
        while box and box[0][0] <= t:
            t_arr, _, sender, tick, data = heapq.heappop(box)
            late = t_arr > (tick + 1) * tick_s
            if late:
                self.net.mark_late(sender, i)
            self._hand(t, t_arr, sender, i, tick, data, late)

    def _hand(
        self, t: float, t_arr: float, sender: int, i: int, tick: int, data: bytes, late: bool
    ) -> None:
        ag = self.agents[i]
        psi = self._decoded.get(data) if self._one_codec else None
        if psi is None:
            psi = ag.receive_bytes(data)
            if psi is not None and self._one_codec:
                self._decoded[data] = psi
        else:  # what receive_bytes does with the bytes it decodes
            ag.receive(psi)
        self._delivered.append(Delivered(t, t_arr, sender, i, tick, psi, late))

    def _put(self, t: float, i: int, psi: Psi, data: bytes) -> None:
        self._bytes_sent += len(data)
        self._sent.append(Sent(t, i, psi, len(data)))

    def _link_totals(self) -> dict[str, int]:
        return self.net.totals()

    # -- internals -----------------------------------------------------------------------------
    def _checked(self, actions: Mapping[int, int] | None) -> dict[int, int]:
        if not actions:
            return {}
        if self.k == self.K:
            raise ValueError(f"tick {self.K} is the final report: no action to fly")
        out = {}
        for i, a in actions.items():
            if not 0 <= int(i) < self.n:
                raise ValueError(f"actions: no agent {i!r} (ids 0..{self.n - 1})")
            if int(a) not in (0, 1, 2):
                raise ValueError(f"actions[{i}] must be 0, 1 or 2 (straight, -w, +w), not {a!r}")
            out[int(i)] = int(a)
        return out

    def _copy(self) -> Simulation:
        """An independent copy for a look-ahead: the read-only parts (scenario, models,
        codecs, methods) shared, the rest (beliefs, streams, links, inboxes) copied."""
        memo: dict[int, object] = {id(self._progress): None, id(self._observe): None}
        memo[id(self.scenario)] = self.scenario  # a look-ahead reports and records nothing
        for ag in self.agents:
            for shared in (ag.model, ag.codec, ag.method, ag.sc):
                memo[id(shared)] = shared
        memo[id(self.world.model)] = self.world.model
        return copy.deepcopy(self, memo)

    def _finish(self) -> RunResult:
        sc, world, rec = self.scenario, self.world, self.record
        ref = {}
        if sc.filter.reference == "grid":  # the exact Bayes reference on the same data
            from lmswarm.estimation.reference import run_reference

            args = (sc.prior, sc.dynamics.area, sc.filter.lik_floor)
            ref = run_reference(
                world.model, rec.states[1:, :, :3], rec.outcomes[1:], rec.est[-1], world.r, *args
            )
        for i, a in enumerate(self.agents):
            rec.belief(i, *(a.belief.particles() or (None, None)))  # None: no cloud (the IEKF)
            rec.counted(i, a.counters())
        beliefs = [a.belief.counters() for a in self.agents]
        return rec.result(
            world,
            self.seed,
            self.run,
            sc,
            time.perf_counter() - self._t_start,
            {
                "resamples": int(sum(b.get("resamples", 0) for b in beliefs)),
                "mh_acceptance": float(np.mean([b.get("mh_acceptance", 0.0) for b in beliefs])),
                "links": self._link_totals(),
                "bytes_sent": self._bytes_sent,
                **ref,
                "tick_latency_s": [float(v) for v in self._tick_latency],
                "rounds": [int(v) for v in self._rounds],
                **(
                    {"plan_information": [float(v) for v in self._plan_information]}
                    if self._score_plans
                    else {}
                ),
            },
        )


def simulate(
    scenario: Scenario,
    seed: int,
    run: int = 0,
    progress: Callable[[int, int], None] | None = None,
    netem: NetemConfig | None = None,
    score_plans: bool = False,
    observe: Callable[[int, list[AgentCore]], None] | None = None,
) -> RunResult:
    """Run one seeded mission to the end (a :class:`Simulation`; see it for the model of
    time, links and coordination); same (scenario, seed, run) gives identical results.
    ``progress(k, K)`` is called after each tick k, ``observe(k, agents)`` (read-only: e.g. a
    recording of every tick's clouds) just before it."""
    return Simulation(scenario, seed, run, progress, netem, score_plans, observe).run_to_end()
