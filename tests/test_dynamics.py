"""Tests of the agent kinematics (eq. 2), fuel, area bounds and plan feasibility.

As `docs/model.md` (Dynamics) reads eq. 2: phi' = phi + u dt, the position moves by v dt along the
new heading, and fuel drops by c dt + |d| dt |u| / w. A plan is safe when its positions stay
inside the area, fuel never goes negative and a constant-turn circle from its last state fits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmswarm.config import DynamicsConfig, Scenario
from lmswarm.model.angles import wrap
from lmswarm.model.dynamics import (
    TURN,
    all_sequences,
    feasible,
    inside,
    rollout,
    safe_actions,
    step,
    turn_circle_fits,
)

CFG = DynamicsConfig()


def circle_centre(s: np.ndarray, sign: float, cfg: DynamicsConfig) -> np.ndarray:
    """Centre of the constant-turn circle from ``s`` (the formula of `turn_circle_fits`)."""
    R = cfg.turn_radius
    th = s[2] + sign * cfg.omega * cfg.dt
    h = 0.5 * cfg.v * cfg.dt
    off = R * math.cos(0.5 * cfg.omega * cfg.dt)
    return np.array(
        [
            s[0] + h * math.cos(th) - sign * off * math.sin(th),
            s[1] + h * math.sin(th) + sign * off * math.cos(th),
        ]
    )


@pytest.mark.parametrize("phi", [0.0, 1.0, -2.5, math.pi, 3.1])
def test_step_implements_eq2(phi):
    s = np.array([10.0, -20.0, phi, 200.0])
    w = CFG.omega
    assert w == pytest.approx(math.radians(15.0))
    for a, du, dfuel in ((0, 0.0, 1.0), (1, -w, 2.0), (2, w, 2.0)):
        n = step(s, a, CFG)
        assert wrap(n[2] - phi) == pytest.approx(du, abs=1e-12)
        assert -math.pi < n[2] <= math.pi
        new_phi = phi + du
        assert n[0] == pytest.approx(10.0 + 30.0 * math.cos(new_phi), abs=1e-12)
        assert n[1] == pytest.approx(-20.0 + 30.0 * math.sin(new_phi), abs=1e-12)
        assert s[3] - n[3] == pytest.approx(dfuel, abs=1e-12)
        # closed form of the fuel drop for general c, d
        assert s[3] - n[3] == pytest.approx(
            CFG.c * CFG.dt + abs(CFG.d) * CFG.dt * abs(TURN[a] * w) / w, abs=1e-12
        )


def test_step_general_parameters_and_vectorized():
    cfg = DynamicsConfig(v=12.0, dt=0.5, omega_deg=20.0, c=0.5, d=-3.0)
    rng = np.random.default_rng(0)
    S = np.column_stack(
        [rng.uniform(-500, 500, (6, 2)), rng.uniform(-np.pi, np.pi, 6), np.full(6, 50.0)]
    )
    A = np.array([0, 1, 2, 2, 1, 0])
    out = step(S, A, cfg)
    for i in range(6):
        u = TURN[A[i]] * cfg.omega
        phi = S[i, 2] + u * cfg.dt
        expected = [
            S[i, 0] + cfg.v * math.cos(phi) * cfg.dt,
            S[i, 1] + cfg.v * math.sin(phi) * cfg.dt,
            float(wrap(phi)),
            S[i, 3] - cfg.c * cfg.dt - abs(cfg.d) * cfg.dt * abs(u) / cfg.omega,
        ]
        np.testing.assert_allclose(out[i], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(step(S[i], A[i], cfg), out[i], rtol=0, atol=0)


@pytest.mark.parametrize("action,sign", [(2, 1.0), (1, -1.0)])
def test_constant_turn_rollout_lies_on_turn_circle(action, sign):
    s0 = np.array([100.0, -50.0, 0.7, 200.0])
    n = round(360 / CFG.omega_deg)  # 24 steps close the polygon
    states = rollout(s0, np.full((1, n), action), CFG)[0]
    assert states.shape == (n, 4)
    c = circle_centre(s0, sign, CFG)
    pts = np.vstack([s0[:2], states[:, :2]])
    d = np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1])
    np.testing.assert_allclose(d, CFG.turn_radius, rtol=0, atol=1e-9)
    assert CFG.turn_radius == pytest.approx(30.0 / (2 * math.sin(math.radians(7.5))))
    np.testing.assert_allclose(states[-1, :3], s0[:3], atol=1e-9)  # back to the start
    # the circle through the vertices is also the one turn_circle_fits uses at every vertex
    for s in states[::5]:
        np.testing.assert_allclose(circle_centre(s, sign, CFG), c, atol=1e-9)


def test_rollout_matches_repeated_step():
    rng = np.random.default_rng(1)
    A = rng.integers(0, 3, (7, 5))
    s0 = np.array([0.0, 0.0, 0.2, 200.0])
    out = rollout(s0, A, CFG)
    assert out.shape == (7, 5, 4)
    for c in range(7):
        s = s0
        for t in range(5):
            s = step(s, A[c, t], CFG)
            np.testing.assert_allclose(out[c, t], s, rtol=0, atol=1e-12)


def _turn_circle_fits_per_sign(s, cfg):
    """turn_circle_fits as one turn at a time (its form before both were stacked)."""
    R, h = cfg.turn_radius, 0.5 * cfg.v * cfg.dt
    off = R * np.cos(0.5 * cfg.omega * cfg.dt)
    ok = np.zeros(s.shape[:-1], dtype=bool)
    for sign in (-1.0, 1.0):
        th = s[..., 2] + sign * cfg.omega * cfg.dt
        cx = s[..., 0] + h * np.cos(th) - sign * off * np.sin(th)
        cy = s[..., 1] + h * np.sin(th) + sign * off * np.cos(th)
        ok |= (np.abs(cx) + R <= cfg.area) & (np.abs(cy) + R <= cfg.area)
    return ok


_CFG2 = DynamicsConfig(v=12.0, dt=0.5, omega_deg=20.0, c=0.5, d=-3.0)


@pytest.mark.parametrize("cfg", [CFG, _CFG2])
def test_rollout_and_turn_circle_bit_identical_to_stepwise(cfg):
    """rollout is step applied to the batch T times, bit for bit (the same operations with
    fewer numpy calls), from one start or one start per candidate, headings at +-pi
    included; turn_circle_fits is the per-sign formula bit for bit."""
    rng = np.random.default_rng(5)
    for trial in range(60):
        C, T = int(rng.integers(1, 30)), int(rng.integers(1, 7))
        A = rng.integers(0, 3, (C, T))
        s = rng.uniform(-cfg.area, cfg.area, (C, 4) if trial % 2 else (4,))
        edge = rng.choice([-np.pi, np.pi, 0.0, 3.0, -3.0])
        s[..., 2] = edge if trial % 5 == 0 else s[..., 2] / 100
        cur, ref = np.broadcast_to(s, (C, 4)), np.empty((C, T, 4))
        for t in range(T):
            cur = step(cur, A[:, t], cfg)
            ref[:, t] = cur
        out = rollout(s, A, cfg)
        assert out.flags.c_contiguous and np.array_equal(out, ref)
        for states in (out[:, -1], out, out[0, 0]):
            np.testing.assert_array_equal(
                turn_circle_fits(states, cfg), _turn_circle_fits_per_sign(states, cfg)
            )


@pytest.mark.parametrize("T", [1, 2, 3, 4, 5])
def test_all_sequences(T):
    A = all_sequences(T)
    assert A.shape == (3**T, T)
    assert len({tuple(r) for r in A}) == 3**T
    assert set(np.unique(A)) <= {0, 1, 2}
    assert np.all(A[0] == 0)


def test_feasible_rejects_leaving_area_and_exhausting_fuel():
    A = all_sequences(3)
    straight = np.zeros((1, 3), dtype=np.int64)
    # facing the east wall from 30 units away: a straight plan leaves the area
    s = np.array([975.0, 0.0, 0.0, 200.0])
    assert not feasible(rollout(s, straight, CFG), CFG)[0]
    # inside all along, but no turn circle fits at the end: still unsafe
    s = np.array([830.0, 0.0, 0.0, 200.0])
    states = rollout(s, straight, CFG)
    assert inside(states[0], CFG).all()
    assert not feasible(states, CFG)[0]
    # fuel: 3 units allow exactly the straight plan (ends at 0), nothing that turns
    s = np.array([0.0, 0.0, 0.0, 3.0])
    ok = feasible(rollout(s, A, CFG), CFG)
    assert ok[0] and ok.sum() == 1
    s[3] = 2.9
    assert not feasible(rollout(s, A, CFG), CFG).any()
    # from the centre with plenty of fuel, everything is feasible
    assert feasible(rollout(np.array([0.0, 0.0, 1.0, 200.0]), A, CFG), CFG).all()


safe_state = (
    st.tuples(
        st.floats(-1000, 1000),
        st.floats(-1000, 1000),
        st.floats(-math.pi, math.pi),
        st.floats(6.0, 200.0),  # enough fuel for three turns (2 units each)
    )
    .map(np.array)
    .filter(lambda s: bool(turn_circle_fits(s, CFG)))
)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(safe_state)
def test_safe_state_always_has_safe_plan_and_action(s):
    A = all_sequences(3)
    ok = feasible(rollout(s, A, CFG), CFG)
    assert ok.any()
    acts = safe_actions(s, CFG)
    assert acts.size > 0
    # each safe action leads to a safe state again
    for a in acts:
        assert turn_circle_fits(step(s, a, CFG), CFG)


def test_random_safe_walk_never_leaves_area():
    sc = Scenario()
    rng = np.random.default_rng(7)
    x0, y0 = sc.agent_starts()[0]
    s = np.array([x0, y0, rng.uniform(0, 2 * np.pi), 10_000.0])  # fuel for 2000 steps
    assert turn_circle_fits(s, CFG)
    a_max = 0.0
    for _ in range(2000):
        acts = safe_actions(s, CFG)
        assert acts.size > 0
        s = step(s, rng.choice(acts), CFG)
        assert inside(s, CFG)
        a_max = max(a_max, abs(s[0]), abs(s[1]))
    assert a_max > 800.0  # the walk did reach the walls, so the bound was exercised
