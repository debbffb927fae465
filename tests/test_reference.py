"""Grid reference: the zoomed grid posterior against a brute-force grid, and in a run."""

from __future__ import annotations

import numpy as np
from test_filter import _measure, _model, _orbit

from lmswarm.config import Scenario
from lmswarm.estimation.reference import grid_posterior
from lmswarm.model.seeker import SeekerModel
from lmswarm.sim.simulator import simulate


def _brute(sk: SeekerModel, sc: Scenario, poses, o, center, half=80.0, n=50, na=40):
    """Mean and sd of (x, y) on one fixed grid of +-half around ``center`` (no zoom)."""
    xs = center[0] - half + (np.arange(n) + 0.5) * 2 * half / n
    ys = center[1] - half + (np.arange(n) + 0.5) * 2 * half / n
    la = np.log([sc.prior.alpha_min, sc.prior.alpha_max])
    las = la[0] + (np.arange(na) + 0.5) * (la[1] - la[0]) / na
    G = np.array(np.meshgrid(xs, ys, np.exp(las), indexing="ij")).reshape(3, -1).T
    ll = sk.loglik(G, poses, o, sc.filter.lik_floor)
    w = np.exp(ll - ll.max())
    w /= w.sum()
    m = w @ G[:, :2]
    return m, np.sqrt(w @ (G[:, :2] - m) ** 2)


def test_zoomed_grid_matches_a_fixed_fine_grid():
    """The zoom from the whole area agrees within 0.15 sd with a fixed grid laid over the
    mass (3.2 units and 0.075 in log alpha; the posterior's sd is 8-12 units), spread
    within 10%. (Log alpha needs the fine axis: the posterior holds only about 0.6 of it.)"""
    sc = Scenario().replace(seeker={"fov_deg": 120.0}, scenario={"starts": [[0.0, 0.0]]})
    sk = _model(sc)
    rng = np.random.default_rng(11)
    r = np.array([100.0, 50.0, 22.3])
    centers = ((60.0, 20.0), (150.0, 110.0), (40.0, 140.0))
    poses = np.concatenate([_orbit(c, float(j), 24, sc) for j, c in enumerate(centers)])
    o = _measure(sk, rng, poses, r)
    g = grid_posterior(sk, poses, o, sc.prior, sc.dynamics.area, sc.filter.lik_floor)
    m, sd = _brute(sk, sc, poses, o, g.mean)
    assert g.regrids >= 2 and np.all(sd < 25.0)
    np.testing.assert_array_less(np.abs(g.mean - m), 0.15 * sd)
    np.testing.assert_allclose(np.sqrt(np.diag(g.cov)), sd, rtol=0.1)


def test_zoom_resolves_a_concentrated_posterior():
    """A posterior of about one unit in a 2000-unit area: doubling the cells moves the mean
    by under 0.15 sd and the spread by under 10%, and the truth is within 4 sd."""
    sc = Scenario().replace(seeker={"fov_deg": 180.0})
    sk = _model(sc)
    rng = np.random.default_rng(8)
    r = np.array([300.0, 300.0, 22.3])
    # orbits near range_max, where the range cut makes the likelihood sharp
    centers = ((300.0 - 560.0, 300.0), (300.0, 300.0 + 560.0), (300.0 + 400.0, 300.0 - 400.0))
    poses = np.concatenate([_orbit(c, 0.5 * j, 30, sc) for j, c in enumerate(centers)])
    o = _measure(sk, rng, poses, r)
    args = (sc.prior, sc.dynamics.area, sc.filter.lik_floor)
    g1 = grid_posterior(sk, poses, o, *args, chunk=3)
    g2 = grid_posterior(sk, poses, o, *args, chunk=3, n_xy=96, n_alpha=16)
    assert g2.sd < 20.0
    assert np.hypot(*(g1.mean - g2.mean)) < 0.15 * g2.sd
    assert abs(g1.sd / g2.sd - 1.0) < 0.1
    assert np.hypot(*(g2.mean - r[:2])) < 4 * g2.sd


def test_run_reports_the_reference_when_asked():
    """filter.reference = "grid" adds the reference and the filters' excess to the summary."""
    sc = Scenario().replace(scenario={"n_steps": 20}, filter={"reference": "grid"})
    s = simulate(sc, 0, 0).summary()
    assert s["ref_sd"] > 0 and np.isfinite(s["ref_error"])
    assert s["ref_excess"] >= 0 and s["ref_excess_sd"] == s["ref_excess"] / s["ref_sd"]
    assert "ref_sd" not in simulate(sc.replace(filter={"reference": "none"}), 0, 0).summary()
