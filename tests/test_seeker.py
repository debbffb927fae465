"""Tests of the seeker model (eqs. 4-8) and its K-bit quantized likelihood (eqs. 20-21).

The closed forms follow `docs/model.md` (sections Seeker and Quantization): rss ~ N(m, sigma^2)
with m = mu log10(1 + max(range_max - dist, 0) / alpha), bearing noise w ~ xi t_5 +
(1 - xi) N(0, pi^2/12) wrapped to the circle, detection iff in range, rss >= 0 and the noisy
relative bearing lies within the field of view.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats
from scipy.special import xlogy

from lmswarm.config import Scenario
from lmswarm.model.angles import wrap
from lmswarm.model.quantizer import cell_rule
from lmswarm.model.seeker import Measurement, SeekerModel


def make_model(bits: int = 4, fov_deg: float = 60.0, beyond_range: str = "silent"):
    sc = Scenario().replace(
        seeker={"fov_deg": fov_deg, "beyond_range": beyond_range}, quantizer={"bits": bits}
    )
    return SeekerModel(sc.seeker, sc.quantizer, sc.prior), sc


def random_poses(rng: np.random.Generator, P: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-900, 900, P), rng.uniform(-900, 900, P), rng.uniform(-np.pi, np.pi, P)]
    )


def random_particles(rng: np.random.Generator, N: int, centre: np.ndarray) -> np.ndarray:
    """Half uniform over the area, half within range_max of ``centre``; log-uniform alpha."""
    n_near = N // 2
    rad = rng.uniform(0, 600, n_near)
    ang = rng.uniform(-np.pi, np.pi, n_near)
    near = np.column_stack([centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang)])
    far = rng.uniform(-1000, 1000, (N - n_near, 2))
    alpha = np.exp(rng.uniform(math.log(5.0), math.log(100.0), N))
    return np.column_stack([np.vstack([near, far]), alpha])


# -- normalization -----------------------------------------------------------------------


@pytest.mark.parametrize("beyond_range", ["silent", "noise"])
@pytest.mark.parametrize("fov_deg", [60.0, 180.0])
@pytest.mark.parametrize("bits", [1, 2, 4, 8])
def test_outcome_probs_sum_to_one(bits, fov_deg, beyond_range):
    model, _ = make_model(bits, fov_deg, beyond_range)
    rng = np.random.default_rng(1000 + bits)
    # K = 8 has 65537 outcomes per (pose, particle): keep the table small
    N, P = (64, 4) if bits <= 4 else (12, 3)
    poses = random_poses(rng, P)
    X = random_particles(rng, N, poses[0])
    out = model.outcome_probs(X, poses)
    L = 2**bits
    assert out.shape == (P, N, L * L + 1)
    assert model.n_outcomes == L * L + 1 and model.NO_DET == L * L
    assert np.all(out >= 0.0) and np.all(out <= 1.0)
    np.testing.assert_allclose(out.sum(axis=-1), 1.0, rtol=0, atol=1e-12)
    # some particles are detectable, so the table is not trivially all no-detection
    assert out[0, :, -1].min() < 0.9


def test_beyond_range_silent_is_never_detected():
    model, _ = make_model()
    rng = np.random.default_rng(2)
    pose = np.array([[0.0, 0.0, 0.3]])
    dist = rng.uniform(600.0, 1400.0, 50)
    ang = rng.uniform(-np.pi, np.pi, 50)
    X = np.column_stack([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(5, 100, 50)])
    X[0, :2] = (600.0, 0.0)  # exactly at range_max: range = 0, nothing heard
    out = model.outcome_probs(X, pose)
    assert np.all(out[..., -1] == 1.0)
    assert np.all(out[..., :-1] == 0.0)
    p = model.prob(X, np.repeat(pose, 3, axis=0), np.array([model.NO_DET, 0, 7]))
    assert np.all(p[:, 0] == 1.0) and np.all(p[:, 1:] == 0.0)


def test_beyond_range_noise_detects_half_the_time_in_view():
    """eq. 4 read literally: beyond range_max, rss = tau, so P(rss >= 0) = 1/2."""
    model, _ = make_model(fov_deg=180.0, beyond_range="noise")
    X = np.array([[900.0, 0.0, 22.3], [0.0, -1200.0, 50.0]])
    out = model.outcome_probs(X, np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(out[0, :, -1], 0.5, atol=1e-12)


# -- closed forms ------------------------------------------------------------------------


@pytest.mark.parametrize("beyond_range", ["silent", "noise"])
def test_detection_probability_without_fov_limit_is_phi_m_over_sigma(beyond_range):
    model, sc = make_model(bits=4, fov_deg=180.0, beyond_range=beyond_range)
    c = sc.seeker
    rng = np.random.default_rng(3)
    pose = np.array([[-200.0, 100.0, 2.0]])
    n = 40
    dist = rng.uniform(1.0, 599.0, n)
    ang = rng.uniform(-np.pi, np.pi, n)
    alpha = rng.uniform(5.0, 100.0, n)
    X = np.column_stack([pose[0, 0] + dist * np.cos(ang), pose[0, 1] + dist * np.sin(ang), alpha])
    out = model.outcome_probs(X, pose)[0]
    dist_true = np.hypot(X[:, 0] - pose[0, 0], X[:, 1] - pose[0, 1])
    m = c.mu * np.log10(1.0 + (c.range_max - dist_true) / alpha)
    expected = stats.norm.cdf(m / c.sigma_rss)
    np.testing.assert_allclose(1.0 - out[:, -1], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[:, :-1].sum(axis=-1), expected, rtol=0, atol=1e-12)
    # the rss factor alone, and its cells are the N(m, sigma^2) masses of [q_a, q_{a+1})
    Pr, Pb = model.cell_probs(X, pose)
    np.testing.assert_allclose(Pr[0].sum(-1), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Pb[0].sum(-1), 1.0, rtol=0, atol=1e-12)
    e = model.rss_edges
    cells = stats.norm.cdf((e[1:] - m[:, None]) / c.sigma_rss) - stats.norm.cdf(
        (e[:-1] - m[:, None]) / c.sigma_rss
    )
    np.testing.assert_allclose(Pr[0], cells, rtol=0, atol=1e-12)


@pytest.mark.parametrize("fov_deg", [30.0, 60.0, 120.0, 180.0])
def test_bearing_cells_match_integrated_mixture_density(fov_deg):
    model, sc = make_model(bits=4, fov_deg=fov_deg)
    c = sc.seeker
    fov = math.radians(fov_deg)
    pose = np.array([[0.0, 0.0, 0.4]])
    deltas = np.array([0.0, 0.5, -1.0, 2.0, -3.0, np.pi])
    X = np.column_stack(
        [100 * np.cos(deltas + 0.4), 100 * np.sin(deltas + 0.4), np.full(deltas.size, 22.3)]
    )
    _, Pb = model.cell_probs(X, pose)
    got = Pb[0].sum(-1)
    # the mixture density of eq. 7 in closed form (scalar, fast under quad), checked on scipy
    ct = float(stats.t.pdf(0.0, c.t_df)) / c.t_scale
    cn = 1.0 / (c.gauss_sd * math.sqrt(2 * math.pi))

    def pdf(w: float) -> float:
        t = ct * (1.0 + (w / c.t_scale) ** 2 / c.t_df) ** (-(c.t_df + 1) / 2)
        return c.xi * t + (1 - c.xi) * cn * math.exp(-0.5 * (w / c.gauss_sd) ** 2)

    ws = np.linspace(-12, 12, 97)
    ref = c.xi * stats.t.pdf(ws, c.t_df, scale=c.t_scale) + (1 - c.xi) * stats.norm.pdf(
        ws, scale=c.gauss_sd
    )
    np.testing.assert_allclose([pdf(w) for w in ws], ref, rtol=1e-12, atol=0)

    for j, delta in enumerate(deltas):
        # P(|wrap(delta + w)| <= fov) = sum_k P(w in [-fov - delta, fov - delta] + 2 pi k)
        tot = 0.0
        for k in range(-5, 6):
            lo, hi = -fov - delta + 2 * np.pi * k, fov - delta + 2 * np.pi * k
            val, _ = integrate.quad(pdf, lo, hi, epsabs=1e-13, epsrel=1e-12)
            tot += val
        assert abs(got[j] - tot) < 1e-6, (delta, got[j], tot)


def test_wrapped_cdf_periodic_and_monotone():
    model, _ = make_model()
    np.testing.assert_allclose(model.G(np.array([-np.pi])), 0.0, atol=1e-12)
    np.testing.assert_allclose(model.G(np.array([np.pi])), 1.0, atol=1e-12)
    np.testing.assert_allclose(model.G(np.array([0.0])), 0.5, atol=1e-7)  # symmetric noise
    x = np.linspace(-np.pi, np.pi, 2001)
    np.testing.assert_allclose(model.G(x + 2 * np.pi), model.G(x) + 1.0, atol=1e-12)
    np.testing.assert_allclose(model.G(x - 2 * np.pi), model.G(x) - 1.0, atol=1e-12)
    # far arguments take the periodic-reduction branch
    np.testing.assert_allclose(model.G(x + 10 * np.pi), model.G(x) + 5.0, atol=1e-9)
    np.testing.assert_allclose(model.G(x) + model.G(-x), 1.0, atol=1e-7)
    for grid in (np.linspace(-3 * np.pi, 3 * np.pi, 20001), np.linspace(-20, 20, 20001)):
        g = model.G(grid)
        assert np.all(np.diff(g) >= -1e-12)


def test_prob_agrees_with_outcome_probs():
    model, _ = make_model(bits=4)
    rng = np.random.default_rng(4)
    M, N = 30, 40
    poses = random_poses(rng, M)
    X = random_particles(rng, N, poses[0])
    # put a few particles next to each pose so detection cells have mass
    X[:M, :2] = poses[:, :2] + rng.normal(0, 150, (M, 2))
    outcomes = rng.integers(0, model.n_outcomes, M)
    outcomes[::5] = model.NO_DET
    p = model.prob(X, poses, outcomes)
    assert p.shape == (N, M)
    table = model.outcome_probs(X, poses)  # (M, N, O)
    expected = table[np.arange(M), :, outcomes].T
    np.testing.assert_allclose(p, expected, rtol=0, atol=1e-12)
    assert expected.max() > 1e-3  # the comparison is not between zeros only


# -- sampling ----------------------------------------------------------------------------


def test_sampling_agrees_with_likelihood():
    model, _ = make_model(bits=4)
    L = model.L
    rng = np.random.default_rng(20240601)
    r = np.array([300.0, 300.0, 22.3])
    pose = np.array([0.0, 300.0, 0.0])  # 300 units west of the emitter, facing it
    n = 20000
    o = np.array([model.quantize(model.sample(rng, pose, r), pose[2]) for _ in range(n)])
    p = model.outcome_probs(r[None], pose[None])[0, 0]
    # no detection: within 4 binomial standard errors
    f0 = np.mean(o == model.NO_DET)
    se = math.sqrt(p[-1] * (1 - p[-1]) / n)
    assert abs(f0 - p[-1]) < 4 * se, (f0, p[-1], se)
    det = o[o != model.NO_DET]
    # rss-cell and bearing-cell marginals among detections: total variation < 0.05
    Pdet = p[:-1].reshape(L, L)
    for axis, cells in ((1, det // L), (0, det % L)):
        expected = Pdet.sum(axis=axis) / Pdet.sum()
        emp = np.bincount(cells, minlength=L) / det.size
        tv = 0.5 * np.abs(emp - expected).sum()
        assert tv < 0.05, (axis, tv)
    # the joint too, with a looser bound (256 cells)
    emp = np.bincount(o, minlength=model.n_outcomes) / n
    assert 0.5 * np.abs(emp - p).sum() < 0.05


def test_sample_conditions_of_eq8():
    model, sc = make_model()
    rng = np.random.default_rng(5)
    r = np.array([300.0, 300.0, 22.3])
    far = model.sample(rng, np.array([300.0, -400.0, math.pi / 2]), r)  # 700 units away
    assert far == Measurement(False)
    for _ in range(200):
        z = model.sample(rng, np.array([100.0, 300.0, 0.2]), r)
        if z.detected:
            assert z.rss >= 0.0
            assert abs(float(wrap(z.bear - 0.2))) <= sc.seeker.fov + 1e-12


# -- quantizer ---------------------------------------------------------------------------


@pytest.mark.parametrize("fov_deg", [60.0, 180.0])
@pytest.mark.parametrize("bits", [1, 4, 8])
def test_quantizer_edges(bits, fov_deg):
    model, _ = make_model(bits, fov_deg)
    L = 2**bits
    fov = math.radians(fov_deg)
    eps = 1e-9
    for phi in (0.0, 2.5, -3.0):
        lo = model.quantize(Measurement(True, 1e-9, float(wrap(phi - fov + eps))), phi)
        hi = model.quantize(Measurement(True, 1e9, float(wrap(phi + fov - eps))), phi)
        assert lo == 0  # rss cell 0, bearing cell 0
        assert hi == (L - 1) * L + (L - 1)  # top rss cell, top bearing cell
        assert model.quantize(Measurement(False), phi) == model.NO_DET == L * L
        # rss cell boundaries q_a = a rss_max / L, lower edge closed
        q = model.rss_max / L
        for a in range(0, L, max(1, L // 4)):
            o = model.quantize(Measurement(True, a * q + 1e-6, phi), phi)
            assert o // L == a


def test_rss_max():
    for bits in (1, 4):
        model, sc = make_model(bits)
        expected = sc.seeker.mu * math.log10(1 + sc.seeker.range_max / sc.prior.alpha_min)
        assert model.rss_max == pytest.approx(expected, rel=1e-14)
        assert model.rss_edges[0] == 0.0 and model.rss_edges[-1] == np.inf
        np.testing.assert_allclose(model.rss_edges[:-1], np.arange(2**bits) * expected / 2**bits)
    assert make_model()[0].rss_max == pytest.approx(66.8 * math.log10(121.0), rel=1e-14)


# -- the planner's tables (CellTables) ---------------------------------------------------


@pytest.mark.parametrize("bits", [1, 4, 8])
def test_cell_tables_match_the_exact_cell_masses(bits):
    """Every-cell rows, detection factors and likelihoods agree with cell_probs / prob: the
    nearest table row moves m by <= 0.005 (|dPr/dm| <= 0.14) and delta by <= 8e-4 rad."""
    model, _ = make_model(bits)
    rng = np.random.default_rng(30 + bits)
    poses = random_poses(rng, 4)
    X = random_particles(rng, 300, poses[0])
    tab = model.tables("all")
    loc = tab.locate(X, poses)
    Pr, Pb, nd, Hc = tab.rows(loc)
    Er, Eb = model.cell_probs(X, poses)
    assert np.abs(Pr - Er).max() < 1e-3 and np.abs(Pb - Eb).max() < 2e-4
    out = model.outcome_probs(X, poses)
    assert np.abs(nd - out[..., -1]).max() < 1e-3
    np.testing.assert_allclose(Hc, -xlogy(out, out).sum(-1), atol=5e-3)
    o = rng.integers(0, model.n_outcomes, (4, 5))
    o[:, 0] = model.NO_DET
    o[:, 1] = 0
    got = tab.lik(loc, o)  # (4, 5, N)
    want = np.stack([model.prob(X, np.repeat(poses[p : p + 1], 5, 0), o[p]).T for p in range(4)])
    assert np.abs(got - want).max() < 1e-3
    assert want.max() > 1e-2


@pytest.mark.parametrize("bits", [2, 4, 8])
def test_cell_tables_sample_draws_from_the_likelihood(bits):
    """20000 outcomes drawn from one particle at a pose: no-detection frequency within 4
    binomial standard errors, the rss and bearing cells' empirical CDFs within the
    Kolmogorov-Smirnov 0.1% critical distance 1.95 / sqrt(n) of the cell masses."""
    model, _ = make_model(bits)
    L = model.L
    tab = model.tables()
    X = np.array([[300.0, 300.0, 22.3], [0.0, 0.0, 50.0]])
    pose = np.array([[100.0, 250.0, 0.4]])
    loc = tab.locate(X, pose)
    n = 20000
    U = np.random.default_rng(7).random((1, n, 3))
    o = tab.sample(loc, np.zeros(n, dtype=np.int64), U)[0]
    p = model.outcome_probs(X[:1], pose)[0, 0]
    f0 = np.mean(o == model.NO_DET)
    assert abs(f0 - p[-1]) < 4 * math.sqrt(p[-1] * (1 - p[-1]) / n) + 1e-3
    det = o[o != model.NO_DET]
    Pdet = p[:-1].reshape(L, L)
    for axis, cells in ((1, det // L), (0, det % L)):
        expected = Pdet.sum(axis=axis) / Pdet.sum()
        emp = np.bincount(cells, minlength=L) / det.size
        ks = np.abs(np.cumsum(emp) - np.cumsum(expected)).max()
        assert ks < 1.95 / math.sqrt(det.size), (axis, ks)


def test_cell_rule_exact_for_few_cells_and_close_for_smooth_sums():
    e = np.linspace(0.0, 10.0, 9)
    lo, _, w = cell_rule(e, 8)
    np.testing.assert_array_equal(lo, e[:-1])
    np.testing.assert_array_equal(w, 1.0)

    def check(e, rule, sd, centres, tol):
        lo, hi, w = rule
        for mu in centres:

            def f(a, b, mu=mu):
                p = stats.norm.cdf(b, mu, sd) - stats.norm.cdf(a, mu, sd)
                return -xlogy(p, p)  # the entropy terms the planner sums

            exact, approx = f(e[:-1], e[1:]).sum(), (w * f(lo, hi)).sum()
            assert abs(approx - exact) < tol, (mu, approx, exact)

    # rss: 256 cells over [0, 139] (the top one open), Gaussian masses of sd 3, a lattice
    # of every 4th cell (0.7 sd); entropies of one Gaussian (the MI, a difference, errs less)
    e = np.linspace(0.0, 139.0, 257)
    e[-1] = np.inf
    rule = cell_rule(e, 32, 4, open_top=True)
    assert rule[2].sum() == pytest.approx(256.0)
    check(e, rule, 3.0, (2.0, 50.3, 137.0), 5e-3)
    # bearing: 256 cells over the field of view, a density of sd 0.9 rad, 6 Gauss nodes
    e = np.linspace(-1.047, 1.047, 257)
    rule = cell_rule(e, 6)
    assert rule[2].sum() == pytest.approx(256.0)
    check(e, rule, 0.9, (-2.0, 0.0, 0.7), 2e-3)


def test_mean_rss_is_eq4_and_rss_range_its_inverse():
    """mean_rss = mu log10(1 + g / alpha) (eq. 4), within rounding of the log10 form, and
    rss_range inverts it; the seeker, quantizer and IEKF read it from the one function."""
    from lmswarm.estimation.iekf import IEKF
    from lmswarm.model.rss import mean_rss, rss_range

    rng = np.random.default_rng(0)
    g, alpha = rng.uniform(0, 600, 1000), rng.uniform(5, 100, 1000)
    m = mean_rss(g, alpha, 66.8)
    np.testing.assert_allclose(m, 66.8 * np.log10(1.0 + g / alpha), rtol=1e-14, atol=1e-13)
    np.testing.assert_allclose(rss_range(m, alpha, 66.8), g, rtol=1e-10, atol=1e-9)
    model, sc = make_model()[0], Scenario()
    assert model.rss_max == mean_rss(sc.seeker.range_max, sc.prior.alpha_min, sc.seeker.mu)
    X = np.column_stack([rng.uniform(-500, 500, (50, 2)), alpha[:50]])
    pose = np.array([[0.0, 0.0, 0.3]])
    m_model, _, _ = model.geometry(X, pose)
    d = np.hypot(X[:, 0], X[:, 1])
    expect = mean_rss(np.maximum(sc.seeker.range_max - d, 0.0), X[:, 2], sc.seeker.mu)
    np.testing.assert_array_equal(m_model[0], expect)
    ekf = IEKF(model, None, sc.prior, sc.dynamics.area, np.random.default_rng(1))
    for x in X[:5]:
        u = np.array([x[0], x[1], np.log(x[2])])
        hr = ekf.predict(u, pose)[0]
        dd = np.hypot(*x[:2])
        assert hr[0] == mean_rss(max(sc.seeker.range_max - dd, 0.0), np.exp(u[2]), sc.seeker.mu)


@pytest.mark.parametrize("bits", [4, 6])
def test_prob_in_range_only_equals_the_dense_form_bit_for_bit(bits, monkeypatch):
    """SeekerModel.prob computing only the pairs in range (``beyond_range = "silent"``) gives
    the dense form's probabilities exactly, in the same memory layout (the sums over
    measurements that follow are then the same sums)."""
    from lmswarm.model import seeker

    model, _ = make_model(bits)
    rng = np.random.default_rng(bits)
    for _ in range(20):
        N, M = 200, int(rng.integers(11, 400))
        X = np.column_stack([rng.uniform(-1000, 1000, (N, 2)), rng.uniform(5, 100, N)])
        poses = np.column_stack([rng.uniform(-1000, 1000, (M, 2)), rng.uniform(-np.pi, np.pi, M)])
        o = rng.integers(0, model.n_outcomes, M)
        o[rng.random(M) < 0.8] = model.NO_DET
        monkeypatch.setattr(seeker, "_SPARSE_MIN", 10**12)
        dense = model.prob(X, poses, o)
        monkeypatch.setattr(seeker, "_SPARSE_MIN", 0)
        monkeypatch.setattr(seeker, "_SPARSE_SHARE", 1.0)
        sparse = model.prob(X, poses, o)
        np.testing.assert_array_equal(sparse, dense)
        assert sparse.strides == dense.strides


def test_locate_in_range_only_reads_what_the_dense_form_reads(monkeypatch):
    """CellTables.locate computing only the pairs in range: the same rows i everywhere, the
    same j where i is not the zero row, and so the same rows, likelihoods, no-detection
    probabilities and draws, bit for bit."""
    model, _ = make_model()
    tab = model.tables()
    rng = np.random.default_rng(7)
    X = np.column_stack([rng.uniform(-1000, 1000, (200, 2)), rng.uniform(5, 100, 200)])
    poses = np.column_stack([rng.uniform(-1000, 1000, (27, 2)), rng.uniform(-np.pi, np.pi, 27)])
    assert_locate_paths_agree(tab, X, poses, rng, monkeypatch, share=(0.0, 0.6))


def assert_locate_paths_agree(tab, X, poses, rng, monkeypatch, share) -> None:
    """``tab.locate`` of ``X`` at ``poses`` on its in-range-only path and on the dense form
    (``_SPARSE_MIN`` forced either way): the same rows i everywhere, the same j where i is not
    the zero row, and so the same rows, likelihoods, no-detection probabilities, draws and
    information, bit for bit; the share of pairs in range lies in the open interval
    ``share``."""
    from lmswarm.model import seeker
    from lmswarm.planning.information import _information

    anc, U = rng.integers(0, 200, 16), rng.random((27, 16, 3))
    out = []
    for sparse in (False, True):
        monkeypatch.setattr(seeker, "_SPARSE_MIN", 0 if sparse else 10**12)
        loc = tab.locate(X, poses)
        z = tab.sample(loc, anc, U)
        out.append(
            (loc, tab.rows(loc, tab.reached(loc)), tab.no_detection(loc), z, tab.lik(loc, z))
        )
    (dense, *rest_d), (sparse, *rest_s) = out
    np.testing.assert_array_equal(sparse.i, dense.i)
    inr = dense.i < tab._zero
    assert share[0] < inr.mean() < share[1]
    np.testing.assert_array_equal(sparse.j[inr], dense.j[inr])
    (rows_d, nd_d, z_d, lik_d), (rows_s, nd_s, z_s, lik_s) = rest_d, rest_s
    np.testing.assert_array_equal(rows_s[1][inr], rows_d[1][inr])  # Pb, read only in range
    for x, y in zip(
        (rows_d[0], *rows_d[2:], nd_d, z_d, lik_d),
        (rows_s[0], *rows_s[2:], nd_s, z_s, lik_s),
        strict=True,
    ):
        np.testing.assert_array_equal(x, y)
    # and the planner's information from them: the out-of-range Pb rows meet zero Pr rows
    W = rng.random((27, 16, 200)).astype(np.float32)
    cols = tab.reached(dense)
    info = [_information(W, *r, tab.wr[cols], tab.wb) for r in (rows_d, rows_s)]
    np.testing.assert_array_equal(info[0], info[1])


@pytest.mark.parametrize("bits, fov_deg", [(4, 60.0), (8, 30.0), (1, 180.0)])
def test_cell_tables_sample_reads_its_rows_tables_bit_for_bit(bits, fov_deg):
    """CellTables.sample reads m, P(rss < 0 | m), delta and the view's G(-+fov - delta) from
    per-row tables: the same draws as forming them from the rows at each call (eqs. 4-8, 20)."""
    from scipy.special import ndtr, ndtri

    from lmswarm.model.seeker import Located

    model, _ = make_model(bits, fov_deg)
    tab = model.tables()
    rng = np.random.default_rng(bits)
    loc = Located(
        rng.integers(0, tab._zero + 1, (27, 200)), rng.integers(0, tab.BX.shape[0], (27, 200))
    )
    anc, U = rng.integers(0, 200, 16), rng.random((27, 16, 3))
    a_loc = loc.take((slice(None), anc))
    det = U[..., 0] < 1.0 - tab.no_detection(a_loc)
    m = np.minimum(a_loc.i, tab._zero - 1) / tab._inv_hm
    delta = a_loc.j / tab._inv_hd - np.pi
    s, L = model.cfg.sigma_rss, model.L
    lo = ndtr(-m / s)
    rss = m + s * ndtri(np.minimum(lo + U[..., 1] * (1.0 - lo), 1.0))
    a = np.clip(rss * (L / model.rss_max), 0, L - 1).astype(np.int64)
    G0, G1 = model.G(-model.fov - delta), model.G(model.fov - delta)
    w = model.G_inverse(G0 + U[..., 2] * (G1 - G0))
    b = np.clip((delta + w + model.fov) * (L / (2 * model.fov)), 0, L - 1).astype(np.int64)
    np.testing.assert_array_equal(tab.sample(loc, anc, U), np.where(det, a * L + b, L * L))
