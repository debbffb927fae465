"""A study's results as arrays: per-replicate metrics of every cell, summaries and pairings.

Every metric of a replicate is computed here, once, from its stored row (final values, link
counters) and its stored per-step error curve (:mod:`lmswarm.experiments.stats`); :data:`METRICS`
names them. Cells are aligned by replicate index: replicate r of every cell ran from the same seeds.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.experiments import stats
from lmswarm.experiments.store import Store, decode_curves
from lmswarm.experiments.study.spec import RADIUS


@dataclass(frozen=True)
class Metric:
    """A per-replicate metric: ``value(row, curves, radius) -> float``; ``label`` for tables."""

    name: str
    label: str
    value: Callable[[dict[str, Any], dict[str, np.ndarray], float], float]


def _col(name: str) -> Callable[[dict[str, Any], dict[str, np.ndarray], float], float]:
    return lambda row, _c, _r: math.nan if row[name] is None else float(row[name])


def _link_share(name: str) -> Callable[[dict[str, Any], dict[str, np.ndarray], float], float]:
    """Share of the packets offered on all links that ended as counter ``name``."""

    def value(row: dict[str, Any], _c: dict[str, np.ndarray], _r: float) -> float:
        links = json.loads(row["links_json"] or "{}")
        return links.get(name, 0) / links["sent"] if links.get("sent") else math.nan

    return value


def _at(step: int) -> Callable[[dict[str, Any], dict[str, np.ndarray], float], float]:
    return lambda _row, c, _r: float(stats.error_at(c["rmse"], (step,))[0])


#: every reported metric, in report order
METRICS = {
    m.name: m
    for m in (
        Metric("rmse", "final RMSE", _col("rmse")),
        Metric(
            "t_localize",
            "time to localize (steps)",
            lambda _row, c, r: float(stats.time_to_localize(c["rmse"], r)),
        ),
        *(Metric(f"err_{s}", f"RMSE at step {s}", _at(s)) for s in stats.STEPS),
        Metric(
            "err_auc",
            "area under the RMSE curve",
            lambda _row, c, _r: float(stats.error_auc(c["rmse"])),
        ),
        Metric("entropy", "final entropy (nat)", _col("entropy")),
        Metric("efficiency", "RMSE / sqrt(CRB)", _col("efficiency")),
        Metric("bytes_per_agent_step", "bytes/agent/tick", _col("bytes_per_agent_step")),
        Metric("plan_information", "plan information (nat)", _col("plan_information")),
        Metric("missed_plans", "missed plans", _col("missed_plans")),
        Metric("missed_measurements", "missed measurements", _col("missed_measurements")),
        Metric("delivered", "delivered", _link_share("delivered")),
        Metric("lost", "lost", _link_share("lost")),
        Metric("queue_dropped", "queue drops", _link_share("queue_dropped")),
        Metric("out_of_range", "out of range", _link_share("out_of_range")),
        Metric("late", "late", _link_share("late")),
    )
}


@dataclass(frozen=True)
class CellData:
    """One cell: ``values[m] : (R,)`` per metric and ``curves : (R, K+1)`` RMSE per step, nan
    where replicate r is missing."""

    id: str
    factors: dict[str, Any]
    values: dict[str, np.ndarray]
    curves: np.ndarray

    @property
    def reference(self) -> str | None:
        return self.factors.get("reference")

    @property
    def n(self) -> int:
        return int(np.isfinite(self.values["rmse"]).sum())


@dataclass(frozen=True)
class Results:
    """Everything a report shows, read from a study folder."""

    name: str
    factors: list[str]
    cells: list[CellData]
    meta: dict[str, str]
    radius: float
    n_steps: int
    wall_s: float
    cpu_s: float = float("nan")  # the replicates' CPU time, s (NaN: a store without it)
    n_cpu: int = 0  # the replicates whose CPU time is stored

    @property
    def grid(self) -> list[CellData]:
        return [c for c in self.cells if c.reference is None]

    @property
    def references(self) -> list[CellData]:
        return [c for c in self.cells if c.reference is not None]

    def by_id(self, cell: str) -> CellData | None:
        return next((c for c in self.cells if c.id == cell), None)

    def reference_for(self, cell: CellData, ref: str = "perfect") -> CellData | None:
        """The ``ref`` arm with the cell's structural factors (``perfect,agents=8`` ...)."""
        for r in self.references:
            same = all(cell.factors.get(k) == v for k, v in r.factors.items() if k != "reference")
            if r.reference == ref and same:
                return r
        return None

    def twin(self, cell: CellData) -> CellData | None:
        """The cell ``cell`` is paired with under the study's baseline (its own factor values
        with the baseline's in their place), ``None`` without a baseline or for ``cell``
        itself. Stores made before twins read the one baseline cell id."""
        values = json.loads(self.meta.get("baseline_factors") or "{}")
        if values:  # by factor values: an id's factor order is the cell's own
            want = {**cell.factors, **values}
            other = next((c for c in self.grid if c.factors == want), None)
        else:
            other = self.by_id(self.meta["baseline"]) if self.meta.get("baseline") else None
        return None if other is cell else other

    def censored(self, cell: CellData, metric: str) -> np.ndarray:
        """``values[metric]`` with a never-localized time counted as K+1 (for differences)."""
        v = cell.values[metric]
        return np.minimum(v, self.n_steps + 1) if metric == "t_localize" else v


def load(out: str | Path) -> Results:
    """Read the store of a study folder into :class:`Results`."""
    out = Path(out)
    with Store(out) as store:
        rows = store.rows()
        cell_factors = store.cell_factors()
        meta = store.meta()
    radius = float(meta.get("radius", RADIUS))
    R = max((r["replicate"] for r in rows), default=-1) + 1
    K = max((len(decode_curves(r["curves"])["rmse"]) for r in rows), default=1) - 1
    timed = [r for r in rows if r.get("cpu_s") is not None]
    cells = []
    for cid, factors in cell_factors.items():
        values = {m: np.full(R, np.nan) for m in METRICS}
        curves = np.full((R, K + 1), np.nan)
        for row in rows:
            if row["cell"] != cid:
                continue
            c = decode_curves(row["curves"])
            curves[row["replicate"]] = c["rmse"]
            for m in METRICS.values():
                values[m.name][row["replicate"]] = m.value(row, c, radius)
        cells.append(CellData(cid, factors, values, curves))
    return Results(
        name=meta.get("name", out.name),
        factors=json.loads(meta.get("factors", "[]")),
        cells=cells,
        meta=meta,
        radius=radius,
        n_steps=K,
        wall_s=float(sum(r["wall_s"] or 0.0 for r in rows)),
        cpu_s=float(sum(r["cpu_s"] for r in timed)) if timed else float("nan"),
        n_cpu=len(timed),
    )


def summary(res: Results) -> list[dict[str, Any]]:
    """Per cell: ``cell``, ``reference``, the factors, ``n`` and, for every metric m,
    ``m_mean``, ``m_lo``, ``m_hi`` (t interval) and ``m_median``, ``m_median_lo``,
    ``m_median_hi`` (order-statistic interval)."""
    out = []
    for c in res.cells:
        d: dict[str, Any] = {"cell": c.id, "reference": c.reference}
        d.update({k: v for k, v in c.factors.items() if k != "reference"})
        d["n"] = c.n
        for m, v in c.values.items():
            d[f"{m}_mean"], d[f"{m}_lo"], d[f"{m}_hi"] = stats.mean_interval(v)
            d[f"{m}_median"], d[f"{m}_median_lo"], d[f"{m}_median_hi"] = stats.median_interval(v)
        d["localized"] = int(np.isfinite(c.values["t_localize"]).sum())
        out.append(d)
    return out


def compare(res: Results, cell: CellData, other: CellData, metric: str) -> stats.Paired:
    """Paired comparison of ``cell`` to ``other`` on ``metric`` (replicate by replicate)."""
    return stats.paired(res.censored(cell, metric), res.censored(other, metric))


def replicate_table(res: Results) -> list[dict[str, Any]]:
    """One dict per stored (cell, replicate): the cell, the replicate and every metric."""
    rows = []
    for c in res.cells:
        for r in np.flatnonzero(np.isfinite(c.values["rmse"])):
            rows.append(
                {"cell": c.id, "replicate": int(r), **{m: float(v[r]) for m, v in c.values.items()}}
            )
    return rows
