"""The planning methods and the beliefs they fly on: one registry entry per method.

A :class:`Method` says everything the rest of the code asks about a method: its name (the
``planner.method`` value), its row label and the paper's reference row in Table 2, the belief
(:class:`Belief`, built by a :class:`Filter`) its agents keep, how it plans (a callable on the
agent core's :class:`Context`), and whether it searches for a first detection when none of
its plans carries information (``planner.search``). The names live in
:data:`lmswarm.registry.METHODS` (:data:`REGISTRY` here), which ``config.METHODS``, the Table 2
command, the run recorder and the agent core read; a new method is

* built in: a :class:`Method` constant here and its name in :data:`lmswarm.registry.METHODS`;
* from an installed package: an entry point of the group ``lmswarm.methods`` naming the
  package's :class:`Method` (every process, pool workers started with spawn included, finds it
  in the package metadata: docs/registry.md);
* in-process only: one :func:`register` call (seen by this process and the workers it forks,
  not by spawned workers nor swarm processes).

The planners import what they use when they run.

Built in, in Table 2's order (section 5.2):

* ``random`` - a random admissible action each step;
* ``coverage`` - the offline coverage routes planned before the flight
(:mod:`lmswarm.planning.coverage`);
* ``iekf`` - the receding-horizon planner on the Gaussian-noise IEKF's predicted information
  (:mod:`lmswarm.estimation.iekf`, section 5.2.3);
* ``proposed`` - the receding-horizon planner on the particle filter's mutual information
  (eqs. 9-15), with the detection search (:mod:`lmswarm.planning.search`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, Protocol, runtime_checkable

import numpy as np

from lmswarm import _jit, registry

if TYPE_CHECKING:
    from lmswarm.config import Scenario
    from lmswarm.model.seeker import SeekerModel
    from lmswarm.planning.coordination import Schedule
    from lmswarm.planning.horizon import Objective


@runtime_checkable
class Belief(Protocol):
    """An agent's belief over the emitter r = [x_T, y_T, alpha]: what the core, the planners
    and the drivers ask of a filter (:class:`lmswarm.estimation.filter.ParticleFilter`,
    :class:`lmswarm.estimation.iekf.IEKF`)."""

    def update(self, poses: np.ndarray, outcomes: np.ndarray) -> None:
        """Fuse a batch of quantized measurements ``outcomes : (B,)`` taken at ``poses : (B, 3)``
        (eq. 19)."""

    def mean(self) -> np.ndarray:
        """Position estimate ``(2,)``."""

    def cov(self) -> np.ndarray:
        """Position covariance ``(2, 2)``."""

    def entropy(self) -> float:
        """Entropy of the position, nats (Table 2)."""

    def sample(self, M: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """``M`` equally weighted draws of r, ``(M, 3)``."""

    def particles(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The cloud ``X : (N, 3)`` and its normalized weights ``W : (N,)``, or None (no cloud)."""

    def counters(self) -> Mapping[str, int | float]:
        """The filter's own counters (e.g. :data:`lmswarm.estimation.metrics.HEALTH`,
        ``resamples``)."""


@dataclass(frozen=True)
class Filter:
    """A family of beliefs: ``build(scenario, model, rng)`` makes an agent's prior belief;
    ``size(scenario)`` is the number of particle rows a run records for it (1 for a belief
    with no cloud, kept as NaN)."""

    name: str
    build: Callable[[Scenario, SeekerModel, np.random.Generator], Belief]
    size: Callable[[Scenario], int]


class Context(Protocol):
    """What a method's planner may read of the agent core (:class:`lmswarm.core.agent.AgentCore`)
    while it plans tick ``k`` from state ``s``."""

    id: int
    k: int
    s: np.ndarray  # (4,) this agent's state s_k
    sc: Scenario
    model: SeekerModel
    belief: Belief
    rng_plan: np.random.Generator  # the agent's planning stream
    seed: int
    run: int
    order: list[int]
    schedule: Schedule
    method: Method

    def planning_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """The belief subsampled to ``planner.plan_particles``: ``X (M, 3)``, ``W (M,)``."""

    def fixed_poses(self, steps: int | None = None, count: bool = True) -> np.ndarray:
        """Poses ``(F, 3)`` of the plans this agent plans given (eq. 14)."""

    def state_of(self, j: int) -> np.ndarray:
        """Agent j's state at this tick, ``(4,)``."""

    def initial_states(self) -> np.ndarray:
        """Every agent's initial state ``(n, 4)`` (this agent's own where not given)."""


class Plan(NamedTuple):
    """A planner's answer: the T actions to fly (the first is flown), the value the planner
    gave them (nats; NaN where it scores none), and whether the detection search chose them."""

    actions: tuple[int, ...]
    value: float = float("nan")
    searched: bool = False


@dataclass(frozen=True)
class Method:
    """One planning method (see the module docstring)."""

    name: str
    label: str  # its row in Table 2
    plan: Callable[[Context], Plan]
    belief: Filter
    paper: tuple[float, float, float, float] | None = None  # Table 2: entropy, RMSE (mean, sd)
    search: bool = False  # plans carrying no information hand over to the detection search
    coordinated: bool = False  # plans are conditioned on the peers' (planner.coordination)


#: every method by name: built in, from entry points, registered (:mod:`lmswarm.registry`)
REGISTRY: registry.Registry[Method] = registry.METHODS

#: ``config.METHODS``: the choices of ``--method`` and of the study's ``method`` factor
METHODS: Sequence[str] = REGISTRY.choices


def register(method: Method) -> Method:
    """Add ``method`` to :data:`REGISTRY` in this process (its name must be new); returns it."""
    return REGISTRY.register(method.name, method)


def unregister(name: str) -> None:
    """Remove a method added by :func:`register` (e.g. a test's toy method)."""
    REGISTRY.unregister(name)


def get(name: str) -> Method:
    """The method ``name`` (imported on first use); :class:`lmswarm.registry.UnknownName`
    listing the valid names for another. An entry point that does not load, or names anything
    but a :class:`Method` of its own name, is a :class:`lmswarm.config.ConfigError`."""
    m = REGISTRY.get(name)
    if not isinstance(m, Method) or m.name != name:
        from lmswarm.config import ConfigError

        raise ConfigError(
            f"planning method {name!r} must be a lmswarm.planning.methods.Method named "
            f"{name!r}, not {m!r}"
        )
    return m


def names() -> tuple[str, ...]:
    """The methods' names, in order (Table 2's, then entry points, then registered), now."""
    return REGISTRY.names()


# -- beliefs ---------------------------------------------------------------------------------
def _particle_filter(sc: Scenario, model: SeekerModel, rng: np.random.Generator) -> Belief:
    from lmswarm.estimation.filter import ParticleFilter

    return ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, rng)


def _iekf(sc: Scenario, model: SeekerModel, rng: np.random.Generator) -> Belief:
    from lmswarm.estimation.iekf import IEKF

    return IEKF(model, None, sc.prior, sc.dynamics.area, rng)


PARTICLES = Filter("particles", _particle_filter, lambda sc: sc.filter.particles)
GAUSSIAN = Filter("iekf", _iekf, lambda sc: 1)  # no cloud: one NaN row


# -- planners --------------------------------------------------------------------------------
def plan_random(c: Context) -> Plan:
    """A random admissible action (one step: a new one is drawn every tick)."""
    from lmswarm.planning.horizon import random_action

    return Plan((random_action(c.s, c.sc.dynamics, c.rng_plan),))


def plan_coverage(c: Context) -> Plan:
    """The offline coverage baseline: fly the route planned before the flight."""
    from lmswarm.planning.coverage import mission_routes

    routes = mission_routes(c.sc, c.seed, c.run, c.initial_states())
    T = c.sc.planner.horizon
    rest = tuple(int(a) for a in routes[c.id, c.k : c.k + T])
    return Plan((rest + (0,) * T)[:T])


def mutual_information(c: Context) -> Objective:
    """Eq. 12's conditional mutual information on the particle belief (planning cloud)."""
    from lmswarm.planning.horizon import information_objective

    X, W = c.planning_cloud()
    return information_objective(c.model, X, W, c.sc.planner, c.rng_plan)


def iekf_gain(c: Context) -> Objective:
    """The IEKF's predicted log-det reduction of its covariance (section 5.2.3)."""
    from lmswarm.estimation import iekf

    def gain(fixed: np.ndarray, keys: np.ndarray, poses: np.ndarray) -> np.ndarray:
        belief = c.belief
        assert isinstance(belief, iekf.IEKF)  # the objective of the method whose belief it is
        return iekf.iekf_information(belief, fixed, poses)

    return gain


def receding_horizon(objective: Callable[[Context], Objective]) -> Callable[[Context], Plan]:
    """The receding-horizon planner (eqs. 9-15) maximizing ``objective(context)``."""

    def plan(c: Context) -> Plan:
        return plan_information(c, objective(c))

    return plan


def plan_information(c: Context, objective: Objective) -> Plan:
    """The policy that runs for every receding-horizon method: with ``joint`` coordination
    the joint optimum over every agent's candidates; else this agent's best response given
    the poses its peers' plans fix (eq. 14), the detection search when no plan carries
    information (``planner.search``), and the tie-break towards the estimate among plans
    within ``planner.tie_tol`` nats of the best."""
    from lmswarm.planning.horizon import best_response, candidate_plans, joint_optimum, with_tail

    p, dyn = c.sc.planner, c.sc.dynamics
    if p.coordination == "joint":
        ids = c.order
        cands = [
            with_tail(*candidate_plans(c.state_of(j), p.horizon, dyn), p.tail, dyn) for j in ids
        ]
        choice = joint_optimum(objective, cands, p.joint_max_candidates)
        mine = ids.index(c.id)
        return Plan(tuple(int(a) for a in cands[mine][0][choice[mine], : p.horizon]))
    A, states = candidate_plans(c.s, p.horizon, dyn)
    # scored on the T poses and the tail's m more (planner.tail), given the peers' as long
    fixed = c.fixed_poses(p.horizon + p.tail)
    best, values = best_response(objective, fixed, *with_tail(A, states, p.tail, dyn))
    if p.search != "none" and c.method.search and values.max() <= p.tie_tol:
        # no plan reaches the belief within T steps: search over a longer horizon
        cs = _plan_search(c, A)
        if cs is not None:
            return Plan(tuple(A[cs].tolist()), float(values[cs]), searched=True)
    if p.tie_tol > 0:
        # among plans within tie_tol nats of the best (all ~0 when the belief is out of
        # the seeker's reach), fly towards the estimate rather than straight on
        best = _tie_break(c, values, best, states, p.tie_tol)
    return Plan(tuple(A[best].tolist()), float(values[best]))


def _tie_break(c: Context, values: np.ndarray, best: int, states: np.ndarray, tol: float) -> int:
    """The plan ending nearest the estimate among those within ``tol`` of ``values[best]``
    (``values : (C,)``, ``states : (C, T, 4)``); the belief's mean is read only when more
    than one ties. Two compiled loops where ``_jit.enabled()``
    (:mod:`~lmswarm.planning.tie_kernel`: the same choice)."""
    if _jit.enabled() and values.dtype == np.float64 and states.dtype == np.float64:
        from lmswarm.planning import tie_kernel

        if tie_kernel.tied_count(values, best, tol) <= 1:
            return best
        mean = np.asarray(c.belief.mean(), dtype=float)
        return tie_kernel.nearest_tied(values, best, tol, states, mean)
    tied = np.flatnonzero(values >= values[best] - tol)
    if tied.size <= 1:
        return best
    d = np.linalg.norm(states[tied, -1, :2] - c.belief.mean(), axis=-1)
    return int(tied[np.argmin(d)])


def _plan_search(c: Context, A: np.ndarray) -> int | None:
    """The safe plan starting the best macro-action for a first detection (search.py)."""
    from lmswarm.planning.search import plan_search

    p = c.sc.planner
    X, W = c.planning_cloud()
    fixed = c.fixed_poses(p.search_steps, count=False)  # counted by the plan already
    args = (c.model, X, W, c.s, A, fixed, p.search_steps, c.sc.dynamics)
    return plan_search(*args, objective=p.search)


# -- the built-in methods, in Table 2's order (the paper's values: 100 runs, end of run) -----
# lmswarm.registry.METHODS names them (name "x" is the constant X here)
RANDOM = Method("random", "random", plan_random, PARTICLES, (14.7725, 0.1237, 557.5756, 56.7275))
COVERAGE = Method(
    "coverage",
    "coverage of field offline",
    plan_coverage,
    PARTICLES,
    (13.4732, 1.0593, 292.5080, 181.2276),
)
IEKF = Method(
    "iekf",
    "Gaussian-noise IEKF",
    receding_horizon(iekf_gain),
    GAUSSIAN,
    (14.7810, 0.1383, 555.8947, 54.0263),
    coordinated=True,
)
PROPOSED = Method(
    "proposed",
    "proposed",
    receding_horizon(mutual_information),
    PARTICLES,
    (12.4540, 0.4812, 145.4161, 73.3486),
    search=True,
    coordinated=True,
)


def paper_table2() -> dict[str, tuple[float, float, float, float]]:
    """The paper's Table 2 rows of the methods that have one, by method name."""
    return {n: m.paper for n in names() if (m := get(n)).paper is not None}


def labels(methods: Sequence[str] | None = None) -> dict[str, str]:
    """Table 2's row label of each method (default: every one), by name."""
    return {m: get(m).label for m in (names() if methods is None else methods)}
