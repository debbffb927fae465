"""A study's plots: metrics against each numeric factor, and the error curves per factor."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.experiments import stats
from lmswarm.experiments.study.results import CellData, Results

#: (metric, axis title, log scale) of the factor plots
_PLOTTED = (
    ("rmse", "final RMSE", True),
    ("t_localize", "time to localize (steps; never = K+1)", False),
    ("err_auc", "area under the RMSE curve", True),
    ("delivered", "share of packets delivered", False),
)
_REF_STYLE = {"perfect": "k", "alone": "tab:red"}
_MAX_PANELS = 8


def write_all(res: Results, out: Path) -> list[Path]:
    """Every plot of the report, written into ``out``; returns their paths."""
    paths = []
    for f in res.factors:
        if _numeric(res, f):
            paths.append(_factor_plot(res, f, out / f"{f}.png"))
        paths.append(_curves_plot(res, f, out / f"curves-{f}.png"))
    return paths


def _numeric(res: Results, f: str) -> bool:
    vals = [c.factors.get(f) for c in res.grid]
    return bool(vals) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)


def _groups(res: Results, f: str) -> dict[tuple, list[CellData]]:
    """The grid cells grouped by the values of every factor but ``f``."""
    others = [g for g in res.factors if g != f]
    groups: dict[tuple, list[CellData]] = {}
    for c in res.grid:
        groups.setdefault(tuple((g, c.factors.get(g)) for g in others), []).append(c)
    return groups


def _values(res: Results, c: CellData, m: str) -> np.ndarray:
    return np.minimum(c.values[m], res.n_steps + 1) if m == "t_localize" else c.values[m]


def _log_axis(ax: Any) -> None:
    from matplotlib.ticker import FuncFormatter

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))  # not 10^1
    ax.yaxis.set_minor_formatter(
        FuncFormatter(lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "25" else "")
    )


def _factor_plot(res: Results, f: str, path: Path) -> Path:
    """Each metric against ``f``: median and its 95 % interval, a line per combination of the
    other factors, the reference arms' medians dashed."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    fig = Figure(figsize=(4.2 * len(_PLOTTED), 3.6), layout="constrained")
    axes = fig.subplots(1, len(_PLOTTED))
    for ax, (m, title, log) in zip(axes, _PLOTTED, strict=True):
        for gkey, members in _groups(res, f).items():
            ds = sorted(members, key=lambda c: c.factors[f])
            x = np.array([c.factors[f] for c in ds], dtype=float)
            iv = np.array([stats.median_interval(_values(res, c, m)) for c in ds])
            ok = np.isfinite(iv[:, 0]) & np.isfinite(x)  # range = inf: no range model
            if not ok.any():
                continue
            name = ", ".join(f"{g}={v}" for g, v in gkey) or "cells"
            (line,) = ax.plot(x[ok], iv[ok, 0], "o-", label=name)
            band = ok & np.isfinite(iv[:, 1]) & np.isfinite(iv[:, 2]) & ((not log) | (iv[:, 1] > 0))
            if band.any():
                ax.fill_between(
                    x[band], iv[band, 1], iv[band, 2], alpha=0.2, color=line.get_color()
                )
        for r in res.references:
            assert r.reference is not None  # res.references: the reference arms only
            v = stats.median_interval(_values(res, r, m))[0]
            if np.isfinite(v) and (v > 0 or not log):
                ax.axhline(v, ls="--", lw=1, color=_REF_STYLE.get(r.reference, "0.5"), label=r.id)
        if log and ax.has_data():
            _log_axis(ax)
        levels = np.array([c.factors[f] for c in res.grid], dtype=float)
        if (levels > 0).all() and levels.max() >= 10 * levels.min():  # e.g. rates 250..20000
            ax.set_xscale("log")
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.set_xlabel(f)
        ax.set_title(title, fontsize="medium")
        ax.grid(alpha=0.3)
    _legend(fig, axes[0])
    fig.savefig(path, dpi=110)
    return path


def _curves_plot(res: Results, f: str, path: Path) -> Path:
    """RMSE against step: a panel per combination of the other factors, a line per value of
    ``f`` (median over replicates, band: interquartile range), the reference arms dashed."""
    from matplotlib.figure import Figure

    groups = list(_groups(res, f).items())[:_MAX_PANELS]
    ncols = min(len(groups), 4)
    nrows = -(-len(groups) // ncols)
    fig = Figure(figsize=(4.2 * ncols, 3.4 * nrows + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharey=True, squeeze=False)).ravel()
    k = np.arange(res.n_steps + 1)
    for ax, (gkey, members) in zip(axes, groups, strict=False):
        for c in sorted(members, key=lambda c: _sortkey(c.factors[f])):
            q = _quartiles(c.curves)
            if q is None:
                continue
            (line,) = ax.plot(k, q[1], lw=1.4, label=f"{f}={c.factors[f]}")
            ax.fill_between(k, q[0], q[2], alpha=0.15, color=line.get_color())
        for r in res.references:
            assert r.reference is not None  # res.references: the reference arms only
            q = _quartiles(r.curves)
            if q is not None and all(r.factors.get(g) == v for g, v in gkey if g in r.factors):
                ax.plot(
                    k, q[1], ls="--", lw=1.2, color=_REF_STYLE.get(r.reference, "0.5"), label=r.id
                )
        ax.axhline(res.radius, ls=":", lw=1, color="0.4")
        _log_axis(ax)
        ax.set_title(", ".join(f"{g}={v}" for g, v in gkey) or res.name, fontsize="medium")
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    for ax in axes[len(groups) :]:
        ax.set_visible(False)
    axes[0].set_ylabel(f"RMSE (dotted: radius {res.radius:g})")
    _legend(fig, axes[0])
    fig.savefig(path, dpi=110)
    return path


def _sortkey(v: Any) -> tuple[int, float, str]:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (0, float(v), "")
    return (1, 0.0, str(v))


def _quartiles(curves: np.ndarray) -> np.ndarray | None:
    """(3, K+1) first quartile, median and third quartile over the stored replicates."""
    ok = np.isfinite(curves).all(axis=1)
    return np.quantile(curves[ok], [0.25, 0.5, 0.75], axis=0) if ok.any() else None


def _legend(fig: Any, ax: Any) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(
            handles, labels, loc="outside lower center", ncols=min(len(labels), 6), fontsize="small"
        )
