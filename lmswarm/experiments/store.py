"""The result store of a study: one SQLite file (``study.sqlite``, WAL mode) in its folder.

Table ``runs`` holds one row per (cell, replicate) with the final metrics, the link counters and
the per-step curves; table ``cells`` records the digest of each cell's scenario and netem
configuration, so that a folder cannot silently mix results of two different studies. Only the
parent process writes: one committed transaction per replicate, so killing the runner loses at
most the replicates still in flight.

``curves`` is the little-endian float32 array of shape (3, K+1) (rows: RMSE, mean entropy over
agents, sqrt(CRB) at every step) as raw bytes; :func:`decode_curves` reads it back.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.config import ConfigError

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
)
COLUMNS = tuple(name for name, _ in _RUNS)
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
    """Per-step curves (each (K+1,)) as raw little-endian float32 bytes of shape (3, K+1)."""
    return np.stack([rmse, entropy, crb]).astype("<f4").tobytes()


def decode_curves(blob: bytes) -> dict[str, np.ndarray]:
    """The curves written by :func:`encode_curves`: ``{"rmse", "entropy", "crb"}`` arrays."""
    a = np.frombuffer(blob, dtype="<f4").reshape(3, -1)
    return {name: a[i].astype(float) for i, name in enumerate(CURVE_NAMES)}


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

    # -- cells -----------------------------------------------------------------------------
    def register_cells(self, cells: Iterable[tuple[str, str, Mapping[str, Any]]]) -> None:
        """Record (cell id, digest, factors) of every cell; a stored cell with another digest
        (the same name for a different configuration) is a :class:`ConfigError`."""
        cells = list(cells)
        known = dict(self.con.execute("SELECT cell, digest FROM cells"))
        for cell, digest, _ in cells:
            if cell in known and known[cell] != digest:
                raise ConfigError(
                    f"{self.path}: cell {cell!r} was run with another configuration; "
                    "use a new output folder"
                )
        with self.con:
            self.con.executemany(
                "INSERT OR IGNORE INTO cells(cell, digest, factors_json) VALUES (?, ?, ?)",
                [(c, d, json.dumps(dict(f), sort_keys=True)) for c, d, f in cells],
            )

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
    def done(self, cell: str) -> set[int]:
        """The replicates of ``cell`` already stored."""
        rows = self.con.execute("SELECT replicate FROM runs WHERE cell = ?", (cell,))
        return {int(r) for (r,) in rows}

    def done_all(self) -> set[tuple[str, int]]:
        """Every stored (cell, replicate)."""
        return {(c, int(r)) for c, r in self.con.execute("SELECT cell, replicate FROM runs")}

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

    def rows(self) -> list[dict[str, Any]]:
        """Every stored row as a dict, ordered by (cell, replicate)."""
        cur = self.con.execute(f"SELECT {', '.join(COLUMNS)} FROM runs ORDER BY cell, replicate")
        return [dict(zip(COLUMNS, r, strict=True)) for r in cur]
