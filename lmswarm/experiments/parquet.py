"""Study and Monte Carlo results as Parquet tables that pandas, duckdb or Arrow read with no
lmswarm code: ``replicates.parquet`` (one row per replicate: its cell's factors, seed, final
metrics, counters) and ``curves.parquet`` (the long table: one row per replicate and step).

It only reads what the commands wrote: a study's SQLite store through
:class:`lmswarm.experiments.store.Store` (``rows``, ``cell_factors``, ``meta``,
:func:`~lmswarm.experiments.store.decode_curves`) (a Monte Carlo folder holds the same store). In
the replicates tables a non-finite value (an infinite sqrt(CRB), a NaN efficiency) is a null, as in
the study's store; the curves keep them (inf sqrt(CRB) before the data make r observable).

Columns, study (:func:`export_study`):
  replicates: study, cell, replicate, seed, one column per factor (null where a cell has no
  such factor, e.g. a reference arm), rmse, entropy, crb_sqrt, efficiency,
  bytes_per_agent_step, missed_plans, missed_measurements, plan_information, wall_s, and the
  link counters summed over links as ``links_sent``, ``links_delivered``, ``links_lost``, ...
  curves: cell, replicate, step, rmse, entropy, crb_sqrt (float64, as stored)
Monte Carlo (:func:`export_montecarlo`): the same tables (a Monte Carlo is a one-cell study in
the one run store; replicate r is run r).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.config import ConfigError

REPLICATES = "replicates.parquet"
CURVES = "curves.parquet"
_METRICS = (
    "rmse",
    "entropy",
    "crb_sqrt",
    "efficiency",
    "bytes_per_agent_step",
    "missed_plans",
    "missed_measurements",
    "plan_information",
    "wall_s",
)


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ConfigError('Parquet output needs pyarrow: pip install "lmswarm[data]"') from None
    return pa, pq


def available() -> bool:
    """Whether pyarrow is installed (the ``[data]`` extra)."""
    import importlib.util

    return importlib.util.find_spec("pyarrow") is not None


def _num(v: Any) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _links(links: Mapping[str, Any] | None) -> dict[str, int]:
    return {f"links_{k}": int(v) for k, v in (links or {}).items()}


def _table(rows: list[dict[str, Any]], first: Iterable[str], floats: Iterable[str] = ()):
    """An Arrow table of ``rows`` with the ``first`` columns leading, then the others in the
    order they first appear; ``floats`` are float64 (also when every value is null); a column
    whose values mix types (a factor of numbers and names) becomes a string column."""
    pa, _ = _pa()
    names = list(dict.fromkeys([*first, *(k for r in rows for k in r)]))
    floats = set(floats)
    cols = {}
    for name in names:
        vals = [r.get(name) for r in rows]
        try:
            cols[name] = pa.array(vals, pa.float64() if name in floats else None)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            cols[name] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    return pa.table(cols)


def _write(table, path: Path) -> Path:
    _, pq = _pa()
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return path


def export_study(folder: str | Path, out: str | Path | None = None) -> tuple[Path, Path]:
    """Write a study folder's store as ``replicates.parquet`` and ``curves.parquet`` into
    ``out`` (default the study folder); returns both paths."""
    from lmswarm.experiments.store import DB_NAME, Store, decode_curves

    pa, _ = _pa()
    folder = Path(folder)
    if not (folder / DB_NAME).exists():
        raise ConfigError(f"{folder} holds no study ({DB_NAME} is missing)")
    out = Path(out) if out is not None else folder
    out.mkdir(parents=True, exist_ok=True)
    with Store(folder) as store:
        rows, factors, meta = store.rows(), store.cell_factors(), store.meta()
    name = meta.get("name")
    factor_names = list(dict.fromkeys(k for f in factors.values() for k in f))
    reps: list[dict[str, Any]] = []
    cell_col: list[str] = []
    rep_col: list[int] = []
    step_col: list[np.ndarray] = []
    curve_cols: dict[str, list[np.ndarray]] = {"rmse": [], "entropy": [], "crb": []}
    for r in rows:
        f = factors.get(r["cell"]) or json.loads(r["factors_json"] or "{}")
        rep = {
            "study": name,
            "cell": r["cell"],
            "replicate": int(r["replicate"]),
            "seed": r["seed"],
            **{k: f.get(k) for k in factor_names},
            **{m: _num(r.get(m)) for m in _METRICS},
            **_links(json.loads(r["links_json"]) if r.get("links_json") else None),
        }
        reps.append(rep)
        if r.get("curves") is not None:
            c = decode_curves(r["curves"])
            n = len(c["rmse"])
            cell_col += [r["cell"]] * n
            rep_col += [int(r["replicate"])] * n
            step_col.append(np.arange(n, dtype=np.int32))
            for k, col in curve_cols.items():
                col.append(np.asarray(c[k], np.float64))
    first = ["study", "cell", "replicate", "seed", *factor_names]
    curves = pa.table(
        {
            "cell": pa.array(cell_col, pa.string()),
            "replicate": pa.array(rep_col, pa.int32()),
            "step": pa.array(np.concatenate(step_col) if step_col else [], pa.int32()),
            **{
                ("crb_sqrt" if k == "crb" else k): pa.array(
                    np.concatenate(v) if v else np.empty(0), pa.float64()
                )
                for k, v in curve_cols.items()
            },
        }
    )
    table = _table(reps, first, _METRICS)
    return _write(table, out / REPLICATES), _write(curves, out / CURVES)


def export_montecarlo(folder: str | Path) -> tuple[Path, Path]:
    """Write a Monte Carlo folder (``lmswarm montecarlo --out DIR``) as ``replicates.parquet``
    and ``curves.parquet`` beside its ``summary.json``: a Monte Carlo is a one-cell study in
    the one run store, so these are :func:`export_study`'s tables (replicate r is run r)."""
    return export_study(folder)
