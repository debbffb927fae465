"""Particle filter: exact fusion, agreement with a grid posterior, no collapse, calibration."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.special import logsumexp

from lmswarm.config import Scenario
from lmswarm.estimation.filter import ParticleFilter
from lmswarm.model import streams
from lmswarm.model.dynamics import rollout
from lmswarm.model.seeker import SeekerModel


def _orbit(center, phase, steps, sc):
    """Poses ``(steps, 3)`` of an agent circling at constant turn around ``center``."""
    R = sc.dynamics.turn_radius
    s = np.array(
        [center[0] + R * np.cos(phase), center[1] + R * np.sin(phase), phase + np.pi / 2, 1e9]
    )
    return rollout(s, np.full((1, steps), 2), sc.dynamics)[0, :, :3]


def _measure(sk, rng, poses, r):
    return np.array([sk.quantize(sk.sample(rng, p, r), p[2]) for p in poses])


def _model(sc):
    return SeekerModel(sc.seeker, sc.quantizer, sc.prior)


def test_batch_update_is_the_product_of_likelihoods():
    """Without resampling, lw after a batch is the sum of the log-likelihoods (eq. 19)."""
    sc = Scenario().replace(filter={"particles": 500, "ess_threshold": 1e-9, "tempering": False})
    sk = _model(sc)
    rng = np.random.default_rng(0)
    pf = ParticleFilter(sk, sc.filter, sc.prior, sc.dynamics.area, rng)
    poses = _orbit((0.0, 0.0), 0.0, 6, sc)
    r = np.array([300.0, 300.0, 22.3])
    o = _measure(sk, rng, poses, r)
    X = pf.X.copy()
    pf.update(poses[:3], o[:3])
    pf.update(poses[3:], o[3:])
    expect = sum(
        np.log(np.maximum(sk.prob(X, poses[k : k + 1], o[k : k + 1])[:, 0], 1e-12))
        for k in range(6)
    )
    np.testing.assert_allclose(pf.lw, expect, atol=1e-9)
    np.testing.assert_array_equal(pf.X, X)


def _grid_posterior(sk, sc, poses, o, n=90, na=24):
    """Posterior mean and sd of (x, y) on a grid over (x, y, log alpha) (uniform prior)."""
    a = sc.dynamics.area
    xs = np.linspace(-a, a, n)
    las = np.linspace(np.log(sc.prior.alpha_min), np.log(sc.prior.alpha_max), na)
    G = np.array(np.meshgrid(xs, xs, np.exp(las), indexing="ij")).reshape(3, -1).T
    ll = sk.loglik(G, poses, o, 1e-12)
    w = np.exp(ll - ll.max())
    w /= w.sum()
    m = w @ G[:, :2]
    sd = np.sqrt(w @ (G[:, :2] - m) ** 2)
    return m, sd


def test_filter_matches_grid_posterior():
    """Resample-move keeps the exact posterior: mean within 0.3 sd of a fine grid's."""
    sc = Scenario().replace(
        dynamics={"area": 500.0},
        filter={"particles": 2000},
        scenario={"starts": [[0.0, 0.0]], "agents": 1},
    )
    sk = _model(sc)
    rng = np.random.default_rng(3)
    r = np.array([150.0, 100.0, 22.3])
    poses = np.concatenate(
        [_orbit((-150.0, -100.0), 0.0, 12, sc), _orbit((200.0, -250.0), 1.0, 12, sc)]
    )
    o = _measure(sk, rng, poses, r)
    m_grid, sd_grid = _grid_posterior(sk, sc, poses, o)
    pf = ParticleFilter(sk, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(4))
    for k in range(0, len(poses), 2):
        pf.update(poses[k : k + 2], o[k : k + 2])
    assert pf.n_resample > 0, "the test should exercise resample-move"
    m = pf.mean()
    sd = np.sqrt(np.diag(pf.cov()))
    assert np.all(np.abs(m - m_grid) < 0.3 * sd_grid), (m, m_grid, sd_grid)
    assert np.all(np.abs(sd / sd_grid - 1) < 0.3), (sd, sd_grid)


def test_posterior_shrinks_below_particle_spacing_without_collapse():
    """After 80 steps of two orbiting agents the cloud is far tighter than the prior grid,
    and stays diverse (no collapse onto a few duplicated particles)."""
    sc = Scenario().replace(filter={"particles": 400}, seeker={"fov_deg": 180.0})
    sk = _model(sc)
    rng = np.random.default_rng(7)
    r = np.array([300.0, 300.0, 22.3])
    poses = np.stack([_orbit((0.0, 50.0), 0.0, 80, sc), _orbit((600.0, 100.0), 2.0, 80, sc)], 1)
    pf = ParticleFilter(sk, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(8))
    for k in range(80):
        pf.update(poses[k], _measure(sk, rng, poses[k], r))
    spacing = 2 * sc.dynamics.area / np.sqrt(pf.N)  # 100 units
    sd = np.sqrt(np.trace(pf.cov()))
    assert sd < spacing / 10, sd
    assert len(np.unique(pf.X[:, 0])) > pf.N / 3
    assert np.linalg.norm(pf.mean() - r[:2]) < 5 * sd + 1.0
    assert 0.1 < pf.accepted < 0.95


@pytest.mark.slow
def test_credible_regions_are_calibrated():
    """Simulation-based calibration: with the emitter drawn from the prior, the truth falls in
    the posterior's 95% region (ranked by Gaussian-fit Mahalanobis distance) at about 95%,
    and the rank statistic is uniform."""
    sc = Scenario().replace(
        dynamics={"area": 500.0},
        filter={"particles": 1000},
        scenario={"starts": [[0.0, 0.0]], "agents": 1},
    )
    sk = _model(sc)
    rng = np.random.default_rng(11)
    poses = np.stack([_orbit((-150.0, 0.0), 0.0, 25, sc), _orbit((150.0, 50.0), 1.0, 25, sc)], 1)
    u = []
    for rep in range(60):
        r = np.array(
            [
                rng.uniform(-500, 500),
                rng.uniform(-500, 500),
                np.exp(rng.uniform(np.log(5), np.log(100))),
            ]
        )
        pf = ParticleFilter(
            sk, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(1000 + rep)
        )
        for k in range(25):
            pf.update(poses[k], _measure(sk, rng, poses[k], r))
        m, C = pf.mean(), pf.cov()
        Ci = np.linalg.inv(C)
        d = pf.X[:, :2] - m
        md = np.einsum("ni,ij,nj->n", d, Ci, d)
        mt = (r[:2] - m) @ Ci @ (r[:2] - m)
        u.append(float(pf.W @ (md < mt)))
    u = np.array(u)
    coverage = np.mean(u < 0.95)
    assert 0.85 <= coverage <= 1.0, coverage
    assert stats.kstest(u, "uniform").pvalue > 0.01


# -- contradicted clouds (issue 12) --------------------------------------------------------
_DATA = Path(__file__).parent / "data" / "south_line_run15_agent6.npz"
_ROOT = Path(__file__).parent.parent


def _replay_south_line(recovery_p):
    """Agent 6 of run 15 of the 8-agent south line (seed 0), fed its recorded batches.

    The batches are those the agent fused in that run before the fix (``tests/data``); the
    filter draws from the agent's own stream, so with recovery off this is the failing run.
    """
    d = np.load(_DATA)
    sc = Scenario.from_toml(_ROOT / "scenarios" / "south-line-8.toml")
    sc = sc.replace(filter={"recovery_p": recovery_p})
    rng = streams.generator(0, 15, streams.AGENT, 6, streams.FILTER)
    pf = ParticleFilter(_model(sc), sc.filter, sc.prior, sc.dynamics.area, rng)
    cut = np.cumsum(d["sizes"])[:-1]
    for P, O in zip(np.split(d["poses"], cut), np.split(d["outcomes"], cut), strict=True):
        pf.update(P, O.astype(np.int64))
    z = (pf.mean() - d["target"][:2]) / np.sqrt(np.diag(pf.cov()))
    return pf, float(np.hypot(*z))


def test_south_line_agent6_recovers_from_floored_measurements():
    """Regression (issue 12): two detections no particle explained froze the cloud 5 sd off.

    Without recovery the replay reproduces the frozen cloud (every particle floored alike, so
    no resampling and no move); with it the floor is counted, the cloud re-seeded, and the
    final mean is within 2 sd of the truth, the cloud as tight in log-likelihood as a
    posterior sample in 3-D (max - mean below 4 nats; it was 15 before the fix).
    """
    frozen, z_off = _replay_south_line(0.0)
    assert frozen.n_floored >= 1 and frozen.n_recoveries == 0
    assert z_off > 4.0
    pf, z_on = _replay_south_line(1e-6)
    assert pf.n_floored >= 1 and pf.n_recoveries >= 1 and pf.n_unresolved == 0
    assert z_on < 2.0
    assert pf.ll.max() - pf.W @ pf.ll < 4.0


def test_contradicted_cloud_is_reseeded_onto_the_posterior():
    """A cloud moved 100 units off its posterior is found out by one impossible detection.

    The cloud is the posterior of 72 measurements around an emitter, shifted east by 100 units
    (a wrong belief its weights cannot see); a detection from 595 units west of the emitter
    is impossible from 650 units and more, floored for every particle. The re-seed must bring
    the mean back within 3 posterior sd of a grid posterior on all the data.
    """
    sc = Scenario().replace(
        seeker={"fov_deg": 180.0},
        filter={"particles": 400},
        scenario={"starts": [[0.0, 0.0]], "agents": 1},
    )
    sk = _model(sc)
    rng = np.random.default_rng(11)
    r = np.array([100.0, 50.0, 22.3])
    centers = ((60.0, 20.0), (150.0, 110.0), (40.0, 140.0))
    poses = np.concatenate([_orbit(c, float(j), 24, sc) for j, c in enumerate(centers)])
    o = _measure(sk, rng, poses, r)
    pf = ParticleFilter(sk, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(5))
    for j in range(3):
        pf.update(poses[24 * j : 24 * (j + 1)], o[24 * j : 24 * (j + 1)])
    assert pf.n_recoveries == 0
    pf.X = pf.X + np.array([100.0, 0.0, 0.0])  # the wrong belief
    pf.ll = sk.loglik(pf.X, poses, o, sc.filter.lik_floor)
    far = np.array([[r[0] - 595.0, r[1], 0.0]])  # facing the emitter, 595 units west
    z = sk.sample(rng, far[0], r)
    while not z.detected:
        z = sk.sample(rng, far[0], r)
    o_far = np.array([sk.quantize(z, 0.0)])
    assert np.all(sk.prob(pf.X, far, o_far) <= sc.filter.lik_floor)
    pf.update(far, o_far)
    assert pf.n_floored == 1 and pf.n_recoveries == 1 and pf.n_unresolved == 0
    m, sd = _zoom_grid_posterior(sk, np.concatenate([poses, far]), np.concatenate([o, o_far]), r)
    assert np.all(np.abs(pf.mean() - m) < 3 * sd)
    assert np.all(np.sqrt(np.diag(pf.cov())) < 2 * sd)


_LOSSY = Path(__file__).parent / "data" / "lossy30_w4_run0_agent0.npz"


def test_first_detection_beyond_the_cloud_is_resolved():
    """Regression (``lmswarm simulate --netem lossy-30 --window 4``, seed 0, agent 0, tick 32).

    The agent's first detection, from 589 units, came after its non-detections had moved the
    whole cloud more than 1000 units away: floored for every particle. The re-seed's kernels
    around the cloud and its 5% prior share found no candidate in the thin crescent the
    detection leaves, so the re-seed ended where it began (``unresolved``) until the next
    detections. Candidates from the detection's range band find it: after the replay no
    particle is beyond range_max of that pose and the detection is no longer contradicted.
    """
    d = np.load(_LOSSY)
    sc = Scenario()
    rng = streams.generator(0, 0, streams.AGENT, 0, streams.FILTER)
    sk = _model(sc)
    pf = ParticleFilter(sk, sc.filter, sc.prior, sc.dynamics.area, rng)
    cut = np.cumsum(d["sizes"])[:-1]
    for P, O in zip(np.split(d["poses"], cut), np.split(d["outcomes"], cut), strict=True):
        pf.update(P, O.astype(np.int64))
    last, o = d["poses"][-1:], d["outcomes"][-1:].astype(np.int64)
    assert o[0] != sk.NO_DET
    assert pf.health() == {"floored": 1, "recoveries": 1, "unresolved": 0}
    assert np.hypot(*(pf.X[:, :2] - last[0, :2]).T).max() < sc.seeker.range_max
    assert pf.predictive_tail(last, o)[0] > sc.filter.recovery_p


def test_reseed_weights_are_the_exhaustive_importance_weights():
    """The re-seed's importance step (:meth:`ParticleFilter._importance`) on the recorded first
    detection beyond the cloud (lossy-30 window-4 run, agent 0), from a cloud with copies:

    * its mixture density equals the sum over every particle's kernel, copies included (the
      direct O(M N) formula), with the uniform prior and the range band: exact, rtol 1e-9;
    * the cheap bound (``exact=False``) is below it everywhere;
    * a candidate it scores has the full history's log-likelihood and log-weight (to 1e-9),
      and every candidate it drops is below the best full log-weight by ``_PRUNE_NATS``, its
      partial log-likelihood above its full one (each log p(o | r) <= 0);
    * the MH moves' bounded log-likelihood keeps a row exactly when its full sum reaches its
      bar, with the full sum.
    """
    from lmswarm.estimation import filter as fl

    d = np.load(_LOSSY)
    sc = Scenario()
    sk = _model(sc)
    pf = ParticleFilter(sk, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(3))
    cut = np.cumsum(d["sizes"])[:-1]
    batches = list(zip(np.split(d["poses"], cut), np.split(d["outcomes"], cut), strict=True))
    for P, O in batches[:-1]:
        pf.update(P, O.astype(np.int64))
    P, O = batches[-1][0], batches[-1][1].astype(np.int64)
    pf.X = pf.X[np.repeat(np.arange(pf.N // 2), 2)]  # every particle twice
    pf._poses, pf._outcomes = np.concatenate([pf._poses, P]), np.concatenate([pf._outcomes, O])
    anchors = pf._anchors(P, O)
    assert len(anchors) == 1
    C, mix = pf._defensive_candidates(anchors)
    log_q = pf._log_q(C, mix)
    # direct: the kernels around all N rows, (M, N, 3) offsets whitened by Sigma's Cholesky
    U = pf._to_u(pf.X)
    Z = np.einsum("mnk,jk->mnj", C[:, None, :] - U[None, :, :], mix.Linv)
    d2 = np.sum(Z * Z, axis=-1)
    S, N = len(fl._RESEED_SCALES), pf.N
    comp = [
        lc
        + logsumexp(-0.5 * d2 / (f * pf.h) ** 2, axis=1)
        - np.log(N)
        - 3 * np.log(f * pf.h)
        - mix.log_det
        for lc, f in zip(mix.log_c[:S], fl._RESEED_SCALES, strict=True)
    ]
    la = pf._la
    comp.append(np.full(len(C), mix.log_c[S] - np.log((la[1] - la[0]) * (2 * pf.area) ** 2)))
    comp.append(mix.log_c[S + 1] + pf._log_range_band(anchors[0], C))
    np.testing.assert_allclose(log_q, logsumexp(np.column_stack(comp), axis=1), rtol=1e-9)
    assert np.all(pf._log_q(C, mix, exact=False) <= log_q + 1e-9)
    ll, lw = pf._importance(C, mix)
    ll_full = sk.loglik(pf._from_u(C), pf._poses, pf._outcomes, sc.filter.lik_floor)
    lw_full = ll_full - log_q
    kept = np.isfinite(lw)
    assert 0 < kept.sum() < len(C)  # it drops some, and not all
    np.testing.assert_allclose(ll[kept], ll_full[kept], rtol=1e-9)
    np.testing.assert_allclose(lw[kept], lw_full[kept], rtol=1e-9, atol=1e-9)
    assert lw_full[kept].max() == lw_full.max()
    assert np.all(lw_full[~kept] < lw_full.max() - fl._PRUNE_NATS)
    assert np.all(ll[~kept] >= ll_full[~kept] - 1e-9)
    # the MH moves' bounded log-likelihood: a row is kept iff its full sum reaches its bar
    t = ll_full + np.random.default_rng(4).normal(0.0, 5.0, len(C))
    ll_b, ok = pf._history_loglik(pf._from_u(C), t)
    assert 0 < ok.sum() < len(C)
    np.testing.assert_array_equal(ok, ll_full >= t)
    np.testing.assert_allclose(ll_b[ok], ll_full[ok], rtol=1e-9)
    assert np.all(ll_b[~ok] >= ll_full[~ok] - 1e-9)


@pytest.mark.parametrize("cell", [3, 5 * 16 + 3, 15 * 16])
def test_range_band_density_is_its_samplers(cell):
    """The re-seed's range-band proposal: its density integrates, over a box, to the share of
    its draws that fall in the box (so the importance weights prior * lik / q are exact)."""
    sc = Scenario()
    pf = ParticleFilter(_model(sc), sc.filter, sc.prior, 5000.0, np.random.default_rng(0))
    anchor = pf._anchors(np.zeros((1, 3)), np.array([cell]))[0]
    S = pf._range_band(anchor, 400_000)
    lo, hi = np.array([100.0, -50.0]), np.array([300.0, 150.0])
    share = np.mean(np.all((S[:, :2] > lo) & (S[:, :2] < hi), axis=1))
    h, n_la = 2.0, 40
    xs, ys = (np.arange(lo[i], hi[i], h) + h / 2 for i in range(2))
    e = np.linspace(*pf._la, n_la + 1)
    G = np.array(np.meshgrid(xs, ys, (e[:-1] + e[1:]) / 2, indexing="ij")).reshape(3, -1).T
    mass = np.exp(pf._log_range_band(anchor, G)).sum() * h * h * (e[1] - e[0])
    assert share > 0.005 or cell == 3  # cell 3: the band lies beyond the box
    assert mass == pytest.approx(share, abs=4e-3 + 0.03 * share)


def _zoom_grid_posterior(sk, poses, o, r, half=80.0, n=65, na=16):
    """Posterior mean and sd of (x, y) on a grid of +-half units around ``r`` (all its mass)."""
    xs = np.linspace(r[0] - half, r[0] + half, n)
    ys = np.linspace(r[1] - half, r[1] + half, n)
    las = np.linspace(np.log(5.0), np.log(100.0), na)
    G = np.array(np.meshgrid(xs, ys, np.exp(las), indexing="ij")).reshape(3, -1).T
    ll = sk.loglik(G, poses, o, 1e-12)
    w = np.exp(ll - ll.max())
    w /= w.sum()
    m = w @ G[:, :2]
    return m, np.sqrt(w @ (G[:, :2] - m) ** 2)


def test_hpd_and_ellipse_cover_a_gaussian_at_their_level():
    """Samples of a Gaussian posterior: both 95% regions hold a draw 95% of the time."""
    from lmswarm.estimation.metrics import ellipse_covers, hpd_covers

    rng = np.random.default_rng(2)
    S = np.array([[4.0, 1.5], [1.5, 2.0]])
    Lc = np.linalg.cholesky(S)
    n, hits_e, hits_h = 400, 0, 0
    for _ in range(n):
        X = rng.standard_normal((500, 2)) @ Lc.T
        r = rng.standard_normal(2) @ Lc.T
        W = np.full(500, 1 / 500)
        hits_e += bool(ellipse_covers(W @ X, np.cov(X.T), r))
        hits_h += hpd_covers(X, W, r)
    # binomial sd at 0.95 over 400 trials is 0.011: allow 3 sd; the KDE widens a little
    assert abs(hits_e / n - 0.95) < 0.033
    assert abs(hits_h / n - 0.95) < 0.033


def test_mean_cov_is_mean_and_cov_bit_for_bit():
    """``mean_cov`` (one normalization of the weights, one mean) gives ``mean()`` and
    ``cov()`` bit for bit; the agent core's ``estimate`` reads it."""
    sc = Scenario()
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    rng = np.random.default_rng(6)
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, rng)
    for _ in range(50):
        pf.X = rng.normal(0.0, rng.uniform(1.0, 500.0), (200, 3))
        pf.lw = rng.normal(0.0, 3.0, 200)
        pf.lw[rng.random(200) < 0.1] = -np.inf
        m, C = pf.mean_cov()
        np.testing.assert_array_equal(m, pf.mean())
        np.testing.assert_array_equal(C, pf.cov())
