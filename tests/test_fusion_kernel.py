"""The fusion's compiled likelihood (lmswarm.model.fusion_kernel) against the numpy path.

The kernel does numpy's floating-point operations in numpy's order; only the elementary
functions (log, log1p, arctan2, hypot, erf) come from another library, so the probabilities
agree to a few ulps, the log-likelihoods within 1e-12 relative (but where a probability is
1 - pdet with pdet within ulps of 1, FOV 180: within today's own rounding error there), and
the MH moves' bounded sums keep and drop the same rows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lmswarm import _jit
from lmswarm.config import Scenario
from lmswarm.estimation.filter import ParticleFilter
from lmswarm.model.seeker import SeekerModel

pytest.importorskip("numba")


def _model(bits=4, fov_deg=60.0, beyond_range="silent"):
    sc = Scenario().replace(
        seeker={"fov_deg": fov_deg, "beyond_range": beyond_range}, quantizer={"bits": bits}
    )
    return SeekerModel(sc.seeker, sc.quantizer, sc.prior), sc


def _cloud(rng, N, centre):
    """Half within range_max of ``centre``, half over the area; log-uniform alpha."""
    n = N // 2
    rad, ang = rng.uniform(0, 650, n), rng.uniform(-np.pi, np.pi, n)
    near = np.column_stack([centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang)])
    far = rng.uniform(-1000, 1000, (N - n, 2))
    alpha = np.exp(rng.uniform(math.log(5.0), math.log(100.0), N))
    return np.column_stack([np.vstack([near, far]), alpha])


def _measured(model, rng, M, r):
    """``M`` poses around the emitter ``r`` and outcomes drawn there (eqs. 4-8, 20)."""
    poses = np.column_stack(
        [
            r[0] + rng.uniform(-700, 700, M),
            r[1] + rng.uniform(-700, 700, M),
            rng.uniform(-np.pi, np.pi, M),
        ]
    )
    o = [model.quantize(model.sample(rng, p, r), float(p[2])) for p in poses]
    return poses, np.array(o, dtype=np.int64)


def _both(monkeypatch, f):
    """``f()`` on the numpy path, then compiled."""
    monkeypatch.setattr(_jit, "MODE", "numpy")
    a = f()
    monkeypatch.setattr(_jit, "MODE", "numba")
    return a, f()


@pytest.mark.parametrize("beyond_range", ["silent", "noise"])
@pytest.mark.parametrize("fov_deg", [60.0, 180.0])
@pytest.mark.parametrize("bits", [1, 4, 8])
def test_prob_and_loglik_agree_with_the_numpy_path(monkeypatch, bits, fov_deg, beyond_range):
    model, sc = _model(bits, fov_deg, beyond_range)
    rng = np.random.default_rng(bits + int(fov_deg))
    r = np.array([50.0, -80.0, 20.0])
    for N, M in ((200, 4), (200, 64), (37, 300)):  # numpy's dense and in-range-only paths
        X = _cloud(rng, N, r)
        poses, o = _measured(model, rng, M, r)
        o[: M // 4] = rng.integers(0, model.n_outcomes, M // 4)  # some unlikely detections
        p0, p1 = _both(monkeypatch, lambda: model.prob(X, poses, o))  # noqa: B023
        assert p1.shape == (N, M)
        np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-13)
        floor = sc.filter.lik_floor
        l0, l1 = _both(monkeypatch, lambda: model.loglik(X, poses, o, floor))  # noqa: B023
        if fov_deg < 180.0:
            np.testing.assert_allclose(l1, l0, rtol=1e-12)
        # with the whole circle in view a no detection where detection is all but certain
        # has p = 1 - pdet, pdet within ulps of 1: today's value is only good to 1e-16 / p
        # relative there, and the two agree within that rounding error
        q = np.maximum(p0, floor)
        bound = 1e-12 * np.abs(l0) + np.where(q < 1e-3, 4e-16 / q, 0.0).sum(axis=1)
        assert np.all(np.abs(l1 - l0) <= bound)


def test_history_loglik_keeps_and_drops_the_rows_the_numpy_path_does(monkeypatch):
    """The MH moves' bounded sums (newest chunks first, a row stopped below its bar): the
    same rows kept, their sums within 1e-12 relative; a dropped row's partial sum is an upper
    bound of its full one."""
    model, sc = _model()
    rng = np.random.default_rng(7)
    r = np.array([-120.0, 60.0, 30.0])
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(1))
    pf._poses, pf._outcomes = _measured(model, rng, 400, r)
    X = _cloud(rng, 600, r)
    l0, l1 = _both(monkeypatch, lambda: model.loglik(X, pf._poses, pf._outcomes, 1e-12))
    np.testing.assert_allclose(l1, l0, rtol=1e-12)
    t = l0 + rng.normal(0.0, 5.0, len(X))
    (ll0, ok0), (ll1, ok1) = _both(monkeypatch, lambda: pf._history_loglik(X, t))
    assert 0 < ok0.sum() < len(X)
    np.testing.assert_array_equal(ok1, ok0)
    np.testing.assert_array_equal(ok1, l0 >= t)
    np.testing.assert_allclose(ll1[ok1], ll0[ok0], rtol=1e-12)
    assert np.all(ll1[~ok1] >= l1[~ok1] - 1e-9)


def test_the_kernels_bearing_and_cell_masses_agree_where_their_shortcuts_switch(monkeypatch):
    """The kernel's own arctangent (an octant's ratio reduced to the nearest of the nodes i / 8)
    and its normal CDF's exact ends (1 from 6 sqrt 2 sigma above an edge, 0 from 28 sqrt 2
    below): particles on the axes, the diagonals, at the pose itself, at the ratios where the
    node switches (i / 8 +- 1/16) and at mean rss values around both ends, at K = 8 (bearing
    cells 0.5 degree wide), against the numpy path."""
    model, sc = _model(bits=8)
    rng = np.random.default_rng(11)
    ratios = np.concatenate([np.arange(17) / 16.0, np.arange(17) / 16.0 + 1e-13, [1e-300]])
    ang = np.concatenate([np.arctan(ratios), np.arange(8) * np.pi / 4])
    ang = np.concatenate([ang + q * np.pi / 2 for q in range(4)])
    rad = np.array([0.0, 1e-9, 3.0, 150.0, 420.0, 590.0, 599.999])
    A, Rd = np.meshgrid(ang, rad)
    dx, dy = (Rd * np.cos(A)).ravel(), (Rd * np.sin(A)).ravel()
    dx[np.abs(dx) < 1e-12 * Rd.ravel()] = 0.0  # the axes exactly, both signed zeros
    dy[np.abs(dy) < 1e-12 * Rd.ravel()] = -0.0
    alpha = np.exp(rng.uniform(math.log(5.0), math.log(100.0), dx.size))
    pose = np.array([[10.0, -20.0, 0.3]])
    X = np.column_stack([pose[0, 0] + dx, pose[0, 1] + dy, alpha])
    r = np.array([pose[0, 0] + 100.0, pose[0, 1] - 50.0, 20.0])
    poses, o = _measured(model, rng, 64, r)
    poses[:, :2] = pose[0, :2]  # every measurement at the one position, headings drawn
    det = rng.integers(0, model.n_outcomes - 1, 32)
    o[:32] = det  # detections in every kind of cell: far below, at and far above m
    p0, p1 = _both(monkeypatch, lambda: model.prob(X, poses, o))
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-13)
    floor = sc.filter.lik_floor
    l0, l1 = _both(monkeypatch, lambda: model.loglik(X, poses, o, floor))
    np.testing.assert_allclose(l1, l0, rtol=1e-12)


def test_in_range_compiled_is_the_numpy_path_bit_for_bit(monkeypatch):
    """:meth:`SeekerModel.in_range` compiled: the same pairs in the same order and the same
    distances and offsets, bit for bit (the planner's tables are located from them),
    including pairs at range_max exactly and within its rounding."""
    model, _ = _model()
    rng = np.random.default_rng(5)
    R = model.cfg.range_max
    poses = np.column_stack([rng.uniform(-800, 800, (40, 2)), rng.uniform(-np.pi, np.pi, 40)])
    X = _cloud(rng, 300, poses[0])
    ang = rng.uniform(-np.pi, np.pi, 40)
    edge = R * (1.0 + rng.integers(-3, 4, 40) * np.finfo(float).eps)
    X[:40, 0] = poses[0, 0] + edge * np.cos(ang)  # on the circle of range_max, within ulps
    X[:40, 1] = poses[0, 1] + edge * np.sin(ang)
    X[40, :2] = poses[1, :2]  # at a pose
    a, b = _both(monkeypatch, lambda: model.in_range(X, poses))
    assert 0 < a[0].size < X.shape[0] * poses.shape[0]
    for u, v in zip(a, b, strict=True):
        assert u.dtype == v.dtype
        np.testing.assert_array_equal(v, u)


def test_compiled_ess_and_tempering_bisection_agree_with_the_numpy_path(monkeypatch):
    """The ESS in one loop (the C library's exp, sums left to right) within 1e-13 relative of
    numpy's, and the tempering bisection's 30 steps turning the same way: the same delta
    bit for bit unless an ESS falls within those ulps of the threshold."""
    from lmswarm.estimation.resampling import ess_of

    model, sc = _model()
    rng = np.random.default_rng(3)
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(1))
    same = 0
    for _ in range(300):
        pf.lw = rng.normal(0.0, rng.uniform(0.1, 3.0), 200)
        pf.lw[rng.random(200) < 0.05] = -np.inf  # particles of weight 0
        ll = -rng.gamma(1.0, rng.uniform(0.5, 20.0), 200)
        e0, e1 = _both(monkeypatch, lambda: ess_of(pf.lw + 0.7 * ll))  # noqa: B023
        assert abs(e1 - e0) <= 1e-13 * e0
        d0, d1 = _both(monkeypatch, lambda: pf._bisect(ll, 1.0, 100.0))  # noqa: B023
        same += d0 == d1
        assert abs(d1 - d0) <= 2.0**-29
    assert same >= 297


def test_batch_prob_gives_update_what_the_numpy_path_computes():
    """``update``'s reading of a batch in one loop: the floored measurements exactly, the
    batch log-likelihood within 1e-12 relative, the predictive within 1e-13 relative."""
    from lmswarm.model.fusion_kernel import batch_prob, pair_prob

    model, sc = _model()
    rng = np.random.default_rng(9)
    r = np.array([30.0, 40.0, 25.0])
    floor = sc.filter.lik_floor
    for M in (1, 4, 13):
        X = _cloud(rng, 200, r)
        poses, o = _measured(model, rng, M, r)
        poses[0, :2] = (5000.0, 5000.0)  # out of everyone's range: a detection there is
        o[0] = 0  # floored for every particle
        W = rng.dirichlet(np.ones(200))
        p, floored, ll, pred = batch_prob(model, X, poses, o, floor, W)
        np.testing.assert_array_equal(p, pair_prob(model, X, poses, o))
        np.testing.assert_array_equal(floored, np.all(p <= floor, axis=0))
        assert floored[0]
        np.testing.assert_allclose(ll, np.log(np.maximum(p, floor)).sum(axis=1), rtol=1e-12)
        np.testing.assert_allclose(pred, W @ p, rtol=1e-13)


def test_the_compiled_mh_sweep_scores_are_the_subset_calls_bit_for_bit(monkeypatch):
    """``mh_scores`` (one MH sweep's scores in two kernel calls on the whole cloud, rows out
    of the support skipped) gives the values of the calls it replaced: the batch's
    log-likelihood of the proposals in the support, the bar t and the history's bounded
    sums on that subset (``_history_loglik``), bit for bit; with and without a batch."""
    from lmswarm.model.fusion_kernel import history, mh_scores

    monkeypatch.setattr(_jit, "MODE", "numba")
    model, sc = _model()
    rng = np.random.default_rng(11)
    r = np.array([80.0, -40.0, 20.0])
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(2))
    pf._poses, pf._outcomes = _measured(model, rng, 300, r)
    bp, bo = _measured(model, rng, 3, r)
    floor = sc.filter.lik_floor
    Xp = _cloud(rng, 400, r)
    ok = rng.random(400) < 0.8
    ll = model.loglik(Xp, pf._poses, pf._outcomes, floor) + rng.normal(0.0, 3.0, 400)
    ll_new = rng.normal(-2.0, 1.0, 400)
    base, phi = np.log(rng.random(400)) + ll, 0.37
    for poses, outcomes in ((bp, bo), (bp[:0], bo[:0])):
        batch = history(model, poses, outcomes)
        hist = pf._history_tables()
        llp, llnp, acc = mh_scores(model, Xp, ok, batch, hist, floor, base, phi, ll_new)
        want_np = np.zeros(400)
        if outcomes.size:
            want_np[ok] = model.loglik(Xp[ok], poses, outcomes, floor)
        t = base + phi * (ll_new - want_np)
        want_p, want_acc = np.full(400, -np.inf), np.zeros(400, dtype=bool)
        want_p[ok], want_acc[ok] = pf._history_loglik(Xp[ok], t[ok])
        want_acc &= want_p > t
        assert 0 < acc.sum() < ok.sum()
        np.testing.assert_array_equal(llnp, want_np)
        np.testing.assert_array_equal(acc, want_acc)
        np.testing.assert_array_equal(llp[ok], want_p[ok])


def test_the_inline_hypot_is_the_c_librarys_bit_for_bit():
    """``fusion_kernel._hypot`` (glibc's hypot algorithm, its two cases a select) against
    ``np.hypot`` on 10^7 pairs: a swarm's offsets, every exponent, nearly equal and very
    unequal pairs, signed zeros, subnormals, infinities and NaN; ``in_range`` uses it only
    where the process's check (``hypot_is_the_c_librarys``) found the same."""
    from lmswarm.model import fusion_kernel as fk

    if not fk.hypot_is_the_c_librarys():
        pytest.skip("this C library's hypot is not glibc's: in_range calls the library")
    fk._bind()
    rng = np.random.default_rng(24)
    n = 2_000_000
    a = rng.uniform(-1.0, 1.0, n)
    cases = [
        (rng.uniform(-1500.0, 1500.0, n), rng.uniform(-1500.0, 1500.0, n)),
        (rng.standard_normal(n) * 10.0 ** rng.uniform(-12, 12, n), rng.standard_normal(n)),
        (a, a * (1.0 + rng.standard_normal(n) * 1e-9)),
        (a, a * 10.0 ** rng.uniform(-20, 0, n)),
        (
            np.ldexp(rng.uniform(0.5, 1.0, n), rng.integers(-1074, 1024, n)),
            np.ldexp(rng.uniform(-1.0, 1.0, n), rng.integers(-1074, 1024, n)),
        ),
    ]
    edge = np.array([0.0, -0.0, 5e-324, 2.0**-511, 2.0**511, 1.7e308, np.inf, -np.inf, np.nan])
    cases.append((np.repeat(edge, edge.size), np.tile(edge, edge.size)))
    for x, y in cases:
        out, lib = np.empty_like(x), np.empty_like(x)
        fk._hypot_pairs(x, y, out, lib)
        with np.errstate(over="ignore"):
            ref = np.hypot(x, y)
        np.testing.assert_array_equal(out.view(np.int64), ref.view(np.int64))
        np.testing.assert_array_equal(lib.view(np.int64), ref.view(np.int64))


def test_fuse_batch_is_batch_prob_and_the_steps_after_it_bit_for_bit(monkeypatch):
    """``fuse_batch`` (update's first reading of a batch in one call) gives the values of
    ``batch_prob`` and of the numpy steps update takes after it: the floored measurements,
    the batch log-likelihood, the predictive, lw + 1.0 ll_new and its ``ess_of``, ll +
    ll_new, the count floored and whether any measurement needs the predictive check."""
    from lmswarm.estimation.resampling import ess_of
    from lmswarm.model.fusion_kernel import batch_prob, fuse_batch

    monkeypatch.setattr(_jit, "MODE", "numba")
    model, sc = _model()
    rng = np.random.default_rng(19)
    r = np.array([-60.0, 20.0, 30.0])
    floor, rp = sc.filter.lik_floor, sc.filter.recovery_p
    checked = 0
    for M in (1, 2, 4, 13):
        for far in (False, True):
            X = _cloud(rng, 200, r)
            poses, o = _measured(model, rng, M, r)
            if far:  # a detection out of everyone's range: floored for every particle
                poses[0, :2], o[0] = (5000.0, 5000.0), 0
            W = rng.dirichlet(np.ones(200))
            lw = rng.normal(0.0, 2.0, 200)
            lw[rng.random(200) < 0.05] = -np.inf
            ll = -rng.gamma(2.0, 30.0, 200)
            got = fuse_batch(model, X, poses, o, floor, W, lw, ll, rp)
            ll_new, lw1, ll1, floored, pred, ess, n_floored, check = got
            _, f0, l0, p0 = batch_prob(model, X, poses, o, floor, W)
            np.testing.assert_array_equal(floored, f0)
            np.testing.assert_array_equal(ll_new, l0)
            np.testing.assert_array_equal(pred, p0)
            np.testing.assert_array_equal(lw1, lw + 1.0 * l0)
            np.testing.assert_array_equal(ll1, ll + l0)
            assert ess == ess_of(lw + 1.0 * l0)
            assert n_floored == int(f0.sum())
            assert check == bool((f0 | (p0 < rp)).any())
            checked += check
    assert 0 < checked < 8
    with pytest.raises(IndexError):
        fuse_batch(model, X, poses, np.full(M, 10_000), floor, W, lw, ll, rp)


def test_mh_sweep_is_the_support_the_scores_and_the_moves_bit_for_bit(monkeypatch):
    """``mh_sweep`` (an MH sweep's support test, scores and accepted moves in one call)
    leaves U, ll and ll_new as ``_in_support``, ``mh_scores`` and the numpy assignments
    leave them, bit for bit, and counts the accepted moves; with and without a batch."""
    from lmswarm.model.fusion_kernel import history, mh_scores, mh_sweep

    monkeypatch.setattr(_jit, "MODE", "numba")
    model, sc = _model()
    rng = np.random.default_rng(13)
    r = np.array([80.0, -40.0, 20.0])
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(2))
    pf._poses, pf._outcomes = _measured(model, rng, 300, r)
    bp, bo = _measured(model, rng, 3, r)
    floor = sc.filter.lik_floor
    box = np.array([pf.area, *pf._la])
    for poses, outcomes in ((bp, bo), (bp[:0], bo[:0])):
        U = pf._to_u(_cloud(rng, 400, r))
        Up = U + rng.normal(0.0, 40.0, U.shape) * [1.0, 1.0, 0.02]
        Up[:25, 0] = pf.area + 1.0  # out of the support
        Up[25:40, 2] = pf._la[1] + 0.1
        Xp = pf._from_u(Up)
        ll = model.loglik(pf._from_u(U), pf._poses, pf._outcomes, floor)
        ll += rng.normal(0.0, 3.0, 400)
        ll_new = rng.normal(-2.0, 1.0, 400)
        log_u, phi = np.log(rng.random(400)), 0.37
        batch = history(model, poses, outcomes)
        hist = pf._history_tables()
        ok = pf._in_support(Up)
        llp, llnp, acc = mh_scores(model, Xp, ok, batch, hist, floor, log_u + ll, phi, ll_new)
        want_U, want_ll, want_new = U.copy(), ll.copy(), ll_new.copy()
        want_U[acc], want_ll[acc], want_new[acc] = Up[acc], llp[acc], llnp[acc]
        n = mh_sweep(model, U, Up, Xp, ll, ll_new, log_u, phi, box, batch, hist, floor)
        assert n == acc.sum() and 0 < n < ok.sum()
        np.testing.assert_array_equal(U, want_U)
        np.testing.assert_array_equal(ll, want_ll)
        np.testing.assert_array_equal(ll_new, want_new)
    with pytest.raises(ValueError, match="in place"):
        mh_sweep(model, U[:, ::-1], Up, Xp, ll, ll_new, log_u, phi, box, batch, hist, floor)


def test_compiled_ancestors_are_numpys_inverse_cdf_bit_for_bit(monkeypatch):
    """``resampling._inverse_cdf`` compiled (``fusion_kernel.ancestors``): the indices of
    np.cumsum / searchsorted(side="right") / the cap at N - 1, for weights with zeros, one
    particle, uniforms on cdf values exactly (the ties), above the last one and NaN; and,
    numpy's bisection step for step, on what no scheme passes: unsorted uniforms, negative,
    infinite and NaN weights."""
    from lmswarm.estimation import resampling
    from lmswarm.model.fusion_kernel import ancestors

    rng = np.random.default_rng(7)
    for trial in range(400):
        N = int(rng.choice([1, 2, 3, 17, 200, 1000]))
        W = rng.dirichlet(np.full(N, rng.uniform(0.05, 2.0)))
        W[rng.random(N) < 0.2] = 0.0
        W = W / W.sum() if W.sum() > 0 else np.full(N, 1.0 / N)
        M = int(rng.integers(1, 2 * N + 2))
        u = np.sort(rng.random(M))
        if trial % 3 == 0:  # uniforms on the cdf's values: ties go right
            cdf = np.cumsum(W)
            u = np.sort(np.concatenate([u, cdf[rng.integers(0, N, M)]]))
        if trial % 7 == 0:
            u = np.concatenate([u, [1.0, 1.5, np.nan]])
        monkeypatch.setattr(resampling._jit, "MODE", "numpy")
        want = resampling._inverse_cdf(u, W)
        monkeypatch.setattr(resampling._jit, "MODE", "numba")
        got = resampling._inverse_cdf(u, W)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
    for trial in range(3000):
        N, M = int(rng.integers(1, 60)), int(rng.integers(0, 80))
        W = rng.normal(0.0, 1.0, N) if trial % 2 else rng.dirichlet(np.ones(N))
        W[rng.random(N) < 0.05] = rng.choice([np.nan, np.inf, -np.inf])
        u = rng.normal(0.5, 0.6, M) if trial % 3 else np.sort(rng.random(M))
        u[rng.random(M) < 0.05] = np.nan
        with np.errstate(invalid="ignore"):
            cdf = np.cumsum(W)
            cdf[-1] = 1.0
            want = np.minimum(np.searchsorted(cdf, u, side="right"), N - 1)
            np.testing.assert_array_equal(ancestors(u, W), want)
    assert ancestors(u.astype(np.float32), W) is None
