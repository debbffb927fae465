"""Gaussian-noise IEKF baseline (section 5.2.3): Kalman limit, stability, skips, planning gain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lmswarm.config import ConfigError, Scenario
from lmswarm.estimation.iekf import IEKF, IEKFConfig, iekf_information, iekf_update
from lmswarm.model.dynamics import rollout
from lmswarm.model.seeker import SeekerModel

SC = Scenario()
SK = SeekerModel(SC.seeker, SC.quantizer, SC.prior)
AREA = SC.dynamics.area
R_TRUE = np.array([300.0, 300.0, 22.3])
NONE = np.empty((0, 3))


def _filter(seed: int = 0, cfg: IEKFConfig | None = None) -> IEKF:
    return IEKF(SK, cfg, SC.prior, AREA, np.random.default_rng(seed))


def _orbit(center, phase, steps):
    """Poses ``(steps, 3)`` of an agent circling at constant turn around ``center``."""
    R = SC.dynamics.turn_radius
    s = np.array(
        [center[0] + R * np.cos(phase), center[1] + R * np.sin(phase), phase + np.pi / 2, 1e9]
    )
    return rollout(s, np.full((1, steps), 2), SC.dynamics)[0, :, :3]


def _measure(rng, poses, r=R_TRUE):
    """Quantized outcomes ``(P,)`` simulated with the real (mixture-noise) seeker (eqs. 4-8)."""
    return np.array([SK.quantize(SK.sample(rng, p, r), p[2]) for p in poses])


def _spd_random(rng, n):
    A = rng.standard_normal((n, n))
    return A @ A.T + n * np.eye(n)


# -- (1) the generic update -------------------------------------------------------------------
def test_linear_gaussian_update_is_the_kalman_filter():
    """h(x) = A x: the IEKF's posterior is the closed-form KF posterior, and it stops at once."""
    rng = np.random.default_rng(1)
    n, p = 3, 2
    m = rng.standard_normal(n)
    P = _spd_random(rng, n)
    A = rng.standard_normal((p, n))
    R = _spd_random(rng, p) * 0.3
    z = rng.standard_normal(p)
    S = A @ P @ A.T + R
    K = P @ A.T @ np.linalg.inv(S)
    m_kf = m + K @ (z - A @ m)
    P_kf = P - K @ S @ K.T
    mu, Pu, it, ok = iekf_update(m, P, z, lambda x: A @ x, lambda x: A, R, 10, 1e-4)
    np.testing.assert_allclose(mu, m_kf, atol=1e-9)
    np.testing.assert_allclose(Pu, P_kf, atol=1e-9)
    assert ok and it == 2  # the second Gauss-Newton step of a linear model is zero
    # a bearing-like component off by 2 pi gives the same posterior once wrapped
    z2 = z + np.array([0.0, 2 * np.pi])
    ang = np.array([False, True])
    mu2, Pu2, _, _ = iekf_update(m, P, z2, lambda x: A @ x, lambda x: A, R, 10, 1e-4, angles=ang)
    np.testing.assert_allclose(mu2, m_kf, atol=1e-9)
    np.testing.assert_allclose(Pu2, P_kf, atol=1e-9)


def test_nonlinear_update_converges_to_the_map():
    """Range-bearing h: the converged iterate zeroes the MAP cost's gradient (Gauss-Newton)."""
    s = np.array([0.0, 0.0])

    def h(x):
        d = x - s
        return np.array([np.hypot(*d), np.arctan2(d[1], d[0])])

    def H(x):
        d = x - s
        r2 = d @ d
        return np.array([d / math.sqrt(r2), [-d[1] / r2, d[0] / r2]])

    m, P = np.array([40.0, 10.0]), np.diag([400.0, 400.0])
    R = np.diag([4.0, 0.05**2])
    z = np.array([50.0, 0.9])
    x, Px, _, ok = iekf_update(m, P, z, h, H, R, 50, 1e-10)
    assert ok
    grad = np.linalg.solve(P, x - m) - H(x).T @ np.linalg.solve(R, z - h(x))
    assert np.linalg.norm(grad) < 1e-8 * np.linalg.norm(np.linalg.solve(P, x - m))
    assert np.all(np.linalg.eigvalsh(Px) > 0) and np.allclose(Px, Px.T)


# -- the filter -------------------------------------------------------------------------------
def test_prior_moments():
    """Moments of the uniform prior: centre, area^2/3, log-alpha range^2/12; 15.55 nat."""
    f = _filter()
    np.testing.assert_array_equal(f.mean(), [0.0, 0.0])
    np.testing.assert_allclose(f.cov(), np.diag([AREA**2 / 3] * 2))
    la = np.log([SC.prior.alpha_min, SC.prior.alpha_max])
    assert f.u[2] == pytest.approx(la.mean())
    assert f.P[2, 2] == pytest.approx((la[1] - la[0]) ** 2 / 12)
    assert f.entropy() == pytest.approx(15.5548, abs=1e-3)  # docs/model.md: uniform prior
    with pytest.raises(ConfigError):
        IEKFConfig(info_block="diag")


def test_measurement_is_the_cell_centre():
    """z of every detection outcome is the quantizer's cell centre (open top cell included)."""
    f = _filter()
    L = SK.L
    o = np.arange(L * L)
    poses = np.column_stack([np.zeros((o.size, 2)), np.linspace(-3, 3, o.size)])
    z = f.measurement(poses, o)
    expect = np.array(
        [SK.quantizer.cell_centre(int(k), p[2]) for k, p in zip(o, poses, strict=True)]
    )
    np.testing.assert_allclose(z, expect, atol=1e-12)


def test_jacobian_matches_finite_differences():
    """H of eqs. 4-6 w.r.t. u = [x, y, log alpha], in range, against central differences."""
    f = _filter()
    u = np.array([120.0, -40.0, math.log(22.3)])
    poses = np.array([[0.0, 0.0, 0.0], [300.0, 100.0, 2.0], [-200.0, -300.0, 1.0]])
    _, _, Hr, Hb, _ = f.predict(u, poses)
    eps = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        hr1, hb1, *_ = f.predict(u + e, poses)
        hr0, hb0, *_ = f.predict(u - e, poses)
        np.testing.assert_allclose(Hr[:, j], (hr1 - hr0) / (2 * eps), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(Hb[:, j], (hb1 - hb0) / (2 * eps), rtol=1e-6, atol=1e-9)
    far = f.predict(u, np.array([[900.0, 900.0, 0.0]]))
    assert far[0][0] == 0.0 and np.all(far[2] == 0.0) and not far[4][0]  # flat beyond range


# -- (2) a 100-step run on the real seeker ----------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stays_positive_definite_and_converges(seed):
    """Four agents circling near the emitter at (300, 300, 22.3), mixture bearing noise.

    Every step the covariance is finite, symmetric and positive definite, det never grows (no
    process noise; Joseph form with the optimal gain), the state stays in the prior box, and
    with detections coming the error falls from 424 to a few tens of units.
    """
    rng = np.random.default_rng(seed)
    f = _filter(seed)
    centres = [(150.0, 150.0), (450.0, 150.0), (450.0, 450.0), (150.0, 450.0)]
    poses = np.stack([_orbit(c, k * np.pi / 2, 100) for k, c in enumerate(centres)], axis=1)
    err0 = np.linalg.norm(f.mean() - R_TRUE[:2])
    det_prev = np.linalg.det(f.P)
    errs = []
    for k in range(100):
        f.update(poses[k], _measure(rng, poses[k]))
        assert np.all(np.isfinite(f.u)) and np.all(np.isfinite(f.P))
        np.testing.assert_array_equal(f.P, f.P.T)
        assert np.linalg.eigvalsh(f.P)[0] > 0
        d = np.linalg.det(f.P)
        assert d <= det_prev * (1 + 1e-9)
        det_prev = d
        assert np.all(np.abs(f.u[:2]) <= AREA)
        errs.append(np.linalg.norm(f.mean() - R_TRUE[:2]))
    assert f.n_measurements == 400
    assert f.n_detections + f.n_skipped == 400 and f.n_detections > 80
    assert f.n_rejected == 0
    assert errs[-1] < 0.1 * err0
    assert np.mean(errs[-20:]) < np.mean(errs[:10])
    assert abs(f.alpha - R_TRUE[2]) < 5.0
    assert f.entropy() < 10.0


def test_degenerate_geometry_stays_finite_and_in_the_box():
    """A detection from a pose on top of the estimate, and one pulling outside the area."""
    f = _filter()
    f.update(np.array([[0.0, 0.0, 0.0]]), np.array([SK.L * (SK.L - 1) + SK.L // 2]))
    assert np.all(np.isfinite(f.P)) and np.linalg.eigvalsh(f.P)[0] > 0
    g = _filter()
    g.u[:2] = [950.0, 950.0]
    pose = np.array([[900.0, 900.0, np.pi / 4]])  # facing out of the area, strong rss
    for _ in range(20):
        g.update(pose, np.array([5 * SK.L + SK.L // 2]))
    assert np.all(np.abs(g.u[:2]) <= AREA)
    assert SC.prior.alpha_min <= g.alpha <= SC.prior.alpha_max
    assert np.linalg.eigvalsh(g.P)[0] > 0


# -- (3) non-detections -------------------------------------------------------------------------
def test_non_detections_leave_the_belief_unchanged():
    """No likelihood for "not seen" (the baseline's limitation): mean and cov untouched."""
    rng = np.random.default_rng(3)
    f = _filter()
    poses = _orbit((300.0, 300.0), 0.0, 8)
    f.update(poses, _measure(rng, poses))
    u, P = f.u.copy(), f.P.copy()
    n_upd = f.n_updates
    far = np.array([[-900.0, -900.0, 0.0], [-800.0, 900.0, 1.0], [900.0, -900.0, 2.0]])
    f.update(far, np.full(3, SK.NO_DET))
    np.testing.assert_array_equal(f.u, u)
    np.testing.assert_array_equal(f.P, P)
    assert f.n_updates == n_upd and f.n_skipped >= 3
    # a batch mixing detections and non-detections = the batch of its detections alone
    g = _filter()
    g.u, g.P = u.copy(), P.copy()
    h = _filter()
    h.u, h.P = u.copy(), P.copy()
    o = np.array([SK.NO_DET, 9 * SK.L + 8, SK.NO_DET, 8 * SK.L + 7])
    ps = _orbit((250.0, 250.0), 1.0, 4)
    g.update(ps, o)
    h.update(ps[[1, 3]], o[[1, 3]])
    np.testing.assert_array_equal(g.u, h.u)
    np.testing.assert_array_equal(g.P, h.P)
    assert (g.n_skipped, g.n_detections, g.n_measurements) == (2, 2, 4)


# -- (4) the planning objective -------------------------------------------------------------------
def _informed(seed=0, steps=30):
    rng = np.random.default_rng(seed)
    f = _filter(seed)
    poses = np.stack([_orbit((200.0, 200.0), 0.0, steps), _orbit((400.0, 400.0), 2.0, steps)], 1)
    for k in range(steps):
        f.update(poses[k], _measure(rng, poses[k]))
    return f


@pytest.mark.parametrize("block", ["position", "full"])
def test_information_facing_vs_away_vs_out_of_range(block):
    """Gain > 0 facing the estimate within range, 0 facing away (out of the FOV) or too far."""
    informed = _informed()
    f = _filter(cfg=IEKFConfig(info_block=block))
    f.u, f.P = informed.u.copy(), informed.P.copy()
    mx, my = f.mean()
    toward = np.pi / 4  # from (mx - 200, my - 200) to the estimate
    facing = np.array([[mx - 200.0, my - 200.0, toward]])
    away = np.array([[mx - 200.0, my - 200.0, toward + np.pi]])
    far = np.array([[mx - 700.0, my - 700.0, toward]])  # 990 units: out of range
    poses = np.stack([facing, away, far])  # (3, 1, 3)
    gain = iekf_information(f, NONE, poses)
    assert gain.shape == (3,)
    assert gain[0] > 0 and gain[1] == 0.0 and gain[2] == 0.0
    # random candidates: >= 0, and the batch equals candidate-by-candidate
    rng = np.random.default_rng(5)
    C = np.column_stack(
        [rng.uniform(-400, 900, 60), rng.uniform(-400, 900, 60), rng.uniform(-np.pi, np.pi, 60)]
    ).reshape(20, 3, 3)
    fixed = C[0]
    g = iekf_information(f, fixed, C[1:])
    assert np.all(g >= 0)
    one = np.array([iekf_information(f, fixed, C[c : c + 1])[0] for c in range(1, 20)])
    np.testing.assert_allclose(g, one, rtol=1e-10, atol=1e-12)


def test_information_subtracts_the_fixed_poses():
    """Chain rule: G(fixed + cand) = G(fixed) + G(cand | fixed); facing twice adds less."""
    f = _informed(1)
    mx, my = f.mean()
    p1 = np.array([[mx - 150.0, my, 0.0], [mx, my - 150.0, np.pi / 2]])
    p2 = np.array([[mx + 150.0, my, np.pi], [mx + 100.0, my + 100.0, -3 * np.pi / 4]])
    g_fixed = iekf_information(f, NONE, p1[None])[0]
    g_cond = iekf_information(f, p1, p2[None])[0]
    g_all = iekf_information(f, NONE, np.concatenate([p1, p2])[None])[0]
    assert g_fixed > 0 and g_cond > 0
    assert g_fixed + g_cond == pytest.approx(g_all, rel=1e-9)
    # the same pose planned by an earlier agent is worth less the second time
    assert iekf_information(f, p2, p2[None])[0] < iekf_information(f, NONE, p2[None])[0]
