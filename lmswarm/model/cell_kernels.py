"""Compiled loops of :class:`lmswarm.model.seeker.CellTables` (``lmswarm._jit``: numba).

:meth:`~lmswarm.model.seeker.CellTables.locate` and
:meth:`~lmswarm.model.seeker.CellTables.sample` are a few dozen numpy calls each on a
decision's 10^3-10^4 pairs (or a few hundred draws), most of them cheap elementwise steps
whose cost is numpy's per-call overhead and one pass over memory each. These kernels do the
elementwise steps in one pass; the transcendental functions stay numpy's and scipy's (log1p,
arctan2, ndtri: numba would call another libm, and a last-bit difference there could move a
table index), so every value is the numpy path's bit for bit: the same IEEE operations in
the same order (no ``fastmath``), float32 where numpy computes in float32.
:func:`inverse_interp` is np.interp's arithmetic (no transcendental function), bit for bit.
The one exception is :func:`near_gain`'s distance, the root of the squared distance where
numpy takes hypot: what :meth:`CellTables.locate` returns from it, two row indices a pair,
is the numpy path's by a bound on the rounding, and computed from hypot's distance where
the bound cannot tell (:func:`locate_rows`).
"""

from __future__ import annotations

import math

import numpy as np

from lmswarm import _jit

#: how close (relative) to range_max a pair's sqrt distance must be for :func:`near_gain` to
#: take the C library's hypot, and the margin (relative to the bound on the rounding) within
#: which :func:`locate_rows` leaves a row index to the exact values (:meth:`CellTables.locate`)
EDGE = 2.0**-40
MARGIN = 1024.0


@_jit.njit
def near_gain(X, poses, R, R2):
    """The pairs of ``poses : (P, 3)`` and particles ``X : (N, 3)`` closer than ``R``, as
    :meth:`SeekerModel.in_range <lmswarm.model.seeker.SeekerModel.in_range>` finds them (the
    squared distance below ``R2`` first), with what :meth:`CellTables.locate` reads of each:
    the flat index ``k`` into ``(P, N)`` (in index order), g / alpha of eq. 4 (eq. 5's g = R -
    d), ``dx`` and ``dy``, ``(K,)`` each (views of ``(P N,)`` buffers).

    d is the square root of the squared distance (within 2 ulp of the C library's hypot that
    in_range takes, a quarter of its cost), and hypot's own value within ``R * EDGE`` of R,
    so the pairs are in_range's exactly; g / alpha is then within a few ulp of the exact one,
    which :func:`locate_rows` accounts for."""
    N = X.shape[0]
    size = poses.shape[0] * N
    k = np.empty(size, dtype=np.int64)
    u, dx, dy = np.empty(size), np.empty(size), np.empty(size)
    edge = R * EDGE
    K = 0
    for p in range(poses.shape[0]):
        px, py = poses[p, 0], poses[p, 1]
        for n in range(N):
            ddx = X[n, 0] - px
            ddy = X[n, 1] - py
            d2 = ddx * ddx + ddy * ddy
            if d2 < R2:
                d = math.sqrt(d2)
                if abs(d - R) <= edge:  # too near the edge to tell by the root
                    d = math.hypot(ddx, ddy)
                if d < R:
                    k[K] = p * N + n
                    u[K] = (R - d) / X[n, 2]
                    dx[K] = ddx
                    dy[K] = ddy
                    K += 1
    return k[:K], u[:K], dx[:K], dy[:K]


@_jit.njit
def locate_rows(k, l1p, atan, phi, P, N, mu, ln10, inv_hm, inv_hd, zero, u, alpha, R, margin):
    """The table rows ``i, j : (P, N)`` from the pairs in range ``k`` (in index order) with
    log1p(g / alpha) ``l1p`` and the bearings arctan2(dy, dx) ``atan`` (``(K,)`` each), the
    poses' headings ``phi : (P,)``: m = mu log1p(g / alpha) / ln 10 (eq. 4) and delta (eq. 6,
    wrapped to (-pi, pi] by one shift) read at the nearest grid row; the pairs out of range
    read the zero row of m and row 0 of delta. Also returns the pairs (indices into ``k``)
    whose row i the caller must take from the exact g / alpha: :func:`near_gain`'s ``u`` is
    within a few ulp of it, so m's grid position t = m inv_hm + 1/2 is within a bound b of
    the exact one's (b = 2^-48 (inv_hm mu / ln 10 (R / alpha + u + log1p u) + t), about 8
    times the rounding's), and int(t) is the exact one's unless t lies within ``margin`` b of
    an integer below the zero row."""
    i = np.full(P * N, zero, dtype=np.int64)
    j = np.zeros(P * N, dtype=np.int64)
    near = np.empty(k.size, dtype=np.int64)
    n_near = 0
    two_pi = 2 * np.pi
    c = inv_hm * mu / ln10
    p, end = 0, N  # the pose of pair f (k ascends: no division)
    for e in range(k.size):
        f = k[e]
        while f >= end:
            p += 1
            end += N
        m = mu * l1p[e] / ln10
        t = m * inv_hm + 0.5
        i[f] = min(np.int64(t), zero - 1)
        if t < zero:
            b = margin * 2.0**-48 * (c * (R / alpha[f - end + N] + u[e] + l1p[e]) + t)
            fr = t - np.floor(t)
            if fr <= b or fr >= 1.0 - b:
                near[n_near] = e
                n_near += 1
        d = atan[e] - phi[p]
        if d > np.pi:
            d -= two_pi
        if d <= -np.pi:
            d += two_pi
        j[f] = np.int64((d + np.pi) * inv_hd + 0.5)
    return i.reshape((P, N)), j.reshape((P, N)), near[:n_near]


@_jit.njit
def no_detection(i, j, Rd, Bd):
    """:meth:`CellTables.no_detection` at the rows ``i, j : (P, N)``: clip(1 - Rd[i] Bd[j], 0,
    1), in float32 as numpy computes it (the tables' float32 product, then float32's 1 - p),
    ``(P, N)``."""
    out = np.empty(i.shape, dtype=np.float32)
    zero32, one32 = np.float32(0.0), np.float32(1.0)
    for p in range(i.shape[0]):
        for n in range(i.shape[1]):
            out[p, n] = min(max(one32 - Rd[i[p, n]] * Bd[j[p, n]], zero32), one32)
    return out


@_jit.njit
def draw_args(i, j, anc, u, segs, D, rows_m, rows_d):
    """The elementwise part of :meth:`CellTables.sample` before its inverse CDFs, for ``D``
    draws at the located rows ``i, j : (rows, N)``, laid out by ``segs : (G, 6)``: segment g
    draws ``ns`` outcomes at each of the rows ``r0 <= r < r1``, the s-th from particle
    ``anc[s * th]`` with the uniforms ``u[uo + 3 s : uo + 3 s + 3]``, ``uo = ub + (r - r0) us``
    (``us = 0``: the same uniforms at every row of the segment), for segs[g] = ``(r0, r1, ns,
    th, ub, us)``; the draws in that order. ``rows_m : (Gm + 1, 3)`` holds each m row's m,
    P(rss < 0 | m) and detection factor, ``rows_d : (Gd, 4)`` each delta row's delta, G(-fov -
    delta), G(fov - delta) and detection factor (one cache line a row; the factors float32
    values widened, exactly). Returns whether each draw detects (``u0 < 1 - nd``, nd in float32
    as :meth:`CellTables.no_detection` computes it), the argument of ndtri (``min(lo + u1 (1 -
    lo), 1)``), of G_inverse (``G0 + u2 (G1 - G0)``), and the rows' m and delta, ``(D,)``
    each."""
    det = np.empty(D, dtype=np.bool_)
    x, y, m, delta = np.empty(D), np.empty(D), np.empty(D), np.empty(D)
    zero32, one32 = np.float32(0.0), np.float32(1.0)
    e = 0
    for g in range(segs.shape[0]):
        r0, r1, ns, th = segs[g, 0], segs[g, 1], segs[g, 2], segs[g, 3]
        ub, us = segs[g, 4], segs[g, 5]
        for r in range(r0, r1):
            uo = ub + (r - r0) * us
            for s in range(ns):
                n = anc[s * th]
                a, b = i[r, n], j[r, n]
                # float32, as numpy computes it
                nd = min(
                    max(one32 - np.float32(rows_m[a, 2]) * np.float32(rows_d[b, 3]), zero32), one32
                )
                v = uo + 3 * s
                det[e] = u[v] < one32 - nd
                lo = rows_m[a, 1]
                x[e] = min(lo + u[v + 1] * (1.0 - lo), 1.0)
                g0 = rows_d[b, 1]
                y[e] = g0 + u[v + 2] * (rows_d[b, 2] - g0)
                m[e] = rows_m[a, 0]
                delta[e] = rows_d[b, 0]
                e += 1
    return det, x, y, m, delta


@_jit.njit
def draw_cells(det, m, nt, w, delta, segs, rows, S, sigma, ca, fov, cb, L):
    """The drawn outcomes ``(rows, S)`` from :func:`draw_args`'s ``det, m, delta`` and the
    inverse CDFs' values ``nt = ndtri(x)``, ``w = G_inverse(y)``, in ``segs``' layout (row r's
    s-th draw at ``[r, s]``, 0 where a row draws fewer than S): rss = m + sigma nt (eq. 4,
    rss >= 0), its cell clip(rss ca, 0, L - 1) (eq. 20, ``ca = L / rss_max``), the bearing
    cell clip((delta + w + fov) cb, 0, L - 1) (``cb = L / (2 fov)``), ``L*L`` for no
    detection."""
    out = np.zeros((rows, S), dtype=np.int64)
    top = L - 1
    e = 0
    for g in range(segs.shape[0]):
        r0, r1, ns = segs[g, 0], segs[g, 1], segs[g, 2]
        for r in range(r0, r1):
            for s in range(ns):
                if not det[e]:
                    out[r, s] = L * L
                else:
                    rss = m[e] + sigma * nt[e]
                    a = np.int64(min(max(rss * ca, 0.0), top))
                    b = np.int64(min(max((delta[e] + w[e] + fov) * cb, 0.0), top))
                    out[r, s] = a * L + b
                e += 1
    return out


@_jit.njit
def inverse_interp(y, xp, fp, start, y0, inv_w):
    """``np.interp(y, xp, fp)`` for ``y : (n,)`` and a non-decreasing ``xp``, bit for bit: each
    value's interval j, the last with xp[j] <= y (numpy's search finds that one, whatever its
    guess), found by bisection between the points ``start`` gives the bucket of y (``start[b]``
    the last point at or below the bucket's left edge ``y0 + b / inv_w``; the bounds checked,
    so the bucket's rounding cannot change j), then numpy's arithmetic: fp[0] below xp[0],
    fp[-1] at and above xp[-1], fp[j] where y is xp[j], else slope (y - xp[j]) + fp[j] with
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) (and numpy's retries where that is NaN);
    NaN for NaN. ``(n,)``."""
    n, B = xp.size, start.size
    out = np.empty(y.size)
    for e in range(y.size):
        v = y[e]
        if math.isnan(v):
            out[e] = v
            continue
        if v < xp[0]:
            out[e] = fp[0]
            continue
        if v >= xp[n - 1]:
            out[e] = fp[n - 1]
            continue
        t = (v - y0) * inv_w
        b = min(np.int64(t), B - 1) if t > 0.0 else 0
        lo = start[b]
        hi = start[b + 1] + 1 if b + 1 < B else n - 1
        while lo > 0 and xp[lo] > v:
            lo -= 1
        while xp[hi] <= v:  # (xp[n - 1] > v)
            hi += 1
        while hi - lo > 1:  # xp[lo] <= v < xp[hi]
            mid = (lo + hi) >> 1
            if xp[mid] <= v:
                lo = mid
            else:
                hi = mid
        j = lo
        if xp[j] == v:
            out[e] = fp[j]
            continue
        slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
        r = slope * (v - xp[j]) + fp[j]
        if math.isnan(r):  # numpy's: from the other end, then the flat value
            r = slope * (v - xp[j + 1]) + fp[j + 1]
            if math.isnan(r) and fp[j] == fp[j + 1]:
                r = fp[j]
        out[e] = r
    return out
