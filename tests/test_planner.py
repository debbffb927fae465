"""Planner: feasibility, coordinate descent on toy objectives with known optima, random baseline."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from lmswarm.config import Scenario
from lmswarm.core.agent import AgentCore
from lmswarm.estimation.filter import ParticleFilter
from lmswarm.model.dynamics import all_sequences, feasible, inside, rollout, turn_circle_fits
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning import methods
from lmswarm.planning.horizon import (
    best_response,
    candidate_plans,
    information_objective,
    joint_optimum,
    random_action,
    with_tail,
)
from lmswarm.planning.information import TAIL_THIN, exact_information, rb_information
from lmswarm.planning.methods import PARTICLES, Method, receding_horizon

DYN = Scenario().dynamics


@settings(max_examples=100, deadline=None)
@given(x=st.floats(-1000, 1000), y=st.floats(-1000, 1000), phi=st.floats(-np.pi, np.pi))
def test_candidates_are_feasible_from_safe_states(x, y, phi):
    s = np.array([x, y, phi, 200.0])
    assume(turn_circle_fits(s, DYN))  # from safe states only; hypothesis draws another one
    A, states = candidate_plans(s, 3, DYN)
    assert len(A) >= 1
    assert feasible(states, DYN).all()


def coordinate_descent(objective, candidates):
    """Sequential allocation, centralized: agent i best-responds to the plans of agents
    1..i-1 (eq. 14); ``candidates[i] = (A_i (C_i, T), states_i (C_i, T, 4))``. The cores run
    the same step one agent at a time (lmswarm.planning.methods.plan_information)."""
    fixed = np.empty((0, 3))
    choice = []
    for A, states in candidates:
        c, _ = best_response(objective, fixed, A, states)
        choice.append(c)
        fixed = np.concatenate([fixed, states[c, :, :3]])
    return choice


def _cands(starts, T=2):
    return [candidate_plans(np.array([*p, 0.0, 200.0]), T, DYN) for p in starts]


def test_separable_objective_coordinate_descent_is_joint_optimal():
    """With an objective that adds per-agent terms, best responses are the joint optimum."""
    goals = np.array([[400.0, 0.0], [-400.0, 0.0]])

    def objective(fixed, keys, poses):
        # reward = -distance of each symbol's pose to its own agent's goal (by symbol block)
        T = 2
        n_blocks = poses.shape[1] // T
        offset = fixed.shape[0] // T
        v = np.zeros(len(poses))
        for b in range(n_blocks):
            g = goals[offset + b]
            v -= np.linalg.norm(poses[:, b * T : (b + 1) * T, :2] - g, axis=-1).sum(axis=1)
        return v

    cands = _cands([(0.0, 0.0), (0.0, 200.0)])
    cd = coordinate_descent(objective, cands)
    jo = joint_optimum(objective, cands, 10_000)
    assert cd == jo


def test_coordinate_descent_on_coverage_toy():
    """Coverage of grid cells (submodular): coordinate descent reaches >= 1/2 of the joint
    optimum (Atanasov et al.), here in fact the optimum, and the second agent avoids the
    first one's cells."""
    cell = 30.0

    def covered(poses):
        return {tuple(np.floor(p[:2] / cell).astype(int)) for p in poses}

    def objective(fixed, keys, poses):
        base = covered(fixed)
        return np.array([len(covered(p) - base) for p in poses], dtype=float)

    cands = _cands([(0.0, 0.0), (0.0, 0.0)], T=2)
    cd = coordinate_descent(objective, cands)
    jo = joint_optimum(objective, cands, 10_000)

    def value(choice):
        poses = np.concatenate([cands[i][1][c, :, :3] for i, c in enumerate(choice)])
        return len(covered(poses))

    assert value(cd) >= 0.5 * value(jo)
    assert value(cd) == value(jo)
    assert not np.array_equal(cands[0][0][cd[0]], cands[1][0][cd[1]])


def test_best_response_returns_the_argmax():
    A, states = _cands([(0.0, 0.0)], T=3)[0]
    target = np.array([60.0, 60.0])

    def objective(fixed, keys, poses):
        return -np.linalg.norm(poses[:, -1, :2] - target, axis=-1)

    c, values = best_response(objective, np.empty((0, 3)), A, states)
    assert c == int(np.argmax(values))
    assert np.linalg.norm(states[c, -1, :2] - target) == np.min(
        np.linalg.norm(states[:, -1, :2] - target, axis=-1)
    )


def test_random_baseline_stays_inside():
    rng = np.random.default_rng(0)
    s = np.array([-500.0, -480.0, 0.3, 1e9])
    for _ in range(3000):
        s = rollout(s, np.array([[random_action(s, DYN, rng)]]), DYN)[0, 0]
        assert inside(s, DYN)


def test_tail_flies_straight_on_from_each_plans_end():
    """with_tail: m poses of eq. 2 with zero yaw rate after each candidate's last state,
    x_{T+k} = x_T + k v dt e(phi_T), heading and keys' prefixes kept; m = 0 is the identity."""
    A, states = _cands([(100.0, -200.0)], T=3)[0]
    assert with_tail(A, states, 0, DYN)[0] is A and with_tail(A, states, 0, DYN)[1] is states
    keys, ext = with_tail(A, states, 4, DYN)
    assert keys.shape == (len(A), 7) and ext.shape == (len(A), 7, 4)
    np.testing.assert_array_equal(keys[:, :3], A)
    assert (keys[:, 3:] == 0).all()
    np.testing.assert_array_equal(ext[:, :3], states)
    phi = states[:, -1, 2]
    k = np.arange(1, 5)[None, :, None]
    e = np.stack([np.cos(phi), np.sin(phi)], axis=-1)[:, None, :]
    np.testing.assert_allclose(ext[:, 3:, :2], states[:, -1:, :2] + k * DYN.v * DYN.dt * e)
    np.testing.assert_allclose(ext[:, 3:, 2], np.repeat(phi[:, None], 4, axis=1))


@pytest.fixture
def recording():
    """A method whose objective records what the receding-horizon planner gives it."""
    calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def objective(c):
        def f(fixed, keys, poses):
            calls.append((fixed, keys, poses))
            return -np.linalg.norm(poses[:, :, :2] - [300.0, 300.0], axis=-1).sum(axis=1)

        return f

    methods.register(Method("recording", "recording", receding_horizon(objective), PARTICLES))
    yield calls
    methods.unregister("recording")


@pytest.mark.parametrize("m", [0, 2])
def test_the_tail_is_what_the_objective_scores(recording, m):
    """planner.tail = 0 hands the objective exactly the paper's inputs (the safe 3^T plans'
    keys and poses, the peers' T poses), so its plans are the paper planner's bit for bit;
    tail m hands it every plan continued by m straight poses, given the peers' T + m."""
    sc = Scenario().replace(planner={"method": "recording", "tail": m}, filter={"particles": 50})
    s0 = {0: np.array([0.0, 0.0, 0.0, 200.0]), 1: np.array([80.0, 0.0, 0.0, 200.0])}
    ag = AgentCore(1, sc, s0[1], 0, [0, 1], 0, s0)
    ag.start_tick(0, None)
    plan = ag.propose()
    (fixed, keys, poses), T = recording[-1], sc.planner.horizon
    A, states = candidate_plans(s0[1], T, sc.dynamics)
    peer = rollout(s0[0], np.zeros((1, T + m), dtype=int), sc.dynamics)[0, :, :3]
    np.testing.assert_array_equal(fixed, peer)
    ref_keys, ref_states = with_tail(A, states, m, sc.dynamics)
    np.testing.assert_array_equal(keys, ref_keys)
    np.testing.assert_array_equal(poses, ref_states[..., :3])
    if m == 0:
        np.testing.assert_array_equal(keys, A)
        np.testing.assert_array_equal(poses, states[..., :3])
    assert len(plan) == T


def test_the_tail_sees_information_beyond_the_horizon():
    """A belief 760 units ahead is out of every T = 3 plan's reach (range_max 600, 90 units
    flown): every plan scores 0 nats. With a tail of 4 (210 units) the plans that end facing
    it reach it, and the best one keeps heading at it."""
    sc = Scenario()
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    rng = np.random.default_rng(0)
    X = np.c_[rng.normal([760.0, 0.0], 10.0, (200, 2)), np.full(200, 22.3)]
    W = np.full(200, 1 / 200)
    s = np.array([0.0, 0.0, 0.0, 200.0])
    A, states = candidate_plans(s, 3, sc.dynamics)
    f = information_objective(model, X, W, sc.planner, np.random.default_rng(1))
    none = np.empty((0, 3))
    assert best_response(f, none, A, states)[1].max() < sc.planner.tie_tol  # all tied at 0
    c, values = best_response(f, none, *with_tail(A, states, 4, sc.dynamics))
    assert values[c] > 0.05
    assert abs(states[c, -1, 2]) <= sc.dynamics.omega + 1e-9  # ends within one turn of it


@pytest.mark.parametrize("seed", [2, 3])
def test_thinned_tail_information_agrees_with_exact(seed):
    """The tail's symbols are conditioned on every TAIL_THIN-th sample, and the estimate stays
    unbiased: one-step plans with a tail of 1, given a peer's pose, mean of 20 RB estimates
    (64 samples, 64 / TAIL_THIN for the tail) within 4 standard errors (+0.002) of exact, at
    K = 2 (17 outcomes a symbol, so the three symbols' joint is enumerable)."""
    sc = Scenario().replace(filter={"particles": 200}, quantizer={"bits": 2})
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, rng)
    r, s = np.array([300.0, 300.0, 22.3]), np.array([*rng.uniform(-200, 600, 2), 0.5, 200.0])
    for _ in range(5):  # a partly informed belief from a few seeded measurements
        s = rollout(s, np.array([[rng.integers(3)]]), sc.dynamics)[0, 0]
        pf.update(s[None, :3], [model.quantize(model.sample(rng, s[:3], r), s[2])])
    peer = rollout(s + [60.0, -40.0, 0.5, 0.0], np.array([[0]]), sc.dynamics)[0, :, :3]
    A = all_sequences(1)
    keys, ext = with_tail(A, rollout(s, A, sc.dynamics), 1, sc.dynamics)
    ex = exact_information(model, pf.X, pf.W, peer, ext[..., :3])
    args = (model, pf.X, pf.W, peer, keys, ext[..., :3], 64)
    reps = np.array([rb_information(*args, np.random.default_rng(q), tail=1) for q in range(20)])
    se = reps.std(axis=0, ddof=1) / np.sqrt(len(reps))
    assert TAIL_THIN > 1 and ex.max() > 0.01
    assert np.all(np.abs(reps.mean(axis=0) - ex) < 4 * se + 2e-3), (reps.mean(0), ex)
