"""Figures of a run and of a Monte Carlo study, in the look of the paper's Figs. 2 and 3.

* :func:`route_panel` draws one map: agent routes, one agent's final particle cloud coloured
  by weight (and/or a 95 % covariance ellipse), the true emitter -- and, when that cloud is
  too small to see at map scale, a zoomed inset of it;
* :func:`fig2` / :func:`fig2_panels` save one map of a :class:`~lmswarm.sim.simulator.RunResult`
  (or of a saved run, :meth:`RunMap.load`) or one panel per method (Fig. 2 (a)-(d));
* :func:`fig3` saves entropy and RMSE against step over many runs, with 10th-90th
  percentile bands, the median sqrt(CRB) and, optionally, the paper's final values.

Figures are built with the object-oriented API (:class:`matplotlib.figure.Figure`, rendered by
Agg on save), not :mod:`matplotlib.pyplot`: importing this module changes no global backend,
needs no display, and no figure stays registered after it is saved.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse
from matplotlib.ticker import ScalarFormatter

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.collections import PathCollection

    from lmswarm.sim.simulator import RunResult

DPI = 120
CHI2_2DOF_95 = -2.0 * math.log(0.05)  # 95 % quantile of chi-square with 2 degrees of freedom
_MAX_AGENT_LABELS = 8  # more agents than this share one "routes" legend entry
ZOOM_FRACTION = 0.10  # zoom when the cloud's +-3 sd extent is below this share of the map width
_ZOOM_SD = 4.0  # the inset spans the weighted mean +- this many sd ...
_ZOOM_MIN_HALF = 2.0  # ... but at least +- this many units
_INSET_SIZE = 0.38  # inset side as a fraction of the panel
_INSET_PAD = 0.02  # gap to the panel's right / top edge ...
_INSET_PAD_BOTTOM = 0.06  # ... and to its bottom / left edge, room for the inset's tick labels


def _save(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as PNG to ``path`` (parents created) and drop its artists."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format="png")
    fig.clear()
    return path


def _fmt(x: float) -> str:
    """A metric for a title: ``12.3``, or ``inf``/``nan`` as such."""
    return f"{x:.1f}" if math.isfinite(x) else str(x)


def covariance_ellipse(
    mean: np.ndarray, cov: np.ndarray, level: float = CHI2_2DOF_95, **kwargs
) -> Ellipse:
    """The ellipse {p : (p - mean)^T cov^-1 (p - mean) = level} as a patch.

    mean : (2,); cov : (2, 2) symmetric positive semi-definite; ``kwargs`` go to
    :class:`~matplotlib.patches.Ellipse`.
    """
    cov = np.asarray(cov, dtype=float)
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 0.0, None)
    width, height = 2.0 * np.sqrt(level * vals[::-1])  # major axis first
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(tuple(np.asarray(mean, dtype=float)[:2]), width, height, angle=angle, **kwargs)


def _weighted_moments(P: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Weighted mean (2,) and covariance (2, 2) of positions ``P[:, :2]``; None if undefined."""
    xy = P[:, :2]
    w_sum = W.sum()
    if not (w_sum > 0 and np.all(np.isfinite(W)) and np.all(np.isfinite(xy))):
        return None
    m = W @ xy / w_sum
    d = xy - m
    cov = (W[:, None] * d).T @ d / w_sum
    return m, cov


def _zoom_half_width(cov: np.ndarray, area: float) -> float | None:
    """Half-width of the inset for a cloud of covariance ``cov``, or None if it is visible.

    The cloud counts as small when its +-3 sd extent along its major axis is below
    ``ZOOM_FRACTION`` of the map width ``2 * area``; the inset then spans +-4 sd (>= 2 units).
    """
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (2, 2) or not np.all(np.isfinite(cov)):
        return None
    sd = math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (cov + cov.T))[-1]), 0.0))
    if 6.0 * sd >= ZOOM_FRACTION * 2.0 * area:
        return None
    return max(_ZOOM_SD * sd, _ZOOM_MIN_HALF)


def _inset_bounds(
    center: np.ndarray, half: float, target: np.ndarray, area: float
) -> tuple[float, float, float, float]:
    """Axes-fraction bounds of the inset: lower right, unless it would hide the zoomed spot or
    the emitter, then upper right, then lower left (upper left holds the legend)."""
    lo, hi = _INSET_PAD_BOTTOM, 1.0 - _INSET_PAD - _INSET_SIZE
    candidates = [(hi, lo), (hi, hi), (lo, lo)]
    points = [np.asarray(center, float)[:2], np.asarray(target, float)[:2]]
    for x0, y0 in candidates:
        # the inset's rectangle in data coordinates, grown by the zoom half-width
        rx = -area + 2.0 * area * np.array([x0, x0 + _INSET_SIZE])
        ry = -area + 2.0 * area * np.array([y0, y0 + _INSET_SIZE])
        hidden = any(
            rx[0] - half <= p[0] <= rx[1] + half and ry[0] - half <= p[1] <= ry[1] + half
            for p in points
        )
        if not hidden:
            return (x0, y0, _INSET_SIZE, _INSET_SIZE)
    return (candidates[0][0], candidates[0][1], _INSET_SIZE, _INSET_SIZE)


def _units(x: float) -> str:
    """A width for the inset's note: ``4.0``, ``12``, ``150``."""
    return f"{x:.1f}" if x < 10 else f"{x:.0f}"


def _zoom_inset(
    ax: Axes,
    center: np.ndarray,
    cov: np.ndarray,
    half: float,
    target: np.ndarray,
    area: float,
    *,
    sc: PathCollection | None = None,
    P: np.ndarray | None = None,
    W: np.ndarray | None = None,
    ellipse: tuple[np.ndarray, np.ndarray] | None = None,
) -> Axes:
    """A zoomed inset of ``ax`` around ``center`` (+- ``half``): the particles ``P`` coloured
    by ``W`` with ``sc``'s colormap and norm, their mean (black x) and 95 % ellipse of ``cov``,
    or, without particles, the given ``ellipse`` and its mean (orange); the emitter (red star).
    """
    ax_in = ax.inset_axes(_inset_bounds(center, half, target, area), zorder=6)
    if P is not None and W is not None:
        order = np.argsort(W)
        ax_in.scatter(
            P[order, 0],
            P[order, 1],
            c=W[order],
            cmap=sc.get_cmap() if sc is not None else "viridis",
            # matplotlib's stubs type the norm property as the Norm ABC, scatter's norm= as its
            # subclass Normalize; a scatter's PathCollection holds a Normalize
            norm=sc.norm if sc is not None else None,  # type: ignore[arg-type]
            s=6,
            linewidths=0,
            alpha=0.8,
            zorder=1,
        )
        ax_in.add_patch(
            covariance_ellipse(center, cov, fill=False, ec="k", lw=1.0, ls="--", zorder=3)
        )
        ax_in.plot(center[0], center[1], "x", color="k", ms=7, mew=1.5, zorder=4)
    if ellipse is not None:
        mean, e_cov = ellipse
        ax_in.add_patch(
            covariance_ellipse(mean, e_cov, fill=False, ec="tab:orange", lw=1.5, zorder=3)
        )
        ax_in.plot(mean[0], mean[1], "+", color="tab:orange", ms=9, mew=1.5, zorder=4)
    t = np.asarray(target, dtype=float)
    ax_in.plot(t[0], t[1], "*", color="red", ms=12, mec="k", mew=0.6, zorder=5)
    ax_in.set_xlim(center[0] - half, center[0] + half)
    ax_in.set_ylim(center[1] - half, center[1] + half)
    ax_in.set_aspect("equal")
    ax_in.locator_params(nbins=4)
    ax_in.ticklabel_format(useOffset=False)
    ax_in.tick_params(labelsize=6, length=2, pad=1)
    ax_in.text(
        0.03,
        0.97,
        f"zoom, width {_units(2.0 * half)} units",
        transform=ax_in.transAxes,
        ha="left",
        va="top",
        fontsize=6,
        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8},
        zorder=7,
    )
    ax.indicate_inset_zoom(ax_in, edgecolor="0.3", alpha=0.8)
    return ax_in


def route_panel(
    ax: Axes,
    states: np.ndarray,
    particles: np.ndarray | None,
    weights: np.ndarray | None,
    target: np.ndarray,
    area: float,
    title: str = "",
    ellipse: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    agent: int = 0,
    legend: bool = True,
    zoom: bool = True,
) -> PathCollection | None:
    """Draw one map of a run on ``ax`` (the paper's Fig. 2 look); returns the particle scatter.

    states : (K+1, n, 4) [x, y, phi, fuel] per tick and agent -- each route is a line with a
    circle at its start and a triangle pointing along the final heading at its end;
    particles : (n, N, 3) [x, y, alpha] per agent, or (N, 3) for one agent, or None;
    weights : (n, N) or (N,) (None: uniform) -- agent ``agent``'s cloud is scattered with
    colour = weight (viridis); target : (3,) or (2,) true emitter, a red star;
    area : half-width, the limits are [-area, area]^2 with equal aspect;
    ellipse : optional (mean (2,), cov (2, 2)) whose 95 % ellipse is drawn (e.g. a Kalman
    filter's belief), with its mean as a cross.
    zoom : when agent ``agent``'s cloud (or, without particles, ``ellipse``) is small -- its
    +-3 sd extent below ``ZOOM_FRACTION`` of the map width -- add an inset (``ax.child_axes``)
    centred on its weighted mean, +-4 sd wide, with the particles, mean, 95 % ellipse and
    emitter, and mark the zoomed square on the map.
    The returned scatter (None without particles) can feed ``fig.colorbar``.
    """
    states = np.asarray(states, dtype=float)
    if states.ndim == 2:  # one agent: (K+1, 4)
        states = states[:, None, :]
    n = states.shape[1]
    colors = [f"C{(i + 1) % 10}" for i in range(n)]  # C0 is left for nothing in particular
    sc = None
    P = W = moments = None
    if particles is not None:
        P = np.asarray(particles, dtype=float)
        P = P[agent] if P.ndim == 3 else P
        W = np.full(len(P), 1.0 / len(P)) if weights is None else np.asarray(weights, float)
        W = W[agent] if W.ndim == 2 else W
        order = np.argsort(W)  # heaviest particles drawn last, on top
        sc = ax.scatter(
            P[order, 0],
            P[order, 1],
            c=W[order],
            cmap="viridis",
            s=3,
            linewidths=0,
            alpha=0.8,
            zorder=1,
            label=f"particles (agent {agent})",
        )
        moments = _weighted_moments(P, W)
        if moments is not None:
            m = moments[0]
            ax.plot(
                m[0],
                m[1],
                "x",
                color="k",
                ms=7,
                mew=1.5,
                zorder=4,
                label=f"estimate (agent {agent})",
            )
    if ellipse is not None:
        mean, cov = ellipse
        ax.add_patch(
            covariance_ellipse(
                mean, cov, fill=False, ec="tab:orange", lw=1.5, zorder=3, label="95% ellipse"
            )
        )
        ax.plot(mean[0], mean[1], "+", color="tab:orange", ms=9, mew=1.5, zorder=4)
    for i in range(n):
        xy = states[:, i, :2]
        label = f"agent {i}" if n <= _MAX_AGENT_LABELS else ("routes" if i == 0 else None)
        ax.plot(xy[:, 0], xy[:, 1], "-", color=colors[i], lw=1.2, zorder=2, label=label)
        ax.plot(xy[0, 0], xy[0, 1], "o", color=colors[i], ms=5, mec="k", mew=0.5, zorder=3)
        heading = math.degrees(states[-1, i, 2]) - 90.0  # (3, 0, 0) is a triangle pointing up
        ax.plot(
            xy[-1, 0],
            xy[-1, 1],
            marker=(3, 0, heading),
            color=colors[i],
            ms=8,
            mec="k",
            mew=0.5,
            ls="none",
            zorder=3,
        )
    t = np.asarray(target, dtype=float)
    ax.plot(t[0], t[1], "*", color="red", ms=14, mec="k", mew=0.6, zorder=5, label="emitter")
    ax.set_xlim(-area, area)
    ax.set_ylim(-area, area)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if title:
        ax.set_title(title, fontsize="medium")
    if legend:
        ax.legend(loc="upper left", fontsize="x-small", framealpha=0.8, markerscale=0.8)
    if zoom:
        if moments is not None:
            half = _zoom_half_width(moments[1], area)
            if half is not None:
                _zoom_inset(
                    ax, moments[0], moments[1], half, t, area, sc=sc, P=P, W=W, ellipse=ellipse
                )
        elif ellipse is not None and particles is None:
            mean = np.asarray(ellipse[0], dtype=float)[:2]
            half = _zoom_half_width(ellipse[1], area) if np.all(np.isfinite(mean)) else None
            if half is not None:
                _zoom_inset(ax, mean, np.asarray(ellipse[1], float), half, t, area, ellipse=ellipse)
    return sc


@dataclass(frozen=True)
class RunMap:
    """What one Fig. 2 map shows of a run: routes ``states : (K+1, n, 4)``, the final belief
    (``particles : (n, N, 3)``, ``weights : (n, N)``, or where there are no particles agent 0's
    ``est[-1, 0]``, ``cov[-1, 0]``), the emitter ``target : (3,)`` and the title's numbers."""

    states: np.ndarray
    particles: np.ndarray
    weights: np.ndarray
    est: np.ndarray
    cov: np.ndarray
    target: np.ndarray
    rmse: np.ndarray  # (K+1,)
    crb: np.ndarray  # (K+1,)
    seed: int
    area: float
    method: str

    @classmethod
    def of(cls, result: RunResult) -> RunMap:
        """The map of a run in memory."""
        sc = result.scenario
        return cls(
            states=result.states,
            particles=result.particles,
            weights=result.weights,
            est=result.est,
            cov=result.cov,
            target=result.target,
            rmse=result.rmse,
            crb=result.crb,
            seed=int(result.seed),
            area=sc.dynamics.area,
            method=sc.planner.method,
        )

    @classmethod
    def load(cls, path: str | Path, area: float, method: str) -> RunMap:
        """The map of a run saved by ``RunResult.save`` (``.npz``), in an area of half-width
        ``area``, planned by ``method``."""
        with np.load(path) as z:
            return cls(
                states=z["states"],
                particles=z["particles"],
                weights=z["weights"],
                est=z["est"],
                cov=z["cov"],
                target=z["target"],
                rmse=z["rmse"],
                crb=z["crb"],
                seed=int(z["seed"]),
                area=float(area),
                method=method,
            )


def _map(result: RunResult | RunMap) -> RunMap:
    return result if isinstance(result, RunMap) else RunMap.of(result)


def _result_panel(fig: Figure, ax: Axes, m: RunMap, title: str) -> None:
    """route_panel of a run's map on ``ax``, with a weight colorbar.

    A Gaussian belief (the IEKF baseline has no particles) is drawn as agent 0's 95% ellipse.
    """
    cloud = bool(np.isfinite(m.particles).all())
    sc = route_panel(
        ax,
        m.states,
        m.particles if cloud else None,
        m.weights if cloud else None,
        m.target,
        m.area,
        title=title,
        ellipse=None if cloud else (m.est[-1, 0], m.cov[-1, 0]),
    )
    if sc is not None:
        cb = fig.colorbar(sc, ax=ax, shrink=0.8, pad=0.02)
        cb.set_label("particle weight", fontsize="small")
        cb.ax.tick_params(labelsize="x-small")
        assert isinstance(cb.formatter, ScalarFormatter)  # a linear norm's colorbar ticks
        cb.formatter.set_powerlimits((-2, 2))
        cb.update_ticks()


def _run_title(m: RunMap, name: str | None = None) -> str:
    """``method, seed s: RMSE r, sqrt(CRB) c`` of a run's last step."""
    name = m.method if name is None else name
    return f"{name}, seed {m.seed}: RMSE {_fmt(float(m.rmse[-1]))}, √CRB {_fmt(float(m.crb[-1]))}"


def fig2(result: RunResult | RunMap, path: str | Path, title: str | None = None) -> Path:
    """Save one map of ``result`` (routes, agent 0's final particles, emitter) as PNG.

    The default title names the planner method, the seed, and the final RMSE and sqrt(CRB).
    Returns ``path``.
    """
    m = _map(result)
    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    ax = fig.subplots()
    _result_panel(fig, ax, m, _run_title(m) if title is None else title)
    return _save(fig, path)


def fig2_panels(results: Mapping[str, RunResult | RunMap], path: str | Path) -> Path:
    """Save one map per method, labelled (a), (b), ... (2 x 2 for four, as the paper's Fig. 2).

    results : method name -> RunResult (or its :class:`RunMap`, e.g. loaded from a saved run),
    drawn in the mapping's order. Returns ``path``.
    """
    if not results:
        raise ValueError("fig2_panels needs at least one result")
    m = len(results)
    ncols = math.ceil(math.sqrt(m))
    nrows = math.ceil(m / ncols)
    fig = Figure(figsize=(5.6 * ncols, 5.0 * nrows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    for j, (ax, (name, res)) in enumerate(zip(axes, results.items(), strict=False)):
        label = f"({chr(ord('a') + j)}) " if j < 26 else ""
        rm = _map(res)
        _result_panel(fig, ax, rm, label + _run_title(rm, name))
    for ax in axes[m:]:
        ax.set_visible(False)
    return _save(fig, path)


def _band(
    a: np.ndarray, positive: bool = False, center: str = "mean"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-column centre and 10th/90th percentiles of ``a : (R, K+1)`` over finite values.

    With ``positive`` only values > 0 count (for a log axis). Columns with no valid value give
    NaN, without the warnings numpy's nan-functions emit.
    """
    a = np.atleast_2d(np.asarray(a, dtype=float))
    ok = np.isfinite(a) & (a > 0) if positive else np.isfinite(a)
    K1 = a.shape[1]
    c, lo, hi = np.full(K1, np.nan), np.full(K1, np.nan), np.full(K1, np.nan)
    for k in range(K1):
        v = a[ok[:, k], k]
        if v.size:
            c[k] = v.mean() if center == "mean" else np.median(v)
            lo[k], hi[k] = np.percentile(v, [10.0, 90.0])
    return c, lo, hi


def _paper_lines(
    ax_h: Axes,
    ax_e: Axes,
    paper_rows: Mapping[str, tuple[float, float]],
    color: Mapping[str, str],
    k_last: int,
) -> bool:
    """The paper's final (entropy, RMSE) of each method: a dotted line and a marker at the
    last step. Returns whether a value landed on the (log) RMSE axis."""
    any_positive = False
    for name, (h, e) in paper_rows.items():
        for ax, v, positive in ((ax_h, h, False), (ax_e, e, True)):
            if v is None or not math.isfinite(v) or (positive and v <= 0):
                continue
            any_positive |= positive
            ax.axhline(v, color=color[name], ls=":", lw=1.2)
            ax.plot(
                [k_last],
                [v],
                "D",
                color=color[name],
                ms=6,
                mec="k",
                mew=0.5,
                ls="none",
                label=f"{name} (paper)",
            )
    return any_positive


def fig3(
    curves: Mapping[str, Mapping[str, np.ndarray]],
    path: str | Path,
    paper_rows: Mapping[str, tuple[float, float]] | None = None,
) -> Path:
    """Save entropy and RMSE against step over runs, per method (the paper's Fig. 3), as PNG.

    curves : method -> {"entropy": (R, K+1), "rmse": (R, K+1), optional "crb": (R, K+1)}
    across R runs (entropy per run is the swarm's, e.g. ``RunResult.entropy.mean(axis=1)``);
    left: mean entropy with a 10th-90th percentile band; right: mean RMSE (log scale) with
    band, and the median sqrt(CRB) dashed (inf/NaN values ignored). Non-finite values, and
    non-positive ones on the log axis, are left out.
    paper_rows : optional method -> (entropy_mean, rmse_mean), the paper's final values, drawn
    as dotted horizontal lines with a marker at the last step. Returns ``path``.
    """
    if not curves:
        raise ValueError("fig3 needs at least one method's curves")
    paper_rows = dict(paper_rows or {})
    names = list(curves) + [m for m in paper_rows if m not in curves]
    color = {m: f"C{j % 10}" for j, m in enumerate(names)}
    fig = Figure(figsize=(11.0, 4.4), layout="constrained")
    ax_h, ax_e = fig.subplots(1, 2)
    k_last = 0
    any_positive = False
    for name, c in curves.items():
        for key, ax, positive in (("entropy", ax_h, False), ("rmse", ax_e, True)):
            if key not in c:
                continue
            mid, lo, hi = _band(c[key], positive=positive)
            steps = np.arange(len(mid))
            k_last = max(k_last, len(mid) - 1)
            if np.isfinite(mid).any():
                any_positive |= positive
                R = np.atleast_2d(c[key]).shape[0]
                ax.plot(steps, mid, "-", color=color[name], lw=1.5, label=f"{name} (R={R})")
                ax.fill_between(
                    steps,
                    lo,
                    hi,
                    where=np.isfinite(lo) & np.isfinite(hi),
                    color=color[name],
                    alpha=0.2,
                    lw=0,
                )
        if "crb" in c:
            med, _, _ = _band(c["crb"], positive=True, center="median")
            if np.isfinite(med).any():
                any_positive = True
                ax_e.plot(
                    np.arange(len(med)),
                    med,
                    "--",
                    color=color[name],
                    lw=1.2,
                    label=f"{name} median √CRB",
                )
    any_positive |= _paper_lines(ax_h, ax_e, paper_rows, color, k_last)
    ax_h.set_xlabel("step k")
    ax_h.set_ylabel("entropy (nats)")
    ax_h.set_title("position entropy", fontsize="medium")
    ax_e.set_xlabel("step k")
    ax_e.set_ylabel("RMSE")
    ax_e.set_title("position RMSE", fontsize="medium")
    if any_positive:
        ax_e.set_yscale("log")
    for ax in (ax_h, ax_e):
        ax.grid(True, alpha=0.3, which="both" if ax is ax_e else "major")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="x-small", framealpha=0.8)
    return _save(fig, path)
