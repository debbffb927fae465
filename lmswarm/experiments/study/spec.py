"""A study's specification: the parsed TOML file, its cells and their reference arms."""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lmswarm.config import ConfigError, Scenario, read_toml
from lmswarm.experiments.study.factors import FACTORS, STRUCTURAL, apply_factors
from netem import LinkConfig, NetemConfig, load_netem

REFERENCES = ("perfect", "alone")
#: what each reference arm is (:meth:`Study.make_cell` makes it), for the report
REFERENCE_DOC = {
    "perfect": "`perfect` (no impairment, sequential coordination)",
    "alone": "`alone` (no communication, independent planning)",
}
#: top-level (and [study]) keys that are another spelling of a factor's list of values
_ALIASES = {"methods": "method", "coordination": "coordination"}
_STUDY_KEYS = (
    "name",
    "seed",
    "replicates",
    "base",
    "description",
    "radius",
    "baseline",
    "references",
    "plan_information",
    *_ALIASES,
)
_TOP_KEYS = ("study", "base", "netem", "grid", "cells", *_ALIASES)
#: default radius of "localized" (units of the area): see
#: :func:`lmswarm.experiments.stats.time_to_localize`
RADIUS = 10.0


def _fmt(v: Any) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def cell_id(factors: dict[str, Any]) -> str:
    """``"loss=0.1,window=4"`` (factors in the study's order); a reference arm is its name,
    followed by its structural factors: ``"alone"``, ``"perfect,agents=8"``."""
    parts = [f"{k}={_fmt(v)}" for k, v in factors.items() if k != "reference"]
    if "reference" in factors:
        parts.insert(0, str(factors["reference"]))
    return ",".join(parts)


@dataclass(frozen=True)
class Cell:
    """One configuration of a study: its id, factor values, scenario and netem config."""

    id: str
    factors: dict[str, Any]
    scenario: Scenario
    netem: NetemConfig

    @property
    def digest(self) -> str:
        """Short hash of the scenario and the netem config (what the results depend on)."""
        blob = json.dumps(
            {"scenario": self.scenario.digest(), "netem": self.netem.to_dict()},
            sort_keys=True,
            default=str,
        ).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


@dataclass(frozen=True)
class Study:
    """A parsed study file (see :mod:`lmswarm.experiments.study` for the format)."""

    name: str
    seed: int
    replicates: int
    base: Scenario = field(default_factory=Scenario)
    netem: NetemConfig = field(default_factory=NetemConfig)
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()  # full factorial of these
    cell_list: tuple[tuple[tuple[str, Any], ...], ...] = ()  # or these explicit cells
    source: str = "study"
    radius: float = RADIUS  # an estimate within this distance of the truth is "localized"
    baseline: tuple[tuple[str, Any], ...] = ()  # factor values every cell's twin takes
    references: tuple[str, ...] = REFERENCES  # the reference arms added to the cells
    # score the information of each tick's plans (the plan_information metric): about doubles
    # a replicate's cost, so only where coordination is studied
    plan_information: bool = False

    # -- parsing ---------------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path) -> Study:
        """Read and validate a study file; any problem is one :class:`ConfigError`."""
        p = Path(path)
        return cls.from_dict(read_toml(p, "study"), source=str(p), root=p.parent)

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str = "study", root: str | Path = "."
    ) -> Study:
        """Build from the TOML tables; paths (``base``, netem files) are relative to ``root``."""
        try:
            return cls._from_dict(data, source, Path(root))
        except ConfigError as e:
            msg = str(e)
            raise ConfigError(msg if msg.startswith(f"{source}:") else f"{source}: {msg}") from None

    @classmethod
    def _from_dict(cls, data: dict[str, Any], source: str, root: Path) -> Study:
        _known(data, _TOP_KEYS, "", "top-level keys")
        st = data.get("study")
        if not isinstance(st, dict):
            raise ConfigError("a study file needs a [study] table (name, seed, replicates)")
        _known(st, _STUDY_KEYS, "study.", "keys")
        base = _base(st, data.get("base", {}), root)
        grid = _aliases(data, st)
        for key, vals in _table(data, "grid", "[grid] must map factors to lists of values").items():
            grid[key] = _values(key, vals, grid)
        study = cls(
            name=_get(st, "name", Path(source).stem, str, "a non-empty string", bool),
            seed=_get(st, "seed", 0, int, "an integer >= 0", lambda v: v >= 0),
            replicates=_get(st, "replicates", None, int, "an integer >= 1", lambda v: v >= 1),
            base=base,
            netem=_links(data, base, root),
            grid=tuple(grid.items()),
            cell_list=_cell_list(data),
            source=source,
            radius=_get(
                st, "radius", RADIUS, float, "a number > 0", lambda v: 0 < v < float("inf")
            ),
            baseline=tuple(
                _table(
                    st,
                    "baseline",
                    "study.baseline must be a table of factor "
                    "values, e.g. { loss = 0.0, window = 0 }",
                ).items()
            ),
            references=_references(st),
            plan_information=_flag(st, "plan_information"),
        )
        ids = [c.id for c in study.cells()]  # validates every factor value
        if len(set(ids)) != len(ids):
            raise ConfigError("two cells have the same factor values")
        for key in dict(study.baseline):
            if key not in study.factors():
                raise ConfigError(f"study.baseline.{key}: {key} is not a factor of the study")
        sets = study.factor_sets()
        for f in sets if study.baseline else ():
            if {**f, **dict(study.baseline)} not in sets:
                raise ConfigError(f"study.baseline {study.twin_id(f)!r} is not a cell of the study")
        return study

    # -- cells -----------------------------------------------------------------------------
    def factor_sets(self) -> list[dict[str, Any]]:
        """The factor values of every non-reference cell, in order."""
        grid = dict(self.grid)
        if self.cell_list:
            extra = {k: v for k, v in grid.items() if k in _ALIASES.values()}
            keys, vals = list(extra), list(extra.values())
            return [
                {**dict(c), **dict(zip(keys, combo, strict=True))}
                for c in self.cell_list
                for combo in itertools.product(*vals)
            ]
        if not grid:
            return []
        keys, vals = list(grid), list(grid.values())
        return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*vals)]

    def factors(self) -> list[str]:
        """The factors the study varies, in the study's order."""
        keys: list[str] = []
        for c in self.cell_list:
            keys += [k for k, _ in c if k not in keys]
        return keys + [k for k, _ in self.grid if k not in keys]

    def make_cell(self, factors: dict[str, Any]) -> Cell:
        """The cell with these factor values (a ``reference`` key makes a reference arm)."""
        ref = factors.get("reference")
        sc, net = apply_factors(
            self.base, self.netem, {k: v for k, v in factors.items() if k != "reference"}
        )
        if ref == "perfect":
            net = NetemConfig()
            sc = sc.replace(planner={"coordination": "sequential"})
        elif ref == "alone":
            net = NetemConfig(link=LinkConfig(loss=1.0))
            sc = sc.replace(planner={"coordination": "independent"})
        elif ref is not None:
            raise ConfigError(f"unknown reference arm {ref!r}; valid: {', '.join(REFERENCES)}")
        return Cell(cell_id(factors), dict(factors), sc, net)

    def cells(self) -> list[Cell]:
        """Every cell: the grid (or list), then the reference arms, crossed with the values of
        the structural factors the cells use."""
        sets = self.factor_sets()
        cells = [self.make_cell(f) for f in sets]
        struct: dict[str, list[Any]] = {}
        for f in sets:
            for k in STRUCTURAL:
                if k in f and f[k] not in struct.setdefault(k, []):
                    struct[k].append(f[k])
        keys = list(struct)
        for ref in self.references:
            for combo in itertools.product(*struct.values()):
                cells.append(
                    self.make_cell({"reference": ref, **dict(zip(keys, combo, strict=True))})
                )
        return cells

    def twin_id(self, factors: dict[str, Any]) -> str:
        """The id of the cell a cell with these factor values is paired with: its own values
        with the baseline's in their place (the one baseline cell when the baseline names
        every factor; e.g. the same loss and agents but ``coordination = "sequential"``)."""
        return cell_id({**factors, **dict(self.baseline)})

    def baseline_id(self) -> str | None:
        """The id of the study's baseline cell when the baseline names every factor (one cell
        for all), else ``None`` (no baseline, or a twin per cell: :meth:`twin_id`)."""
        if not self.baseline or set(dict(self.baseline)) != set(self.factors()):
            return None
        return self.twin_id({k: None for k in self.factors()})


# -- parsing helpers ---------------------------------------------------------------------------
def _known(table: dict[str, Any], valid: tuple[str, ...], prefix: str, what: str) -> None:
    for key in table:
        if key not in valid:
            raise ConfigError(f"unknown key {prefix}{key}; valid {what}: {', '.join(valid)}")


def _get(st: dict[str, Any], key: str, default: Any, kind: type, what: str, ok: Any) -> Any:
    """``study.<key>`` (or ``default``), of type ``kind`` with ``ok(value)`` true."""
    v = st.get(key, default)
    is_kind = isinstance(v, (int, float)) if kind is float else isinstance(v, kind)
    if v is None or isinstance(v, bool) or not is_kind or not ok(v):
        raise ConfigError(f"study.{key} must be {what}")
    return float(v) if kind is float else v


def _table(data: dict[str, Any], key: str, msg: str) -> dict[str, Any]:
    v = data.get(key, {})
    if not isinstance(v, dict):
        raise ConfigError(msg)
    return v


def _base(st: dict[str, Any], over: Any, root: Path) -> Scenario:
    """The base scenario: ``study.base`` (a file), then the ``[base.<section>]`` overrides."""
    base = Scenario()
    if "base" in st:
        if not isinstance(st["base"], str):
            raise ConfigError("study.base must be the path of a scenario file")
        base = Scenario.from_toml(root / st["base"])
    if not isinstance(over, dict):
        raise ConfigError("[base] must hold scenario sections, e.g. [base.scenario]")
    for sec, values in over.items():
        if not isinstance(values, dict):
            raise ConfigError(f"base.{sec} must be a table")
        try:
            base = base.replace(**{sec: values})
        except ConfigError as e:
            raise ConfigError(f"base: {e}") from None
    return base


def _links(data: dict[str, Any], base: Scenario, root: Path) -> NetemConfig:
    """The base link model: ``[netem]``, else the base scenario's ``comms.netem``."""
    if "netem" in data:
        return NetemConfig.from_dict(_table(data, "netem", "[netem] must be a table"))
    ref = base.comms.netem
    cand = root / ref
    return load_netem(cand if ref.endswith(".toml") and cand.exists() else ref)


def _values(key: str, vals: Any, grid: dict[str, Any]) -> tuple[Any, ...]:
    if key not in FACTORS:
        raise ConfigError(f"unknown key grid.{key}; valid factors: {', '.join(FACTORS)}")
    if key in grid:
        raise ConfigError(f"grid.{key}: {key} is already a factor of [study]")
    if not isinstance(vals, list) or not vals:
        raise ConfigError(f"grid.{key} must be a non-empty list of values")
    if len(set(map(repr, vals))) != len(vals):
        raise ConfigError(f"grid.{key} lists a value twice")
    return tuple(vals)


def _aliases(data: dict[str, Any], st: dict[str, Any]) -> dict[str, tuple[Any, ...]]:
    """``methods = [...]`` and ``coordination = [...]``, at the top level or in [study]."""
    grid: dict[str, tuple[Any, ...]] = {}
    for key, name in _ALIASES.items():
        if key in data and key in st:
            raise ConfigError(f"{key} is given twice (top level and [study])")
        vals = data.get(key, st.get(key))
        if vals is None:
            continue
        valid = list(FACTORS[name].choices)
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"{key} must be a non-empty list of {valid}")
        for v in vals:
            if v not in FACTORS[name].choices:  # lmswarm.config.METHODS loads policy:... too
                raise ConfigError(f"{key}: {v!r} is not one of {valid}")
        grid[name] = tuple(vals)
    return grid


def _flag(st: dict[str, Any], key: str) -> bool:
    v = st.get(key, False)
    if not isinstance(v, bool):
        raise ConfigError(f"study.{key} must be true or false")
    return v


def _references(st: dict[str, Any]) -> tuple[str, ...]:
    refs = st.get("references", list(REFERENCES))
    if not isinstance(refs, list) or not all(r in REFERENCES for r in refs):
        raise ConfigError(f"study.references must be a list of {list(REFERENCES)} (or [])")
    if len(set(refs)) != len(refs):
        raise ConfigError("study.references lists an arm twice")
    return tuple(refs)


def _cell_list(data: dict[str, Any]) -> tuple[tuple[tuple[str, Any], ...], ...]:
    if "cells" not in data:
        return ()
    if "grid" in data:
        raise ConfigError("give [grid] or [[cells]], not both")
    cs = data["cells"]
    if not isinstance(cs, list) or not cs or not all(isinstance(c, dict) for c in cs):
        raise ConfigError("[[cells]] must be a list of tables of factor values")
    for n, c in enumerate(cs):
        for key in c:
            if key not in FACTORS:
                raise ConfigError(
                    f"unknown key cells[{n}].{key}; valid factors: {', '.join(FACTORS)}"
                )
    return tuple(tuple(c.items()) for c in cs)
