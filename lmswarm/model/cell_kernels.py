"""Compiled loops of :class:`lmswarm.model.seeker.CellTables` (``lmswarm._jit``: numba).

:meth:`~lmswarm.model.seeker.CellTables.locate` and
:meth:`~lmswarm.model.seeker.CellTables.sample` are a few dozen numpy calls each on a
decision's 10^3-10^4 pairs (or a few hundred draws), most of them cheap elementwise steps
whose cost is numpy's per-call overhead and one pass over memory each. These kernels do the
elementwise steps in one pass; the transcendental functions stay numpy's and scipy's (log1p,
arctan2, ndtri, interp: numba would call another libm, and a last-bit difference there could
move a table index), so every value is the numpy path's bit for bit: the same IEEE
operations in the same order (no ``fastmath``), float32 where numpy computes in float32.
"""

from __future__ import annotations

import numpy as np

from lmswarm import _jit


@_jit.njit
def gain_ratio(k, dist, alpha, N, range_max):
    """g / alpha of eq. 4 (eq. 5's g = range_max - d) for the pairs in range ``k : (K,)``
    (flat into ``(P, N)``) at distances ``dist``, the particles' alpha ``alpha : (N,)``."""
    u = np.empty(k.size)
    for e in range(k.size):
        u[e] = (range_max - dist[e]) / alpha[k[e] % N]
    return u


@_jit.njit
def locate_rows(k, l1p, atan, phi, P, N, mu, ln10, inv_hm, inv_hd, zero):
    """The table rows ``i, j : (P, N)`` from the pairs in range ``k`` with log1p(g / alpha)
    ``l1p`` and the bearings arctan2(dy, dx) ``atan`` (``(K,)`` each), the poses' headings
    ``phi : (P,)``: m = mu log1p(g / alpha) / ln 10 (eq. 4) and delta (eq. 6, wrapped to
    (-pi, pi] by one shift) read at the nearest grid row; the pairs out of range read the
    zero row of m and row 0 of delta."""
    i = np.full(P * N, zero, dtype=np.int64)
    j = np.zeros(P * N, dtype=np.int64)
    two_pi = 2 * np.pi
    for e in range(k.size):
        f = k[e]
        m = mu * l1p[e] / ln10
        i[f] = min(np.int64(m * inv_hm + 0.5), zero - 1)
        d = atan[e] - phi[f // N]
        if d > np.pi:
            d -= two_pi
        if d <= -np.pi:
            d += two_pi
        j[f] = np.int64((d + np.pi) * inv_hd + 0.5)
    return i.reshape((P, N)), j.reshape((P, N))


@_jit.njit
def sample_args(i, j, anc, U, Rd, Bd, m_row, lo_row, d_row, G0_row, G1_row):
    """The elementwise part of :meth:`CellTables.sample` before its inverse CDFs, at the
    located rows ``i, j : (P, N)`` of the ancestors ``anc : (S,)`` with uniforms ``U : (Pu,
    S, 3)`` (``Pu`` 1 or P): whether each draw detects (``U0 < 1 - nd``, nd in float32 as
    :meth:`CellTables.no_detection` computes it), the argument of ndtri (``min(lo + U1 (1 -
    lo), 1)``), of G_inverse (``G0 + U2 (G1 - G0)``), and the rows' m and delta, ``(P, S)``
    each."""
    P, S = i.shape[0], anc.size
    det = np.empty((P, S), dtype=np.bool_)
    x = np.empty((P, S))
    y = np.empty((P, S))
    m = np.empty((P, S))
    delta = np.empty((P, S))
    zero32, one32 = np.float32(0.0), np.float32(1.0)
    for p in range(P):
        pu = p if U.shape[0] > 1 else 0
        for s in range(S):
            a, b = i[p, anc[s]], j[p, anc[s]]
            nd = min(max(one32 - Rd[a] * Bd[b], zero32), one32)  # float32, as numpy
            det[p, s] = U[pu, s, 0] < one32 - nd
            lo = lo_row[a]
            x[p, s] = min(lo + U[pu, s, 1] * (1.0 - lo), 1.0)
            g0 = G0_row[b]
            y[p, s] = g0 + U[pu, s, 2] * (G1_row[b] - g0)
            m[p, s] = m_row[a]
            delta[p, s] = d_row[b]
    return det, x, y, m, delta


@_jit.njit
def sample_cells(det, m, nt, w, delta, sigma, ca, fov, cb, L):
    """The drawn outcomes ``(P, S)`` from :func:`sample_args`'s ``det, m, delta`` and the
    inverse CDFs' values ``nt = ndtri(x)``, ``w = G_inverse(y)``: rss = m + sigma nt (eq. 4,
    rss >= 0), its cell clip(rss ca, 0, L - 1) (eq. 20, ``ca = L / rss_max``), the bearing
    cell clip((delta + w + fov) cb, 0, L - 1) (``cb = L / (2 fov)``), ``L*L`` for no
    detection."""
    P, S = det.shape
    out = np.empty((P, S), dtype=np.int64)
    top = L - 1
    for p in range(P):
        for s in range(S):
            if not det[p, s]:
                out[p, s] = L * L
                continue
            rss = m[p, s] + sigma * nt[p, s]
            a = np.int64(min(max(rss * ca, 0.0), top))
            b = np.int64(min(max((delta[p, s] + w[p, s] + fov) * cb, 0.0), top))
            out[p, s] = a * L + b
    return out
