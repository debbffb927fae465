"""Particle filter: exact fusion, agreement with a grid posterior, no collapse, calibration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from lmswarm.config import Scenario
from lmswarm.dynamics import rollout
from lmswarm.filter import ParticleFilter
from lmswarm.seeker import SeekerModel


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
