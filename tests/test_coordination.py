"""Coordination rounds: interaction graph, greedy colouring, schedules, and the parallel modes
in the simulator (deterministic, and the chain / independent at the extremes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lmswarm.config import ConfigError, Scenario
from lmswarm.core.agent import AgentCore
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning.coordination import (
    MODES,
    greedy_coloring,
    interaction_graph,
    interaction_radius,
    nearest,
    scenario_graph,
    schedule,
    swarm_information,
    tick_schedule,
)
from lmswarm.planning.information import exact_information
from lmswarm.sim.simulator import simulate
from lmswarm.wire.packets import Psi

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


# -- a bounded neighbourhood (planner.neighbours) ---------------------------------------------
def _clustered(seed: int, clusters: int = 3, size: int = 12) -> np.ndarray:
    """``(clusters * size, 2)``: clusters 3000 apart of agents within 150 of their centre, so
    the distance test (radius 1380) joins every pair of a cluster and no other."""
    rng = np.random.default_rng(seed)
    C = np.c_[3000.0 * np.arange(clusters), np.zeros(clusters)]
    return (C[:, None, :] + rng.uniform(-150, 150, (clusters, size, 2))).reshape(-1, 2)


def test_nearest_breaks_ties_by_index_and_ranks_unknown_last():
    P = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [np.nan, np.nan]])
    d2 = ((P[:, None] - P[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(np.flatnonzero(nearest(d2, 1)[0]), [1])  # 1, 2, 3 tie
    np.testing.assert_array_equal(np.flatnonzero(nearest(d2, 2)[0]), [1, 2])
    np.testing.assert_array_equal(np.flatnonzero(nearest(d2, 4)[0]), [1, 2, 3, 4])
    assert not nearest(d2, 9).diagonal().any() and nearest(d2, 9).sum(1).max() == 4


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("m", [1, 2, 3, 6])
def test_bounded_graph_is_symmetric_in_the_distance_test_and_keeps_the_m_nearest(seed, m):
    """Clusters of 12 that the distance test makes cliques (12 colours): with m the graph
    keeps each agent's m nearest (either way), so its degree is at most m + 6 m (an agent is
    among the m nearest of at most 6 m others in the plane: 60-degree cones) and the colours
    at most the degree + 1, whatever the cluster size."""
    P, r = _clustered(seed), 1380.0
    full, adj = interaction_graph(P, r), interaction_graph(P, r, m)
    np.testing.assert_array_equal(adj, adj.T)
    assert not (adj & ~full).any() and not adj.diagonal().any()
    d2 = ((P[:, None] - P[None]) ** 2).sum(-1)
    assert (adj >= nearest(d2, m)).all()  # within one cluster every nearest is in range
    deg = adj.sum(1)
    assert deg.min() >= m and deg.max() <= min(7 * m, 11)
    c = greedy_coloring(adj)
    assert _proper(adj, c) and c.max() + 1 <= deg.max() + 1
    assert greedy_coloring(full).max() + 1 == 12


def test_bounded_rounds_do_not_grow_with_the_swarm_from_the_paper_start():
    """The paper's starts (a ring of radius 150 beyond the fourth: every pair in range): with
    m = 3 colored needs a number of rounds and jacobi conditions on a number of peers bounded
    by the neighbourhood, not N."""
    for n in (8, 16, 32, 64):
        sc = Scenario().replace(scenario={"agents": n}, planner={"neighbours": 3})
        pos = dict(enumerate(np.array(sc.agent_starts())))
        col = tick_schedule(sc.replace(planner={"coordination": "colored"}), range(n), pos)
        jac = tick_schedule(sc.replace(planner={"coordination": "jacobi"}), range(n), pos)
        assert col.n_rounds <= 7 * 3 + 1 and col.adj.sum(1).max() <= 7 * 3, n
        assert max(len(jac.conditions_on(i)) for i in range(n)) <= 7 * 3, n
        assert all(col.round_of(j) < col.round_of(i) for i in range(n) for j in col.waits_for(i))
    assert col.n_rounds <= 4 and jac.adj.sum(1).max() <= 5  # the ring at 64: measured values


@pytest.mark.parametrize("seed", range(3))
def test_neighbours_beyond_the_swarm_is_every_agent_in_range(seed):
    P = np.random.default_rng(seed).uniform(0, 3000, (15, 2))
    full = interaction_graph(P, 1380.0)
    assert 0 < full.sum() < 15 * 14  # the distance test decides some pairs
    for m in (14, 15, 40):
        np.testing.assert_array_equal(interaction_graph(P, 1380.0, m), full)
    pos = dict(enumerate(P))
    for mode in ("colored", "jacobi"):
        a, b = schedule(mode, range(15), pos, 1380.0), schedule(mode, range(15), pos, 1380.0, 14)
        assert a.rounds == b.rounds and all(a.conditions_on(i) == b.conditions_on(i) for i in pos)


def test_default_graph_is_the_plain_distance_test():
    sc = Scenario().replace(scenario={"agents": 30})
    assert sc.planner.neighbours == 0
    P = _clustered(0, 3, 10)
    d2 = ((P[:, None] - P[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(
        scenario_graph(sc, P), (d2 <= 1380.0**2) & ~np.eye(30, dtype=bool)
    )


def test_neighbours_is_validated():
    for bad in (-1, 2.5, True, "3"):
        with pytest.raises(ConfigError, match=r"planner\.neighbours"):
            Scenario().replace(planner={"neighbours": bad})


def test_every_core_computes_the_same_bounded_schedule():
    """Under perfect links every agent knows the same positions, so every core's graph and
    rounds are the same, and whoever an agent waits for plans in an earlier round."""
    P = _clustered(1, 2, 6)
    n = len(P)
    sc = SMALL.replace(
        scenario={"agents": n, "starts": P.tolist()},
        planner={"coordination": "colored", "neighbours": 2},
        dynamics={"area": 4000.0},
    )
    s0 = {i: np.array([*P[i], 0.0, 200.0]) for i in range(n)}
    cores = [AgentCore(i, sc, s0[i], 0, list(range(n)), 0, s0) for i in range(n)]
    for c in cores:
        c.start_tick(0, None)
    ref = cores[0].schedule
    assert ref.n_rounds < 6  # bounded: the distance test alone needs 6 (two cliques of 6)
    for c in cores:
        assert c.schedule.rounds == ref.rounds
        np.testing.assert_array_equal(c.schedule.adj, ref.adj)
        assert all(ref.round_of(j) < c.round() for j in c.waits_for())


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
    from lmswarm.model.dynamics import rollout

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


@pytest.mark.parametrize("mode", ["jacobi", "colored"])
def test_neighbours_beyond_the_swarm_changes_no_run(mode):
    """m >= N - 1 keeps every pair in range: the run is m = 0's bit for bit, with loss (the
    schedules come from predicted positions) and with the paper's start."""
    sc = SMALL.replace(planner={"coordination": mode}, comms={"netem": "lossy-30"})
    ref = simulate(sc, 6)
    for m in (3, 10):
        got = simulate(sc.replace(planner={"neighbours": m}), 6)
        _same(ref, got)
        assert got.counters == ref.counters


def test_bounded_colored_swarm_misses_no_plan_under_perfect_links():
    """Two clusters of six: the distance test gives 6 rounds; with m = 2 the cores' common
    schedule has fewer, every waited-for plan arrives (consistent schedules), and the tick
    lasts the rounds times the planning time."""
    P = _clustered(2, 2, 6)
    sc = SMALL.replace(
        scenario={"agents": 12, "starts": P.tolist(), "n_steps": 4},
        planner={"coordination": "colored", "neighbours": 2},
        dynamics={"area": 4000.0},
    )
    full = simulate(sc.replace(planner={"neighbours": 0}), 0)
    r = simulate(sc, 0)
    assert full.counters["rounds"] == [6] * 4
    assert max(r.counters["rounds"]) < 6
    assert sum(r.counters["missed_plans"]) == 0
    np.testing.assert_allclose(
        r.counters["tick_latency_s"], np.array(r.counters["rounds"]) * sc.timing.compute_s
    )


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
