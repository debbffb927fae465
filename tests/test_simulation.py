"""The steppable Simulation: equal to simulate() bit for bit, inspectable, drivable."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lmswarm.config import Scenario
from lmswarm.model.dynamics import step
from lmswarm.planning.horizon import candidate_plans
from lmswarm.sim.simulator import Simulation, simulate
from lmswarm.sim.testing import Lockstep
from netem import load_netem

SMALL = Scenario().replace(
    filter={"particles": 60},
    planner={"plan_particles": 30, "horizon": 2},
    scenario={"n_steps": 4, "agents": 3},
)


TIMING = ("decision_s", "fuse_s")  # wall-clock times, never equal between two runs


def assert_same_run(a, b, counters: bool = True) -> None:
    """Every array of two RunResults equal (NaN where NaN) but the wall-clock times, the
    shapes of those, and the counters."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name in TIMING:
            assert x.shape == y.shape, f.name
            continue
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
    if counters:
        assert a.counters == b.counters


@pytest.mark.parametrize("link", ["perfect", "lossy-30"])
@pytest.mark.parametrize("mode", ["sequential", "independent", "joint", "jacobi", "colored"])
@pytest.mark.parametrize("method", ["random", "coverage", "iekf", "proposed"])
def test_iterated_to_the_end_equals_simulate(method, mode, link):
    sc = SMALL.replace(planner={"method": method, "coordination": mode})
    ref = simulate(sc, 3, netem=load_netem(link))
    sim = Simulation(sc, 3, netem=load_netem(link))
    ticks = [t.k for t in sim]
    assert ticks == list(range(sc.scenario.n_steps + 1)) and sim.done
    assert_same_run(sim.result(), ref)


def test_inspection_changes_nothing_and_matches_the_record():
    """Reading beliefs, peers, masks and the planner's look-ahead between ticks leaves the run
    as simulate() makes it; the per-tick rmse and entropy are the run's."""
    sc = SMALL.replace(comms={"window": 2})
    link = load_netem("lossy-30")
    ref = simulate(sc, 5, netem=link, score_plans=True)
    sim = Simulation(sc, 5, netem=link, score_plans=True)
    assert sim.last is None and sim.last_measurement(0) is None and (sim.plans() == -1).all()
    for tick in sim:
        k = tick.k
        np.testing.assert_array_equal(sim.rmse, ref.rmse[: k + 1])
        np.testing.assert_array_equal(sim.entropy, ref.entropy[: k + 1])
        np.testing.assert_array_equal(sim.states, ref.states[k + 1] if k < sim.K else sim.states)
        for i in range(sim.n):
            b = sim.belief(i)
            np.testing.assert_array_equal(b.mean, ref.est[k, i])
            np.testing.assert_array_equal(b.cov, ref.cov[k, i])
            assert b.entropy == ref.entropy[k, i] and b.cloud[0].shape == (60, 3)
            z = sim.last_measurement(i)
            assert (z is None) == (k == 0)
            if z is not None:
                assert z[0] == ref.outcomes[k, i]
                np.testing.assert_array_equal(z[1], ref.states[k, i, :3])
            for j, (psi, age) in sim.peers(i).items():
                assert j != i and psi.sender == j and age == sim.k - psi.tick >= 1
        assert [s.sender for s in tick.sent] == list(range(sim.n))  # the chain's order
        assert all(s.psi.tick == k for s in tick.sent)
        assert sum(s.nbytes for s in tick.sent) > 0
        assert all(d.t >= d.t_arrival for d in tick.delivered)
        if k < sim.K:
            np.testing.assert_array_equal(sim.plans(), ref.plans[k])
        if sim.k < sim.K:
            sim.expert_actions()
            sim.safe_mask()
    with pytest.raises(RuntimeError, match="over"):
        sim.step()
    assert_same_run(sim.result(), ref)
    assert sim.result() is sim.result()  # made once


def test_expert_actions_are_the_plans_the_next_tick_flies():
    sc = SMALL.replace(planner={"method": "proposed"})
    sim = Simulation(sc, 2, netem=load_netem("lossy-30"))
    while sim.k < sim.K:
        expert = sim.expert_plans()
        sim.step()
        np.testing.assert_array_equal(sim.plans(), expert)
    with pytest.raises(RuntimeError, match="no decision"):
        sim.expert_actions()
    assert_same_run(sim.run_to_end(), simulate(sc, 2, netem=load_netem("lossy-30")))


def test_safe_mask_is_the_planners_candidate_rule():
    sc = SMALL.replace(scenario={"n_steps": 6})
    sim = Simulation(sc, 1)
    T, dyn = sc.planner.horizon, sc.dynamics
    while sim.k < sim.K:
        mask = sim.safe_mask()
        assert mask.shape == (sim.n, 3) and mask.any(axis=1).all()
        for i, s in enumerate(sim.states):
            firsts = set(candidate_plans(s, T, dyn)[0][:, 0].tolist())
            assert set(np.flatnonzero(mask[i]).tolist()) == firsts
        sim.step()
        assert mask[np.arange(sim.n), sim.plans()[:, 0]].all()  # the planner flew a safe one


def test_overridden_actions_are_flown_and_sent():
    sim = Simulation(SMALL, 4)
    dyn = SMALL.dynamics
    while sim.k < sim.K:
        s_before = sim.states
        k = sim.k
        tick = sim.step(actions={1: 2, 2: 0})
        np.testing.assert_allclose(sim.states[1], step(s_before[1], 2, dyn), rtol=0, atol=0)
        np.testing.assert_allclose(sim.states[2], step(s_before[2], 0, dyn), rtol=0, atol=0)
        sent = {s.sender: s.psi for s in tick.sent}
        assert sent[1].plan == (2,) and sent[2].plan == (0,) and len(sent[0].plan) == 2
        assert sim.record.plans[k, 1].tolist() == [2, -1]
    res = sim.run_to_end()  # the report tick
    assert (res.plans[:, 1, 0] == 2).all() and (res.plans[:, 2, 0] == 0).all()
    assert np.isfinite(res.rmse).all()


def test_bad_overrides_are_refused_in_one_line():
    sim = Simulation(SMALL, 0)
    with pytest.raises(ValueError, match="no agent 7"):
        sim.step(actions={7: 0})
    with pytest.raises(ValueError, match="0, 1 or 2"):
        sim.step(actions={0: 3})
    assert sim.k == 0  # nothing ran
    with pytest.raises(RuntimeError, match="before the end"):
        sim.result()
    while sim.k < sim.K:
        sim.step()
    with pytest.raises(ValueError, match="final report"):
        sim.step(actions={0: 1})


def test_lockstep_equals_perfect_links_for_the_chain():
    sc = SMALL.replace(scenario={"n_steps": 6, "agents": 4})
    ref = simulate(sc, 4, netem=load_netem("perfect"))
    lock = Lockstep(sc, 4).run_to_end()
    assert_same_run(lock, ref, counters=False)
    assert lock.counters["links"] == ref.counters["links"]
    assert lock.counters["missed_plans"] == [0, 0, 0, 0]


def test_lockstep_drop_loses_exactly_the_chosen_packets():
    """Agent 0's packets never reach agent 3: 3 misses 0's plan every decision tick and
    its measurements (no window), and nobody else misses anything."""
    sc = SMALL.replace(scenario={"n_steps": 5, "agents": 4})
    sim = Lockstep(sc, 1, drop=lambda sender, receiver, tick: (sender, receiver) == (0, 3))
    res = sim.run_to_end()
    K = sc.scenario.n_steps
    assert res.counters["missed_plans"] == [0, 0, 0, K]
    assert res.counters["missed_measurements"] == [0, 0, 0, K]
    assert res.counters["links"]["lost"] == K + 1
    assert res.counters["links"]["delivered"] == (K + 1) * 4 * 3 - (K + 1)


def test_plan_scoring_with_a_gaussian_belief_records_nan():
    """score_plans scores the plans on agent 0's particle cloud; the IEKF keeps none, so the
    scores are NaN (it raised before: a study with plan_information and method iekf)."""
    from lmswarm.config import Scenario
    from lmswarm.sim.simulator import simulate

    sc = Scenario().replace(
        planner={"method": "iekf"}, scenario={"n_steps": 3, "agents": 2}, filter={"particles": 50}
    )
    res = simulate(sc, 0, score_plans=True)
    assert len(res.counters["plan_information"]) == 3
    assert np.isnan(res.counters["plan_information"]).all()
