"""Scenario configuration: frozen dataclasses with validation, and the TOML form.

Paper values (section 5.1, read as `docs/model.md` says) are the defaults, so
``Scenario()`` *is* the paper scenario. A TOML scenario file has one table per
section (``[scenario]``, ``[dynamics]``, ``[seeker]``, ``[quantizer]``,
``[prior]``, ``[filter]``, ``[planner]``); unknown keys and out-of-range values
raise :class:`ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

# every named choice is checked against its registry, which knows the names without importing
# the implementations: this module imports nothing else of lmswarm
from lmswarm import registry
from lmswarm._version import __version__

# one validation helper for every configuration; ConfigError and read_toml are also this
# module's public names (the CLI catches ConfigError from any of them)
from netem import validation
from netem.validation import ConfigError, check, read_toml

# the names of each choice (live, read-only views of lmswarm.registry): --method, --coordination,
# ... and the study factors take their choices from here
METHODS = registry.METHODS.choices
RESAMPLERS = registry.RESAMPLERS.choices
REFERENCES = registry.REFERENCES.choices
COORDINATION = registry.COORDINATION.choices  # lmswarm.planning.coordination
SEARCHES = registry.SEARCHES.choices  # planner.search: when no plan carries information
ESTIMATORS = registry.ESTIMATORS.choices
PREDICTORS = registry.PREDICTORS.choices
COMPUTE = registry.COMPUTE.choices
BEYOND_RANGE = registry.BEYOND_RANGE.choices
NETEM_PRESETS = registry.NETEM_PRESETS.choices
#: |U|, the number of actions (turn left, straight, turn right: lmswarm.model.dynamics.TURN)
N_ACTIONS = 3


def _check_choice(value: str, choices: Sequence[str], key: str) -> None:
    """A :class:`ConfigError` naming ``key`` and the valid names unless ``value`` is one."""
    if value not in choices:  # (the names of entry points are read only then)
        raise ConfigError(f"{key} must be one of {list(choices)}, not {value!r}")


@dataclass(frozen=True, slots=True)
class DynamicsConfig:
    """Agent kinematics and fuel (eq. 2, fuel as `docs/model.md` reads it)."""

    v: float = 30.0  # speed, units per step
    dt: float = 1.0
    omega_deg: float = 15.0  # max yaw change per step, degrees
    fuel0: float = 200.0  # gamma_0
    c: float = 1.0  # fuel per unit time of flight
    d: float = -1.0  # fuel per unit time of a full turn (sign ignored: |d| is charged)
    area: float = 1000.0  # agents and emitter live in [-area, area]^2

    def __post_init__(self) -> None:
        check(self.v > 0, "dynamics.v must be > 0")
        check(self.dt > 0, "dynamics.dt must be > 0")
        check(0 < self.omega_deg < 180, "dynamics.omega_deg must be in (0, 180)")
        check(self.fuel0 > 0, "dynamics.fuel0 must be > 0")
        check(self.c >= 0, "dynamics.c must be >= 0")
        check(self.area > 0, "dynamics.area must be > 0")
        check(
            self.turn_radius * 2 < 2 * self.area,
            "dynamics: turn radius v/(2 sin(omega/2)) must fit in the area",
        )

    @property
    def omega(self) -> float:
        """Yaw rate w in radians per step."""
        return math.radians(self.omega_deg)

    @property
    def turn_radius(self) -> float:
        """Radius of the circle through the vertices of a constant-turn path."""
        return self.v * self.dt / (2.0 * math.sin(self.omega * self.dt / 2.0))


@dataclass(frozen=True, slots=True)
class SeekerConfig:
    """Passive seeker (eqs. 4-8)."""

    mu: float = 66.8  # eq. 4 gain (sign fixed, docs/model.md)
    range_max: float = 600.0  # eq. 5 sensitivity
    sigma_rss: float = 3.0  # tau ~ N(0, sigma_rss^2)
    xi: float = 0.3  # eq. 7 weight of the Student-t component
    t_df: float = 5.0
    t_scale: float = 1.0  # radians
    gauss_sd: float = math.pi / math.sqrt(12.0)  # N(0, pi^2/12)
    fov_deg: float = 60.0  # half-angle; 180 means no limit
    beyond_range: str = "silent"  # "silent" (default) or "noise" (eq. 4 read literally)

    def __post_init__(self) -> None:
        check(self.mu > 0, "seeker.mu must be > 0")
        check(self.range_max > 0, "seeker.range_max must be > 0")
        check(self.sigma_rss > 0, "seeker.sigma_rss must be > 0")
        check(0 <= self.xi <= 1, "seeker.xi must be in [0, 1]")
        check(self.t_df > 0, "seeker.t_df must be > 0")
        check(self.t_scale > 0, "seeker.t_scale must be > 0")
        check(self.gauss_sd > 0, "seeker.gauss_sd must be > 0")
        check(0 < self.fov_deg <= 180, "seeker.fov_deg must be in (0, 180]")
        _check_choice(self.beyond_range, BEYOND_RANGE, "seeker.beyond_range")

    @property
    def fov(self) -> float:
        return math.radians(self.fov_deg)


@dataclass(frozen=True, slots=True)
class QuantizerConfig:
    """K-bit quantizer per component (eqs. 20-21)."""

    bits: int = 4

    def __post_init__(self) -> None:
        check(isinstance(self.bits, int) and 1 <= self.bits <= 8, "quantizer.bits must be 1..8")

    @property
    def levels(self) -> int:
        return 2**self.bits


@dataclass(frozen=True, slots=True)
class PriorConfig:
    """Prior on r = [x_T, y_T, alpha]: uniform position over the area, log-uniform alpha."""

    alpha_min: float = 5.0
    alpha_max: float = 100.0

    def __post_init__(self) -> None:
        check(self.alpha_min > 0, "prior.alpha_min must be > 0")
        check(self.alpha_max > self.alpha_min, "prior.alpha_max must be > prior.alpha_min")


@dataclass(frozen=True, slots=True)
class FilterConfig:
    """Particle filter (eqs. 17-19) with resample-move rejuvenation."""

    particles: int = 200
    resampler: str = "systematic"
    ess_threshold: float = 0.5  # resample when ESS < ess_threshold * N
    tempering: bool = True  # split a collapsing update into ESS-controlled stages
    moves: int = 3  # Metropolis-Hastings rejuvenation sweeps after each resampling
    bandwidth: float = 0.0  # proposal scale in cloud sd; 0 = adaptive from (4/(5N))^(1/7)
    lik_floor: float = 1e-12  # floor on a measurement's probability (outlier guard)
    recovery_p: float = 1e-6  # predictive tail that contradicts the cloud; 0: no recovery
    reference: str = "none"  # "grid": each run also reports the exact grid posterior (slow)

    def __post_init__(self) -> None:
        check(
            isinstance(self.particles, int) and 10 <= self.particles <= 1_000_000,
            "filter.particles must be an integer in [10, 1000000]",
        )
        check(0 < self.ess_threshold <= 1, "filter.ess_threshold must be in (0, 1]")
        check(isinstance(self.moves, int) and self.moves >= 0, "filter.moves must be >= 0")
        check(self.bandwidth >= 0, "filter.bandwidth must be >= 0")
        check(0 <= self.lik_floor < 1e-3, "filter.lik_floor must be in [0, 1e-3)")
        check(0 <= self.recovery_p < 0.5, "filter.recovery_p must be in [0, 0.5)")
        _check_choice(self.reference, REFERENCES, "filter.reference")
        _check_choice(self.resampler, RESAMPLERS, "filter.resampler")


@dataclass(frozen=True, slots=True)
class PlannerConfig:
    """Receding-horizon planner (eqs. 9-15)."""

    method: str = "proposed"
    coordination: str = "sequential"
    horizon: int = 3  # T
    estimator: str = "rb"  # Rao-Blackwellized MI ("exact" only for tiny problems)
    mi_samples: int = 16  # conditioning samples of the RB estimator
    plan_particles: int = 200  # particles subsampled from the belief for planning
    joint_max_candidates: int = 20_000
    tie_tol: float = 1e-3  # nats; plans this close to the best tie, broken towards the estimate
    search: str = "detection"  # all plans ~0 nats: "detection"/"soonest" search, "none" ties
    search_steps: int = 20  # macro-action length of the search objective, steps
    # m: jacobi / colored interact only with each agent's m nearest (either way); 0 = all
    neighbours: int = 0
    tail: int = 0  # m: poses of straight flight scored after each plan's T (0: the paper's)

    def __post_init__(self) -> None:
        _check_choice(self.method, METHODS, "planner.method")
        _check_choice(self.coordination, COORDINATION, "planner.coordination")
        _check_choice(self.estimator, ESTIMATORS, "planner.estimator")
        check(
            isinstance(self.horizon, int) and 1 <= self.horizon <= 6, "planner.horizon must be 1..6"
        )
        check(
            isinstance(self.mi_samples, int) and self.mi_samples >= 1,
            "planner.mi_samples must be >= 1",
        )
        check(self.tie_tol >= 0, "planner.tie_tol must be >= 0")
        _check_choice(self.search, SEARCHES, "planner.search")
        check(
            isinstance(self.search_steps, int) and 1 <= self.search_steps <= 200,
            "planner.search_steps must be 1..200",
        )
        check(isinstance(self.tail, int) and 0 <= self.tail <= 12, "planner.tail must be 0..12")
        check(
            isinstance(self.plan_particles, int) and self.plan_particles >= 10,
            "planner.plan_particles must be >= 10",
        )
        check(
            isinstance(self.neighbours, int) and self.neighbours >= 0,
            "planner.neighbours must be an integer >= 0",
        )


@dataclass(frozen=True, slots=True)
class CommsConfig:
    """What agents put on the air (the link itself is a netem configuration)."""

    window: int = 0  # m: earlier own measurements repeated in every packet
    key: str = ""  # swarm key for packet authentication (HMAC-SHA256); empty = none
    netem: str = "perfect"  # netem preset name or TOML file for the simulator's links
    predict: str = "shift"  # stand-in for a missing plan: "shift", "straight" or "none"

    def __post_init__(self) -> None:
        check(isinstance(self.window, int) and 0 <= self.window <= 16, "comms.window must be 0..16")
        _check_choice(self.predict, PREDICTORS, "comms.predict")

    @property
    def key_bytes(self) -> bytes | None:
        return self.key.encode() if self.key else None


@dataclass(frozen=True, slots=True)
class TimingConfig:
    """The virtual clock of the simulator (and the wall clock of real agents)."""

    tick_s: float = 1.0  # tick period
    deadline_s: float = 0.1  # agent i plans at the latest at tick start + (i + 1) * deadline_s
    # planning time model: "constant" (compute_s), "measured" (wall time of each decision) or
    # "cpu" (its process CPU time: each agent's own processor, whatever else loads the machine)
    compute: str = "constant"
    compute_s: float = 0.01  # planning time under "constant"

    def __post_init__(self) -> None:
        check(self.tick_s > 0, "timing.tick_s must be > 0")
        check(self.deadline_s > 0, "timing.deadline_s must be > 0")
        _check_choice(self.compute, COMPUTE, "timing.compute")
        check(self.compute_s >= 0, "timing.compute_s must be >= 0")


def _default_starts() -> tuple[tuple[float, float], ...]:
    return ((-500.0, -480.0), (-600.0, -600.0), (-500.0, -720.0), (-400.0, -600.0))


@dataclass(frozen=True, slots=True)
class ScenarioConfig:
    """The mission: swarm, emitter, duration."""

    n_steps: int = 100
    target: tuple[float, float] = (300.0, 300.0)
    alpha: float = 22.3
    starts: tuple[tuple[float, float], ...] = field(default_factory=_default_starts)
    yaw0: tuple[float, ...] = ()  # empty: each agent's yaw ~ U(0, 2 pi) from the run's seed
    agents: int = 4  # use the first `agents` starts; more agents get starts on a ring

    def __post_init__(self) -> None:
        check(
            isinstance(self.n_steps, int) and 1 <= self.n_steps <= 100_000,
            "scenario.n_steps must be 1..100000",
        )
        check(len(self.target) == 2, "scenario.target must be [x, y]")
        check(self.alpha > 0, "scenario.alpha must be > 0")
        check(
            isinstance(self.agents, int) and 1 <= self.agents <= 64, "scenario.agents must be 1..64"
        )
        check(len(self.starts) >= 1, "scenario.starts must list at least one [x, y]")
        for s in self.starts:
            check(len(s) == 2, "scenario.starts entries must be [x, y]")
        check(
            not self.yaw0 or len(self.yaw0) >= self.agents,
            "scenario.yaw0 must be empty or give one yaw (radians) per agent",
        )


SECTIONS = {
    "scenario": ScenarioConfig,
    "dynamics": DynamicsConfig,
    "seeker": SeekerConfig,
    "quantizer": QuantizerConfig,
    "prior": PriorConfig,
    "filter": FilterConfig,
    "planner": PlannerConfig,
    "comms": CommsConfig,
    "timing": TimingConfig,
}


@dataclass(frozen=True, slots=True)
class Scenario:
    """Everything a run needs besides its seed."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    seeker: SeekerConfig = field(default_factory=SeekerConfig)
    quantizer: QuantizerConfig = field(default_factory=QuantizerConfig)
    prior: PriorConfig = field(default_factory=PriorConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    comms: CommsConfig = field(default_factory=CommsConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)

    def __post_init__(self) -> None:
        a = self.dynamics.area
        tx, ty = self.scenario.target
        check(abs(tx) <= a and abs(ty) <= a, "scenario.target must lie inside the area")
        for x, y in self.agent_starts():
            check(abs(x) < a and abs(y) < a, "scenario.starts must lie inside the area")
        check(
            self.prior.alpha_min <= self.scenario.alpha <= self.prior.alpha_max,
            "scenario.alpha must lie inside [prior.alpha_min, prior.alpha_max]",
        )
        pl = self.planner
        if pl.coordination == "joint":
            # eq. 9 by brute force: up to |U|^T plans per agent, their product over the swarm
            worst = (N_ACTIONS**pl.horizon) ** self.scenario.agents
            check(
                worst <= pl.joint_max_candidates,
                f"planner.coordination 'joint' with {self.scenario.agents} agents and horizon "
                f"{pl.horizon} means up to {worst} joint plans (> planner.joint_max_candidates = "
                f"{pl.joint_max_candidates}); use fewer agents, a shorter horizon or sequential",
            )

    # -- derived ---------------------------------------------------------------------------
    def agent_starts(self) -> list[tuple[float, float]]:
        """Start positions of the agents: the listed ones, then a ring around their mean."""
        sc = self.scenario
        starts = [(float(s[0]), float(s[1])) for s in sc.starts[: sc.agents]]
        if len(starts) < sc.agents:
            cx = sum(s[0] for s in sc.starts) / len(sc.starts)
            cy = sum(s[1] for s in sc.starts) / len(sc.starts)
            extra = sc.agents - len(starts)
            rad = 150.0
            for j in range(extra):
                th = 2 * math.pi * j / extra
                starts.append((cx + rad * math.cos(th), cy + rad * math.sin(th)))
        return starts

    def replace(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some values changed: ``s.replace(filter={"particles": 200})``."""
        kw = {}
        for name, values in sections.items():
            if name not in SECTIONS:
                raise ConfigError(f"unknown section [{name}]; valid: {', '.join(SECTIONS)}")
            kw[name] = _build(SECTIONS[name], values, name, base=getattr(self, name))
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    def digest(self) -> str:
        """Stable short hash of every input that changes a result (keys results to it).

        Every value, with ``comms.netem`` replaced by the link model it names (a preset's or a
        file's *contents*: an edited netem file must not match the runs made before), and the
        package version. Source edits within a version are caught by the callers that resume
        (:func:`lmswarm.experiments.cluster.code_digest`).
        """
        from netem import load_netem

        d = self.to_dict()
        d["comms"]["netem"] = load_netem(self.comms.netem).to_dict()
        blob = json.dumps({"scenario": d, "version": __version__}, sort_keys=True, default=list)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    # -- file form -------------------------------------------------------------------------
    def to_toml(self, netem: str | None = None, key: bool = True) -> str:
        """TOML text (the scenario file format) that :meth:`from_toml` reads back to an equal
        scenario; ``netem`` replaces ``comms.netem`` (a file path is read relative to the
        written file), ``key`` False leaves ``comms.key`` out (a secret)."""
        lines: list[str] = []
        d = self.to_dict()
        d["comms"]["netem"] = netem or self.comms.netem
        if not key:
            del d["comms"]["key"]
        for name, values in d.items():
            lines += ["", f"[{name}]"] if lines else [f"[{name}]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "scenario") -> Scenario:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: expected tables of keys")
        kw = {}
        for name, values in data.items():
            if name not in SECTIONS:
                raise ConfigError(
                    f"{source}: unknown section [{name}]; valid sections: {', '.join(SECTIONS)}"
                )
            if not isinstance(values, dict):
                raise ConfigError(f"{source}: [{name}] must be a table")
            kw[name] = _build(SECTIONS[name], values, name, source=source)
        try:
            return cls(**kw)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """The scenario in the TOML file ``path``; a netem file it names (``comms.netem``, not a
        preset) is relative to the scenario file, not to the working directory."""
        sc = cls.from_dict(read_toml(path, "scenario"), source=str(path))
        netem = sc.comms.netem
        if netem not in NETEM_PRESETS and not Path(netem).is_absolute():
            comms = dataclasses.replace(sc.comms, netem=str(Path(path).parent / netem))
            sc = dataclasses.replace(sc, comms=comms)
        return sc


def _toml_value(v: Any) -> str:
    """A TOML value: bool, int, float (shortest round-trip repr, ``inf``/``nan`` as TOML
    spells them), string, or an array of them (``starts``: of arrays)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(t) for t in v) + "]"
    return json.dumps(v)  # a basic TOML string


def _coerce(value: Any, default: Any, key: str) -> Any:
    """Coerce a TOML value to the type of the field's default, or raise naming the key."""
    if isinstance(default, bool):
        return validation.boolean(value, key)
    if isinstance(default, int):
        return validation.integer(value, key)
    if isinstance(default, float):
        return validation.number(value, key)
    if isinstance(default, str):
        return validation.string(value, key)
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be an array")
        pairs = bool(default) and isinstance(default[0], tuple)  # e.g. starts = [[x, y], ...]
        out = []
        for v in value:
            nested = isinstance(v, (list, tuple))
            if nested != pairs:
                raise ConfigError(f"{key} must hold {'[x, y] pairs' if pairs else 'numbers'}")
            items = v if nested else [v]
            if not all(validation.is_number(t) for t in items):
                raise ConfigError(f"{key} must hold finite numbers")
            out.append(tuple(float(t) for t in v) if nested else float(v))
        return tuple(out)
    return value


def _build(
    klass: type, values: dict[str, Any], section: str, base: Any = None, source: str = ""
) -> Any:
    names = {f.name: f for f in fields(klass)}
    current = base if base is not None else klass()
    kw = {}
    for key, value in values.items():
        if key not in names:
            pre = f"{source}: " if source else ""
            raise ConfigError(f"{pre}unknown key {section}.{key}; valid keys: {', '.join(names)}")
        kw[key] = _coerce(value, getattr(current, key), f"{section}.{key}")
    try:
        return dataclasses.replace(current, **kw)
    except ConfigError as e:
        pre = f"{source}: " if source else ""
        raise ConfigError(f"{pre}{e}") from None


def load_scenario(path: str | Path | None) -> Scenario:
    """The paper scenario, or the one in ``path``."""
    return Scenario() if path is None else Scenario.from_toml(path)
