"""The table of study factors: one :class:`Factor` per knob a study may vary.

Adding a factor is one entry in :data:`_TABLE`: its name, value type, meaning and the function
that sets it on a (scenario, netem config) pair. Parsing, validation, the reference arms and the
report's legend all read this table. Factors are applied in table order, whatever order a study
lists them in, so that a factor can build on another (``burst`` turns the ``loss`` into a
Gilbert-Elliott chain of the same mean).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from lmswarm.config import COORDINATION, METHODS, ConfigError, Scenario
from netem import GEModel, LinkConfig, NetemConfig
from netem.config import RangeModel

Apply = Callable[[Scenario, NetemConfig, Any], tuple[Scenario, NetemConfig]]


@dataclass(frozen=True)
class Factor:
    """One study factor: ``apply(scenario, netem, value) -> (scenario, netem)``.

    ``kind`` is ``int``, ``float`` or ``str`` (with ``choices``); ``structural`` factors change
    the mission rather than the links, so the reference arms are crossed with them.
    """

    name: str
    kind: type
    doc: str
    apply: Apply
    structural: bool = False
    choices: Sequence[str] = ()  # a registry's live view (lmswarm.config.METHODS)
    allow_inf: bool = False

    def check(self, value: Any) -> Any:
        """``value`` converted to this factor's type; a wrong one raises :class:`ConfigError`."""
        if self.kind is str:
            if not isinstance(value, str):
                raise ConfigError(f"factor {self.name} must be a string, not {value!r}")
            if self.choices and value not in self.choices:
                raise ConfigError(
                    f"factor {self.name}: {value!r} is not one of {list(self.choices)}"
                )
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"factor {self.name} must be a number, not {value!r}")
        if self.kind is int:
            if not isinstance(value, int):
                raise ConfigError(f"factor {self.name} must be an integer, not {value!r}")
            return value
        if not (self.allow_inf or math.isfinite(value)):
            raise ConfigError(f"factor {self.name} must be a finite number, not {value!r}")
        return float(value)


# -- helpers that build the apply functions ----------------------------------------------------
def _scenario(section: str, key: str) -> Apply:
    """A factor that sets ``scenario.<section>.<key>``."""

    def apply(sc: Scenario, net: NetemConfig, v: Any) -> tuple[Scenario, NetemConfig]:
        return sc.replace(**{section: {key: v}}), net

    return apply


def _links(fn: Callable[[LinkConfig, Any], LinkConfig]) -> Apply:
    """A factor that maps ``fn(link, value)`` over the default link and every override."""

    def apply(sc: Scenario, net: NetemConfig, v: Any) -> tuple[Scenario, NetemConfig]:
        return sc, dataclasses.replace(
            net, link=fn(net.link, v), links=tuple((k, fn(c, v)) for k, c in net.links)
        )

    return apply


def _netem(fn: Callable[[NetemConfig, Any], NetemConfig]) -> Apply:
    def apply(sc: Scenario, net: NetemConfig, v: Any) -> tuple[Scenario, NetemConfig]:
        return sc, fn(net, v)

    return apply


def _ge(link: LinkConfig, **kw: float) -> LinkConfig:
    ge = link.gemodel if link.gemodel is not None else GEModel(p=0.0)
    return dataclasses.replace(link, loss=0.0, gemodel=dataclasses.replace(ge, **kw))


def _burst(link: LinkConfig, b: float) -> LinkConfig:
    """Simple Gilbert chain with mean burst length b = 1/r and stationary loss p/(p+r) equal to
    the link's Bernoulli loss L: p = L r / (1 - L). ``b = 0`` keeps the Bernoulli loss."""
    if b == 0:
        return link
    L = link.loss
    if b < 1:
        raise ConfigError(
            f"factor burst must be 0 (Bernoulli) or a mean burst length >= 1, not {b}"
        )
    r = 1.0 / b
    p = L * r / (1.0 - L) if L < 1 else 1.0
    if p > 1:
        raise ConfigError(
            f"factor burst = {b}: at loss {L} a burst must last at least {L / (1 - L):.3g} packets"
        )
    return dataclasses.replace(link, loss=0.0, gemodel=GEModel(p=p, r=r))


def _range(net: NetemConfig, v: float) -> NetemConfig:
    rm = None if math.isinf(v) else RangeModel(loss_range=0.7 * v, max_range=v)
    return dataclasses.replace(net, range_model=rm)


# -- the table ---------------------------------------------------------------------------------
_TABLE = (
    Factor(
        "loss",
        float,
        "Bernoulli loss probability on every link (drops a Gilbert-Elliott model)",
        _links(lambda c, v: dataclasses.replace(c, loss=v, gemodel=None)),
    ),
    Factor(
        "burst",
        float,
        "mean loss-burst length in packets: every link's loss becomes a Gilbert chain of the "
        "same mean loss (p = loss r / (1 - loss), r = 1 / burst); 0 keeps Bernoulli loss",
        _links(_burst),
    ),
    Factor(
        "ge_p",
        float,
        "Gilbert-Elliott good -> bad probability on every link (drops Bernoulli loss)",
        _links(lambda c, v: _ge(c, p=v)),
    ),
    Factor(
        "ge_r",
        float,
        "Gilbert-Elliott bad -> good probability on every link (drops Bernoulli loss)",
        _links(lambda c, v: _ge(c, r=v)),
    ),
    Factor(
        "delay",
        float,
        "mean delay on every link, s",
        _links(lambda c, v: dataclasses.replace(c, delay=v)),
    ),
    Factor(
        "jitter",
        float,
        "delay jitter on every link, s",
        _links(lambda c, v: dataclasses.replace(c, jitter=v)),
    ),
    Factor(
        "deadline",
        float,
        "planning deadline step timing.deadline_s, s",
        _scenario("timing", "deadline_s"),
    ),
    Factor(
        "rate_bps",
        float,
        "per-sender radio rate cap, bit/s (0: no cap)",
        _netem(lambda n, v: dataclasses.replace(n, rate_bps=v)),
    ),
    Factor(
        "range",
        float,
        "range model: max_range = value, loss_range = 0.7 value (inf: no range model)",
        _netem(_range),
        allow_inf=True,
    ),
    Factor("bits", int, "quantizer bits K", _scenario("quantizer", "bits")),
    Factor(
        "window", int, "earlier own measurements repeated per packet", _scenario("comms", "window")
    ),
    Factor("agents", int, "swarm size", _scenario("scenario", "agents"), structural=True),
    Factor(
        "coordination",
        str,
        "planner coordination",
        _scenario("planner", "coordination"),
        choices=COORDINATION,
    ),
    Factor(
        "neighbours",
        int,
        "jacobi/colored neighbourhood bound planner.neighbours: each agent's m nearest (0: all)",
        _scenario("planner", "neighbours"),
    ),
    Factor(
        "tail",
        int,
        "planner.tail: poses of straight flight scored after each plan (0: the paper's)",
        _scenario("planner", "tail"),
    ),
    Factor(
        "method",
        str,
        "planning method",
        _scenario("planner", "method"),
        structural=True,
        choices=METHODS,
    ),
    Factor("particles", int, "filter particles", _scenario("filter", "particles"), structural=True),
)

#: every factor a study may vary, by name, in the order they are applied
FACTORS: dict[str, Factor] = {f.name: f for f in _TABLE}
#: factors that change the mission rather than the links: the reference arms are crossed
#: with these when a study varies them
STRUCTURAL = tuple(f.name for f in _TABLE if f.structural)


def factor(name: str) -> Factor:
    """The factor called ``name``; an unknown name raises :class:`ConfigError` listing them."""
    try:
        return FACTORS[name]
    except KeyError:
        raise ConfigError(f"unknown factor {name!r}; valid factors: {', '.join(FACTORS)}") from None


def apply_factor(
    scenario: Scenario, netem_cfg: NetemConfig, name: str, value: Any
) -> tuple[Scenario, NetemConfig]:
    """The (scenario, netem config) with factor ``name`` set to ``value`` (see :data:`FACTORS`
    for what each one means). Bad names or values raise :class:`ConfigError`."""
    f = factor(name)
    return f.apply(scenario, netem_cfg, f.check(value))


def apply_factors(
    scenario: Scenario, netem_cfg: NetemConfig, values: dict[str, Any]
) -> tuple[Scenario, NetemConfig]:
    """Every factor of ``values`` applied in table order; errors name the factor and value."""
    sc, net = scenario, netem_cfg
    for name in sorted(values, key=lambda k: list(FACTORS).index(factor(k).name)):
        try:
            sc, net = apply_factor(sc, net, name, values[name])
        except ConfigError as e:
            raise ConfigError(f"{name} = {values[name]!r}: {e}") from None
    return sc, net
