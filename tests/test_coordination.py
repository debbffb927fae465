"""Coordination rounds: interaction graph, greedy colouring, schedules, and the parallel modes
in the simulator (deterministic, and the chain / independent at the extremes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lmswarm.agent import AgentCore
from lmswarm.config import ConfigError, Scenario
from lmswarm.coordination import (
    MODES,
    greedy_coloring,
    interaction_graph,
    interaction_radius,
    schedule,
    swarm_information,
)
from lmswarm.information import exact_information
from lmswarm.packets import Psi
from lmswarm.seeker import SeekerModel
from lmswarm.simulator import simulate

SMALL = Scenario().replace(
    filter={"particles": 100}, planner={"plan_particles": 50}, scenario={"n_steps": 6}
)
# two clusters of three, 1700 apart; range 200 gives an interaction radius of 2 (200 + 90)
CLUSTERS = [[-600, -600], [-650, -600], [-600, -650], [600, 600], [650, 600], [600, 650]]
# four agents 1400 apart: no pair interacts
APART = [[-700, -700], [700, -700], [700, 700], [-700, 700]]


def _proper(adj, color):
    i, j = np.nonzero(adj)
    return bool((color[i] != color[j]).all())


# -- the graph and its colouring --------------------------------------------------------------
def test_interaction_radius_is_twice_sensing_range_plus_horizon_flight():
    assert interaction_radius(600.0, 30.0, 1.0, 3) == 2 * (600 + 90)
    sc = Scenario()
    assert interaction_radius(sc.seeker.range_max, sc.dynamics.v, sc.dynamics.dt, 3) == 1380.0


def test_graph_is_the_distance_test_symmetric_without_self_loops():
    P = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0001]])
    adj = interaction_graph(P, 10.0)
    expect = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]], dtype=bool)  # the boundary counts
    np.testing.assert_array_equal(adj, expect)


def test_all_interacting_is_the_chain_none_is_one_round():
    n = 7
    full = ~np.eye(n, dtype=bool)
    np.testing.assert_array_equal(greedy_coloring(full), np.arange(n))
    np.testing.assert_array_equal(greedy_coloring(np.zeros((n, n), bool)), np.zeros(n))


def test_two_clusters_colour_in_parallel():
    adj = interaction_graph(np.array(CLUSTERS, float), interaction_radius(200.0, 30.0, 1.0, 3))
    np.testing.assert_array_equal(greedy_coloring(adj), [0, 1, 2, 0, 1, 2])


def test_path_and_grid_colourings_have_known_sizes():
    path = interaction_graph(np.c_[np.arange(9.0), np.zeros(9)], 1.0)
    np.testing.assert_array_equal(greedy_coloring(path), np.arange(9) % 2)
    g = np.array([(x, y) for y in range(6) for x in range(6)], float)
    king = interaction_graph(g, 1.5)  # 8 neighbours: row-major greedy needs exactly 4
    c = greedy_coloring(king)
    assert _proper(king, c) and c.max() + 1 == 4
    rook = interaction_graph(g, 1.0)  # 4 neighbours: a chessboard
    c = greedy_coloring(rook)
    assert _proper(rook, c) and c.max() + 1 == 2


@pytest.mark.parametrize("seed", range(5))
def test_colouring_is_proper_and_within_max_degree_plus_one(seed):
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, 10, size=(40, 2))
    adj = interaction_graph(P, 2.0)
    c = greedy_coloring(adj)
    assert _proper(adj, c)
    assert c.max() + 1 <= adj.sum(1).max() + 1


# -- schedules --------------------------------------------------------------------------------
def test_sequential_waits_for_the_agents_before_it():
    s = schedule("sequential", [3, 1, 2])
    assert s.rounds == (0, 1, 2) and s.n_rounds == 3
    assert s.waits_for(3) == set() and s.waits_for(2) == {3, 1}
    assert s.conditions_on(2) == [3, 1]


def test_colored_schedules_match_the_chain_independent_and_clusters():
    order = list(range(6))
    near = {i: np.array([5.0 * i, 0.0]) for i in order}
    full, seq = schedule("colored", order, near, 100.0), schedule("sequential", order)
    assert full.rounds == seq.rounds
    assert all(full.waits_for(i) == seq.waits_for(i) for i in order)
    assert all(full.conditions_on(i) == seq.conditions_on(i) for i in order)
    none = schedule("colored", order, near, 1.0)
    assert none.n_rounds == 1 and all(none.waits_for(i) == set() for i in order)
    two = schedule("colored", order, dict(enumerate(np.array(CLUSTERS, float))), 580.0)
    assert two.n_rounds == 3
    assert two.waits_for(5) == {3, 4} and two.waits_for(2) == {0, 1}


def test_jacobi_waits_for_nobody_and_conditions_on_its_neighbours():
    pos = dict(enumerate(np.array(CLUSTERS, float)))
    s = schedule("jacobi", range(6), pos, 580.0)
    assert s.n_rounds == 1 and all(s.waits_for(i) == set() for i in range(6))
    assert s.conditions_on(4) == [3, 5] and s.conditions_on(0) == [1, 2]


def test_an_unknown_agent_interacts_with_everyone():
    pos = {0: np.zeros(2), 2: np.array([1e4, 0.0])}
    s = schedule("colored", [0, 1, 2], pos, 10.0)
    assert s.rounds == (0, 1, 0)  # 0 and 2 are far apart; 1 may be near either
    assert s.waits_for(1) == {0, 2} and s.waits_for(2) == set()


def test_bad_modes_and_missing_positions_are_refused():
    with pytest.raises(ValueError, match="coordination must be one of"):
        schedule("gossip", [0, 1])
    with pytest.raises(ValueError, match="needs the agents' positions"):
        schedule("colored", [0, 1])
    assert set(MODES) >= {"jacobi", "colored"}
    with pytest.raises(ConfigError, match=r"planner\.coordination"):
        Scenario().replace(planner={"coordination": "gossip"})


def test_core_answers_waits_for_after_start_tick():
    sc = SMALL.replace(planner={"coordination": "colored"})
    s0 = {0: np.array([0.0, 0.0, 0.0, 200.0]), 1: np.array([5000.0, 0.0, 0.0, 200.0])}
    sc = sc.replace(dynamics={"area": 6000.0})
    s0[2] = np.array([50.0, 0.0, 0.0, 200.0])
    cores = [AgentCore(i, sc, s0[i], 0, [0, 1, 2], 0, s0) for i in range(3)]
    for c in cores:
        c.start_tick(0, None)
    assert [c.waits_for() for c in cores] == [set(), set(), {0}]
    assert [c.round() for c in cores] == [0, 0, 1]


def test_jacobi_predicts_from_the_packet_of_an_earlier_tick():
    """A peer's packet of this tick that arrived early is not used: the prediction shifts the
    plan of its packet of the tick before (same plans whatever the arrival order)."""
    sc = SMALL.replace(planner={"coordination": "jacobi", "horizon": 2})
    s = {0: np.array([0.0, 0.0, 0.0, 200.0]), 1: np.array([100.0, 0.0, 0.0, 200.0])}
    ag = AgentCore(0, sc, s[0], 0, [0, 1], 0, s)
    ag.start_tick(0, None)
    ag.receive(Psi(1, 0, None, tuple(s[1]), (1, 2)))
    ag.decide()
    ag.end_tick()
    ag.start_tick(1, None)
    before = ag.fixed_poses()
    ag.receive(Psi(1, 1, None, (999.0, 0.0, 0.0, 199.0), (0, 0)))  # early, this tick's
    np.testing.assert_array_equal(ag.fixed_poses(), before)
    assert ag.missed_plans == 0  # predictions are jacobi's design, not misses


# -- the plans' information -------------------------------------------------------------------
def test_swarm_information_of_one_pose_is_the_exact_information():
    sc = Scenario()
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-300, 300, (300, 2)), rng.uniform(5, 100, 300)]
    W = np.full(300, 1 / 300)
    s = np.array([[-200.0, 0.0, 0.0, 200.0]])
    plan = np.array([[1, -1, -1]])
    got = swarm_information(model, X, W, s, plan, sc.dynamics, np.random.default_rng(1))
    from lmswarm.dynamics import rollout

    pose = rollout(s[0], np.array([[1]]), sc.dynamics)[:, :, :3]
    want = exact_information(model, X, W, np.empty((0, 3)), pose)[0]
    # the planner's bounded cell rule is within 1e-3 nat of the every-cell sum (issue 14)
    assert got == pytest.approx(want, abs=1e-3)
    assert swarm_information(model, X, W, s, np.full((1, 3), -1), sc.dynamics, rng) == 0.0


# -- the simulator ----------------------------------------------------------------------------
def _same(a, b):
    for k in ("states", "est", "cov", "plans", "outcomes", "particles", "weights"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


@pytest.mark.parametrize("mode", ["jacobi", "colored"])
def test_parallel_modes_are_deterministic_for_a_seed(mode):
    sc = SMALL.replace(planner={"coordination": mode}, comms={"netem": "lossy-30"})
    a, b = simulate(sc, 4), simulate(sc, 4)
    _same(a, b)
    assert a.counters["tick_latency_s"] == b.counters["tick_latency_s"]
    assert not np.array_equal(a.states, simulate(sc, 5).states)


def test_colored_with_every_agent_interacting_is_sequential():
    seq = simulate(SMALL, 3)
    col = simulate(SMALL.replace(planner={"coordination": "colored"}), 3)
    assert col.counters["rounds"] == [4] * 6  # the paper's start: every pair interacts
    _same(seq, col)
    assert col.counters["tick_latency_s"] == seq.counters["tick_latency_s"]


def test_colored_with_no_agent_interacting_is_independent():
    sc = SMALL.replace(scenario={"starts": APART}, seeker={"range_max": 200.0})
    ind = simulate(sc.replace(planner={"coordination": "independent"}), 3)
    col = simulate(sc.replace(planner={"coordination": "colored"}), 3)
    assert col.counters["rounds"] == [1] * 6
    _same(ind, col)


def test_tick_latency_is_the_rounds_times_the_planning_time():
    """Perfect links, constant planning time c: the chain's tick lasts n c, jacobi's and
    independent's c, colored's (colours) c, two clusters of three giving 3 c."""
    c = SMALL.timing.compute_s
    sc = SMALL.replace(
        scenario={"starts": CLUSTERS, "agents": 6, "n_steps": 3}, seeker={"range_max": 200.0}
    )
    want = {"sequential": 6, "colored": 3, "jacobi": 1, "independent": 1}
    for mode, rounds in want.items():
        r = simulate(sc.replace(planner={"coordination": mode}), 0)
        assert r.counters["rounds"] == [rounds] * 3, mode
        np.testing.assert_allclose(r.counters["tick_latency_s"], rounds * c, atol=1e-9)


def test_score_plans_records_the_information_without_changing_the_run():
    a = simulate(SMALL, 2)
    b = simulate(SMALL, 2, score_plans=True)
    _same(a, b)
    info = np.array(b.counters["plan_information"])
    assert info.shape == (6,) and np.all(info >= 0) and np.all(np.isfinite(info))
    assert "plan_information" not in a.counters
    assert math.isfinite(info.sum())


def test_cpu_planning_time_moves_the_clock_not_jacobis_plans():
    """Under perfect links jacobi plans at the tick start whatever the planning times, so the
    "cpu" model (each decision's process CPU time) changes the latencies, not the plans."""
    const = simulate(SMALL.replace(planner={"coordination": "jacobi"}), 1)
    cpu = simulate(SMALL.replace(planner={"coordination": "jacobi"}, timing={"compute": "cpu"}), 1)
    _same(const, cpu)
    assert all(t > 0 for t in cpu.counters["tick_latency_s"])
    with pytest.raises(ConfigError, match=r"timing\.compute"):
        Scenario().replace(timing={"compute": "gpu"})
