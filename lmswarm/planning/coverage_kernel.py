"""The coverage baseline's genetic algorithm as compiled loops: the fitness count and the repair.

:func:`lmswarm.planning.coverage._row_masks` cuts every row of cell centres within range of a
pose by the seeker's footprint as some thirty numpy calls on ``(B, M, rows)`` arrays, and
scatters each pose's column masks into a ``(B, M, n)`` array before OR-ing them over the
poses; :func:`~lmswarm.planning.coverage.repair_routes` steps 800 routes at once through 100
steps of numpy calls on small arrays. The two were 85 % of a coverage replicate's CPU time.

* :func:`covered_counts` does the count per (individual, pose, row) in one loop, OR-ing each
  interval's bits straight into the individual's row masks. The per-pose elementary functions
  (the half-planes' slopes ``cot(phi -+ fov)``) are numpy's sin and cos, computed before the
  loop as before; the loop does only what IEEE 754 rounds exactly (``+ - * /``, ``sqrt``,
  ``ceil``, ``floor``, comparisons) in the numpy path's order, so the counts are the numpy
  path's bit for bit.
* :func:`repair` repairs each (individual, agent) route on its own, step by step, with
  `lmswarm.model.dynamics.step` and ``turn_circle_fits`` written out in their order of
  operations. Its sin and cos are the C library's (a state depends on the step before, so
  numpy cannot compute them first); numpy's float64 sin and cos are the C library's on the
  builds we test, so the repaired routes are the same bit for bit there.

``tests/test_coverage.py`` compares both with the numpy path, and ``LMSWARM_KERNELS=numpy``
runs the numpy path.
"""

from __future__ import annotations

import math

import numpy as np

from lmswarm import _jit

__all__ = ["covered_counts", "footprint_mode", "repair", "warm"]

#: (1 << k) - 1 for k = 0..64: masks of the k lowest bits
_LOW = np.array([(1 << k) - 1 for k in range(65)], dtype=np.uint64)
#: _SPAN[65 a + b]: bits a..b-1 set (zero when b <= a), the column masks of both paths
_SPAN = (_LOW[None, :] & ~_LOW[:, None]).ravel()


@_jit.njit
def _kernel(  # noqa: PLR0912, PLR0915 (one loop, numba compiles it whole)
    poses: np.ndarray,
    trig: np.ndarray,
    c0: float,
    side: float,
    fov: float,
    mode: int,
    Rg: float,
    m: int,
    n: int,
    span: np.ndarray,
    out: np.ndarray,
) -> None:
    """Covered cells ``out : (B,)`` int64 of ``poses : (B, M, >=3)``.

    ``trig : (4, B, M)``: numpy's sin and cos of phi - fov, then of phi + fov (unused for the
    full disc); ``c0`` the first cell centre and ``side`` the cell side (`grid_centres`);
    ``fov`` the half-angle; ``mode``: 0 the full disc, 1 the disc and both half-planes (fov <=
    90 degrees), 2 the disc and either half-plane; ``m`` rows per pose; ``n`` cells a side;
    ``span : (65 * 65,)`` the bit spans. Per pose `_pose_terms`' values, then per row
    `_row_masks`' cut, in their order of operations.
    """
    B, M = poses.shape[0], poses.shape[1]
    nw = (n + 63) // 64
    RR = Rg * Rg
    mask = np.zeros((n, nw), dtype=np.uint64)
    k1 = l1 = h1 = k2 = l2 = h2 = 0.0
    for b in range(B):
        mask[:] = 0
        for p in range(M):
            up = (poses[b, p, 0] - c0) / side
            vp = (poses[b, p, 1] - c0) / side
            j0 = np.ceil(vp - Rg)  # first row within Rg
            base = j0 - vp
            if mode != 0:  # coverage._bound of the rays at phi - fov and phi + fov
                s1 = trig[0, b, p]
                s1 = 1e-12 if abs(s1) < 1e-12 else s1
                k1 = trig[1, b, p] / s1
                l1, h1 = (-np.inf, 0.0) if s1 > 0 else (0.0, np.inf)  # lower iff sin < 0
                s2 = trig[2, b, p]
                s2 = 1e-12 if abs(s2) < 1e-12 else s2
                k2 = trig[3, b, p] / s2
                l2, h2 = (0.0, np.inf) if s2 > 0 else (-np.inf, 0.0)  # lower iff sin > 0
            for r in range(max(0, int(-j0)), min(m, int(n - j0))):  # the rows inside the grid
                row = j0 + r
                dy = base + r
                hh = RR - dy * dy
                half = math.sqrt(max(hh, 0.0))
                lo_d = up - half if hh >= 0.0 else np.inf
                hi_d = up + half
                for c in range(2 if mode == 2 else 1):
                    if mode == 0:
                        lo, hi = lo_d, hi_d
                    elif mode == 1:
                        t1 = up + k1 * dy
                        t2 = up + k2 * dy
                        lo = max(lo_d, t1 + l1, t2 + l2)
                        hi = min(hi_d, t1 + h1, t2 + h2)
                    elif c == 0:
                        t1 = up + k1 * dy
                        lo, hi = max(lo_d, t1 + l1), min(hi_d, t1 + h1)
                    else:
                        t2 = up + k2 * dy
                        lo, hi = max(lo_d, t2 + l2), min(hi_d, t2 + h2)
                    a = min(max(np.ceil(lo), 0.0), float(n))
                    e = min(max(np.floor(hi) + 1.0, 0.0), float(n))
                    if e <= a:
                        continue  # an empty cut
                    i = int(row)
                    for w in range(nw):
                        aw = min(max(a - 64 * w, 0.0), 64.0)
                        ew = min(max(e - 64 * w, 0.0), 64.0)
                        mask[i, w] |= span[int(aw * 65.0 + ew)]
        total = 0
        for i in range(n):
            for w in range(nw):  # popcount by the SWAR sums of bit pairs, nibbles, bytes
                x = mask[i, w]
                x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
                x = (x & np.uint64(0x3333333333333333)) + (
                    (x >> np.uint64(2)) & np.uint64(0x3333333333333333)
                )
                x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
                total += int((x * np.uint64(0x0101010101010101)) >> np.uint64(56))
        out[b] = total


def footprint_mode(fov: float) -> int:
    """How the footprint of half-angle ``fov`` cuts a row: 0 the full disc (fov >= 180
    degrees), 1 the disc and both half-planes (fov <= 90), 2 the disc and either."""
    return 0 if fov >= math.pi else (1 if fov <= 0.5 * math.pi else 2)


def covered_counts(
    poses: np.ndarray, c0: float, side: float, fov: float, Rg: float, n: int
) -> np.ndarray:
    """Covered cells ``(B,)`` int64 of ``poses : (B, M, >=3)`` (the arguments of `_kernel`)."""
    mode = footprint_mode(fov)
    out = np.empty(poses.shape[0], dtype=np.int64)
    m = math.floor(2.0 * Rg) + 1
    P = np.ascontiguousarray(poses, dtype=float)
    trig = np.empty((4,) + P.shape[:2])
    if mode != 0:  # the elementary functions by numpy, as coverage._bound takes them
        np.sin(P[..., 2] - fov, out=trig[0])
        np.cos(P[..., 2] - fov, out=trig[1])
        np.sin(P[..., 2] + fov, out=trig[2])
        np.cos(P[..., 2] + fov, out=trig[3])
    _kernel(P, trig, float(c0), float(side), float(fov), mode, float(Rg), m, int(n), _SPAN, out)
    return out


@_jit.njit
def _repair_kernel(
    s0: np.ndarray, A: np.ndarray, dyn: np.ndarray, par: np.ndarray, area: float, states: np.ndarray
) -> None:
    """`lmswarm.planning.coverage.repair_routes` in place: ``A : (P, n, K)`` int64 repaired,
    ``states : (P, n, K, 4)`` filled, from ``s0 : (n, 4)``. Each (individual, agent) route is
    repaired on its own, step by step: an unsafe action becomes the safe one (of 0, 1, 2)
    whose new heading points most towards the centre, the first on ties. ``dyn``: v, dt, w,
    c dt, |d| dt; ``par``: w dt, and dynamics.turn_circle_fits' h, off and R."""
    P, n, K = A.shape
    v, dt, omega, cdt, ddt = dyn[0], dyn[1], dyn[2], dyn[3], dyn[4]
    wdt, h, off, R = par[0], par[1], par[2], par[3]
    cur = np.empty(4)
    nxt = np.empty(4)
    for p in range(P):
        for i in range(n):
            cur[:] = s0[i]
            for k in range(K):
                g = A[p, i, k]
                best = -np.inf
                alt = g
                for t in range(4):  # the gene, then (if it is unsafe) actions 0, 1, 2
                    a = g if t == 0 else t - 1
                    turn = 0.0 if a == 0 else (-1.0 if a == 1 else 1.0)  # dynamics.TURN
                    # dynamics.step (eq. 2), with angles.wrap
                    q = cur[2] + turn * omega * dt
                    phi = np.pi - (np.pi - q) % (2.0 * np.pi)
                    x = cur[0] + v * math.cos(phi) * dt
                    y = cur[1] + v * math.sin(phi) * dt
                    gam = cur[3] - cdt - ddt * abs(turn)
                    # coverage._safe: inside, fuel, and dynamics.turn_circle_fits
                    safe = abs(x) <= area and abs(y) <= area and gam >= 0.0
                    if safe:
                        fits = False
                        for sign in (-1.0, 1.0):
                            th = phi + sign * wdt
                            cx = x + h * math.cos(th) - sign * off * math.sin(th)
                            cy = y + h * math.sin(th) + sign * off * math.cos(th)
                            fits = fits or (abs(cx) + R <= area and abs(cy) + R <= area)
                        safe = fits
                    if t == 0:
                        if safe:
                            nxt[0], nxt[1], nxt[2], nxt[3] = x, y, phi, gam
                            break
                        continue
                    toward = -(x * math.cos(phi) + y * math.sin(phi))
                    if not safe:
                        toward = toward - 1e12
                    if toward > best:
                        best, alt = toward, a
                        nxt[0], nxt[1], nxt[2], nxt[3] = x, y, phi, gam
                A[p, i, k] = alt
                states[p, i, k] = nxt
                cur[:] = nxt


def repair(s0: np.ndarray, A: np.ndarray, dyn) -> tuple[np.ndarray, np.ndarray]:
    """`lmswarm.planning.coverage.repair_routes` compiled: the same routes and states."""
    A = np.array(A, dtype=np.int64)  # a copy, repaired in place
    P, n, K = A.shape
    states = np.empty((P, n, K, 4))
    pars = np.array([dyn.v, dyn.dt, dyn.omega, dyn.c * dyn.dt, abs(dyn.d) * dyn.dt], dtype=float)
    R = dyn.turn_radius
    circle = np.array(
        [dyn.omega * dyn.dt, 0.5 * dyn.v * dyn.dt, R * np.cos(0.5 * dyn.omega * dyn.dt), R]
    )
    _repair_kernel(np.ascontiguousarray(s0, dtype=float), A, pars, circle, float(dyn.area), states)
    return A, states


def warm() -> None:
    """Compile both kernels (or load them from numba's disk cache) with one tiny call each."""
    from lmswarm.config import DynamicsConfig

    covered_counts(np.zeros((1, 1, 3)), -1.0, 2.0, 1.0, 1.0, 1)
    repair(np.zeros((1, 4)), np.zeros((1, 1, 1), dtype=np.int64), DynamicsConfig())
