"""The filter's likelihood as one compiled loop (eqs. 4-8, 19-21): the fusion's kernel.

:meth:`SeekerModel.prob <lmswarm.model.seeker.SeekerModel.prob>` and ``loglik`` form the
likelihood of M measurements at N particles as some 40 numpy calls on ``(M, N)`` arrays;
the filter calls them about 1,400 times a replicate (each MH sweep scores its proposals
against the whole history), so most of a fusion is numpy's per-call cost and the
temporaries' memory traffic. :func:`pair_loglik` is the same arithmetic per pair, in the
same order, in one loop over particles and measurements (compiled by numba, ``_jit``):

* a pair out of range (``beyond_range = "silent"``) is decided by its squared distance
  alone (no hypot, no logarithm): a detection there has probability 0, so log max(0, floor),
  a no detection probability 1, log 1 = 0, which adds nothing;
* each particle's sum is formed measurement by measurement in the order numpy's reduction
  over the measurement axis takes them (``loglik`` reduces an F-ordered ``(N, M)`` array:
  left to right), chunk by chunk (``bounds``), and a particle stops once its sum is below
  its bar ``t`` (the MH moves' bound, :meth:`ParticleFilter._history_loglik`), as the numpy
  path stops it at the end of the chunk.

The floating-point operations are numpy's, operation for operation, but for the distance
(the square root of dx^2 + dy^2, where numpy takes hypot: the same value within an ulp) and
the elementary functions, which differ in their last bit (numpy's SIMD log, log1p and
arctan2 against the C library's, scipy's ndtr against ``erf``/``erfc``), so the
log-likelihoods agree within 1e-12 relative (``tests/test_fusion_kernel.py``), not bit for
bit. A detection whose rss cell alone has mass below floor / 2 scores log floor without its
bearing (its probability is below the floor whatever the bearing). ``LMSWARM_KERNELS=numpy``
runs today's numpy path.

Around the kernel, the filter's glue in one call each, the same operations as the numpy
steps they replace (bit for bit, ``tests/test_fusion_kernel.py``): :func:`fuse_batch`
(update's first reading of a batch), :func:`mh_sweep` (an MH sweep once its proposals are
drawn), :func:`ancestors` (``resampling._inverse_cdf``); and :func:`in_range` (the
planner's pairs in range) with the C library's hypot inline (:func:`_hypot`).
"""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np

from lmswarm import _jit

__all__ = [
    "ancestors",
    "batch_prob",
    "ess_line",
    "fuse_batch",
    "history",
    "hypot_is_the_c_librarys",
    "in_range",
    "mh_scores",
    "mh_sweep",
    "pair_loglik",
    "pair_prob",
    "warm",
]

_SQRT1_2 = math.sqrt(0.5)
_THREE_PI = 3 * np.pi
_TWO_PI = 2 * np.pi
_LN10 = math.log(10.0)
_HALF_PI = 0.5 * math.pi
# atan(i / 8), i = 0..8: the nodes of the kernel's arctangent (a constant array to numba)
_ATAN_NODES = np.array([math.atan(i / 8.0) for i in range(9)])

# numba compiles a kernel's call of another kernel from the callee's numba dispatcher, read
# from this module's globals when the caller is first compiled: :func:`_bind` sets these
_hypot_nb: Any = None
_kernel_nb: Any = None
_batch_stats_nb: Any = None
_ess_line_nb: Any = None
_below_nb: Any = None


@_jit.njit
def _kernel(  # noqa: PLR0912, PLR0915 (one loop, numba compiles it whole)
    X: np.ndarray,
    poses: np.ndarray,
    cells: np.ndarray,
    det: np.ndarray,
    chunks: np.ndarray,
    t: np.ndarray,
    par: np.ndarray,
    GdG: np.ndarray,
    p_out: np.ndarray,
    ll: np.ndarray,
    alive: np.ndarray,
) -> None:
    """The pairs of ``X : (N, 3)`` and ``poses : (M, 3)`` with outcome cells ``cells : (4,
    M)`` (rss lo, hi, bearing lo, hi) and detection flags ``det : (M,)``.

    ``par`` = (range_max, mu, sigma_rss, silent, floor, log floor, 1 / h of the G table),
    ``GdG : (n, 2)`` the G table's values and differences side by side (:func:`_G_table`).
    With ``p_out : (N, M)`` (not empty) writes P(o_m | r_n) there; otherwise adds to
    ``ll : (N,)`` the sum of log max(P, floor) over each chunk of measurements
    ``chunks[c, 0]:chunks[c, 1]`` in turn, and clears ``alive[n]`` (stopping row n) when a
    chunk leaves ``ll[n] < t[n]``.
    """
    R, mu, s, silent, floor, log_floor, inv_h = (
        par[0],
        par[1],
        par[2],
        par[3] != 0.0,
        par[4],
        par[5],
        par[6],
    )
    R2 = (R * R) * (1.0 + 1e-9)
    top = GdG.shape[0] - 1
    write = p_out.shape[0] > 0
    N, n_chunks = X.shape[0], chunks.shape[0]
    for n in range(N):
        if not alive[n]:
            continue
        x, y, al = X[n, 0], X[n, 1], X[n, 2]
        for c in range(n_chunks):
            acc = 0.0
            for m in range(chunks[c, 0], chunks[c, 1]):
                dx = x - poses[m, 0]
                dy = y - poses[m, 1]
                d2 = dx * dx + dy * dy
                # out of range: first on the squared distance, then on the distance itself
                out = silent and d2 >= R2
                dist = 0.0
                if not out:
                    dist = math.sqrt(d2)  # hypot's value within an ulp, at a tenth of its cost
                    out = silent and not dist < R
                if out:
                    if write:
                        p_out[n, m] = 0.0 if det[m] else 1.0
                    elif det[m]:
                        acc += log_floor
                        if not ll[n] + acc >= t[n]:
                            break
                    continue
                g = max(R - dist, 0.0)  # eq. 5
                # eq. 4, mu log1p(g / alpha) / ln 10, with log1p(z) = log(1 + z) z / ((1 + z)
                # - 1) (exact to 2 ulps given log's rounding; the C library's log1p costs
                # three times a log here)
                z = g / al
                w = 1.0 + z
                l1p = z if w == 1.0 else math.log(w) * (z / (w - 1.0))
                mr = mu * l1p / _LN10
                # cell mass: ndtr((m - lo) / s) - ndtr((m - hi) / s) (eq. 21)
                # ndtr branch for branch as scipy forms it (0.5 + 0.5 erf(x) near 0, 1 - 0.5
                # erfc(|x|) above, x = a / sqrt 2) with the C library's erf and erfc: near 1
                # its rounding is then scipy's almost always, so a difference of two values
                # near 1 (a cell far below m) is today's
                pr = 0.0
                for k in range(2):
                    if k == 1 and not cells[1, m] < np.inf:
                        break  # ndtr(-inf) = 0: the open top of NO_DET's cell
                    xe = ((mr - cells[k, m]) / s) * _SQRT1_2
                    if xe >= 6.0:  # 0.5 erfc(6) = 1.1e-17 < 2^-54: 1 - it rounds to 1
                        q = 1.0
                    elif xe <= -28.0:  # erfc(28) underflows to 0
                        q = 0.0
                    elif abs(xe) < 1.0:
                        q = 0.5 + 0.5 * math.erf(xe)
                    else:
                        q = 0.5 * math.erfc(abs(xe))
                        if xe > 0:
                            q = 1.0 - q
                    pr = q if k == 0 else pr - q
                if det[m] and not write and pr < 0.5 * floor:
                    # a detection in a cell this far from m: P = pr pb < floor whatever the
                    # bearing (pb <= 1), so its term is log floor (no arctan2 needed)
                    acc += log_floor
                    if not ll[n] + acc >= t[n]:
                        break
                    continue
                # eq. 6: atan2(dy, dx) within 2 ulps (as numpy's and the C library's differ)
                # at half the C library's cost: the octant's ratio r = min / max of |dx|,
                # |dy| in [0, 1], its nearest node c = i / 8, atan r = atan c + atan u with
                # u = (r - c) / (1 + r c), |u| <= 1/16, whose series to u^15 is exact to
                # 1e-19 relative; then the octant's reflections
                ax, ay = abs(dx), abs(dy)
                if ax > 0.0 or ay > 0.0:
                    swap = ay > ax
                    if swap:
                        ax, ay = ay, ax
                    i8 = int(ay / ax * 8.0 + 0.5)
                    c8 = i8 * 0.125
                    u = (ay - c8 * ax) / (ax + c8 * ay)
                    zz = u * u
                    sr = -1.0 / 15.0
                    sr = sr * zz + 1.0 / 13.0
                    sr = sr * zz - 1.0 / 11.0
                    sr = sr * zz + 1.0 / 9.0
                    sr = sr * zz - 1.0 / 7.0
                    sr = sr * zz + 1.0 / 5.0
                    sr = sr * zz - 1.0 / 3.0
                    th = _ATAN_NODES[i8] + (u + u * (zz * sr))
                    if swap:
                        th = _HALF_PI - th
                    if dx < 0.0:
                        th = math.pi - th
                    th = math.copysign(th, dy)
                else:
                    th = math.atan2(dy, dx)  # the signed zeros' conventions
                delta = th - poses[m, 2]  # wrapped to (-pi, pi]
                if delta > np.pi:
                    delta -= _TWO_PI
                if delta <= -np.pi:
                    delta += _TWO_PI
                # bearing mass: G(bhi - delta) - G(blo - delta), G the wrapped noise's CDF
                gv = 0.0
                for k in range(2):
                    xg = cells[3 - k, m] - delta
                    sh = 0.0
                    if xg >= _THREE_PI or xg <= -_THREE_PI:
                        sh = math.floor((xg + np.pi) / _TWO_PI)
                        xg = xg - _TWO_PI * sh
                    u = (xg + _THREE_PI) * inv_h
                    i = min(max(int(u), 0), top)
                    v = sh + (GdG[i, 0] + (u - i) * GdG[i, 1])
                    gv = v if k == 0 else gv - v
                pdet = pr * gv
                p = pdet if det[m] else 1.0 - pdet
                p = min(max(p, 0.0), 1.0)
                if write:
                    p_out[n, m] = p
                    continue
                acc += math.log(max(p, floor))
                # terms are <= 0, so the sum at the chunk's end is at most ll + acc: a row
                # below its bar now is below it there (rounding is monotone) and stops here
                if not ll[n] + acc >= t[n]:
                    break
            if write:
                continue
            ll[n] += acc
            if not ll[n] >= t[n]:
                alive[n] = False
                break


_HYPOT_BIG = 2.0**511  # glibc's hypot scales beyond these (LARGE_VAL, TINY_VAL, EPS)
_HYPOT_TINY = 2.0**-511
_HYPOT_EPS = 2.0**-54


@_jit.njit
def _hypot(x: float, y: float) -> float:
    """hypot(x, y) as the C library here forms it (glibc >= 2.35, its non-FMA kernel: the
    square root of ax^2 + ay^2 corrected by one Newton step on the error terms, Borges
    2019), with its two cases as a select instead of a branch: 4-5 ns against its 16-18 ns
    call, the same value bit for bit (:func:`hypot_is_the_c_librarys` checks it before
    :func:`in_range` uses it; ``tests/test_fusion_kernel.py`` on 10^7 pairs). Huge, tiny,
    very unequal and non-finite arguments are the library's own call."""
    x, y = abs(x), abs(y)
    ax, ay = (y, x) if x < y else (x, y)  # as glibc orders them: a NaN falls to the call
    if ax > _HYPOT_BIG or ay < _HYPOT_TINY or not ay > ax * _HYPOT_EPS:
        return math.hypot(x, y)
    h = math.sqrt(ax * ax + ay * ay)
    d1 = h - ay  # h <= 2 ay: the two sides' terms
    s1 = ax * (2.0 * d1 - ax) + (d1 - 2.0 * (ax - ay)) * d1
    d2 = h - ax  # else
    s2 = 2.0 * d2 * (ax - 2.0 * ay) + ((4.0 * d2 - ay) * ay + d2 * d2)
    return h - (s1 if h <= 2.0 * ay else s2) / (2.0 * h)


@_jit.njit
def _hypot_pairs(x: np.ndarray, y: np.ndarray, out: np.ndarray, lib: np.ndarray) -> None:
    """:func:`_hypot` and the C library's hypot of each pair, into ``out`` and ``lib``."""
    for i in range(x.size):
        out[i] = _hypot_nb(x[i], y[i])
        lib[i] = math.hypot(x[i], y[i])


_hypot_ok: list[bool] = []


def hypot_is_the_c_librarys() -> bool:
    """Whether :func:`_hypot` gives numpy's ``np.hypot`` (the C library's) bit for bit on a
    fixed sample: 200,000 pairs at the scales of a swarm's geometry and over the whole
    exponent range, equal, nearly equal and very unequal pairs, zeros, infinities and NaN
    (checked once per process; where it does not, :func:`in_range` calls the library)."""
    if not _hypot_ok:
        rng = np.random.default_rng(20261221)
        n = 25_000
        u = rng.uniform(-1.0, 1.0, n)
        xs = [
            rng.uniform(-2000.0, 2000.0, n),
            rng.standard_normal(n) * 10.0 ** rng.uniform(-8.0, 8.0, n),
            u,
            np.ldexp(rng.uniform(0.5, 1.0, n), rng.integers(-1070, 1024, n)),
        ]
        ys = [
            rng.uniform(-2000.0, 2000.0, n),
            rng.standard_normal(n) * 10.0 ** rng.uniform(-8.0, 8.0, n),
            u * (1.0 + rng.standard_normal(n) * 1e-8),
            np.ldexp(rng.uniform(0.5, 1.0, n), rng.integers(-1070, 1024, n)),
        ]
        edge = np.array([0.0, -0.0, 1.0, np.inf, -np.inf, np.nan, 5e-324, 1.8e308, 3.0, 4.0])
        x = np.concatenate([*xs, *ys, np.repeat(edge, edge.size)])
        y = np.concatenate([*ys, *xs, np.tile(edge, edge.size)])
        out, lib = np.empty_like(x), np.empty_like(x)
        _hypot_pairs(x, y, out, lib)
        with np.errstate(over="ignore"):
            ref = np.hypot(x, y)
        _hypot_ok.append(
            bool(np.array_equal(out.view(np.int64), ref.view(np.int64)))
            and bool(np.array_equal(lib.view(np.int64), ref.view(np.int64)))
        )
    return _hypot_ok[0]


@_jit.njit
def _near(
    X: np.ndarray,
    poses: np.ndarray,
    R: float,
    R2: float,
    k: np.ndarray,
    dist: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    inline: bool,
) -> int:
    """:meth:`SeekerModel.in_range <lmswarm.model.seeker.SeekerModel.in_range>` in one loop:
    writes the pairs closer than ``R`` (their flat index into ``(P, N)``, distance, dx, dy) to
    the front of ``k``, ``dist``, ``dx``, ``dy`` (``(P N,)`` each) in index order and returns
    how many. The same operations as the numpy path (the squared distance below ``R2`` first,
    then the C library's hypot, which numpy calls too: :func:`_hypot` where ``inline``), so
    the same pairs and values."""
    N, n_near = X.shape[0], 0
    for p in range(poses.shape[0]):
        px, py = poses[p, 0], poses[p, 1]
        for n in range(N):
            ddx = X[n, 0] - px
            ddy = X[n, 1] - py
            if ddx * ddx + ddy * ddy < R2:
                d = _hypot_nb(ddx, ddy) if inline else math.hypot(ddx, ddy)
                if d < R:
                    k[n_near] = p * N + n
                    dist[n_near] = d
                    dx[n_near] = ddx
                    dy[n_near] = ddy
                    n_near += 1
    return n_near


def in_range(model, X: np.ndarray, poses: np.ndarray):
    """``model.in_range(X, poses)`` compiled: the same ``k``, ``dist``, ``dx``, ``dy``."""
    X = np.ascontiguousarray(X, dtype=float)
    P = _poses(poses)
    size = P.shape[0] * X.shape[0]
    k, dist = np.empty(size, dtype=np.int64), np.empty(size)
    dx, dy = np.empty(size), np.empty(size)
    R = float(model.cfg.range_max)
    _bind()
    n = _near(X, P, R, (R * R) * (1.0 + 1e-9), k, dist, dx, dy, hypot_is_the_c_librarys())
    return k[:n], dist[:n], dx[:n], dy[:n]


@_jit.njit
def _batch_stats(
    p: np.ndarray,
    floor: float,
    W: np.ndarray,
    floored: np.ndarray,
    ll: np.ndarray,
    pred: np.ndarray,
) -> None:
    """What ``ParticleFilter.update`` reads of a batch's ``p : (N, M)`` with weights ``W :
    (N,)``: whether each measurement is at or below ``floor`` for every particle (``floored :
    (M,)``), each particle's sum of log max(p, floor) (``ll : (N,)``, left to right) and the
    predictive sum_n W_n p_nm (``pred : (M,)``)."""
    N, M = p.shape
    for m in range(M):
        floored[m] = True
        pred[m] = 0.0
    for n in range(N):
        acc = 0.0
        for m in range(M):
            v = p[n, m]
            if not v <= floor:
                floored[m] = False
            acc += math.log(max(v, floor))
            pred[m] += W[n] * v
        ll[n] = acc


def batch_prob(model, X, poses, outcomes, floor: float, W: np.ndarray):
    """:func:`pair_prob` and, from it in one more loop, whether each measurement is floored
    for every particle ``(M,)``, the log-likelihood of the batch ``(N,)`` and the predictive
    probability of each measurement ``(M,)`` under the weights ``W : (N,)``."""
    p = pair_prob(model, X, poses, outcomes)
    N, M = p.shape
    floored, ll, pred = np.empty(M, dtype=np.bool_), np.empty(N), np.empty(M)
    _batch_stats(p, float(floor), np.ascontiguousarray(W, dtype=float), floored, ll, pred)
    return p, floored, ll, pred


@_jit.njit
def ess_line(lw: np.ndarray, ll: np.ndarray, c: float, hi: float, thr: float, n_iter: int) -> float:
    """The fusion's effective sample size in one loop: of the log-weights ``lw + c ll``
    (``n_iter = 0``), or (``n_iter > 0``) the lower end after ``n_iter`` bisection steps on
    (0, ``hi``] for ESS(lw + delta ll) >= ``thr`` (``ParticleFilter._bisect``). Each ESS is
    ``resampling.ess_of``'s operations with the C library's exp and its sums left to right:
    within a few ulps of numpy's, so a bisection step turns the other way only where the ESS
    is that close to ``thr``."""
    N = lw.size
    a = np.empty(N)
    lo = 0.0
    for _ in range(max(n_iter, 1)):
        mid = c if n_iter == 0 else 0.5 * (lo + hi)
        top = -np.inf
        for n in range(N):
            a[n] = lw[n] + mid * ll[n] if mid != 0.0 else lw[n]  # (0 x -inf is NaN)
            top = max(top, a[n])
        s1, s2 = 0.0, 0.0
        for n in range(N):
            w = math.exp(a[n] - top)
            s1 += w
            s2 += w * w
        ess = s1 * s1 / s2
        if n_iter == 0:
            return ess
        if ess >= thr:
            lo = mid
        else:
            hi = mid
    return lo


def _constants(model, floor: float) -> np.ndarray:
    """``par`` of :func:`_kernel` for ``model`` and ``floor`` (cached on the model)."""
    cache = model.__dict__.setdefault("_fusion_par", {})
    par = cache.get(floor)
    if par is None:
        c = model.cfg
        with np.errstate(divide="ignore"):
            log_floor = float(np.log(np.float64(floor)))
        par = np.array(
            [c.range_max, c.mu, c.sigma_rss, float(model.silent), floor, log_floor, model._inv_h]
        )
        cache[floor] = par
    return par


def _G_table(model) -> np.ndarray:
    """The model's G table for the kernel, ``(n, 2)``: ``_Gx[i]`` and ``_dGx[i]`` in one row,
    so an interpolation reads one cache line, not two (cached on the model)."""
    GdG = model.__dict__.get("_fusion_G")
    if GdG is None:
        GdG = model._fusion_G = np.column_stack([model._Gx[:-1], model._dGx])
    return GdG


def _cells(model, outcomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cells ``(4, M)`` of ``outcomes : (M,)`` (:attr:`SeekerModel._cells`) and their
    detection flags ``(M,)``."""
    o = np.asarray(outcomes, dtype=np.int64).reshape(-1)
    return _cell_table(model).take(o, axis=1), o != model.NO_DET


def _poses(poses: np.ndarray) -> np.ndarray:
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    return P if P.flags.c_contiguous else np.ascontiguousarray(P)


def pair_prob(model, X: np.ndarray, poses: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
    """P(o_m | r_n, pose_m), ``(N, M)``: :meth:`SeekerModel.prob` in one compiled loop."""
    X = np.ascontiguousarray(X, dtype=float)
    P = _poses(poses)
    cells, det = _cells(model, outcomes)
    N, M = len(X), P.shape[0]
    out = np.empty((N, M))
    one = np.zeros(N)
    alive = np.ones(N, dtype=np.bool_)
    chunks = np.array([[0, M]])
    par = _constants(model, 0.0)
    _kernel(X, P, cells, det, chunks, one, par, _G_table(model), out, one, alive)
    return out


def pair_loglik(
    model,
    X: np.ndarray,
    poses: np.ndarray,
    outcomes: np.ndarray,
    floor: float,
    chunks: list[slice] | None = None,
    t: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """sum_m log max(P(o_m | r_n), floor) for ``X : (N, 3)``, chunk by chunk, and which rows
    kept it at or above ``t : (N,)`` after every chunk (a row dropped keeps a partial sum).

    ``chunks`` are slices (step 1) of the measurements, summed in the order given (e.g.
    newest first, :func:`~lmswarm.estimation.filter._newest_first`; default: one chunk, all
    of them), ``t`` defaults to -inf (no bar). Returns ``ll : (N,)`` and ``alive : (N,)``.
    """
    X = np.ascontiguousarray(X, dtype=float)
    P = _poses(poses)
    cells, det = _cells(model, outcomes)
    M = P.shape[0]
    ch = _chunk_bounds(chunks, M)
    N = len(X)
    tt = np.full(N, -np.inf) if t is None else np.ascontiguousarray(t, dtype=float)
    ll = np.zeros(N)
    alive = np.ones(N, dtype=np.bool_)
    par = _constants(model, floor)
    _kernel(X, P, cells, det, ch, tt, par, _G_table(model), np.empty((0, 0)), ll, alive)
    return ll, alive


def _chunk_bounds(chunks: list[slice] | None, M: int) -> np.ndarray:
    """``chunks`` (slices of step 1 of ``M`` measurements; None: one chunk, all of them) as
    the kernel's ``(C, 2)`` bounds."""
    if chunks is None:
        return np.array([[0, M]], dtype=np.int64)
    return np.array([ch.indices(M)[:2] for ch in chunks], dtype=np.int64).reshape(-1, 2)


def history(model, poses: np.ndarray, outcomes: np.ndarray, chunks: list[slice] | None = None):
    """What :func:`mh_scores` reads of a measurement history ``poses : (B, 3)``, ``outcomes :
    (B,)``, made once per history (the filter keeps it until its next fusion): the poses
    C-ordered, the cells and detection flags (:func:`_cells`) and the chunks' bounds (as
    :func:`pair_loglik` takes ``chunks``)."""
    cells, det = _cells(model, outcomes)
    return _poses(poses), cells, det, _chunk_bounds(chunks, det.size)


def mh_scores(
    model,
    Xp: np.ndarray,
    ok: np.ndarray,
    batch,
    hist,
    floor: float,
    base: np.ndarray,
    phi: float,
    ll_new: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One MH sweep's scores of the proposals ``Xp : (N, 3)`` in the support ``ok : (N,)``
    (``ParticleFilter._resample_move``), in two calls of the kernel on the whole cloud (rows
    out of the support skipped, not copied out): the batch's log-likelihood ``llnp`` (0 out
    of the support, or with no batch), the bar t = ``base`` + phi (ll_new - llnp) (``base`` =
    log u + ll), the history's bounded log-likelihood ``llp`` (:func:`pair_loglik` with the
    chunks and bars ``t``) and the acceptances ``acc`` = in the support, kept, llp > t.
    ``batch`` and ``hist`` are :func:`history` of the batch (one chunk) and of the history.
    Row for row the operations of ``pair_loglik`` on the rows in the support, so the same
    values. Returns ``llp``, ``llnp``, ``acc``, ``(N,)`` each."""
    Xp = np.ascontiguousarray(Xp, dtype=float)
    N = Xp.shape[0]
    par = _constants(model, floor)
    G = _G_table(model)
    empty = np.empty((0, 0))
    llnp = np.zeros(N)
    if batch[2].size:
        P, cells, det, ch = batch
        _kernel(Xp, P, cells, det, ch, np.full(N, -np.inf), par, G, empty, llnp, ok.copy())
    t = base + phi * (ll_new - llnp)
    llp = np.zeros(N)
    acc = ok.copy()
    P, cells, det, chunks = hist
    _kernel(Xp, P, cells, det, chunks, t, par, G, empty, llp, acc)
    acc &= llp > t
    return llp, llnp, acc


def _bind() -> None:
    """Set the dispatchers the compound kernels call (once per process, before the first
    call of any of them)."""
    global _hypot_nb, _kernel_nb, _batch_stats_nb, _ess_line_nb, _below_nb  # noqa: PLW0603
    if _kernel_nb is None:  # (numba reads them as globals)
        _below_nb = cast(Any, _below).dispatcher()
        _hypot_nb = cast(Any, _hypot).dispatcher()
        _batch_stats_nb = cast(Any, _batch_stats).dispatcher()
        _ess_line_nb = cast(Any, ess_line).dispatcher()
        _kernel_nb = cast(Any, _kernel).dispatcher()


def _cell_table(model) -> np.ndarray:
    """The model's outcome cells ``(4, n_outcomes)`` (:attr:`SeekerModel._cells` stacked;
    cached on the model)."""
    table = model.__dict__.get("_fusion_cells")
    if table is None:
        table = model._fusion_cells = np.stack(model._cells)
    return table


@_jit.njit
def _fuse_batch(
    X: np.ndarray,
    poses: np.ndarray,
    table: np.ndarray,
    outcomes: np.ndarray,
    no_det: int,
    par: np.ndarray,
    GdG: np.ndarray,
    W: np.ndarray,
    lw: np.ndarray,
    ll: np.ndarray,
    floor: float,
    recovery_p: float,
    ll_new: np.ndarray,
    lw1: np.ndarray,
    ll1: np.ndarray,
    floored: np.ndarray,
    pred: np.ndarray,
) -> tuple[float, int, bool, bool]:
    """What ``ParticleFilter.update`` computes of a batch before it tempers, in one call:
    :func:`batch_prob`'s loops (the cells gathered as :func:`_cells` takes them, the
    probabilities of :func:`pair_prob`, then :func:`_batch_stats`: ``floored``, ``ll_new``,
    ``pred``), then the first stage's log-weights ``lw1 = lw + 1.0 ll_new``, the history's
    ``ll1 = ll + ll_new`` and ESS(lw1) (:func:`ess_line`, as ``resampling.ess_of``). Returns
    the ESS, the number floored, whether any measurement is floored or has ``pred <
    recovery_p`` (update's candidates for the predictive check) and False where an outcome
    is not an index of ``table`` (nothing else is then written)."""
    N, M, n_cells = X.shape[0], outcomes.size, table.shape[1]
    cells = np.empty((4, M))
    det = np.empty(M, dtype=np.bool_)
    for m in range(M):
        o = outcomes[m]
        if o < -n_cells or o >= n_cells:
            return 0.0, 0, False, False
        j = o + n_cells if o < 0 else o  # np.take's negative indices
        for k in range(4):
            cells[k, m] = table[k, j]
        det[m] = o != no_det
    chunks = np.zeros((1, 2), dtype=np.int64)
    chunks[0, 1] = M
    p = np.empty((N, M))
    one = np.zeros(N)
    _kernel_nb(X, poses, cells, det, chunks, one, par, GdG, p, one, np.ones(N, dtype=np.bool_))
    _batch_stats_nb(p, floor, W, floored, ll_new, pred)
    n_floored, bad = 0, False
    for m in range(M):
        n_floored += floored[m]
        bad = bad or floored[m] or pred[m] < recovery_p
    for n in range(N):
        lw1[n] = lw[n] + 1.0 * ll_new[n]
        ll1[n] = ll[n] + ll_new[n]
    return _ess_line_nb(lw1, lw1, 0.0, 0.0, 0.0, 0), n_floored, bad, True


def fuse_batch(
    model,
    X: np.ndarray,
    poses: np.ndarray,
    outcomes: np.ndarray,
    floor: float,
    W: np.ndarray,
    lw: np.ndarray,
    ll: np.ndarray,
    recovery_p: float,
):
    """``ParticleFilter.update``'s first reading of a batch ``poses : (M, 3)``, ``outcomes :
    (M,)`` by the cloud ``X : (N, 3)`` with weights ``W``, log-weights ``lw`` and history
    log-likelihoods ``ll`` (``(N,)`` each), in one compiled call (:func:`_fuse_batch`):
    the values of :func:`batch_prob` and of the numpy steps after it, bit for bit. Returns
    ``ll_new``, ``lw1 = lw + 1.0 ll_new``, ``ll1 = ll + ll_new`` (``(N,)``), ``floored``,
    ``pred`` (``(M,)``), ESS(lw1), the number floored and whether any measurement is a
    candidate for the predictive check (floored, or ``pred < recovery_p``)."""
    X = np.ascontiguousarray(X, dtype=float)
    P = _poses(poses)
    o = np.ascontiguousarray(outcomes, dtype=np.int64).reshape(-1)
    N, M = X.shape[0], o.size
    ll_new, lw1, ll1 = np.empty(N), np.empty(N), np.empty(N)
    floored, pred = np.empty(M, dtype=np.bool_), np.empty(M)
    table = _cell_table(model)
    _bind()
    ess, n_floored, bad, valid = _fuse_batch(
        X,
        P,
        table,
        o,
        int(model.NO_DET),
        _constants(model, 0.0),
        _G_table(model),
        np.ascontiguousarray(W, dtype=float),
        np.ascontiguousarray(lw, dtype=float),
        np.ascontiguousarray(ll, dtype=float),
        float(floor),
        float(recovery_p),
        ll_new,
        lw1,
        ll1,
        floored,
        pred,
    )
    if not valid:
        table.take(o, axis=1)  # raises the IndexError np.take raises
    return ll_new, lw1, ll1, floored, pred, ess, int(n_floored), bool(bad)


@_jit.njit
def _mh_sweep(
    U: np.ndarray,
    Up: np.ndarray,
    Xp: np.ndarray,
    ll: np.ndarray,
    ll_new: np.ndarray,
    log_u: np.ndarray,
    phi: float,
    box: np.ndarray,
    bP: np.ndarray,
    bcells: np.ndarray,
    bdet: np.ndarray,
    bch: np.ndarray,
    hP: np.ndarray,
    hcells: np.ndarray,
    hdet: np.ndarray,
    hch: np.ndarray,
    par: np.ndarray,
    GdG: np.ndarray,
) -> int:
    """One MH sweep after its proposals are drawn, in one call: the support test of ``Up``
    (``ParticleFilter._in_support``'s comparisons, ``box`` = (area, log alpha min, max)),
    :func:`mh_scores`'s two kernel calls and bar, and the accepted moves written in place
    (``U[acc], ll[acc], ll_new[acc] = Up[acc], llp[acc], llnp[acc]``). Returns how many
    were accepted."""
    N = U.shape[0]
    a, la0, la1 = box[0], box[1], box[2]
    ok = np.empty(N, dtype=np.bool_)
    for n in range(N):
        ok[n] = abs(Up[n, 0]) <= a and abs(Up[n, 1]) <= a and Up[n, 2] >= la0 and Up[n, 2] <= la1
    empty = np.empty((0, 0))
    llnp = np.zeros(N)
    if bdet.size:
        _kernel_nb(Xp, bP, bcells, bdet, bch, np.full(N, -np.inf), par, GdG, empty, llnp, ok.copy())
    t = np.empty(N)
    for n in range(N):
        t[n] = (log_u[n] + ll[n]) + phi * (ll_new[n] - llnp[n])
    llp = np.zeros(N)
    acc = ok.copy()
    _kernel_nb(Xp, hP, hcells, hdet, hch, t, par, GdG, empty, llp, acc)
    n_acc = 0
    for n in range(N):
        if acc[n] and llp[n] > t[n]:
            for i in range(3):
                U[n, i] = Up[n, i]
            ll[n] = llp[n]
            ll_new[n] = llnp[n]
            n_acc += 1
    return n_acc


def mh_sweep(
    model,
    U: np.ndarray,
    Up: np.ndarray,
    Xp: np.ndarray,
    ll: np.ndarray,
    ll_new: np.ndarray,
    log_u: np.ndarray,
    phi: float,
    box: np.ndarray,
    batch,
    hist,
    floor: float,
) -> int:
    """One MH sweep of ``ParticleFilter._resample_move`` once its proposals ``Up`` (u-space)
    and ``Xp`` (their particles) and uniforms ``log_u`` are drawn: the support (``box`` =
    area, log alpha min, max), the scores and bar of :func:`mh_scores` and the accepted
    moves applied to ``U : (N, 3)``, ``ll``, ``ll_new`` (``(N,)``; in place, so they must be
    C-ordered float64), in one compiled call (:func:`_mh_sweep`); the same values bit for
    bit. Returns the number of accepted moves."""
    for a in (U, ll, ll_new):
        if a.dtype != np.float64 or not a.flags.c_contiguous or not a.flags.writeable:
            raise ValueError("mh_sweep writes U, ll and ll_new in place: C-ordered float64")
    bP, bcells, bdet, bch = batch
    hP, hcells, hdet, hch = hist
    _bind()
    return int(
        _mh_sweep(
            U,
            np.ascontiguousarray(Up, dtype=float),
            np.ascontiguousarray(Xp, dtype=float),
            ll,
            ll_new,
            np.ascontiguousarray(log_u, dtype=float),
            float(phi),
            box,
            bP,
            bcells,
            bdet,
            bch,
            hP,
            hcells,
            hdet,
            hch,
            _constants(model, floor),
            _G_table(model),
        )
    )


@_jit.njit
def _below(a: float, b: float) -> bool:
    """numpy's order of float64 for sorting and searching: a < b, NaN after every number."""
    return a < b or (math.isnan(b) and not math.isnan(a))


@_jit.njit
def _ancestors(u: np.ndarray, W: np.ndarray, out: np.ndarray) -> None:
    """``resampling._inverse_cdf`` in one loop, into ``out``: the cumulative sum of ``W`` left
    to right (``np.cumsum``'s order) with its last value set to 1, then numpy's own
    ``searchsorted(cdf, u, side="right")`` (its bisection step for step: the bounds kept from
    the last uniform when the uniforms do not fall, its NaN-last order; so the same indices
    for any input, sorted or not), capped at N - 1."""
    N = W.size
    cdf = np.empty(N)
    s = W[0]
    cdf[0] = s
    for i in range(1, N):
        s = s + W[i]
        cdf[i] = s
    cdf[N - 1] = 1.0
    lo, hi = 0, N
    last = u[0] if u.size else 0.0
    for i in range(u.size):
        x = u[i]
        if not _below_nb(x, last):
            hi = N
        else:
            lo = 0
            hi = hi + 1 if hi < N else N
        last = x
        while lo < hi:
            mid = lo + ((hi - lo) >> 1)
            if not _below_nb(x, cdf[mid]):
                lo = mid + 1
            else:
                hi = mid
        out[i] = min(lo, N - 1)


def ancestors(u: np.ndarray, W: np.ndarray) -> np.ndarray | None:
    """:func:`_ancestors` for float64 arrays ``u : (M,)`` and ``W : (N,)``, N >= 1: the
    ancestors ``(M,)`` int64; None (numpy's own then) for other types or no weights."""
    if not (type(u) is np.ndarray and type(W) is np.ndarray):
        return None
    if W.dtype != np.float64 or u.dtype != np.float64 or W.ndim != 1 or u.ndim != 1:
        return None
    if W.size == 0:
        return None
    out = np.empty(u.size, dtype=np.int64)
    _bind()
    _ancestors(u if u.flags.c_contiguous else np.ascontiguousarray(u), np.ascontiguousarray(W), out)
    return out


_warm: list[bool] = []


def warm(model) -> None:
    """Compile (or load from the disk cache) the kernel now, once per process: importing
    numba and loading the kernel take about a second, which a swarm agent must not spend in
    its first fusion, on a deadline (the filter calls this when it is built)."""
    if not _warm:
        pair_loglik(model, np.zeros((1, 3)) + 1.0, np.zeros((1, 3)), np.zeros(1, np.int64), 0.0)
        in_range(model, np.zeros((1, 3)) + 1.0, np.zeros((1, 3)))
        ess_line(np.zeros(2), np.zeros(2), 0.0, 1.0, 1.0, 1)
        # seeker.prob's kernel (batch_prob, now only the tests' reference, is not warmed: the
        # filter's batches go through fuse_batch)
        pair_prob(model, np.zeros((1, 3)) + 1.0, np.zeros((1, 3)), np.zeros(1, np.int64))
        one, zero = np.ones(1), np.zeros(1)
        X1, P1, o1 = np.zeros((1, 3)) + 1.0, np.zeros((1, 3)), np.zeros(1, np.int64)
        fuse_batch(model, X1, P1, o1, 0.0, one, zero, zero.copy(), 0.0)
        tables = history(model, P1, o1)
        box = np.array([2.0, 0.0, 2.0])
        mh_sweep(
            model, X1.copy(), X1, X1, zero.copy(), zero.copy(), zero, 0.5, box, tables, tables, 0.0
        )
        ancestors(np.full(1, 0.5), one)
        hypot_is_the_c_librarys()
        _warm.append(True)
