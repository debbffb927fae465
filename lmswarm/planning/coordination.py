"""Who plans when, given whose plans: the rounds of one tick (pure, no IO).

Coordination modes (``planner.coordination``, registry :data:`MODES`):

* ``sequential`` - the paper's chain (eq. 14): the agent in position q of ``order`` plans in
  round q, given the plans of the q agents before it;
* ``colored`` - agents are ordered only against agents they can interact with. The
  interaction graph joins i and j when their planned footprints can overlap within the
  horizon (:func:`interaction_graph`); a greedy colouring of it in ``order`` gives the rounds
  (:func:`greedy_coloring`), and an agent plans in its colour's round given the plans of its
  neighbours of earlier colours. Every pair interacting gives the chain, none gives
  ``independent``;
* ``jacobi`` - every agent plans in round 0, given every interacting agent's plan predicted
  from its latest packet of an earlier tick;
* ``independent`` - round 0, given nothing;
* ``joint`` - round 0: every agent solves the whole swarm's plan (eq. 9) from known states.

``planner.neighbours`` = m > 0 bounds the interaction graph of ``colored`` and ``jacobi`` to
each agent's m nearest agents, either way (:func:`interaction_graph`), so an agent's rounds
and the plans it conditions on are bounded by its neighbourhood, not the swarm.

A :class:`Schedule` answers, for one agent and tick, which peers' current-tick packets it
waits for before planning (:meth:`Schedule.waits_for`), which peers' plans it conditions on
(:meth:`Schedule.conditions_on`, received this tick or predicted), and its round (the
deadline of round r is ``t_k + (r + 1) * timing.deadline_s``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lmswarm.config import COORDINATION, DynamicsConfig, Scenario
from lmswarm.model.dynamics import rollout
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning.information import rb_information

MODES = COORDINATION  # lmswarm.registry.COORDINATION; validated in lmswarm.config
# modes whose rounds depend on where the agents are
GEOMETRIC = ("jacobi", "colored")


def interaction_radius(range_max: float, v: float, dt: float, T: int) -> float:
    """Distance below which two agents' plans can interact within the horizon.

    Over T steps an agent flies at most T v dt from where it is, and its seeker reads an
    emitter within ``range_max`` of a pose (eq. 5), so the regions two plans can sense overlap
    only if the agents are within 2 (range_max + T v dt) of each other now. Outside it each
    plan's measurements are about a different part of the belief. That decoupling is an
    approximation: one emitter cannot be seen by both, so two distant plans still share
    information through their non-detections; it is exact when at most one of the two
    regions holds belief mass.
    """
    return 2.0 * (float(range_max) + int(T) * float(v) * float(dt))


def scenario_radius(sc: Scenario) -> float:
    """The :func:`interaction_radius` of a scenario's seeker, dynamics and horizon."""
    dyn = sc.dynamics
    return interaction_radius(sc.seeker.range_max, dyn.v, dyn.dt, sc.planner.horizon)


def interaction_graph(P: np.ndarray, radius: float, neighbours: int = 0) -> np.ndarray:
    """Adjacency of the interaction graph, ``(n, n)`` bool, symmetric, no self-loops.

    P : (n, 2) positions of the agents (in ``order``); i ~ j iff |p_i - p_j| <= radius and,
    with ``neighbours`` = m > 0 (``planner.neighbours``), j is among i's m nearest agents or i
    among j's (:func:`nearest`): a neighbourhood bounded by m whatever n, the information each
    agent decides from, as in Resource-Aware distributed Greedy. m = 0 keeps every pair the
    distance test joins. A row of NaN (a position unknown) is joined to nobody here.
    """
    P = np.asarray(P, dtype=float).reshape(-1, 2)
    d2 = ((P[:, None, :] - P[None, :, :]) ** 2).sum(-1)
    adj = d2 <= float(radius) ** 2
    np.fill_diagonal(adj, False)
    if neighbours > 0:
        knn = nearest(d2, int(neighbours))
        adj &= knn | knn.T
    return adj


def nearest(d2: np.ndarray, m: int) -> np.ndarray:
    """``(n, n)`` bool: row i marks i's m nearest other agents, by squared distance ``d2``
    (n, n), ties broken by the lower index; NaN distances (unknown positions) rank last."""
    d2 = np.array(d2, dtype=float)
    n = d2.shape[0]
    d2[np.isnan(d2)] = np.finfo(float).max
    np.fill_diagonal(d2, np.inf)  # never its own neighbour (it ranks after every other)
    rank = np.argsort(d2, axis=1, kind="stable")[:, : min(m, n - 1)]  # stable: index breaks ties
    knn = np.zeros((n, n), dtype=bool)
    np.put_along_axis(knn, rank, True, axis=1)
    return knn


def greedy_coloring(adj: np.ndarray) -> np.ndarray:
    """Greedy colouring in index order: each vertex takes the smallest colour unused by its
    already-coloured neighbours. Returns ``(n,)`` int colours 0..c-1.

    A complete graph gets colours 0..n-1 (the chain), an empty one colour 0 for all; at most
    max degree + 1 colours.
    """
    adj = np.asarray(adj, dtype=bool)
    n = adj.shape[0]
    color = np.full(n, -1, dtype=np.int64)
    for q in range(n):  # over agents, not particles: n <= 64
        used = color[:q][adj[q, :q]]
        free = np.ones(q + 1, dtype=bool)
        free[used] = False
        color[q] = int(np.argmax(free))
    return color


@dataclass(frozen=True, slots=True)
class Schedule:
    """One tick's coordination: ``order`` of ids, ``rounds[q]`` of agent ``order[q]``,
    ``adj`` the interaction graph over positions of ``order`` (``None``: every pair)."""

    mode: str
    order: tuple[int, ...]
    rounds: tuple[int, ...]
    adj: np.ndarray | None = None

    @property
    def n_rounds(self) -> int:
        return max(self.rounds) + 1 if self.rounds else 0

    def round_of(self, i: int) -> int:
        return self.rounds[self.order.index(i)]

    def _neighbours(self, q: int) -> list[int]:
        if self.adj is None:
            return [j for p, j in enumerate(self.order) if p != q]
        return [self.order[p] for p in np.flatnonzero(self.adj[q])]

    def waits_for(self, i: int) -> set[int]:
        """Peers whose plan of this tick agent ``i`` waits for before planning."""
        if self.mode not in ("sequential", "colored"):
            return set()
        q = self.order.index(i)
        r = self.rounds[q]
        return {j for j in self._neighbours(q) if self.round_of(j) < r}

    def conditions_on(self, i: int) -> list[int]:
        """Peers whose plans agent ``i`` plans given, in ``order``: this tick's where waited
        for (predicted if missing), otherwise predicted from the latest packet."""
        if self.mode == "jacobi":
            q = self.order.index(i)
            return self._neighbours(q)
        waits = self.waits_for(i)
        return [j for j in self.order if j in waits]


def schedule(
    mode: str,
    order: Sequence[int],
    positions: Mapping[int, np.ndarray] | None = None,
    radius: float = np.inf,
    neighbours: int = 0,
) -> Schedule:
    """The rounds of one tick. ``positions`` (id -> (2,) known position) are needed by the
    :data:`GEOMETRIC` modes, with the :func:`interaction_radius` and the neighbourhood bound
    ``neighbours`` (:func:`interaction_graph`); an agent missing from them interacts with
    every agent (it may be anywhere, so among anyone's nearest)."""
    if mode not in MODES:
        raise ValueError(f"coordination must be one of {list(MODES)}, not {mode!r}")
    order = tuple(int(i) for i in order)
    n = len(order)
    if mode == "sequential":
        return Schedule(mode, order, tuple(range(n)))
    if mode not in GEOMETRIC:
        return Schedule(mode, order, (0,) * n)
    if positions is None:
        raise ValueError(f"coordination {mode!r} needs the agents' positions")
    P = np.array(
        [
            np.asarray(positions[i], dtype=float)[:2] if i in positions else (np.nan,) * 2
            for i in order
        ]
    ).reshape(n, 2)
    adj = interaction_graph(P, radius, neighbours)
    unknown = np.isnan(P).any(axis=1)  # an agent never heard of may be anywhere
    adj |= unknown[:, None] | unknown[None, :]
    np.fill_diagonal(adj, False)
    rounds = greedy_coloring(adj) if mode == "colored" else np.zeros(n, dtype=np.int64)
    return Schedule(mode, order, tuple(int(r) for r in rounds), adj)


def tick_schedule(
    sc: Scenario, order: Sequence[int], positions: Mapping[int, np.ndarray] | None = None
) -> Schedule:
    """The rounds of one tick of scenario ``sc`` (its ``planner.coordination``,
    :func:`scenario_radius` and ``planner.neighbours``), from the agents' known ``positions``
    (id -> (2,)); what the agent core schedules after ``start_tick`` and what a run's analysis
    recomputes from its states."""
    mode = sc.planner.coordination
    if mode not in GEOMETRIC:
        return schedule(mode, order)
    return schedule(mode, order, positions, scenario_radius(sc), sc.planner.neighbours)


def scenario_graph(sc: Scenario, P: np.ndarray) -> np.ndarray:
    """The interaction graph ``(n, n)`` of scenario ``sc`` (:func:`scenario_radius`,
    ``planner.neighbours``) over positions P : (n, 2)."""
    return interaction_graph(P, scenario_radius(sc), sc.planner.neighbours)


def swarm_information(
    model: SeekerModel,
    X: np.ndarray,
    W: np.ndarray,
    states: np.ndarray,
    plans: np.ndarray,
    dyn: DynamicsConfig,
    rng: np.random.Generator,
    S: int = 64,
) -> float:
    """I(R; Z^1..Z^n) of every agent's plan together, in nats (eq. 9's objective).

    X : (N, 3), W : (N,) the belief it is scored on; states : (n, 4) the agents' states the
    plans fly from; plans : (n, T) int actions, -1 padded. The Rao-Blackwellized estimator
    (``S`` samples) over the n T planned poses as one candidate: the yardstick that compares
    coordination modes whatever each agent optimized.
    """
    poses = [
        rollout(s, np.array([p[p >= 0]]), dyn)[0, :, :3]
        for s, p in zip(states, plans, strict=True)
        if (p >= 0).any()
    ]
    if not poses:
        return 0.0
    P = np.concatenate(poses)[None]  # (1, M, 3)
    keys = np.arange(P.shape[1])[None]
    return float(rb_information(model, X, W, np.empty((0, 3)), keys, P, S, rng)[0])
