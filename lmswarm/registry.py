"""Named choices: one small :class:`Registry` type, and the registry of every choice a scenario
names.

A scenario selects its parts by name (``planner.method = "proposed"``, ``filter.resampler =
"systematic"``, ...). Each kind of choice is one :class:`Registry` below: it maps a name to an
entry (the object or factory the name selects), its :meth:`~Registry.get` raises
:class:`UnknownName` (a ``KeyError`` and a ``ValueError``) listing the valid names, and it knows
its names *without importing any implementation*: a built-in entry is a lazy :class:`Ref`
``"module:attr"``, imported on first :meth:`~Registry.get`. So :mod:`lmswarm.config` validates
a name with no import of planning or estimation code, and this module imports nothing of
lmswarm (it is the bottom layer, beside :mod:`netem`, which it wraps but does not change).

Planning methods also come from installed packages: every entry point of the group
``lmswarm.methods`` (``importlib.metadata``) is a method, named by the entry point, whose
object is a :class:`lmswarm.planning.methods.Method`. Entry points are read from the
installed packages' metadata by each process itself, so a pool worker started with ``spawn``
or ``forkserver`` knows them too; a method added with :meth:`Registry.register` lives only in
the process that added it (and in the workers it forks).

Some choices select code paths rather than objects (a coordination mode is a branch of
:func:`lmswarm.planning.coordination.schedule`); their entries are one-line descriptions, and
the module that implements them is named in the comment above each registry.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar, overload

from netem.config import PRESETS as _NETEM_PRESETS
from netem.validation import ConfigError

if TYPE_CHECKING:
    from importlib.metadata import EntryPoint

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Ref:
    """A lazy reference ``"package.module:attr"`` to a registry entry, imported when used."""

    target: str

    def load(self) -> Any:
        module, _, attr = self.target.partition(":")
        obj: Any = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
        return obj


class UnknownName(KeyError, ValueError):
    """A name no registry entry has; the message lists the valid ones."""

    def __str__(self) -> str:
        return str(self.args[0])


class Registry(Generic[T]):
    """Names of one kind of choice (``kind``, e.g. "planning method"), each to its entry.

    ``entries``: the built-in names, in order, each to its entry or to a :class:`Ref` to it;
    ``group``: an entry-point group whose entry points add names after the built-in ones (in
    name order; a built-in name wins over an entry point's); :meth:`register` adds more, after
    those. A name is known from the start; its entry is imported on first :meth:`get` and kept.
    ``resolvers``: name prefixes, each to a :class:`Ref` to ``resolve(name) -> bool`` that
    registers a name of that form when it is first asked about (``policy:pkg.module:fn``).
    """

    def __init__(
        self,
        kind: str,
        entries: Mapping[str, T | Ref] | None = None,
        group: str | None = None,
        resolvers: Mapping[str, Ref] | None = None,
    ) -> None:
        self.kind = kind
        self.group = group
        self._resolvers: dict[str, Ref] = dict(resolvers or {})
        self._resolving: set[str] = set()
        self._builtin: dict[str, T | Ref] = dict(entries or {})
        self._plugins: dict[str, EntryPoint] | None = None  # read on first need
        self._added: dict[str, T] = {}
        self._loaded: dict[str, T] = {}
        #: the names as a live, read-only sequence (argparse ``choices``, ``config.METHODS``)
        self.choices: Sequence[str] = _Names(self)

    # -- names -------------------------------------------------------------------------------
    def _entry_points(self) -> dict[str, EntryPoint]:
        if self._plugins is None:
            found: dict[str, EntryPoint] = {}
            if self.group is not None:
                from importlib.metadata import entry_points

                for ep in sorted(entry_points(group=self.group), key=lambda e: e.name):
                    if ep.name not in self._builtin:
                        found.setdefault(ep.name, ep)
            self._plugins = found
        return self._plugins

    def names(self) -> tuple[str, ...]:
        """Every name, in order: built-in, entry points, registered."""
        return (*self._builtin, *self._entry_points(), *self._added)

    def __contains__(self, name: object) -> bool:
        if name in self._builtin or name in self._added:
            return True  # no entry-point scan for the common case
        if self._resolve(name):
            return True
        return self.group is not None and name in self._entry_points()

    def _resolve(self, name: object) -> bool:
        """Register ``name`` through the resolver of its prefix, if it has one (True then)."""
        if not isinstance(name, str) or name in self._resolving:
            return False  # (a resolver asking whether its name is known yet: not yet)
        for prefix, ref in self._resolvers.items():
            if name.startswith(prefix):
                self._resolving.add(name)
                try:
                    return bool(ref.load()(name)) and name in self._added
                finally:
                    self._resolving.discard(name)
        return False

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.names())

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {list(self.names())})"

    # -- entries -----------------------------------------------------------------------------
    def get(self, name: str) -> T:
        """The entry ``name`` (imported on first use), or :class:`UnknownName` listing the valid
        names."""
        if name in self._loaded:
            return self._loaded[name]
        if name in self._added or self._resolve(name):
            return self._added[name]
        if name in self._builtin:
            entry = self._builtin[name]
            obj = entry.load() if isinstance(entry, Ref) else entry
        elif name in self:
            ep = self._entry_points()[name]
            try:
                obj = ep.load()
            except Exception as e:  # an installed package's mistake: one line, the cause chained
                raise ConfigError(
                    f"{self.kind} {name!r} (entry point {ep.value!r} of {self.group}) does not "
                    f"load: {type(e).__name__}: {e}"
                ) from e
        else:
            raise UnknownName(f"unknown {self.kind} {name!r}; valid: {', '.join(self.names())}")
        self._loaded[name] = obj
        return obj

    def __getitem__(self, name: str) -> T:
        return self.get(name)

    def items(self) -> list[tuple[str, T]]:
        """Every (name, entry), in order (imports every entry)."""
        return [(n, self.get(n)) for n in self.names()]

    def values(self) -> list[T]:
        return [self.get(n) for n in self.names()]

    def register(self, name: str, entry: T) -> T:
        """Add ``entry`` as ``name`` in this process (the name must be new); returns it."""
        if name in self:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        self._added[name] = entry
        return entry

    def unregister(self, name: str) -> None:
        """Remove a name added by :meth:`register` (built-in and entry-point names stay)."""
        if name in self._added:
            del self._added[name]
            self._loaded.pop(name, None)
        elif name in self:
            raise ValueError(f"{self.kind} {name!r} was not added by register()")
        else:
            raise UnknownName(f"unknown {self.kind} {name!r}; valid: {', '.join(self.names())}")


class _Names(Sequence[str]):
    """A registry's names: a live, read-only tuple-like view."""

    def __init__(self, registry: Registry[Any]) -> None:
        self._registry = registry

    @overload
    def __getitem__(self, i: int) -> str: ...
    @overload
    def __getitem__(self, i: slice) -> tuple[str, ...]: ...
    def __getitem__(self, i: int | slice) -> str | tuple[str, ...]:
        return self._registry.names()[i]

    def __len__(self) -> int:
        return len(self._registry)

    def __contains__(self, name: object) -> bool:
        return name in self._registry

    def __iter__(self) -> Iterator[str]:
        return iter(self._registry.names())

    def __repr__(self) -> str:
        return repr(self._registry.names())


# -- the registries ----------------------------------------------------------------------------
#: ``planner.method``: :class:`lmswarm.planning.methods.Method` objects, in Table 2's order,
#: then those of installed packages (entry-point group ``lmswarm.methods``); a
#: ``policy:pkg.module:fn`` is registered when first asked about
#: (:func:`lmswarm.planning.policy.resolve`)
METHODS: Registry[Any] = Registry(
    "planning method",
    {
        name: Ref(f"lmswarm.planning.methods:{name.upper()}")
        for name in ("random", "coverage", "iekf", "proposed")
    },
    group="lmswarm.methods",
    resolvers={"policy:": Ref("lmswarm.planning.policy:resolve")},
)

#: ``filter.resampler``: ``f(W, rng, M=None) -> (M,)`` ancestor indices
#: (:mod:`lmswarm.estimation.resampling`)
RESAMPLERS: Registry[Any] = Registry(
    "resampler",
    {
        name: Ref(f"lmswarm.estimation.resampling:{name}")
        for name in ("systematic", "stratified", "multinomial", "residual")
    },
)

#: ``filter.reference`` (:mod:`lmswarm.sim.simulator`, :mod:`lmswarm.estimation.reference`)
REFERENCES: Registry[str] = Registry(
    "reference",
    {
        "none": "no reference",
        "grid": "the exact grid posterior on each run's data "
        "(lmswarm.estimation.reference.run_reference)",
    },
)

#: ``planner.coordination`` (:func:`lmswarm.planning.coordination.schedule`)
COORDINATION: Registry[str] = Registry(
    "coordination mode",
    {
        "sequential": "the paper's chain (eq. 14): each agent given the plans before it",
        "independent": "every agent in round 0, given nothing",
        "joint": "every agent solves the swarm's plan (eq. 9) from known states",
        "jacobi": "every agent in round 0, given its peers' predicted plans",
        "colored": "rounds by a greedy colouring of the interaction graph",
    },
)

#: ``planner.search``: planning when no plan carries information
#: (:func:`lmswarm.planning.search.plan_search`)
SEARCHES: Registry[str] = Registry(
    "search mode",
    {
        "detection": "the macro-action most likely to give a first detection",
        "soonest": "the macro-action giving a first detection soonest",
        "none": "no search: ties broken towards the estimate",
    },
)

#: ``planner.estimator`` (:func:`lmswarm.planning.horizon.information_objective`)
ESTIMATORS: Registry[str] = Registry(
    "information estimator",
    {"rb": "Rao-Blackwellized mutual information", "exact": "exact (tiny problems only)"},
)

#: ``comms.predict``: the stand-in for a missing plan
#: (:meth:`lmswarm.core.agent.AgentCore.fixed_poses`)
PREDICTORS: Registry[str] = Registry(
    "plan predictor",
    {
        "shift": "the last packet's plan flown on, padded with straight flight",
        "straight": "straight flight from where the agent should be",
        "none": "the agent left out",
    },
)

#: ``timing.compute``: the planning time model (:func:`lmswarm.sim.simulator.simulate`)
COMPUTE: Registry[str] = Registry(
    "planning time model",
    {
        "constant": "timing.compute_s",
        "measured": "the wall time of each decision",
        "cpu": "the process CPU time of each decision",
    },
)

#: ``seeker.beyond_range`` (:mod:`lmswarm.model.seeker`)
BEYOND_RANGE: Registry[str] = Registry(
    "beyond-range reading",
    {"silent": "no reading beyond range", "noise": "eq. 4 read literally: noise"},
)

#: ``comms.netem`` presets: :class:`netem.NetemConfig` objects. :mod:`netem` imports nothing
#: of ours, so it keeps its own ``netem.PRESETS``; this registry wraps those names.
NETEM_PRESETS: Registry[Any] = Registry("netem preset", _NETEM_PRESETS)
