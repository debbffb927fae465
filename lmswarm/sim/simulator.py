"""In-process swarm simulation: a world and N agent cores in lockstep, perfect communication.

Tick k = 0..n_steps: every agent measures at s_k (from k = 1), then the agents decide in
coordination order, each receiving the packets of the agents before it first (eq. 13); the
remaining packets of the tick are delivered, every agent fuses, metrics are recorded, and
the agents fly their first actions. The last tick only exchanges measurements, so a run of
n_steps steps has n_steps decisions and n_steps measurements per agent.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable

import numpy as np

from lmswarm.config import Scenario
from lmswarm.core.agent import AgentCore
from lmswarm.model import streams
from lmswarm.model.streams import link_seed
from lmswarm.model.world import World
from lmswarm.planning.coordination import swarm_information
from lmswarm.sim.record import Recorder, RunResult
from netem import Netem, NetemConfig, load_netem


def simulate(
    scenario: Scenario,
    seed: int,
    run: int = 0,
    progress: Callable[[int, int], None] | None = None,
    netem: NetemConfig | None = None,
    score_plans: bool = False,
    observe: Callable[[int, list[AgentCore]], None] | None = None,
) -> RunResult:
    """Run one seeded mission; same (scenario, seed, run) gives identical results.

    Packets travel as bytes through the netem link model (``netem``, default the scenario's
    ``comms.netem``) on a virtual clock: tick k starts at k * tick_s; the agent in position q
    of the coordination order plans once the tick's packets of the agents before it have
    arrived, or at its deadline t_k + (q + 1) * deadline_s, whichever is first; it sends its
    packet after its planning time (``timing.compute``); whatever arrives by the end of the
    tick is fused then, later arrivals in the tick they arrive. ``perfect`` links deliver
    everything at once, so the run equals lockstep perfect communication.

    Coordination runs in rounds that each agent's core schedules (:meth:`AgentCore.round`,
    :meth:`AgentCore.waits_for`, :mod:`lmswarm.planning.coordination`); for ``sequential`` the round
    is the position q above. Each agent owns its processor: its planning time counts from its
    own t_plan, so agents of one round plan in parallel in virtual time however many cores run
    the simulation. ``counters`` gets ``tick_latency_s`` (K,) (the tick's last plan sent,
    from the tick start) and ``rounds`` (K,); with ``score_plans``, ``plan_information``
    (K,): the information of all the tick's plans together, I(R; Z^1..Z^n) in nats, on agent
    0's belief at the end of the tick (:func:`lmswarm.planning.coordination.swarm_information`, its
    own random stream), one yardstick for every coordination mode. ``observe(k, agents)`` is
    called at the end of every tick (read-only: e.g. a recording of every tick's clouds).
    """
    t_start = time.perf_counter()
    sc = scenario
    world = World(sc, seed, run)
    s0 = world.initial_states()
    n, K = len(s0), sc.scenario.n_steps
    order = list(range(n))
    init = {i: s0[i] for i in range(n)}
    agents = [AgentCore(i, sc, s0[i], seed, order, run, init) for i in range(n)]
    net = Netem(netem if netem is not None else load_netem(sc.comms.netem), n, link_seed(seed, run))
    tm = sc.timing

    rec = Recorder.of(sc, n)
    inbox: list[list] = [[] for _ in range(n)]  # heaps of (t_arrival, n, sender, tick, bytes)
    counter = itertools.count()
    bytes_sent = 0  # Psi bytes put on the air, one count per broadcast
    tick_latency = np.zeros(K)  # virtual s from tick start to the tick's last plan sent
    rounds = np.zeros(K, dtype=np.int64)  # coordination rounds of each tick
    plan_information = np.full(K, np.nan)
    see = observe or (lambda k, agents: None)
    score_rng = streams.generator(seed, run, streams.SCORE)

    def deliver(i: int, t: float) -> None:
        box = inbox[i]
        while box and box[0][0] <= t:
            t_arr, _, sender, tick, data = heapq.heappop(box)
            if t_arr > (tick + 1) * tm.tick_s:
                net.mark_late(sender, i)
            agents[i].receive_bytes(data)

    # each agent's processor is busy until its last send: a chain whose rounds' deadlines
    # outlast the tick (16 rounds of 0.1 s in a 1 s tick) plans or reports when it is free
    t_free = np.full(n, -np.inf)
    for k in range(K + 1):
        t0 = k * tm.tick_s
        for i, ag in enumerate(agents):
            ag.start_tick(k, world.measure(i, k, ag.s) if k >= 1 else None)
            rec.measured(k, i, ag.s, ag.outcome)
        first: dict[tuple[int, int], float] = {}  # first arrival of this tick's packet j -> i
        positions = rec.states[k, :, :2]
        # the rounds of coordinate descent (eq. 14), as each core schedules them: an agent
        # plans once the packets it waits for have arrived, or at its round's deadline; every
        # agent owns its processor (it sends after its own planning time from its own t_plan)
        turn = sorted(order, key=lambda i: (agents[i].round(), order.index(i)))
        t_last = t0
        for i in turn:  # on the report tick (k = K) the core schedules the chain of order
            ag = agents[i]
            if k < K:
                arr = [first.get((j, i), np.inf) for j in ag.waits_for()]
                t_plan = min(t0 + (ag.round() + 1) * tm.deadline_s, max([t0, *arr]))
                t_plan = max(t_plan, t_free[i])
                deliver(i, t_plan)
                psi, data = ag.decide()
                rec.planned(k, i, psi.plan, ag.decision_time)
                c = {"measured": ag.decision_time, "cpu": ag.decision_cpu}.get(
                    tm.compute, tm.compute_s
                )
                t_send = t_plan + c
                t_last = max(t_last, t_send)
            else:
                t_send = max(t0, t_free[i])
                deliver(i, t_send)
                psi, data = ag.report()
            t_free[i] = t_send
            others = [j for j in order if j != i]
            bytes_sent += len(data)
            for d in net.send(t_send, i, data, others, positions):
                heapq.heappush(inbox[d.receiver], (d.t_arrival, next(counter), i, k, d.data))
                key = (i, d.receiver)
                first[key] = min(first.get(key, np.inf), d.t_arrival)
        for i in order:  # the rest of the tick's packets
            deliver(i, t0 + tm.tick_s)
            agents[i].end_tick()
            rec.estimated(k, i, *agents[i].estimate(), agents[i].fuse_time)
        if k < K:
            tick_latency[k] = t_last - t0
            rounds[k] = agents[0].schedule.n_rounds
            if score_plans:  # I(R; every plan of tick k) on agent 0's belief after the tick
                X, W = agents[0].belief.particles()
                plan_information[k] = swarm_information(
                    world.model, X, W, rec.states[k], rec.plans[k], sc.dynamics, score_rng
                )
        see(k, agents)
        if progress is not None:
            progress(k, K)

    ref = {}
    if sc.filter.reference == "grid":  # the exact Bayes reference on the same data
        from lmswarm.estimation.reference import run_reference

        args = (sc.prior, sc.dynamics.area, sc.filter.lik_floor)
        ref = run_reference(
            world.model, rec.states[1:, :, :3], rec.outcomes[1:], rec.est[-1], world.r, *args
        )
    for i, a in enumerate(agents):
        rec.belief(i, *(a.belief.particles() or (None, None)))  # None: no cloud (the IEKF)
        rec.counted(i, a.counters())
    beliefs = [a.belief.counters() for a in agents]
    return rec.result(
        world,
        seed,
        run,
        sc,
        time.perf_counter() - t_start,
        {
            "resamples": int(sum(b.get("resamples", 0) for b in beliefs)),
            "mh_acceptance": float(np.mean([b.get("mh_acceptance", 0.0) for b in beliefs])),
            "links": net.totals(),
            "bytes_sent": bytes_sent,
            **ref,
            "tick_latency_s": [float(v) for v in tick_latency],
            "rounds": [int(v) for v in rounds],
            **({"plan_information": [float(v) for v in plan_information]} if score_plans else {}),
        },
    )
