"""The one run store: a SQLite file (``study.sqlite``, WAL mode) in a results folder, written by
Monte Carlo (one cell), Table 2 (one cell per method) and studies (a cell per factor setting).

Table ``runs`` holds one row per (cell, replicate) (:func:`run_row`: the final metrics of
:meth:`lmswarm.sim.record.RunResult.summary`, the counters and the per-step curves); table
``cells`` records the digest of each cell's scenario and netem configuration, so that a folder
cannot silently mix results of two configurations; ``meta`` holds the digest of the code that
made the rows (:meth:`Store.claim`: rows of other lmswarm code are refused, not reused) and
what a report needs. Only the parent process writes: one committed transaction per replicate,
so killing the runner loses at most the replicates still in flight, and the same command
resumes (:func:`lmswarm.experiments.study.run.run_cells`). A row is done for a seed: replicate
r of a cell run with another seed is redone. A cell may keep each run's full arrays
(``RunResult.save``) in a file beside the store; the row's ``result`` names it.

``curves`` is the array of shape (3, K+1) (rows: RMSE, mean entropy over agents, sqrt(CRB) at
every step) in ``.npy`` form, float64 (stores written before hold raw little-endian float32);
:func:`decode_curves` reads either. :func:`summarize` is the one summary of a cell's rows.
"""

from __future__ import annotations

import io
import json
import sqlite3
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lmswarm.config import ConfigError
from lmswarm.estimation.metrics import efficiency

if TYPE_CHECKING:
    from lmswarm.sim.record import RunResult

DB_NAME = "study.sqlite"
CURVE_NAMES = ("rmse", "entropy", "crb")

#: the columns of ``runs``, in table order, with their SQLite types
_RUNS = (
    ("cell", "TEXT NOT NULL"),
    ("replicate", "INT NOT NULL"),
    ("seed", "INT"),
    ("factors_json", "TEXT"),
    ("rmse", "REAL"),
    ("entropy", "REAL"),
    ("crb_sqrt", "REAL"),
    ("efficiency", "REAL"),
    ("bytes_per_agent_step", "REAL"),
    ("missed_plans", "REAL"),
    ("missed_measurements", "REAL"),
    ("links_json", "TEXT"),
    ("plan_information", "REAL"),
    ("wall_s", "REAL"),
    ("curves", "BLOB"),
    ("decision_ms", "REAL"),  # median planning wall time of the run, ms
    ("counters_json", "TEXT"),  # every counter of the run (RunResult.counters)
    ("result", "TEXT"),  # the run's arrays (RunResult.save), relative to the store; or NULL
    ("cpu_s", "REAL"),  # the replicate's CPU time in its worker process, s (NULL: not measured)
)
COLUMNS = tuple(name for name, _ in _RUNS)
_NO_ARGS: tuple[Any, ...] = ()  # the parameters of a query without any
#: the REAL columns (non-finite values are stored as NULL)
_REAL = frozenset(name for name, kind in _RUNS if kind == "REAL")

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS runs(
    {", ".join(f"{name} {kind}" for name, kind in _RUNS)},
    PRIMARY KEY(cell, replicate)
);
CREATE TABLE IF NOT EXISTS cells(
    cell TEXT PRIMARY KEY,
    digest TEXT NOT NULL,
    factors_json TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


def encode_curves(rmse: np.ndarray, entropy: np.ndarray, crb: np.ndarray) -> bytes:
    """Per-step curves (each (K+1,)) as the ``.npy`` bytes of a float64 array (3, K+1)."""
    buf = io.BytesIO()
    np.save(buf, np.stack([rmse, entropy, crb]).astype(np.float64), allow_pickle=False)
    return buf.getvalue()


def decode_curves(blob: bytes) -> dict[str, np.ndarray]:
    """The curves written by :func:`encode_curves` (or, in an older store, raw float32 of
    shape (3, K+1)): ``{"rmse", "entropy", "crb"}`` float arrays."""
    if blob[:6] == b"\x93NUMPY":
        a = np.load(io.BytesIO(blob), allow_pickle=False)
    else:
        a = np.frombuffer(blob, dtype="<f4").reshape(3, -1)
    return {name: a[i].astype(float) for i, name in enumerate(CURVE_NAMES)}


def run_row(
    res: RunResult,
    cell: str,
    factors: Mapping[str, Any],
    plan_information: bool = False,
    result: str | None = None,
) -> dict[str, Any]:
    """The store row of one run (replicate ``res.run``, seed ``res.seed``) of ``cell``.

    The final metrics are :meth:`RunResult.summary`'s (one definition of a run's RMSE,
    entropy, sqrt(CRB), efficiency and decision time). ``bytes_per_agent_step`` is the
    payload bytes the agents offer to their radios (one count per broadcast, before loss,
    without ``overhead_bytes``) divided by agents x (K+1) ticks (every agent sends one packet
    in each of the K+1 ticks). With ``plan_information`` (``study.plan_information``) the row
    has the information the swarm's plans added, summed over the ticks (nats; each tick's
    plans together on agent 0's belief, on its own stream:
    :func:`lmswarm.planning.coordination.swarm_information`), else NULL. ``result``: where
    the run's arrays were saved, relative to the store's folder.
    """
    s = res.summary()
    ticks, n = res.entropy.shape
    ent = res.entropy.mean(axis=1)
    c = res.counters
    return {
        "cell": cell,
        "replicate": int(res.run),
        "seed": int(res.seed),
        "factors_json": json.dumps(dict(factors), sort_keys=True),
        "rmse": s["rmse"],
        "entropy": s["entropy"],
        "crb_sqrt": s["crb_sqrt"],
        "efficiency": s["efficiency"],
        "bytes_per_agent_step": c["bytes_sent"] / (n * ticks),
        "missed_plans": float(np.mean(c["missed_plans"])),
        "missed_measurements": float(np.mean(c["missed_measurements"])),
        "links_json": json.dumps(c["links"], sort_keys=True),
        "plan_information": float(np.sum(c["plan_information"])) if plan_information else None,
        "wall_s": float(res.wall_s),
        "curves": encode_curves(res.rmse, ent, res.crb),
        "decision_ms": s["decision_ms_median"],
        "counters_json": json.dumps(c, sort_keys=True),
        "result": result,
    }


def _value(row: Mapping[str, Any], name: str) -> float:
    v = row.get(name)
    return float("nan") if v is None else float(v)


def summarize(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The summary of a cell's rows (the aggregates of a Monte Carlo's ``summary.json`` and of
    a Table 2 row): RMSE mean, sd (ddof 1), RMS and median over runs; entropy mean and sd;
    sqrt(CRB) mean over runs with a finite bound; ``efficiency`` = RMS error / RMS sqrt(CRB)
    (:func:`lmswarm.estimation.metrics.efficiency`); the median of the runs' median decision
    times; link counters summed and per-agent counters averaged over runs (when recorded)."""
    rm = np.array([_value(r, "rmse") for r in rows])
    en = np.array([_value(r, "entropy") for r in rows])
    cr = np.array([_value(r, "crb_sqrt") for r in rows])  # NULL: no finite bound
    fin = np.isfinite(cr)
    crb_rms = float(np.sqrt(np.mean(cr[fin] ** 2))) if fin.any() else float("inf")

    def sd(a: np.ndarray) -> float:
        return float(np.std(a, ddof=1)) if a.size > 1 else 0.0

    rmse_rms = float(np.sqrt(np.mean(rm**2)))
    return {
        "runs": len(rows),
        "rmse_mean": float(rm.mean()),
        "rmse_sd": sd(rm),
        "rmse_rms": rmse_rms,
        "rmse_median": float(np.median(rm)),
        "entropy_mean": float(en.mean()),
        "entropy_sd": sd(en),
        "crb_sqrt_mean": float(cr[fin].mean()) if fin.any() else float("inf"),
        "efficiency": efficiency(rmse_rms, crb_rms),
        "decision_ms_median": float(np.median([_value(r, "decision_ms") for r in rows])),
        **_comm_summary([json.loads(r["counters_json"] or "{}") for r in rows]),
    }


def _comm_summary(counters: list[dict[str, Any]]) -> dict[str, Any]:
    """Link counters summed over runs; missed plans and measurements per agent and run."""
    have = [c for c in counters if "links" in c]
    if not have:
        return {}
    links: dict[str, int] = {}
    for c in have:
        for k, v in c["links"].items():
            links[k] = links.get(k, 0) + int(v)

    def per_agent(key: str) -> list[float]:
        return [float(v) for v in np.mean([c[key] for c in have], axis=0)]

    return {
        "links": links,
        "missed_plans_per_run": per_agent("missed_plans"),
        "missed_measurements_per_run": per_agent("missed_measurements"),
        "recovered_per_run": per_agent("recovered"),
        "rejected_per_run": per_agent("rejected"),
    }


def _sql_float(v: Any) -> float | None:
    """SQLite REAL: non-finite floats (inf sqrt(CRB), nan efficiency) are stored as NULL."""
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


class Store:
    """The SQLite store of one study folder (created on first use)."""

    def __init__(self, out: str | Path):
        self.folder = Path(out)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / DB_NAME
        self.con = sqlite3.connect(self.path, timeout=30.0)
        self.con.execute("PRAGMA journal_mode=WAL")
        self.con.execute("PRAGMA synchronous=NORMAL")
        self.con.executescript(_SCHEMA)
        have = {r[1] for r in self.con.execute("PRAGMA table_info(runs)")}
        for name, kind in _RUNS:  # a store made before a column was added: NULL there
            if name not in have:
                self.con.execute(f"ALTER TABLE runs ADD COLUMN {name} {kind}")
        self.con.commit()

    # -- context manager -------------------------------------------------------------------
    def close(self) -> None:
        """Close the connection."""
        self.con.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- code identity ---------------------------------------------------------------------
    def claim(self, code: str | None = None) -> None:
        """Refuse a store whose rows other lmswarm code made (their numbers may differ), with
        one line naming both; else record ``code`` (default
        :func:`lmswarm.experiments.cluster.code_digest`) as the code of the rows to come."""
        if code is None:
            from lmswarm.experiments.cluster import code_digest

            code = code_digest()
        old = self.meta().get("code", code)
        has_rows = self.con.execute("SELECT 1 FROM runs LIMIT 1").fetchone() is not None
        if old != code and has_rows:
            raise ConfigError(
                f"{self.folder} holds runs of other lmswarm code ({old}, this is {code}): "
                "remove them or choose another --out"
            )
        self.set_meta("code", code)

    # -- cells -----------------------------------------------------------------------------
    def register_cells(
        self, cells: Iterable[tuple[str, str, Mapping[str, Any]]], replace: bool = False
    ) -> int:
        """Record (cell id, digest, factors) of every cell. A stored cell with another digest
        (the same name for a different configuration) is a :class:`ConfigError`, or with
        ``replace`` is forgotten with its rows (a Monte Carlo rerun with another scenario).
        Returns the number of rows forgotten."""
        cells = list(cells)
        known = dict(self.con.execute("SELECT cell, digest FROM cells"))
        stale = [c for c, d, _ in cells if c in known and known[c] != d]
        if stale and not replace:
            raise ConfigError(
                f"{self.path}: cell {stale[0]!r} was run with another configuration; "
                "use a new output folder"
            )
        forgotten = 0
        with self.con:
            for c in stale:
                forgotten += self.con.execute("DELETE FROM runs WHERE cell = ?", (c,)).rowcount
                self.con.execute("DELETE FROM cells WHERE cell = ?", (c,))
            self.con.executemany(
                "INSERT OR IGNORE INTO cells(cell, digest, factors_json) VALUES (?, ?, ?)",
                [(c, d, json.dumps(dict(f), sort_keys=True)) for c, d, f in cells],
            )
        return forgotten

    def set_meta(self, key: str, value: str) -> None:
        """Store one key/value pair (e.g. the study's name)."""
        with self.con:
            self.con.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (key, value))

    def meta(self) -> dict[str, str]:
        """Every stored key/value pair."""
        return dict(self.con.execute("SELECT key, value FROM meta"))

    def cell_factors(self) -> dict[str, dict[str, Any]]:
        """Cell id -> its factor values, for every registered cell."""
        rows = self.con.execute("SELECT cell, factors_json FROM cells ORDER BY rowid")
        return {c: json.loads(f) for c, f in rows}

    # -- runs ------------------------------------------------------------------------------
    def done(self, cell: str, seed: int | None = None) -> set[int]:
        """The replicates of ``cell`` already stored (run with ``seed``, if given)."""
        return {r for c, r in self.done_all(seed) if c == cell}

    def done_all(self, seed: int | None = None) -> set[tuple[str, int]]:
        """Every stored (cell, replicate) (run with ``seed``, if given)."""
        q, args = "SELECT cell, replicate FROM runs", _NO_ARGS
        if seed is not None:
            q, args = q + " WHERE seed = ?", (int(seed),)
        return {(c, int(r)) for c, r in self.con.execute(q, args)}

    def add(self, row: Mapping[str, Any]) -> None:
        """Insert one replicate's row (keys: :data:`COLUMNS`) in its own committed transaction."""
        vals = []
        for col in COLUMNS:
            v = row.get(col)
            if col in _REAL:
                v = _sql_float(v)
            vals.append(v)
        marks = ", ".join("?" * len(COLUMNS))
        with self.con:
            self.con.execute(
                f"INSERT OR REPLACE INTO runs({', '.join(COLUMNS)}) VALUES ({marks})", vals
            )

    def rows(self, cell: str | None = None) -> list[dict[str, Any]]:
        """Every stored row (of ``cell``, if given) as a dict, ordered by (cell, replicate)."""
        q, args = f"SELECT {', '.join(COLUMNS)} FROM runs", _NO_ARGS
        if cell is not None:
            q, args = q + " WHERE cell = ?", (cell,)
        cur = self.con.execute(q + " ORDER BY cell, replicate", args)
        return [dict(zip(COLUMNS, r, strict=True)) for r in cur]
