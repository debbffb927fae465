"""Coverage-of-field offline planning: the baseline of the paper's section 5.2.2 (its ref. [1]).

Routes are planned **once, before the flight**, by a genetic algorithm over every agent's whole
action sequence, and then flown open loop; the estimator during the flight is the usual
particle filter, only the planning differs.

Chromosome
    An individual is ``A : (n_agents, K)`` action indices (0 straight, 1 turn -w, 2 turn +w,
    `lmswarm.model.dynamics`), K = the mission's number of steps; agent i's route is the states
    ``s_1..s_K`` that `lmswarm.model.dynamics.step` reaches from its start ``s0[i]``. Each state
    after a move is a measurement pose (the seeker measures after the move, `docs/model.md`,
    "Seeker").

Fitness (to maximize, units^2)
    ``F(A) = C(A) - end_weight * sum_i |p_K^i - g| - penalty * N_out(A)``, where

    - ``C(A)`` is the covered area. The area [-area, area]^2 is cut into n x n square cells,
      ``n = max(1, round(2 area / cell))`` (side ``2 area / n``, i.e. ``cell`` when it divides
      the area). A cell is covered when its centre lies inside the seeker footprint of at least
      one pose ``(x, y, phi)`` of any agent at any step: the circular sector of radius
      ``seeker.range_max`` and half-angle ``seeker.fov_deg`` around the heading,
      ``{c : |c - p| <= range_max and (c - p) . e(phi) >= |c - p| cos(fov)}`` (180 degrees is the
      full disc). ``C`` = number of covered cells x cell area: the union, so overlapping
      footprints count once.
    - ``p_K^i`` is agent i's last position and ``g`` the route end (below); ``end_weight`` is
      in units^2 per unit (`GAConfig`).
    - ``N_out`` counts the (agent, step) states outside the area or with negative fuel, and
      ``penalty = (2 area)^2 + end_weight * n_agents * 2 sqrt(2) area`` (the largest possible
      coverage plus the largest possible end term), so a route with a single step outside scores
      no better than the worst feasible one.

    It is computed exactly, vectorized over the population: for every pose and every row of
    cell centres within range_max of it, the footprint cuts the row in at most two intervals of
    columns (one when ``fov <= 90`` degrees: a disc cut by two half-planes), which become
    64-bit column masks that are OR-ed over the poses of an individual and popcounted. The cost
    is P x poses x (2 range_max / cell) rows per generation, not x cells, in chunks of the
    population that bound memory. `covered_cells` gives the covered grid itself.

Route end, and the estimated emitter position
    The paper ends every route at "the estimated position of the radar offset by (100, 100)".
    The routes are planned before the flight, when the swarm has taken no measurement, so the
    estimate is the mean of the prior, uniform over the area: its centre ``(0, 0)``. The end
    point is ``route_goal(estimate) = estimate + END_OFFSET``, clipped into the area; the
    estimate is a parameter (``route_goal(estimate=...)``) for other priors. The end is a soft
    constraint: the distance term above.

Choice of ``end_weight`` (default 300 units^2 per unit)
    Flying one unit through ground not yet covered adds about a swath width of coverage,
    ``2 range_max sin(min(fov, 90 deg))`` = 1039 units^2 per unit in the paper scenario
    (range_max 600, fov 60 deg). With ``end_weight`` = 300, below that, an agent that can still
    sweep new ground prefers sweeping to heading for the end point (coverage dominates); once
    the ground around it is covered the end term takes over and the route is pulled to the end
    point: 100 units of end error cost 30 000 units^2, 12 cells of 50 x 50, about one step of
    fresh swath (30 units x 1039). In the paper scenario the footprint is large for the field:
    random safe routes of the 4 agents already cover a median 97.5% of the cells, so the GA
    reaches full coverage early and spends the remaining generations on the end term. Measured
    there (popsize 100, 25 generations, one seed; sum of the 4 end distances): end_weight 0
    left the ends 3704 units off, 100: 1443, 300: 1324 at 100% coverage, 1000: 1198 but at
    95-99% coverage (coverage no longer dominates). The GA closes the ends slowly (a change
    early in a turn sequence moves everything after it), so ends stay 100-600 units off.

Feasibility (repair and penalty)
    With ``GAConfig.repair`` (default) every chromosome is decoded with a repair before it is
    evaluated: at each step, an action whose next state is unsafe (outside the area, negative
    fuel, or no constant-turn circle fitting inside from it, `lmswarm.model.dynamics.safe_actions`)
    is replaced by the safe action whose new heading points most towards the centre of the area,
    and the repaired action is written back into the chromosome (Lamarckian repair). From a
    safe start a safe action always exists, so every individual, and the returned best routes,
    stay inside the area throughout, and flying the returned actions with
    `lmswarm.model.dynamics.step` reproduces them exactly. The penalty term remains for routes given
    to `coverage_fitness` directly, and for ``repair=False``.

Genetic algorithm (`plan_routes`)
    Initial population: uniform random actions. Each generation keeps the ``elite`` best
    individuals unchanged; the rest are children: parents by tournaments of size
    ``tournament`` (with replacement), paired; with probability ``pc`` a pair is crossed by
    two-point crossover, with independent cut points for each agent's sequence (the children
    swap the actions between the cuts); each gene of a child then mutates with probability
    ``pm`` to one of the two other actions, uniformly. Children are repaired and evaluated.
    Paper values: popsize 200, pc 0.9, pm 0.05, 50 generations. All randomness comes from the
    ``rng`` passed in, drawn in a fixed order, so a seed gives the same routes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lmswarm import _jit
from lmswarm.config import DynamicsConfig, SeekerConfig, check
from lmswarm.model.dynamics import inside, step, turn_circle_fits
from lmswarm.planning.coverage_kernel import _SPAN, footprint_mode

#: the paper's offset of the route end from the estimated emitter position (section 5.2.2)
END_OFFSET = (100.0, 100.0)

_POP8 = np.array([bin(i).count("1") for i in range(256)], dtype=np.int64)
_CHUNK = 1 << 16  # elements of the (poses x rows) arrays built at once


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


@dataclass(frozen=True, slots=True)
class GAConfig:
    """Genetic algorithm of the coverage baseline (defaults: the paper's section 5.2.2)."""

    popsize: int = 200
    pc: float = 0.9  # crossover probability of a pair
    pm: float = 0.05  # mutation probability of a gene
    generations: int = 50  # MAXGEN
    cell: float = 50.0  # side of the coverage grid's cells, units
    end_weight: float = 300.0  # units^2 of coverage per unit of route-end error (module doc)
    tournament: int = 2  # tournament size of the parent selection
    elite: int = 2  # best individuals copied unchanged into the next generation
    repair: bool = True  # repair unsafe actions while decoding (else only the penalty)

    def __post_init__(self) -> None:
        check(_is_int(self.popsize) and self.popsize >= 2, "coverage.popsize must be >= 2")
        check(0.0 <= self.pc <= 1.0, "coverage.pc must be in [0, 1]")
        check(0.0 <= self.pm <= 1.0, "coverage.pm must be in [0, 1]")
        check(
            _is_int(self.generations) and self.generations >= 0,
            "coverage.generations must be an integer >= 0",
        )
        check(math.isfinite(self.cell) and self.cell > 0, "coverage.cell must be > 0")
        check(
            math.isfinite(self.end_weight) and self.end_weight >= 0,
            "coverage.end_weight must be >= 0",
        )
        check(
            _is_int(self.tournament) and 1 <= self.tournament <= self.popsize,
            "coverage.tournament must be an integer in [1, popsize]",
        )
        check(
            _is_int(self.elite) and 0 <= self.elite < self.popsize,
            "coverage.elite must be an integer in [0, popsize)",
        )
        check(isinstance(self.repair, bool), "coverage.repair must be true or false")


# -- the grid and the footprint ------------------------------------------------------------------


def route_goal(
    estimate: np.ndarray | tuple[float, float] = (0.0, 0.0),
    dyn: DynamicsConfig | None = None,
    offset: tuple[float, float] = END_OFFSET,
) -> np.ndarray:
    """The route end ``(2,)``: the estimated emitter position ``(2,)`` plus ``offset``.

    Before the flight the estimate is the prior mean, the centre of the area ``(0, 0)``, so the
    paper's end point is ``(100, 100)``. With ``dyn`` the point is clipped into the area.
    """
    g = np.asarray(estimate, dtype=float).reshape(2) + np.asarray(offset, dtype=float)
    if dyn is not None:
        g = np.clip(g, -dyn.area, dyn.area)
    return g


def grid_centres(dyn: DynamicsConfig, cfg: GAConfig) -> tuple[np.ndarray, float]:
    """Cell centres ``(n,)`` along x (and y) of the coverage grid, and the cell side.

    ``n = max(1, round(2 area / cfg.cell))`` cells of side ``2 area / n`` tile the area exactly;
    cell ``(j, i)`` (row j, column i) has centre ``(c[i], c[j])``.
    """
    n = max(1, round(2.0 * dyn.area / cfg.cell))
    side = 2.0 * dyn.area / n
    return -dyn.area + side * (np.arange(n) + 0.5), side


def _bound(b: np.ndarray, lower_if_sin_positive: bool):
    """The row cut of the half-plane bounded by the ray at angle ``b : (B, M)``.

    On the row at height dy above the pose the half-plane is ``dx >= k dy`` or ``dx <= k dy``
    with ``k = cot(b)``; returns ``k`` and the offsets ``(o_lo, o_hi)`` (0 or -+inf) such that
    the cut is ``[k dy + o_lo, k dy + o_hi]``. A horizontal ray (sin b = 0) is tilted by 1e-12,
    which moves the boundary by less than 1e-9 units inside the area.
    """
    sb = np.sin(b)
    sb = np.where(np.abs(sb) < 1e-12, 1e-12, sb)
    k = np.cos(b) / sb
    lower = (sb > 0) == lower_if_sin_positive
    return k, np.where(lower, 0.0, -np.inf), np.where(lower, np.inf, 0.0)


def _pose_terms(poses: np.ndarray, centres: np.ndarray, side: float, seeker: SeekerConfig):
    """What the footprint's row cuts need of each pose of ``poses : (B, M, >=3)``, in grid units.

    Returns ``u, v : (B, M)`` the pose's column and row (centres at the integers 0..n-1),
    ``j0 : (B, M)`` its first row within ``Rg``, ``cut : (B, M, 6)`` the two half-planes'
    ``k, o_lo, o_hi`` (`_bound`) bounded by the rays at phi -+ fov, ``mode`` (0: the full disc,
    fov >= 180 degrees; 1: the disc and both half-planes, fov <= 90; 2: the disc and either)
    and ``Rg``, range_max in grid units.
    """
    c0 = centres[0]
    u = (poses[..., 0] - c0) / side
    v = (poses[..., 1] - c0) / side
    phi = poses[..., 2]
    Rg = seeker.range_max / side
    fov = seeker.fov
    j0 = np.ceil(v - Rg)  # first row within Rg
    mode = footprint_mode(fov)
    if mode == 0:
        return u, v, j0, np.zeros(u.shape + (6,)), 0, Rg
    # H1 = {cross(e(phi - fov), d) >= 0}: dx >= k dy when sin(phi - fov) < 0
    k1, l1, h1 = _bound(phi - fov, lower_if_sin_positive=False)
    # H2 = {cross(d, e(phi + fov)) >= 0}: dx >= k dy when sin(phi + fov) > 0
    k2, l2, h2 = _bound(phi + fov, lower_if_sin_positive=True)
    cut = np.stack([k1, l1, h1, k2, l2, h2], axis=-1)
    return u, v, j0, cut, mode, Rg


def _row_masks(poses: np.ndarray, centres: np.ndarray, side: float, seeker: SeekerConfig):
    """Union of the footprints of ``poses : (B, M, >=3)`` as column bitmasks ``(B, n, W)``.

    Bit b of word w of row j is set when the centre of cell (j, 64 w + b) lies inside the
    footprint of at least one of the M poses of batch element b. ``W = ceil(n / 64)``.
    Computed in grid units (centres at the integers 0..n-1), over the rows within range_max of
    each pose: the footprint's cut of a row is the disc's chord intersected with the two
    half-planes bounded by the rays at phi -+ fov (both for fov <= 90 degrees, either one
    beyond), an interval of columns (two beyond 90 degrees) whose bitmask is OR-ed into the row.
    """
    B = poses.shape[0]
    n = centres.size
    nw = -(-n // 64)
    u2, v2, j02, cut, mode, Rg = _pose_terms(poses, centres, side, seeker)
    u, v, j0 = u2[..., None], v2[..., None], j02[..., None]  # (B, M, 1)
    m = math.floor(2.0 * Rg) + 1  # at most m rows lie within Rg of a pose
    dy = (j0 - v) + np.arange(m, dtype=float)  # (B, M, m): row centre minus pose, grid units
    h2 = Rg * Rg - dy * dy
    half = np.sqrt(np.maximum(h2, 0.0))
    lo_d = np.where(h2 >= 0.0, u - half, np.inf)  # the disc's chord, absolute columns
    hi_d = u + half
    if mode == 0:  # full disc
        cuts = [(lo_d, hi_d)]
    else:
        k1, l1, h1, k2, l2, h2_ = (cut[..., i, None] for i in range(6))
        t1 = u + k1 * dy
        t2 = u + k2 * dy
        if mode == 1:  # convex sector: disc & H1 & H2
            lo = np.maximum(np.maximum(lo_d, t1 + l1), t2 + l2)
            hi = np.minimum(np.minimum(hi_d, t1 + h1), t2 + h2_)
            cuts = [(lo, hi)]
        else:  # disc & (H1 | H2)
            cuts = [
                (np.maximum(lo_d, t1 + l1), np.minimum(hi_d, t1 + h1)),
                (np.maximum(lo_d, t2 + l2), np.minimum(hi_d, t2 + h2_)),
            ]
    # global row of each (pose, window row), shifted by one into a padded grid whose first and
    # last rows collect the rows outside the grid (dropped); a pose's rows are distinct, so
    # each pose writes its own masks, then the poses are OR-ed
    row = np.clip(j0 + np.arange(m, dtype=float), -1, n).astype(np.intp) + 1
    out = np.zeros((B, (n + 2) * nw), dtype=np.uint64)
    for lo, hi in cuts:
        # half-open column range [a, b) of the centres c with lo <= c <= hi
        a = np.clip(np.ceil(lo), 0, n)
        b = np.clip(np.floor(hi) + 1.0, 0, n)
        for w in range(nw):
            if nw == 1:
                key = (a * 65.0 + b).astype(np.intp)
            else:
                aw = np.clip(a - 64 * w, 0, 64)
                key = (aw * 65.0 + np.clip(b - 64 * w, 0, 64)).astype(np.intp)
            per_pose = np.zeros(row.shape[:2] + ((n + 2) * nw,), dtype=np.uint64)
            np.put_along_axis(per_pose, row * nw + w, _SPAN[key], axis=2)
            out |= np.bitwise_or.reduce(per_pose, axis=1)
    return out.reshape(B, n + 2, nw)[:, 1:-1]


def _popcount(m: np.ndarray) -> np.ndarray:
    """Set bits of ``m : (B, ...)`` uint64 summed per batch element: ``(B,)`` int."""
    if hasattr(np, "bitwise_count"):  # numpy >= 2.0
        return np.bitwise_count(m).reshape(m.shape[0], -1).sum(axis=1, dtype=np.int64)
    b = np.ascontiguousarray(m).view(np.uint8).reshape(m.shape[0], -1)
    return _POP8[b].sum(axis=1)


def _covered_counts(poses: np.ndarray, dyn, seeker, cfg) -> np.ndarray:
    """Covered cells of each batch element of ``poses : (B, M, >=3)``: ``(B,)`` int."""
    centres, side = grid_centres(dyn, cfg)
    B, M = poses.shape[:2]
    if _jit.enabled():  # the same counts, bit for bit, in one compiled loop
        from lmswarm.planning.coverage_kernel import covered_counts

        Rg = seeker.range_max / side
        return covered_counts(poses, centres[0], side, seeker.fov, Rg, centres.size)
    chunk = max(1, _CHUNK // max(1, M * centres.size))
    out = np.empty(B, dtype=np.int64)
    for i in range(0, B, chunk):  # chunks of the population bound the memory
        out[i : i + chunk] = _popcount(_row_masks(poses[i : i + chunk], centres, side, seeker))
    return out


def covered_cells(
    poses: np.ndarray, dyn: DynamicsConfig, seeker: SeekerConfig, cfg: GAConfig
) -> np.ndarray:
    """Covered-cell grid of poses ``(..., M, >=3)`` (x, y, phi): ``(..., n, n)`` bool.

    Element ``[..., j, i]`` is cell (row j, column i), centre ``(c[i], c[j])`` with ``c`` from
    `grid_centres`. For plots and checks; the fitness uses the packed form.
    """
    poses = np.asarray(poses, dtype=float)
    lead = poses.shape[:-2]
    flat = poses.reshape((-1,) + poses.shape[-2:])
    centres, side = grid_centres(dyn, cfg)
    n = centres.size
    M = flat.shape[1]
    chunk = max(1, _CHUNK // max(1, M * n))
    masks = np.zeros((flat.shape[0], n, -(-n // 64)), dtype=np.uint64)
    for i in range(0, flat.shape[0], chunk):
        masks[i : i + chunk] = _row_masks(flat[i : i + chunk], centres, side, seeker)
    bits = (masks[..., None] >> np.arange(64, dtype=np.uint64)) & np.uint64(1)
    grid = bits.reshape(masks.shape[:2] + (-1,))[..., :n].astype(bool)
    return grid.reshape(lead + (n, n))


# -- routes, repair, fitness ---------------------------------------------------------------------


def rollout_routes(s0: np.ndarray, A: np.ndarray, dyn: DynamicsConfig) -> np.ndarray:
    """States of routes ``A : (P, n_agents, K)`` from ``s0 : (n_agents, 4)``: ``(P, n, K, 4)``.

    ``states[p, i, k]`` is agent i's state after its (k+1)-th move (`lmswarm.model.dynamics.step`).
    """
    A = np.asarray(A, dtype=np.int64)
    P, n, K = A.shape
    out = np.empty((P, n, K, 4))
    cur = np.broadcast_to(np.asarray(s0, dtype=float), (P, n, 4))
    for k in range(K):  # loop over steps, vectorized over the population and the agents
        cur = step(cur, A[..., k], dyn)
        out[:, :, k] = cur
    return out


def repair_routes(
    s0: np.ndarray, A: np.ndarray, dyn: DynamicsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Repaired routes ``(P, n, K)`` of ``A : (P, n, K)`` and their states ``(P, n, K, 4)``.

    Step by step, an action whose next state is unsafe (outside the area, negative fuel, or no
    turn circle fitting, as `lmswarm.model.dynamics.safe_actions`) is replaced by the safe action
    whose new heading points most towards the centre; with no safe action (only from an unsafe
    start) the most centre-pointing action. Safe routes are returned unchanged.
    """
    if _jit.enabled():  # the same routes and states, in one compiled loop
        from lmswarm.planning.coverage_kernel import repair

        return repair(s0, A, dyn)
    A = np.asarray(A, dtype=np.int64)
    P, n, K = A.shape
    out = np.empty_like(A)
    states = np.empty((P, n, K, 4))
    cur = np.broadcast_to(np.asarray(s0, dtype=float), (P, n, 4))
    acts = np.arange(3)
    for k in range(K):  # loop over steps, vectorized over the population and the agents
        gene = A[..., k].copy()
        nxt = step(cur, gene, dyn)  # (P, n, 4)
        bad = np.nonzero(~_safe(nxt, dyn))
        if bad[0].size:  # only the few unsafe genes try the three actions
            cand = step(cur[bad][:, None, :], acts, dyn)  # (b, 3, 4)
            ok = _safe(cand, dyn)
            toward = -(cand[..., 0] * np.cos(cand[..., 2]) + cand[..., 1] * np.sin(cand[..., 2]))
            alt = np.argmax(np.where(ok, toward, toward - 1e12), axis=1)
            gene[bad] = alt
            nxt[bad] = cand[np.arange(alt.size), alt]
        out[..., k] = gene
        states[:, :, k] = cur = nxt
    return out, states


def _safe(s: np.ndarray, dyn: DynamicsConfig) -> np.ndarray:
    """Whether states ``s : (..., 4)`` are safe to be in (as
    `lmswarm.model.dynamics.safe_actions`)."""
    return inside(s, dyn) & (s[..., 3] >= 0.0) & turn_circle_fits(s, dyn)


def _penalty(n_agents: int, dyn: DynamicsConfig, cfg: GAConfig) -> float:
    a = dyn.area
    return (2.0 * a) ** 2 + cfg.end_weight * n_agents * 2.0 * math.sqrt(2.0) * a


def fitness_terms(
    states: np.ndarray,
    goal: np.ndarray,
    dyn: DynamicsConfig,
    seeker: SeekerConfig,
    cfg: GAConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three terms of the fitness of rolled-out routes ``states : (P, n, K, 4)``.

    Returns the covered area ``(P,)`` in units^2, the route-end distances to ``goal : (2,)``
    ``(P, n)`` in units, and the number of infeasible (agent, step) states ``(P,)`` int.
    """
    P, n, K, _ = states.shape
    _, side = grid_centres(dyn, cfg)
    covered = _covered_counts(states.reshape(P, n * K, 4), dyn, seeker, cfg) * side**2
    end = np.hypot(*(states[:, :, -1, :2] - np.asarray(goal, dtype=float)).transpose(2, 0, 1))
    bad = ~inside(states, dyn) | (states[..., 3] < 0.0)
    return covered, end, bad.sum(axis=(1, 2))


def _fitness(states, goal, dyn, seeker, cfg) -> np.ndarray:
    covered, end, bad = fitness_terms(states, goal, dyn, seeker, cfg)
    return covered - cfg.end_weight * end.sum(axis=1) - _penalty(states.shape[1], dyn, cfg) * bad


def coverage_fitness(
    A: np.ndarray,
    s0: np.ndarray,
    goal: np.ndarray,
    dyn: DynamicsConfig,
    seeker: SeekerConfig,
    cfg: GAConfig,
) -> np.ndarray:
    """Fitness ``(P,)`` (units^2) of the population ``A : (P, n_agents, K)`` int (module doc).

    ``s0 : (n_agents, 4)`` start states, ``goal : (2,)`` route end. The routes are evaluated as
    given (no repair): covered area - end_weight * sum of end distances - penalty * steps out.
    """
    A = np.asarray(A, dtype=np.int64)
    if A.ndim != 3:
        raise ValueError(f"A must be (P, n_agents, K), not {A.shape}")
    s0 = np.asarray(s0, dtype=float)
    if s0.shape != (A.shape[1], 4):
        raise ValueError(f"s0 must be ({A.shape[1]}, 4), not {s0.shape}")
    return _fitness(rollout_routes(s0, A, dyn), goal, dyn, seeker, cfg)


# -- the genetic algorithm -----------------------------------------------------------------------


def _tournament(fit: np.ndarray, m: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """Indices ``(m,)`` of the winners of m tournaments of ``size`` draws with replacement."""
    idx = rng.integers(0, fit.size, size=(m, size))
    return idx[np.arange(m), np.argmax(fit[idx], axis=1)]


def _crossover(pa: np.ndarray, pb: np.ndarray, pc: float, rng: np.random.Generator):
    """Two-point crossover of pairs ``pa, pb : (m, n, K)``, cuts drawn per agent."""
    m, n, K = pa.shape
    do = rng.random((m,)) < pc  # (m,): a shape tuple, as m (from .shape) is untyped
    cuts = np.sort(rng.integers(0, K + 1, size=(m, n, 2)), axis=-1)
    pos = np.arange(K)
    seg = (pos >= cuts[..., :1]) & (pos < cuts[..., 1:]) & do[:, None, None]
    return np.where(seg, pb, pa), np.where(seg, pa, pb)


def _mutate(A: np.ndarray, pm: float, rng: np.random.Generator) -> np.ndarray:
    """Each gene of ``A : (m, n, K)`` becomes one of the two other actions with probability pm."""
    hit = rng.random(A.shape) < pm
    shift = rng.integers(1, 3, size=A.shape)
    return np.where(hit, (A + shift) % 3, A)


def plan_routes(
    s0: np.ndarray,
    goal: np.ndarray,
    dyn: DynamicsConfig,
    seeker: SeekerConfig,
    cfg: GAConfig,
    rng: np.random.Generator,
    *,
    n_steps: int = 100,
) -> tuple[np.ndarray, dict]:
    """Plan the swarm's routes once by the genetic algorithm (module doc).

    ``s0 : (n_agents, 4)`` start states, ``goal : (2,)`` route end (`route_goal`), ``n_steps``
    = K, the route length. Returns the best individual's actions ``(n_agents, K)`` int and a
    history dict: ``best``, ``mean`` ``(generations + 1,)`` fitness per generation (index 0:
    the initial population); and, for the returned routes, ``fitness`` (float), ``covered``
    (units^2), ``end_distance`` ``(n_agents,)`` (units), ``outside`` (infeasible steps, int).
    """
    s0 = np.asarray(s0, dtype=float)
    if s0.ndim != 2 or s0.shape[1] != 4:
        raise ValueError(f"s0 must be (n_agents, 4), not {s0.shape}")
    if not (_is_int(n_steps) and n_steps >= 1):
        raise ValueError("n_steps must be an integer >= 1")
    goal = np.asarray(goal, dtype=float).reshape(2)
    P, n, K = cfg.popsize, s0.shape[0], n_steps

    def evaluate(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if cfg.repair:
            A, states = repair_routes(s0, A, dyn)
        else:
            states = rollout_routes(s0, A, dyn)
        return A, _fitness(states, goal, dyn, seeker, cfg)

    pop, fit = evaluate(rng.integers(0, 3, size=(P, n, K)))
    best, mean = [fit.max()], [fit.mean()]
    n_kids = P - cfg.elite
    n_pairs = -(-n_kids // 2)
    for _ in range(cfg.generations):
        elite = np.argsort(-fit, kind="stable")[: cfg.elite]
        par = _tournament(fit, 2 * n_pairs, cfg.tournament, rng)
        ca, cb = _crossover(pop[par[:n_pairs]], pop[par[n_pairs:]], cfg.pc, rng)
        kids = _mutate(np.concatenate([ca, cb])[:n_kids], cfg.pm, rng)
        kids, kfit = evaluate(kids)
        pop = np.concatenate([pop[elite], kids])
        fit = np.concatenate([fit[elite], kfit])
        best.append(fit.max())
        mean.append(fit.mean())
    b = int(np.argmax(fit))
    routes = pop[b].copy()
    covered, end, bad = fitness_terms(rollout_routes(s0, routes[None], dyn), goal, dyn, seeker, cfg)
    history = {
        "best": np.array(best),
        "mean": np.array(mean),
        "fitness": float(fit[b]),
        "covered": float(covered[0]),
        "end_distance": end[0],
        "outside": int(bad[0]),
    }
    return routes, history


_ROUTES: dict[tuple, np.ndarray] = {}
_DIGEST: list = []  # [scenario, its digest]: the digest reads the netem file, once per scenario


def _digest(scenario) -> str:
    """``scenario.digest()``, computed once per scenario object (not on every tick)."""
    if not _DIGEST or _DIGEST[0] is not scenario:
        _DIGEST[:] = [scenario, scenario.digest()]
    return _DIGEST[1]


def mission_routes(scenario, seed: int, run: int, s0: np.ndarray) -> np.ndarray:
    """The whole swarm's offline routes for one run, ``(n_agents, K)`` action indices.

    Planned once per (scenario, seed, run) with the GA's own stream
    ``SeedSequence(seed, spawn_key=(run, SCENARIO, 1))``, so every agent that asks (in one
    process or in many) flies its part of the same plan; cached within a process.
    """
    from lmswarm.model import streams

    key = (_digest(scenario), int(seed), int(run))
    if key not in _ROUTES:
        rng = streams.generator(seed, run, streams.SCENARIO, 1)
        routes, _ = plan_routes(
            np.asarray(s0, dtype=float),
            route_goal(dyn=scenario.dynamics),
            scenario.dynamics,
            scenario.seeker,
            GAConfig(),
            rng,
            n_steps=scenario.scenario.n_steps,
        )
        _ROUTES.clear()  # one run at a time per process
        _ROUTES[key] = routes
    return _ROUTES[key]
