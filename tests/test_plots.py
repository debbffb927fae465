"""Figures: each writes a non-empty PNG, with no warnings, from small synthetic data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.figure import Figure

from lmswarm.config import Scenario
from lmswarm.sim.simulator import RunResult
from lmswarm.viz.plots import RunMap, covariance_ellipse, fig2, fig2_panels, fig3, route_panel

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == PNG_MAGIC


def fake_result(
    seed: int = 0, method: str = "proposed", K: int = 12, n: int = 4, N: int = 300
) -> RunResult:
    """A RunResult of the paper scenario's shape with synthetic arrays (no simulation)."""
    rng = np.random.default_rng(seed)
    sc = Scenario().replace(planner={"method": method})
    target = np.array([*sc.scenario.target, sc.scenario.alpha])
    starts = np.array(sc.agent_starts())[:n]
    phi = rng.uniform(0, 2 * np.pi, n) + np.cumsum(rng.normal(0, 0.2, (K + 1, n)), axis=0)
    step = 30.0 * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    xy = starts + np.concatenate([np.zeros((1, n, 2)), np.cumsum(step[:-1], axis=0)])
    fuel = 200.0 - np.arange(K + 1)[:, None] * np.ones(n)
    states = np.concatenate([xy, phi[..., None], fuel[..., None]], axis=-1)
    est = target[:2] + rng.normal(0, 50, (K + 1, n, 2))
    cov = np.broadcast_to(np.eye(2) * 900.0, (K + 1, n, 2, 2)).copy()
    particles = np.concatenate(
        [target[:2] + rng.normal(0, 80, (n, N, 2)), rng.uniform(5, 100, (n, N, 1))], axis=-1
    )
    weights = rng.random((n, N))
    weights /= weights.sum(axis=1, keepdims=True)
    crb = np.full(K + 1, np.inf)
    crb[2:] = 400.0 / np.arange(2, K + 1)
    return RunResult(
        seed=seed,
        run=0,
        scenario=sc,
        states=states,
        est=est,
        cov=cov,
        entropy=np.full((K + 1, n), 12.0) - np.linspace(0, 3, K + 1)[:, None],
        rmse=np.linspace(500, 20, K + 1),
        crb=crb,
        plans=np.full((K, n, 3), -1, np.int16),
        decision_s=np.full((K, n), 1e-3),
        outcomes=np.full((K + 1, n), -1, np.int32),
        particles=particles,
        weights=weights,
        target=target,
        wall_s=0.0,
    )


def test_fig2_writes_png(tmp_path):
    out = fig2(fake_result(), tmp_path / "fig2.png")
    assert out == tmp_path / "fig2.png"
    assert _is_png(out)


def test_fig2_uniform_weights_and_custom_title(tmp_path):
    r = fake_result()
    r.weights = np.full_like(r.weights, 1.0 / r.weights.shape[1])  # constant colour scale
    assert _is_png(fig2(r, tmp_path / "sub" / "f.png", title="uniform"))


def test_fig2_panels_four_methods(tmp_path):
    results = {
        m: fake_result(seed=j, method=("proposed", "random")[j % 2])
        for j, m in enumerate(["proposed", "random", "independent", "joint"])
    }
    assert _is_png(fig2_panels(results, tmp_path / "panels.png"))
    assert _is_png(fig2_panels({"proposed": results["proposed"]}, tmp_path / "one.png"))
    with pytest.raises(ValueError, match="at least one"):
        fig2_panels({}, tmp_path / "none.png")


def test_route_panel_with_ellipse_and_no_particles():
    r = fake_result()
    fig = Figure()
    ax = fig.subplots()
    sc = route_panel(
        ax,
        r.states,
        None,
        None,
        r.target,
        1000.0,
        title="kf",
        ellipse=(np.array([280.0, 310.0]), np.array([[900.0, 300.0], [300.0, 400.0]])),
    )
    assert sc is None
    assert ax.get_xlim() == (-1000.0, 1000.0)
    assert len(ax.patches) == 1


def _cloud(sd: float, center=(300.0, 300.0), n: int = 4, N: int = 400, seed: int = 3):
    """Particles (n, N, 3) around ``center`` with spread ``sd``, and random weights (n, N)."""
    rng = np.random.default_rng(seed)
    xy = np.asarray(center) + rng.normal(0.0, sd, (n, N, 2))
    particles = np.concatenate([xy, rng.uniform(5, 100, (n, N, 1))], axis=-1)
    weights = rng.random((n, N))
    return particles, weights / weights.sum(axis=1, keepdims=True)


def test_route_panel_tight_cloud_gets_zoom_inset(tmp_path):
    r = fake_result()
    fig = Figure(layout="constrained")
    ax = fig.subplots()
    particles, weights = _cloud(sd=1.5)
    sc = route_panel(ax, r.states, particles, weights, r.target, 1000.0, title="tight")
    assert sc is not None
    assert ax.get_xlim() == (-1000.0, 1000.0)  # the map itself is not zoomed
    (inset,) = ax.child_axes
    m = weights[0] @ particles[0, :, :2] / weights[0].sum()
    x0, x1 = inset.get_xlim()
    y0, y1 = inset.get_ylim()
    assert (x0 + x1) / 2 == pytest.approx(m[0])
    assert (y0 + y1) / 2 == pytest.approx(m[1])
    assert 2.0 * 4.0 * 1.0 < x1 - x0 < 2.0 * 4.0 * 2.0  # about +-4 sd
    (isc,) = inset.collections
    assert isc.norm is sc.norm
    assert isc.get_cmap() is sc.get_cmap()
    assert len(inset.patches) == 1  # the 95 % ellipse of the weighted covariance
    assert any(t.get_text().startswith("zoom, width ") for t in inset.texts)
    fig.savefig(tmp_path / "tight.png", format="png")  # renders without warnings
    assert _is_png(tmp_path / "tight.png")


def test_route_panel_wide_cloud_or_zoom_off_has_no_inset():
    r = fake_result()
    particles, weights = _cloud(sd=80.0)
    for parts, wts, zoom in ((particles, weights, True), (*_cloud(sd=1.5), False)):
        fig = Figure()
        ax = fig.subplots()
        route_panel(ax, r.states, parts, wts, r.target, 1000.0, zoom=zoom)
        assert ax.child_axes == []


def test_route_panel_degenerate_cloud_zooms_at_least_two_units():
    r = fake_result()
    particles, _ = _cloud(sd=0.0)
    fig = Figure()
    ax = fig.subplots()
    route_panel(ax, r.states, particles, None, r.target, 1000.0)
    (inset,) = ax.child_axes
    assert inset.get_xlim() == pytest.approx((298.0, 302.0))


def test_route_panel_small_ellipse_without_particles_zooms():
    r = fake_result()
    fig = Figure()
    ax = fig.subplots()
    mean = np.array([280.0, 310.0])
    route_panel(ax, r.states, None, None, r.target, 1000.0, ellipse=(mean, np.diag([9.0, 4.0])))
    (inset,) = ax.child_axes
    assert inset.get_xlim() == pytest.approx((268.0, 292.0))  # mean +- 4 sd, sd = 3
    assert inset.get_ylim() == pytest.approx((298.0, 322.0))
    assert len(inset.patches) == 1


def test_fig2_tight_cloud_writes_png(tmp_path):
    r = fake_result()
    r.particles, r.weights = _cloud(sd=2.0, center=r.target[:2])
    assert _is_png(fig2(r, tmp_path / "zoom.png"))
    results = {"proposed": r, "random": fake_result(seed=1, method="random")}
    assert _is_png(fig2_panels(results, tmp_path / "zoom_panels.png"))


def test_covariance_ellipse_axes():
    e = covariance_ellipse(np.zeros(2), np.diag([1.0, 4.0]))
    s = math.sqrt(-2 * math.log(0.05))
    assert e.width == pytest.approx(2 * 2 * s)  # major axis along y
    assert e.height == pytest.approx(2 * 1 * s)
    assert e.angle == pytest.approx(90.0)


def test_fig3_with_inf_zero_nan_and_paper_rows(tmp_path):
    rng = np.random.default_rng(1)
    R, K = 5, 15
    curves = {}
    for j, m in enumerate(["proposed", "random"]):
        rmse = np.abs(rng.normal(300, 50, (R, K + 1))) * np.exp(-0.1 * (j + 1) * np.arange(K + 1))
        rmse[0, 3] = 0.0  # must not break the log axis
        rmse[1, 4] = np.nan
        crb = np.full((R, K + 1), np.inf)
        crb[:, 3:] = 200.0 / np.arange(3, K + 1)
        curves[m] = {
            "entropy": 12.0 - 0.2 * np.arange(K + 1) + rng.normal(0, 0.3, (R, K + 1)),
            "rmse": rmse,
            "crb": crb,
        }
    curves["no_crb"] = {"entropy": np.full((1, K + 1), 10.0), "rmse": np.full((1, K + 1), 50.0)}
    paper = {"proposed": (7.3, 14.0), "random": (9.1, 60.0), "joint": (7.0, float("nan"))}
    assert _is_png(fig3(curves, tmp_path / "fig3.png", paper_rows=paper))


def test_fig3_all_inf_crb_and_zero_rmse(tmp_path):
    K = 6
    curves = {
        "m": {
            "entropy": np.zeros((2, K + 1)),
            "rmse": np.zeros((2, K + 1)),
            "crb": np.full((2, K + 1), np.inf),
        }
    }
    assert _is_png(fig3(curves, tmp_path / "degenerate.png"))


def test_saved_run_draws_the_same_map_as_the_run_in_memory(tmp_path):
    """RunMap.load of RunResult.save is the map of the run itself (what table2's fig2 draws)."""
    r = fake_result(seed=5, method="random")
    r.save(tmp_path / "run.npz")
    a, b = RunMap.of(r), RunMap.load(tmp_path / "run.npz", r.scenario.dynamics.area, "random")
    for k in ("states", "particles", "weights", "est", "cov", "target", "rmse", "crb"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert (a.seed, a.area, a.method) == (b.seed, b.area, b.method) == (5, 1000.0, "random")
    assert _is_png(fig2_panels({"random": b, "in memory": r}, tmp_path / "p.png"))
