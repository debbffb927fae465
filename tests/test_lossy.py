"""The simulator over netem links: perfect = lockstep, dedupe, rejects, windows, determinism."""

from __future__ import annotations

import numpy as np

from lmswarm.config import Scenario
from lmswarm.core.agent import AgentCore
from lmswarm.sim.simulator import simulate
from lmswarm.sim.testing import Lockstep
from lmswarm.wire.codec import Codec
from lmswarm.wire.packets import Psi
from netem import LinkConfig, NetemConfig, load_netem

SMALL = Scenario().replace(
    filter={"particles": 100}, planner={"plan_particles": 50}, scenario={"n_steps": 10}
)


def test_perfect_links_reproduce_lockstep_exactly():
    r = simulate(SMALL, 4, netem=load_netem("perfect"))
    ref = Lockstep(SMALL, 4).run_to_end()  # packets handed over in order, via bytes
    for name in ("states", "est", "cov", "plans", "outcomes", "particles", "weights", "rmse"):
        np.testing.assert_array_equal(getattr(r, name), getattr(ref, name), err_msg=name)
    assert r.counters["missed_plans"] == [0, 0, 0, 0]
    assert r.counters["missed_measurements"] == [0, 0, 0, 0]


def test_duplicated_packets_change_nothing():
    dup = NetemConfig(link=LinkConfig(duplicate=1.0))
    a = simulate(SMALL, 5, netem=load_netem("perfect"))
    b = simulate(SMALL, 5, netem=dup)
    np.testing.assert_array_equal(a.est, b.est)
    np.testing.assert_array_equal(a.states, b.states)
    assert b.counters["links"]["duplicated"] > 0
    assert sum(b.counters["duplicates"]) == b.counters["links"]["duplicated"]


def test_corrupted_packets_are_all_rejected():
    bad = NetemConfig(link=LinkConfig(corrupt=0.3))
    r = simulate(SMALL, 6, netem=bad)
    assert r.counters["links"]["corrupted"] > 10
    assert sum(r.counters["rejected"]) == r.counters["links"]["corrupted"]


def test_loss_costs_plans_and_the_window_recovers_measurements():
    lossy = load_netem("lossy-30")
    r0 = simulate(SMALL, 7, netem=lossy)
    r4 = simulate(SMALL.replace(comms={"window": 4}), 7, netem=lossy)
    assert r0.counters["links"]["lost"] > 0
    assert sum(r0.counters["missed_plans"]) > 0
    assert sum(r4.counters["recovered"]) > 0
    assert sum(r4.counters["missed_measurements"]) < sum(r0.counters["missed_measurements"])
    again = simulate(SMALL.replace(comms={"window": 4}), 7, netem=lossy)
    np.testing.assert_array_equal(r4.est, again.est)  # same seed, same deliveries


def _agent(key: str = "") -> AgentCore:
    sc = SMALL.replace(comms={"key": key})
    return AgentCore(1, sc, np.array([0.0, 0.0, 0.0, 200.0]), seed=0, order=[0, 1])


def test_replayed_late_and_reordered_packets():
    ag = _agent()
    codec = ag.codec
    pk = [codec.encode(Psi(0, t, 17 * t, (10.0 * t, 0.0, 0.0, 199.0), (0,))) for t in (1, 2, 3)]
    ag.start_tick(3, None)
    ag.receive_bytes(pk[2])
    ag.receive_bytes(pk[0])  # late and out of order: still fused
    ag.receive_bytes(pk[2])  # replayed: not fused twice
    ag.decide()
    ag.end_tick()
    assert ag.fused == 2 and ag.duplicates == 1
    ag.receive_bytes(pk[1])  # between ticks: fused on the next
    ag.start_tick(4, None)
    ag.decide()
    assert ag.fused == 3


def test_forged_packets_are_rejected_with_a_key():
    ag = _agent(key="swarm secret")
    ag.start_tick(1, None)
    psi = Psi(0, 1, 5, (10.0, 0.0, 0.0, 199.0), (0,))
    ag.receive_bytes(Codec(ag.model.L, b"wrong secret").encode(psi))
    ag.receive_bytes(Codec(ag.model.L).encode(psi))  # no key at all
    ag.receive_bytes(b"\x93\x01\x02\x03")
    ag.decide()
    ag.end_tick()
    assert ag.rejected == 3 and ag.fused == 0
    ag.receive_bytes(ag.codec.encode(psi))
    ag.start_tick(2, None)
    ag.decide()
    assert ag.fused == 1


def test_window_entries_fuse_missed_measurements_once():
    ag = _agent()
    ag.start_tick(5, None)
    win = ((3, 10, (1.0, 2.0, 0.0)), (4, 11, (2.0, 2.0, 0.0)))
    ag.receive_bytes(ag.codec.encode(Psi(0, 5, 12, (3.0, 2.0, 0.0, 190.0), (0,), window=win)))
    ag.receive_bytes(ag.codec.encode(Psi(0, 4, 11, (2.0, 2.0, 0.0, 191.0), (0,))))  # late
    ag.decide()
    ag.end_tick()
    assert ag.fused == 3 and ag.recovered == 2


def test_a_chain_outlasting_the_tick_never_sends_back_in_time():
    """4 rounds of 0.1 s in a 0.25 s tick, every packet lost: each agent waits out its round's
    deadline, so the last agents are still planning when the next tick (and the report tick)
    starts. They plan and report when their processor is free, later than the tick start,
    instead of sending before their previous packet (which the link model refuses)."""
    sc = SMALL.replace(timing={"tick_s": 0.25, "deadline_s": 0.1})
    r = simulate(sc, 3, netem=NetemConfig(link=LinkConfig(loss=1.0)))
    assert r.counters["links"]["delivered"] == 0
    assert sum(r.counters["missed_plans"]) > 0
    assert np.isfinite(r.rmse[-1])
