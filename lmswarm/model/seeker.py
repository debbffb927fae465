"""Passive seeker (eqs. 4-8) and the likelihood of its K-bit quantized output (eqs. 20-21).

A measurement taken at pose ``[x, y, phi]`` of an emitter ``r = [x_T, y_T, alpha]`` is either
"no detection" or a detection ``(rss, bear)``. Broadcast and fused measurements are
quantized: one *outcome* integer per measurement,

    o = a * L + b   for a detection in rss cell a and relative-bearing cell b,
    o = L * L       (``NO_DET``) for no detection,

so a pose has ``L*L + 1`` outcomes. Their probabilities for N particles at P poses come from
two factor tables (rss and bearing are independent given r):

    P(o = a L + b | r) = Pr[a] * Pb[b],   P(NO_DET | r) = 1 - sum(Pr) * sum(Pb),

with ``Pr[a]`` the mass of rss cell a (zero beyond range_max under ``beyond_range="silent"``)
and ``Pb[b]`` the mass of bearing cell b of the wrapped mixture noise (eq. 7), the detection
conditions of eq. 8 folded in (rss >= 0, |bear - phi| <= phi_fov on the noisy values).

The planner reads all of these from :class:`CellTables`, interpolation tables over the two
numbers through which a particle enters them at a pose (its mean rss m and relative bearing
delta); with the ``"bounded"`` cell rule their width does not grow with L.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.special import ndtr, ndtri, stdtr, xlogy

from lmswarm import _jit
from lmswarm.config import PriorConfig, QuantizerConfig, SeekerConfig
from lmswarm.model.angles import wrap
from lmswarm.model.quantizer import Quantizer, cell_rule
from lmswarm.model.rss import _LN10, mean_rss

RULES = ("bounded", "all")
"""Cell rules of :class:`CellTables`: ``"all"`` enumerates every cell (the reference),
``"bounded"`` at most 67 rss x 8 bearing representative cells whatever L (32 x 6 at K = 5,
64 x 6 at K = 6, 65 x 6 at K = 7, 67 x 6 at K = 8)."""
RSS_NODES = 32  # the bounded rule sums every rss cell up to L = RSS_NODES, then
RSS_STEP = 0.7  # ... a lattice of every g-th cell, g cells about RSS_STEP * sigma_rss wide
BEAR_NODES = 6  # ... and every bearing cell up to L = 8, then 6 Gauss nodes, one panel
# SeekerModel.prob computes only the pairs in range when there are at least _SPARSE_MIN pairs
# and at most this share of them is in range (below, the dense form costs less)
_SPARSE_MIN, _SPARSE_SHARE = 2048, 0.6


def _relative_bearing(dx: np.ndarray, dy: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """True bearing of the offsets ``dx, dy`` relative to the heading ``phi`` (eq. 6), wrapped
    to (-pi, pi] (both angles lie in (-pi, pi], so one shift wraps the difference)."""
    delta = np.arctan2(dy, dx) - phi
    delta -= (2 * np.pi) * (delta > np.pi)
    delta += (2 * np.pi) * (delta <= -np.pi)
    return delta


def _clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """``np.clip(x, lo, hi)`` as two ufunc calls (the same values; np.clip's Python wrapper
    costs more than the clip on the small arrays of the hot paths)."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True, slots=True)
class Measurement:
    """A raw seeker reading: ``detected`` with ``rss`` and absolute bearing ``bear`` (rad)."""

    detected: bool
    rss: float = 0.0
    bear: float = 0.0


@lru_cache(maxsize=8)
def _wrapped_cdf_table(xi: float, df: float, scale: float, sd: float, n: int = 8193):
    """Grid and values of G on [-pi, pi]: the CDF of the bearing noise w wrapped to the circle.

    G(x) = sum_k F(x + 2 pi k) - F(-pi + 2 pi k), F the mixture CDF of eq. 7
    (xi * t_df(scale) + (1 - xi) * N(0, sd^2)); G(-pi) = 0, G(pi) = 1.
    """
    grid = np.linspace(-np.pi, np.pi, n)
    k = np.arange(-40, 41)[:, None] * 2 * np.pi

    def F(x):
        return xi * stdtr(df, x / scale) + (1 - xi) * ndtr(x / sd)

    G = (F(grid[None, :] + k) - F(-np.pi + k)).sum(axis=0)
    G = (G - G[0]) / (G[-1] - G[0])
    G.setflags(write=False)
    return grid, G


_CELLS: dict[tuple, tuple] = {}  # SeekerModel._cells by the edges
_SAMPLE_ROWS: dict[tuple, tuple] = {}  # CellTables' rows for sample by its tables' key


def _shared(cache: dict, key: tuple, make) -> tuple:
    """``make()``'s arrays, made read-only and kept under ``key`` (its values: equal models'
    arrays are equal, so they share one copy; a model's construction then costs a key's hash
    where it cost every outcome's or row's arrays). At most 8 keys."""
    out = cache.get(key)
    if out is None:
        out = make()
        for a in out:
            if isinstance(a, np.ndarray):
                a.setflags(write=False)
            else:
                for b in a:
                    b.setflags(write=False)
        while len(cache) >= 8:
            del cache[next(iter(cache))]
        cache[key] = out
    return out


#: buckets of :meth:`SeekerModel.G_inverse`'s compiled search (equal widths of G's range)
_G_BUCKETS = 8192


@lru_cache(maxsize=8)
def _extended_G(xi: float, df: float, scale: float, sd: float):
    """G's table extended by periodicity to [-3 pi, 3 pi] for branch-free interpolation: the
    values ``Gx``, their steps ``dGx``, the grid ``Gx_grid`` where they are, its points per
    radian ``inv_h``, and the index of G's inverse (``(start, y0, inv_w)``: the last table
    point at or below the left edge of each of :data:`_G_BUCKETS` equal buckets of G's range
    from ``y0``, ``inv_w`` buckets per unit; None if ``Gx`` descended anywhere). Shared by the
    models with these noise parameters (read-only)."""
    grid, G = _wrapped_cdf_table(xi, df, scale, sd)
    n = grid.size - 1
    Gx = np.concatenate([G[:-1] - 1.0, G[:-1], G + 1.0])
    dGx = np.diff(Gx)
    Gx_grid = np.linspace(-3 * np.pi, 3 * np.pi, Gx.size)  # where Gx is
    assert Gx.size == 3 * n + 1
    index = None
    if (dGx >= 0).all():
        y0, inv_w = float(Gx[0]), _G_BUCKETS / float(Gx[-1] - Gx[0])
        edges = y0 + np.arange(_G_BUCKETS) / inv_w
        start = np.maximum(np.searchsorted(Gx, edges, side="right") - 1, 0).astype(np.int64)
        start.setflags(write=False)
        index = (start, y0, inv_w)
    for a in (Gx, dGx, Gx_grid):
        a.setflags(write=False)
    return Gx, dGx, Gx_grid, n / (2 * np.pi), index


class SeekerModel:
    """Seeker sampling and quantized likelihoods, vectorized over particles and poses."""

    def __init__(self, seeker: SeekerConfig, quantizer: QuantizerConfig, prior: PriorConfig):
        self.cfg = seeker
        self.quantizer = q = Quantizer(quantizer, seeker, prior)
        self.L, self.NO_DET, self.n_outcomes = q.L, q.NO_DET, q.n_outcomes
        self.fov, self.rss_max = q.fov, q.rss_max
        self.rss_edges, self.bear_edges = q.rss_edges, q.bear_edges
        self._Gx, self._dGx, self._Gx_grid, self._inv_h, self._G_index = _extended_G(
            seeker.xi, seeker.t_df, seeker.t_scale, seeker.gauss_sd
        )
        self.silent = seeker.beyond_range == "silent"  # no detection beyond range_max
        # the cell of each outcome, (L*L + 1,) each: rss [lo, hi), relative bearing [blo, bhi)
        # (shared by the models with these edges: 65,537 outcomes at K = 8)
        key = (self.L, self.NO_DET, tuple(self.rss_edges), tuple(self.bear_edges), self.fov)
        self._cells = _shared(_CELLS, key, self._outcome_cells)
        # the planner's tables are built with the model (shared by equal models), so the
        # first planning decision costs what the others do (a swarm agent plans on a deadline)
        self._tables: dict[str, CellTables] = {"bounded": CellTables(self, "bounded")}

    def _outcome_cells(self) -> tuple[np.ndarray, ...]:
        o = np.arange(self.n_outcomes)
        det = o != self.NO_DET
        a, b = np.where(det, o // self.L, 0), np.where(det, o % self.L, 0)
        return (
            np.where(det, self.rss_edges[a], 0.0),
            np.where(det, self.rss_edges[a + 1], np.inf),
            np.where(det, self.bear_edges[b], -self.fov),
            np.where(det, self.bear_edges[b + 1], self.fov),
        )

    def tables(self, rule: str = "bounded") -> CellTables:
        """The planner's :class:`CellTables` under cell rule ``rule`` (one of :data:`RULES`)."""
        if rule not in RULES:
            raise ValueError(f"cell rule must be one of {list(RULES)}, not {rule!r}")
        if rule not in self._tables:
            self._tables[rule] = CellTables(self, rule)
        return self._tables[rule]

    # -- noise ---------------------------------------------------------------------------
    def G(self, x: np.ndarray) -> np.ndarray:
        """Wrapped-noise CDF extended to the real line: G(x + 2 pi) = G(x) + 1.

        Linear interpolation in a uniform table over [-3 pi, 3 pi] (error < 1e-7), which
        covers every argument the likelihoods form; others are reduced by periodicity.
        """
        x = np.asarray(x, dtype=float)
        if x.size and (
            np.maximum.reduce(x, None) >= 3 * np.pi or np.minimum.reduce(x, None) <= -3 * np.pi
        ):
            n = np.floor((x + np.pi) / (2 * np.pi))
            return n + self.G(x - 2 * np.pi * n)
        u = (x + 3 * np.pi) * self._inv_h
        i = u.astype(np.int64)
        np.maximum(i, 0, out=i)
        np.minimum(i, self._Gx.size - 2, out=i)
        return self._Gx.take(i) + (u - i) * self._dGx.take(i)

    def G_inverse(self, y: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`G` on [-3 pi, 3 pi] (linear interpolation in the same table):
        the noise value w with G(w) = y, for drawing w by inverse CDF. ``np.interp(y, Gx,
        Gx_grid)``; compiled for float64 arrays where ``_jit.enabled()``
        (:func:`~lmswarm.model.cell_kernels.inverse_interp`: np.interp's values bit for bit,
        its bisection of the whole table replaced by one of a bucket's points)."""
        fast = isinstance(y, np.ndarray) and y.ndim and y.dtype == np.float64
        if fast and self._G_index is not None and _jit.enabled():
            from lmswarm.model import cell_kernels as ck

            w = ck.inverse_interp(y.ravel(), self._Gx, self._Gx_grid, *self._G_index)
            return w.reshape(y.shape)
        return np.interp(y, self._Gx, self._Gx_grid)

    def sample_noise(self, rng: np.random.Generator, size=None) -> np.ndarray:
        """Bearing noise w of eq. 7: t_df with probability xi, else Gaussian."""
        c = self.cfg
        t = rng.standard_t(c.t_df, size=size) * c.t_scale
        g = rng.normal(0.0, c.gauss_sd, size=size)
        return np.where(rng.random(size=size) < c.xi, t, g)

    # -- geometry ------------------------------------------------------------------------
    def geometry(self, X: np.ndarray, poses: np.ndarray):
        """Mean rss ``m``, in-range mask and relative true bearing for ``X:(N,3)``, ``poses:(P,3)``.

        Returns arrays of shape (P, N).
        """
        c = self.cfg
        dx = X[None, :, 0] - poses[:, None, 0]
        dy = X[None, :, 1] - poses[:, None, 1]
        dist = np.hypot(dx, dy)
        rng_ = np.maximum(c.range_max - dist, 0.0)  # eq. 5, max(range_max - dist, 0)
        m = mean_rss(rng_, X[None, :, 2], c.mu)  # eq. 4 mean
        inr = dist < c.range_max if self.silent else np.ones_like(dist, dtype=bool)
        return m, inr, _relative_bearing(dx, dy, poses[:, None, 2])

    def in_range(self, X: np.ndarray, poses: np.ndarray):
        """The pairs of ``poses : (P, 3)`` and particles ``X : (N, 3)`` closer than range_max:
        flat indices ``k`` into ``(P, N)`` and their ``dist``, ``dx``, ``dy`` (``(K,)`` each,
        the values :meth:`geometry` forms). The distance (hypot) is taken only where the
        squared distance is below range_max^2 (1 + 1e-9), a superset of the pairs in range
        whatever the rounding of either. Compiled (the same operations, so the same values)
        where ``_jit.enabled()``."""
        if _jit.enabled():
            from lmswarm.model.fusion_kernel import in_range

            return in_range(self, X, poses)
        dx = X[None, :, 0] - poses[:, None, 0]
        dy = X[None, :, 1] - poses[:, None, 1]
        R = self.cfg.range_max
        c = np.flatnonzero(dx * dx + dy * dy < (R * R) * (1.0 + 1e-9))
        dx, dy = dx.ravel().take(c), dy.ravel().take(c)
        dist = np.hypot(dx, dy)
        ok = np.flatnonzero(dist < R)
        return c.take(ok), dist.take(ok), dx.take(ok), dy.take(ok)

    # -- sampling ------------------------------------------------------------------------
    def sample(self, rng: np.random.Generator, pose: np.ndarray, r: np.ndarray) -> Measurement:
        """Draw one raw measurement at ``pose : (3,)`` of the emitter ``r : (3,)`` (eqs. 4-8)."""
        c = self.cfg
        x, y, phi = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
        xt, yt, alpha = (float(v) for v in np.asarray(r, dtype=float).reshape(3))
        # :meth:`geometry` of one pair in floats: the same IEEE operations, and numpy's own
        # hypot, log1p and arctan2 (their loops at n = 1, as on geometry's (1, 1) arrays)
        dx, dy = xt - x, yt - y
        dist = float(np.hypot(dx, dy))
        g = max(c.range_max - dist, 0.0)  # eq. 5
        m = c.mu * float(np.log1p(g / alpha)) / _LN10  # eq. 4 mean (rss.mean_rss)
        inr = dist < c.range_max if self.silent else True
        delta = float(np.arctan2(dy, dx)) - phi  # eq. 6, wrapped as _relative_bearing
        if delta > np.pi:
            delta -= 2 * np.pi
        if delta <= -np.pi:
            delta += 2 * np.pi
        rss = float(m + c.sigma_rss * rng.standard_normal())  # eq. 4
        rel = float(wrap(delta + self.sample_noise(rng)))  # eqs. 6-7
        detected = inr and rss >= 0.0 and abs(rel) <= self.fov  # eq. 8
        if not detected:
            return Measurement(False)
        return Measurement(True, rss, float(wrap(rel + phi)))

    def quantize(self, z: Measurement, phi: float) -> int:
        """Outcome index of ``z`` taken with heading ``phi`` (eq. 20)."""
        return self.quantizer.quantize(z.detected, z.rss, z.bear, phi)

    # -- likelihood tables ---------------------------------------------------------------
    def cell_probs(self, X: np.ndarray, poses: np.ndarray):
        """Factor tables of eq. 21 for particles ``X : (N, 3)`` at ``poses : (P, 3)``.

        Returns ``Pr : (P, N, L)`` (rss cell masses, zero out of range) and
        ``Pb : (P, N, L)`` (bearing cell masses). Outcome probabilities are
        ``Pr[..., a] * Pb[..., b]`` and ``1 - Pr.sum(-1) * Pb.sum(-1)`` for no detection.
        """
        m, inr, delta = self.geometry(X, np.atleast_2d(poses))
        s = self.cfg.sigma_rss
        # p(a | r) = F(q_{a+1}) - F(q_a) written as ndtr(m - q_a) - ndtr(m - q_{a+1}) (eq. 21)
        Fr = ndtr((m[..., None] - self.rss_edges) / s)
        Pr = (Fr[..., :-1] - Fr[..., 1:]) * inr[..., None]
        Gb = self.G(self.bear_edges - delta[..., None])
        Pb = np.diff(Gb, axis=-1)
        return np.maximum(Pr, 0.0), np.maximum(Pb, 0.0)

    def outcome_probs(self, X: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Probabilities of every outcome, ``(P, N, L*L + 1)`` (the last is no detection)."""
        Pr, Pb = self.cell_probs(X, poses)
        P, N, L = Pr.shape
        out = np.empty((P, N, L * L + 1))
        out[..., :-1] = (Pr[..., :, None] * Pb[..., None, :]).reshape(P, N, L * L)
        out[..., -1] = np.clip(1.0 - Pr.sum(-1) * Pb.sum(-1), 0.0, 1.0)
        return out

    def prob(self, X: np.ndarray, poses: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """P(o_m | r_n, pose_m) for ``X : (N, 3)``, ``poses : (M, 3)``, ``outcomes : (M,)``.

        Returns ``(N, M)``. Computes only the cells observed, so the cost is O(N M).
        Compiled (:mod:`~lmswarm.model.fusion_kernel`) where ``_jit.enabled()``.
        """
        if _jit.enabled():
            from lmswarm.model.fusion_kernel import pair_prob

            return pair_prob(self, X, poses, outcomes)
        poses = np.atleast_2d(poses)
        o = np.asarray(outcomes, dtype=np.int64).reshape(-1)
        if self.silent and o.size * len(X) >= _SPARSE_MIN:
            near = self.in_range(X, poses)
            if near[0].size <= _SPARSE_SHARE * o.size * len(X):
                return self._prob_in_range(X, poses, o, *near)
        m, inr, delta = self.geometry(X, poses)  # (M, N)
        s = self.cfg.sigma_rss
        det = o != self.NO_DET
        # each outcome's cell [lo, hi) x [blo, bhi) (all of rss >= 0 in view for NO_DET)
        lo, hi, blo, bhi = (e.take(o)[:, None] for e in self._cells)
        pr = ndtr((m - lo) / s) - ndtr((m - hi) / s)  # cell mass
        Gb = self.G(np.concatenate([bhi - delta, blo - delta]))
        M = len(o)
        pb = Gb[:M] - Gb[M:]
        pdet = inr * pr * pb
        p = np.where(det[:, None], pdet, 1.0 - pdet)
        return _clip(p, 0.0, 1.0).T

    def _prob_in_range(self, X, poses, o, k, dist, dx, dy) -> np.ndarray:
        """:meth:`prob` computed only at the measurement-particle pairs in range
        (:meth:`in_range`, ``beyond_range = "silent"``): elsewhere a detection has probability
        0 and no detection 1 exactly, as the dense form gives them (its in-range values are
        these, operation for operation)."""
        c, N = self.cfg, len(X)
        det = o != self.NO_DET
        p = np.empty((len(o), N))
        p[...] = np.where(det, 0.0, 1.0)[:, None]
        if k.size == 0:
            return p.T
        mi, ni = np.divmod(k, N)
        om = o.take(mi)
        m = mean_rss(c.range_max - dist, X[ni, 2], c.mu)  # eq. 4 (in range: g > 0)
        delta = _relative_bearing(dx, dy, poses[mi, 2])  # eq. 6
        lo, hi, blo, bhi = (e.take(om) for e in self._cells)
        s = c.sigma_rss
        pr = ndtr((m - lo) / s) - ndtr((m - hi) / s)  # cell mass
        K = k.size
        Gb = self.G(np.concatenate([bhi - delta, blo - delta]))
        pdet = pr * (Gb[:K] - Gb[K:])
        p.ravel()[k] = _clip(np.where(det.take(mi), pdet, 1.0 - pdet), 0.0, 1.0)
        return p.T

    def loglik(
        self, X: np.ndarray, poses: np.ndarray, outcomes: np.ndarray, floor: float = 0.0
    ) -> np.ndarray:
        """sum_m log max(P(o_m | r_n), floor) over measurements, ``(N,)`` (eqs. 19, 21);
        compiled (:mod:`~lmswarm.model.fusion_kernel`) where ``_jit.enabled()``."""
        if len(outcomes) == 0:
            return np.zeros(len(X))
        if _jit.enabled():
            from lmswarm.model.fusion_kernel import pair_loglik

            return pair_loglik(self, X, poses, outcomes, floor)[0]
        p = self.prob(X, poses, outcomes)
        with np.errstate(divide="ignore"):
            return np.log(np.maximum(p, floor)).sum(axis=1)


class Located(NamedTuple):
    """Where particles fall in the tables of :class:`CellTables`: rows ``i`` over m (the
    zero row for particles out of range) and ``j`` over delta (any row where ``i`` is the zero
    row: nothing read there depends on it), ``(P, N)`` each."""

    i: np.ndarray
    j: np.ndarray

    def take(self, idx) -> Located:
        """The rows ``idx`` of the pose axis (or any index of both arrays)."""
        return Located(self.i[idx], self.j[idx])


@lru_cache(maxsize=4)
def _tables(model_key: tuple, rule: str):
    """Tables of :class:`CellTables`, shared by every model with the same parameters."""
    (sigma, rss_edges, bear_edges, fov, Gkey) = model_key
    rss_edges, bear_edges = np.array(rss_edges), np.array(bear_edges)
    grid, G = _wrapped_cdf_table(*Gkey)

    def Gf(x):  # the wrapped CDF extended by periodicity (the exact values, not the table)
        n = np.floor((x + np.pi) / (2 * np.pi))
        return n + np.interp(x - 2 * np.pi * n, grid, G)

    hm = 0.01
    mg = np.arange(0.0, rss_edges[-2] + 10 * sigma + 2 * hm, hm)
    dg = np.linspace(-np.pi, np.pi, 4097)

    # every cell's mass from the CDFs at the edges (eq. 21): N(m, sigma^2) for rss, the
    # wrapped noise shifted by delta for the relative bearing
    R = -np.diff(ndtr((mg[:, None] - rss_edges) / sigma), axis=1)
    B = np.diff(Gf(bear_edges - dg[:, None]), axis=1)
    R, B = np.maximum(R, 0.0), np.maximum(B, 0.0)
    nodes = (RSS_NODES, BEAR_NODES) if rule == "bounded" else (np.inf, np.inf)
    L = rss_edges.size - 1
    g = max(1, int(RSS_STEP * sigma * L / rss_edges[-2] + 0.5)) if L > 1 else 1
    lo, hi, wr = cell_rule(rss_edges, nodes[0] if g > 1 else np.inf, g, open_top=True)
    q = np.searchsorted(rss_edges, lo + 1e-9 * sigma) - 1  # the rss nodes are whole cells
    assert np.allclose(rss_edges[q], lo) and np.allclose(rss_edges[q + 1], hi)
    Rq = R[:, q]
    lo, hi, wb = cell_rule(bear_edges, nodes[1] if L > 8 else np.inf)
    Bq = B.copy() if lo.size == L else np.maximum(Gf(hi - dg[:, None]) - Gf(lo - dg[:, None]), 0)
    # masses below 1e-12 (a contribution below 3e-11 nat) are set to 0: as float32 their
    # products would be subnormal numbers, which cost ~100x as much arithmetic
    Rq[Rq < 1e-12], Bq[Bq < 1e-12] = 0.0, 0.0
    # per-particle sums: S~ = sum w P, H~ = -sum w P log P under the rule, and the exact
    # detection factors P(rss >= 0 | m), P(|bear - phi| <= fov | delta)
    RX = np.column_stack([Rq @ wr, -xlogy(Rq, Rq) @ wr, ndtr(mg / sigma), Rq])
    BX = np.column_stack([Bq @ wb, -xlogy(Bq, Bq) @ wb, Gf(fov - dg) - Gf(-fov - dg), Bq])
    # rows over which each rss node has mass, for leaving out nodes no particle reaches
    has = Rq > 0
    span = np.stack([has.argmax(0), has.shape[0] - 1 - has[::-1].argmax(0)])
    f32 = np.float32
    R, RX = (np.vstack([T, np.zeros(T.shape[1])]).astype(f32) for T in (R, RX))  # + zero row
    # C order: a particle's row is contiguous, so gathering rows (ndarray.take) copies blocks
    R, B, RX, BX = (np.ascontiguousarray(T, dtype=f32) for T in (R, B, RX, BX))
    out = (R, B, RX, BX, wr.astype(f32), wb.astype(f32), span)
    for T in out:
        T.setflags(write=False)
    return hm, len(dg) - 1, out


class CellTables:
    """The planner's view of the quantized likelihood, tabulated over m and delta.

    At a pose a particle enters every cell mass only through its mean rss m (eq. 4) and
    relative bearing delta (eq. 6), and whether it is in range, so each per-particle
    quantity is a row of a table over m or over delta, read at the nearest grid point
    (steps of 0.01 in m against sigma_rss = 3, of 2 pi / 4096 in delta; a particle out of
    range reads a row of zeros):

    * ``R : (Gm + 1, L)``, ``B : (Gd, L)``: every cell's mass, for drawing the conditioning
      outcomes and weighing particles by them (:meth:`sample`, :meth:`lik`);
    * ``RX : (Gm + 1, 3 + Qr)``, ``BX : (Gd, 3 + Qb)``: S~ = sum_q w_q P_q,
      H~ = -sum_q w_q P_q log P_q, the exact detection factor (P(rss >= 0 | m),
      P(|bear - phi| <= phi_fov | delta)), then the masses of the rule's representative cells
      (:func:`~lmswarm.model.quantizer.cell_rule`, weights ``wr``, ``wb``) (:meth:`rows`).

    Reading the nearest row moves a particle's m by at most 0.005 and its delta by 8e-4 rad,
    for the marginal and the conditional entropies alike. Shared between equal models.
    """

    def __init__(self, model: SeekerModel, rule: str):
        c = model.cfg
        key = (
            c.sigma_rss,
            tuple(model.rss_edges),
            tuple(model.bear_edges),
            model.fov,
            (c.xi, c.t_df, c.t_scale, c.gauss_sd),
        )
        self.model, self.rule, self.L = model, rule, model.L
        hm, nd, out = _tables(key, rule)
        self.R, self.B, self.RX, self.BX, self.wr, self.wb, self._span = out
        self._Rf, self._Bf = self.R.ravel(), self.B.ravel()  # read at i * L + a
        self._inv_hm, self._inv_hd = 1.0 / hm, nd / (2 * np.pi)
        self.Qr, self.Qb = self.wr.size, self.wb.size
        self._zero = self.R.shape[0] - 1  # the row of zeros
        rows = _shared(_SAMPLE_ROWS, (key, rule), self._sample_rows)
        self._Rd, self._Bd, self._m_row, self._lo_row, self._delta_row, self._draw_rows = rows

    def _sample_rows(self) -> tuple:
        """The detection factors ``_Rd``, ``_Bd`` (float32, as :meth:`no_detection` reads
        them) and what :meth:`sample` reads of each row: m (the zero row reads the last
        one's), P(rss < 0 | m), and delta with the view's edges' noise CDF G(-+phi_fov -
        delta)."""
        model = self.model
        m_row = np.minimum(np.arange(self._zero + 1), self._zero - 1) / self._inv_hm
        lo_row = ndtr(-m_row / model.cfg.sigma_rss)
        delta = np.arange(self.BX.shape[0]) / self._inv_hd - np.pi
        G0, G1 = model.G(np.stack([-model.fov - delta, model.fov - delta]))
        Rd, Bd = self.RX[:, 2].copy(), self.BX[:, 2].copy()
        # the same side by side for the compiled draws, a row's values in one cache line
        draw = (np.column_stack([m_row, lo_row, Rd]), np.column_stack([delta, G0, G1, Bd]))
        return Rd, Bd, m_row, lo_row, (delta, G0, G1), draw

    def locate(self, X: np.ndarray, poses: np.ndarray) -> Located:
        """Table rows of particles ``X : (N, 3)`` seen from ``poses : (P, 3)``.

        A particle out of range (``beyond_range = "silent"``) reads the zero row of m, where
        every quantity is 0 (or 1: no detection) whatever delta, so its ``j`` is left 0 and
        only the pairs in range are computed (however many are in range: once the squared
        distances are taken, the pairs in range cost less than every pair again)."""
        poses = np.atleast_2d(poses)
        model = self.model
        if model.silent and poses.shape[0] * len(X) >= _SPARSE_MIN:
            if _jit.enabled():  # the same rows (cell_kernels: by a bound, else hypot's)
                from lmswarm.model import cell_kernels as ck

                c = model.cfg
                P, R = np.ascontiguousarray(poses, dtype=float), float(c.range_max)
                X = np.ascontiguousarray(X, dtype=float)
                k, u, dx, dy = ck.near_gain(X, P, R, (R * R) * (1.0 + 1e-9))  # m's g / alpha
                l1p, alpha = np.log1p(u), np.ascontiguousarray(X[:, 2])
                i, j, near = ck.locate_rows(
                    k, l1p, np.arctan2(dy, dx), np.ascontiguousarray(P[:, 2]), P.shape[0],
                    len(X), c.mu, _LN10, self._inv_hm, self._inv_hd, self._zero, u, alpha, R,
                    ck.MARGIN,
                )  # fmt: skip
                if near.size:  # rows too near a grid point's edge: from hypot's distance
                    f = k.take(near)
                    dist = np.hypot(dx.take(near), dy.take(near))
                    l1p = np.log1p((R - dist) / alpha.take(f % len(X)))
                    t = c.mu * l1p / _LN10 * self._inv_hm + 0.5
                    i.ravel()[f] = np.minimum(t.astype(np.int64), self._zero - 1)
                return Located(i, j)
            k, dist, dx, dy = model.in_range(X, poses)
            pi, ni = np.divmod(k, len(X))
            i = np.full(poses.shape[0] * len(X), self._zero, dtype=np.int64)
            j = np.zeros(i.size, dtype=np.int64)
            m = mean_rss(model.cfg.range_max - dist, X[:, 2].take(ni), model.cfg.mu)  # eq. 4
            i[k] = np.minimum((m * self._inv_hm + 0.5).astype(np.int64), self._zero - 1)
            delta = _relative_bearing(dx, dy, poses[:, 2].take(pi))  # eq. 6
            j[k] = ((delta + np.pi) * self._inv_hd + 0.5).astype(np.int64)
            return Located(i.reshape(poses.shape[0], -1), j.reshape(poses.shape[0], -1))
        m, inr, delta = model.geometry(X, poses)
        i = np.minimum((m * self._inv_hm + 0.5).astype(np.int64), self._zero - 1)
        if self.model.silent:
            np.copyto(i, self._zero, where=~inr)
        j = ((delta + np.pi) * self._inv_hd + 0.5).astype(np.int64)
        return Located(i, j)

    def reached(self, loc: Located) -> slice:
        """The rss nodes some in-range particle gives mass above 1e-12 (a contiguous run)."""
        i = loc.i[loc.i < self._zero]
        if i.size == 0:
            return slice(0, 0)
        q = np.flatnonzero((self._span[1] >= i.min()) & (self._span[0] <= i.max()))
        return slice(int(q[0]), int(q[-1]) + 1) if q.size else slice(0, 0)

    def rows(self, loc: Located, cols: slice = slice(None)):
        """The rule's rows: ``Pr : (P, N, Qr)`` (rss nodes ``cols``), ``Pb : (P, N, Qb)``, the
        no-detection probability ``nd`` and the entropy ``Hc`` of each particle's outcome
        under the rule, ``(P, N)`` each.

        Hc = -sum_qr w_q v_r Pr_q Pb_r log(Pr_q Pb_r) - nd log nd = H~r S~b + H~b S~r + h(nd).
        """
        c0, c1, _ = cols.indices(self.Qr)
        # the tables are C-ordered: ndarray.take along axis 0 copies whole rows, 5x faster
        # than fancy indexing here
        r = self.RX.take(loc.i, axis=0)
        b = self.BX.take(loc.j, axis=0)
        nd = _clip(1.0 - r[..., 2] * b[..., 2], 0.0, 1.0)
        Hc = r[..., 1] * b[..., 0] + b[..., 1] * r[..., 0] - xlogy(nd, nd)
        return r[..., 3 + c0 : 3 + c1], b[..., 3:], nd, Hc

    def no_detection(self, loc: Located) -> np.ndarray:
        """P(no detection | r_n), ``(P, N)``: 1 - P(in range, rss >= 0) P(in view), in float32;
        compiled (one pass, the same float32 operations) where ``_jit.enabled()``."""
        f32 = np.float32
        if _jit.enabled() and loc.i.ndim == 2 and self._Rd.dtype == self._Bd.dtype == f32:
            from lmswarm.model import cell_kernels as ck

            return ck.no_detection(loc.i, loc.j, self._Rd, self._Bd)
        sr, sb = self._Rd.take(loc.i), self._Bd.take(loc.j)
        return _clip(1.0 - sr * sb, 0.0, 1.0)

    def sample(
        self, loc: Located, anc: np.ndarray, U: np.ndarray, nd: np.ndarray | None = None
    ) -> np.ndarray:
        """Outcomes drawn at each pose from particles ``anc : (S,)`` with uniforms ``U``.

        ``U : (P, S, 3)`` (or ``(1, S, 3)``: the same at every pose): detection with
        probability P(det | r); then, by inverse CDF, the rss from N(m, sigma^2) given
        rss >= 0 and the relative bearing delta + w given |delta + w| <= phi_fov (eqs.
        4-8), quantized (eq. 20): O(1) per draw whatever L.
        Returns ``(P, S)`` ints (``L*L`` for no detection). ``nd`` is :meth:`no_detection`
        of ``loc`` (or the ``nd`` of :meth:`rows`, the same values) when the caller has it.
        """
        model, L = self.model, self.L
        if _jit.enabled() and nd is None:  # the same values, the elementwise steps compiled
            P, S = loc.i.shape[0], anc.size
            segs = np.array([[0, P, S, 1, 0, 3 * S if U.shape[0] > 1 else 0]], dtype=np.int64)
            u = np.ascontiguousarray(U, dtype=float).reshape(-1)
            return self.draws(loc, np.asarray(anc, dtype=np.int64), u, segs, P * S, S)
        a_loc = loc.take((slice(None), anc))
        nd_a = self.no_detection(a_loc) if nd is None else nd.take(anc, axis=1)
        det = U[..., 0] < 1.0 - nd_a
        m, lo = self._m_row.take(a_loc.i), self._lo_row.take(a_loc.i)  # the rows' m, delta
        delta, G0, G1 = (T.take(a_loc.j) for T in self._delta_row)
        s = model.cfg.sigma_rss
        rss = m + s * ndtri(np.minimum(lo + U[..., 1] * (1.0 - lo), 1.0))  # eq. 4, rss >= 0
        a = _clip(rss * (L / model.rss_max), 0, L - 1).astype(np.int64)  # eq. 20
        w = model.G_inverse(G0 + U[..., 2] * (G1 - G0))  # eq. 7, in view
        b = _clip((delta + w + model.fov) * (L / (2 * model.fov)), 0, L - 1).astype(np.int64)
        return np.where(det, a * L + b, L * L)

    def draws(
        self, loc: Located, anc: np.ndarray, u: np.ndarray, segs: np.ndarray, D: int, S: int
    ) -> np.ndarray:
        """:meth:`sample`'s outcomes for many groups of poses at once, compiled
        (:func:`~lmswarm.model.cell_kernels.draw_args`: ``segs : (G, 6)`` rows ``(r0, r1, ns,
        th, ub, us)``, ``D`` draws in all): the located rows ``r0 <= r < r1`` each draw ``ns``
        outcomes, the s-th from particle ``anc[s * th]`` with the uniforms ``u[ub + (r - r0) us
        + 3 s :][:3]`` (``u`` flat, float64), as :meth:`sample` draws them (the same values bit
        for bit: scipy's ndtri and G_inverse's np.interp values, on every draw at once). Returns
        ``(rows of loc, S)`` ints, row r's s-th outcome at ``[r, s]``, 0 past its ``ns``."""
        from lmswarm.model import cell_kernels as ck

        model, L = self.model, self.L
        det, x, y, m, delta = ck.draw_args(loc.i, loc.j, anc, u, segs, D, *self._draw_rows)
        nt, w = ndtri(x), model.G_inverse(y)
        ca, cb = L / model.rss_max, L / (2 * model.fov)
        rows = loc.i.shape[0]
        return ck.draw_cells(
            det, m, nt, w, delta, segs, rows, S, model.cfg.sigma_rss, ca, model.fov, cb, L
        )

    def lik(self, loc: Located, o: np.ndarray, nd: np.ndarray | None = None) -> np.ndarray:
        """p(o_ps | r_n) for outcomes ``o : (P, S)`` at the located poses: ``(P, S, N)``.

        ``nd`` is :meth:`no_detection` of ``loc`` when the caller has it already.
        """
        L = self.L
        det = o < L * L
        a, b = np.divmod(np.where(det, o, 0)[:, :, None], L)  # the cell (0, 0) for NO_DET
        pr = self._Rf.take((loc.i * L)[:, None, :] + a)  # (P, S, N)
        pb = self._Bf.take((loc.j * L)[:, None, :] + b)
        nd = self.no_detection(loc) if nd is None else nd
        np.multiply(pr, pb, out=pr)
        if nd.dtype != pr.dtype:
            return np.where(det[..., None], pr, nd[:, None, :])
        np.copyto(pr, nd[:, None, :], where=~det[..., None])  # in place of np.where
        return pr
