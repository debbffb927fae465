"""Coverage-of-field offline planning baseline (section 5.2.2): fitness, repair, genetic algorithm.

The fitness is the area of the grid cells whose centres some seeker footprint (sector of radius
range_max, half-angle fov) covers along the routes, minus end_weight times the route ends'
distances to the goal, minus a penalty per step outside the area. Small cases keep it fast.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import lmswarm.planning.coverage as cov
from lmswarm import _jit
from lmswarm.config import ConfigError, DynamicsConfig, SeekerConfig
from lmswarm.model.dynamics import feasible, inside, rollout
from lmswarm.planning.coverage import (
    END_OFFSET,
    GAConfig,
    coverage_fitness,
    covered_cells,
    fitness_terms,
    grid_centres,
    plan_routes,
    repair_routes,
    rollout_routes,
    route_goal,
)

DYN = DynamicsConfig()
SEEKER = SeekerConfig()
SMALL = GAConfig(popsize=40, generations=15, cell=100.0)
GOAL = route_goal()
# two agents; the second starts 200 units from the east wall heading at it
S0 = np.array([[-500.0, -480.0, 0.7, 200.0], [800.0, 0.0, 0.0, 200.0]])


def brute_force_cells(poses: np.ndarray, dyn, seeker, cfg) -> np.ndarray:
    """Covered cells ``(n, n)`` of poses ``(M, 3)`` by testing every (pose, cell centre) pair."""
    c, _ = grid_centres(dyn, cfg)
    X, Y = np.meshgrid(c, c)  # [j, i] = (c[i], c[j])
    out = np.zeros(X.shape, dtype=bool)
    for x, y, phi in poses[:, :3]:
        dx, dy = X - x, Y - y
        dist = np.hypot(dx, dy)
        ahead = dx * math.cos(phi) + dy * math.sin(phi) >= dist * math.cos(seeker.fov)
        out |= (dist <= seeker.range_max) & ahead
    return out


@pytest.mark.parametrize(
    ("fov", "cell"), [(30.0, 100.0), (60.0, 100.0), (90.0, 50.0), (120.0, 25.0), (180.0, 150.0)]
)
def test_coverage_matches_brute_force(fov, cell):
    """Exact union on the grid, including fov > 90 (non-convex) and grids wider than 64 cells."""
    rng = np.random.default_rng(int(fov))
    seeker = SeekerConfig(fov_deg=fov, range_max=400.0)
    cfg = GAConfig(cell=cell)
    poses = np.column_stack(
        [rng.uniform(-1200, 1200, (3, 7, 2)).reshape(-1, 2), rng.uniform(-4, 4, 21)]
    ).reshape(3, 7, 3)
    grid = covered_cells(poses, DYN, seeker, cfg)
    for b in range(3):
        np.testing.assert_array_equal(grid[b], brute_force_cells(poses[b], DYN, seeker, cfg))


def test_fitness_is_brute_force_area_for_feasible_routes(monkeypatch):
    """With end_weight 0 and routes inside, the fitness is the covered cells x cell area."""
    monkeypatch.setattr(cov, "_CHUNK", 64)  # force many population chunks
    rng = np.random.default_rng(1)
    cfg = GAConfig(cell=100.0, end_weight=0.0)
    s0 = np.array([[0.0, 0.0, 0.3, 200.0], [-200.0, 100.0, -2.0, 200.0]])
    A = rng.integers(0, 3, size=(5, 2, 8))
    f = coverage_fitness(A, s0, GOAL, DYN, SEEKER, cfg)
    _, side = grid_centres(DYN, cfg)
    for p in range(5):
        states = np.concatenate([rollout(s0[i], A[p, i][None], DYN)[0] for i in range(2)])
        assert inside(states, DYN).all()
        count = brute_force_cells(states, DYN, SEEKER, cfg).sum()
        assert f[p] == pytest.approx(count * side**2)
    # and each individual alone scores the same as in the population
    one = [coverage_fitness(A[p : p + 1], s0, GOAL, DYN, SEEKER, cfg)[0] for p in range(5)]
    np.testing.assert_allclose(f, one)


def test_fitness_terms_add_up():
    """fitness = covered - end_weight * sum of end distances - penalty * steps outside."""
    rng = np.random.default_rng(2)
    A = rng.integers(0, 3, size=(6, 2, 20))
    states = rollout_routes(S0, A, DYN)
    covered, end, out = fitness_terms(states, GOAL, DYN, SEEKER, SMALL)
    np.testing.assert_allclose(end, np.linalg.norm(states[:, :, -1, :2] - GOAL, axis=-1))
    np.testing.assert_array_equal(out, (~inside(states, DYN)).sum(axis=(1, 2)))
    pen = (2 * DYN.area) ** 2 + SMALL.end_weight * 2 * 2 * math.sqrt(2) * DYN.area
    f = coverage_fitness(A, S0, GOAL, DYN, SEEKER, SMALL)
    np.testing.assert_allclose(f, covered - SMALL.end_weight * end.sum(axis=1) - pen * out)


def test_straight_run_beats_tight_circle():
    """A straight run across the field covers more, and scores more, than a tight circle."""
    s0 = np.array([[-800.0, 0.0, 0.0, 200.0]])
    K = 55  # 1650 units east: ends at x = 850, inside
    straight = np.zeros((1, 1, K), dtype=np.int64)
    circle = np.full((1, 1, K), 2, dtype=np.int64)  # turn +w every step: radius ~115
    cfg = GAConfig(cell=50.0)
    f_s, f_c = (coverage_fitness(A, s0, GOAL, DYN, SEEKER, cfg)[0] for A in (straight, circle))
    c_s, c_c = (
        fitness_terms(rollout_routes(s0, A, DYN), GOAL, DYN, SEEKER, cfg)[0][0]
        for A in (straight, circle)
    )
    for A in (straight, circle):
        assert inside(rollout_routes(s0, A, DYN), DYN).all()
    assert c_s > 1.3 * c_c  # 1.63e6 against 1.01e6 units^2
    assert f_s > f_c


def test_leaving_the_area_scores_below_every_feasible_route():
    s0 = np.array([[800.0, 0.0, 0.0, 200.0]])
    out_route = np.zeros((1, 1, 20), dtype=np.int64)  # straight east through the wall
    f = coverage_fitness(out_route, s0, GOAL, DYN, SEEKER, SMALL)[0]
    worst_feasible = -SMALL.end_weight * 2 * math.sqrt(2) * DYN.area
    assert f <= worst_feasible
    _, _, n_out = fitness_terms(rollout_routes(s0, out_route, DYN), GOAL, DYN, SEEKER, SMALL)
    assert n_out[0] == 20 - 6  # x = 830, ..., 980 inside, then 14 steps beyond 1000


def test_repair_keeps_routes_safe_and_is_idempotent():
    A = np.zeros((3, 2, 40), dtype=np.int64)  # straight on: the second agent hits the wall
    A[1] = 1
    fixed, states = repair_routes(S0, A, DYN)
    assert not np.array_equal(fixed, A)
    np.testing.assert_array_equal(states, rollout_routes(S0, fixed, DYN))
    for i in range(2):
        assert feasible(states[:, i], DYN).all()
    again, _ = repair_routes(S0, fixed, DYN)
    np.testing.assert_array_equal(again, fixed)


def test_ga_improves_and_history_never_decreases():
    routes, hist = plan_routes(S0, GOAL, DYN, SEEKER, SMALL, np.random.default_rng(3), n_steps=20)
    assert routes.shape == (2, 20)
    assert hist["best"].shape == hist["mean"].shape == (SMALL.generations + 1,)
    assert hist["best"][-1] > hist["best"][0]
    assert np.all(np.diff(hist["best"]) >= 0)  # elitism
    f = coverage_fitness(routes[None], S0, GOAL, DYN, SEEKER, SMALL)[0]
    assert f == pytest.approx(hist["best"][-1]) == pytest.approx(hist["fitness"])


def test_planned_routes_are_feasible():
    routes, hist = plan_routes(S0, GOAL, DYN, SEEKER, SMALL, np.random.default_rng(4), n_steps=20)
    assert set(np.unique(routes)) <= {0, 1, 2}
    for i in range(2):
        states = rollout(S0[i], routes[i][None], DYN)
        assert inside(states, DYN).all()
        assert feasible(states, DYN).all()
    assert hist["outside"] == 0


def test_same_seed_same_routes():
    runs = [
        plan_routes(S0, GOAL, DYN, SEEKER, SMALL, np.random.default_rng(s), n_steps=20)
        for s in (7, 7, 8)
    ]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1]["best"], runs[1][1]["best"])
    assert not np.array_equal(runs[0][0], runs[2][0])


def test_route_goal_is_the_prior_mean_plus_the_offset():
    np.testing.assert_array_equal(route_goal(), [100.0, 100.0])
    assert END_OFFSET == (100.0, 100.0)
    np.testing.assert_array_equal(route_goal((950.0, -20.0), DYN), [1000.0, 80.0])


@pytest.mark.parametrize(
    "kw",
    [
        {"popsize": 1},
        {"popsize": 10.0},
        {"pc": 1.5},
        {"pm": -0.1},
        {"generations": -1},
        {"cell": 0.0},
        {"end_weight": -1.0},
        {"end_weight": math.inf},
        {"tournament": 0},
        {"tournament": 300},
        {"elite": 200},
        {"elite": True},
        {"repair": 1},
    ],
)
def test_config_validation(kw):
    with pytest.raises(ConfigError):
        GAConfig(**kw)


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="A must be"):
        coverage_fitness(np.zeros((2, 20), dtype=int), S0, GOAL, DYN, SEEKER, SMALL)
    with pytest.raises(ValueError, match="s0 must be"):
        coverage_fitness(np.zeros((1, 3, 20), dtype=int), S0, GOAL, DYN, SEEKER, SMALL)


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed (the fast extra)")
@pytest.mark.parametrize(
    ("fov", "cell"), [(30.0, 100.0), (60.0, 50.0), (90.0, 50.0), (120.0, 25.0), (180.0, 150.0)]
)
def test_compiled_counts_equal_numpy_counts(fov, cell, monkeypatch):
    """The compiled count is the numpy path's, exactly: random poses, some outside the area, on
    grids of one word and of several (cell 25: 80 cells a row), every footprint mode."""
    rng = np.random.default_rng(int(fov) + int(cell))
    seeker = SeekerConfig(fov_deg=fov, range_max=600.0)
    cfg = GAConfig(cell=cell)
    B, M = 30, 40
    poses = np.concatenate(
        [rng.uniform(-1300, 1300, (B, M, 2)), rng.uniform(-7, 7, (B, M, 1))], axis=-1
    )
    poses[0, :, 2] = np.pi / 2  # horizontal rays at fov 90: the tilted boundary
    monkeypatch.setattr(_jit, "MODE", "numpy")
    want = cov._covered_counts(poses, DYN, seeker, cfg)
    monkeypatch.setattr(_jit, "MODE", "numba")
    got = cov._covered_counts(poses, DYN, seeker, cfg)
    np.testing.assert_array_equal(got, want)
    assert want.min() > 0


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed (the fast extra)")
def test_compiled_plan_routes_equal_numpy(monkeypatch):
    """The genetic algorithm plans the same routes on both paths (the counts are exact)."""
    runs = {}
    for mode in ("numpy", "numba"):
        monkeypatch.setattr(_jit, "MODE", mode)
        runs[mode] = plan_routes(S0, GOAL, DYN, SEEKER, SMALL, np.random.default_rng(3), n_steps=30)
    np.testing.assert_array_equal(runs["numba"][0], runs["numpy"][0])
    np.testing.assert_array_equal(runs["numba"][1]["best"], runs["numpy"][1]["best"])


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed (the fast extra)")
def test_compiled_repair_equals_numpy(monkeypatch):
    """The compiled repair returns the numpy path's routes and states exactly, from starts
    near the walls (many repairs) and from an unsafe start."""
    rng = np.random.default_rng(5)
    s0 = np.array([[-900.0, 950.0, 2.0, 200.0], [800.0, 0.0, 0.0, 200.0], [0.0, 0.0, 1.0, 3.0]])
    A = rng.integers(0, 3, size=(25, 3, 60))
    monkeypatch.setattr(_jit, "MODE", "numpy")
    want = repair_routes(s0, A, DYN)
    monkeypatch.setattr(_jit, "MODE", "numba")
    got = repair_routes(s0, A, DYN)
    assert (want[0] != A).any()  # some genes were repaired
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
