"""The planner's poses as compiled loops: eq. 2 rolled out, and the safe candidates.

Every planning decision rolls out poses from a state (``dynamics.rollout``: the 3^T
candidates, the peers' plans, the search's macro-actions) and checks the candidates' safety
(``dynamics.feasible``, ``turn_circle_fits``), a few dozen numpy calls on arrays of a few
dozen numbers each, so the calls' overhead, not the arithmetic, was what they cost (about a
tenth of a paper replicate). Here each is one loop:

* :func:`rollout` is `lmswarm.model.dynamics.rollout` (and ``step``, a rollout of one step);
* :func:`safe_plans` is the rollout of `lmswarm.planning.horizon.candidate_plans` with
  `lmswarm.model.dynamics.feasible` and the candidates' fallbacks in the same pass.

The loops do numpy's operations in numpy's order: the yaw wrap ``pi - (pi - a) % 2 pi`` is
Python's float ``%``, which numba compiles as CPython's ``float_divmod`` (the sign of the
divisor, a zero remainder +0), numpy's ``np.remainder`` on floats; the rest is ``+ - *`` and
comparisons, which IEEE 754 rounds exactly, and ``cos``/``sin`` from the C library, which
numpy's float64 cos and sin equal on the builds we test. So the states are the numpy path's
bit for bit; ``tests/test_dynamics_kernel.py`` compares them, and ``LMSWARM_KERNELS=numpy``
runs the numpy path.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from lmswarm import _jit
from lmswarm.config import DynamicsConfig

__all__ = ["macro_states", "params", "rollout", "safe_plans", "step", "warm"]


@lru_cache(maxsize=32)
def params(cfg: DynamicsConfig) -> np.ndarray:
    """The kernels' constants of ``cfg``, computed as the numpy path computes them:
    v, dt, w, c dt, |d| dt, then `turn_circle_fits`' h = v dt / 2, off = R cos(w dt / 2), R,
    and the area's half-side (read-only, ``(9,)``)."""
    R = cfg.turn_radius
    p = np.array(
        [
            cfg.v,
            cfg.dt,
            cfg.omega,
            cfg.c * cfg.dt,
            abs(cfg.d) * cfg.dt,
            0.5 * cfg.v * cfg.dt,
            R * np.cos(0.5 * cfg.omega * cfg.dt),
            R,
            cfg.area,
        ]
    )
    p.setflags(write=False)
    return p


@_jit.njit
def _kernel(  # noqa: PLR0912, PLR0915 (one loop, numba compiles it whole)
    s0: np.ndarray, A: np.ndarray, par: np.ndarray, out: np.ndarray, ok: np.ndarray, mode: int
) -> None:
    """States ``out : (C, T, 4)`` (or the poses only, ``(C, T, 3)``) reached by ``A : (C, T)``
    int64 from ``s0 : (C, 4)`` (or every one from ``s0 : (1, 4)``), ``par`` = :func:`params`:
    `dynamics.rollout`'s operations per element, in its order. ``mode`` 1: `candidate_plans`'
    mask ``ok[:, 0]`` too, `dynamics.feasible` (inside at every step, fuel never negative, a
    turn circle from the last state, `dynamics.turn_circle_fits`), else inside at every step,
    else every candidate; ``mode`` 2: `search.macro_plans`' mask ``ok : (C, T)``, inside with
    fuel at every step up to t; 0: no mask."""
    C, T = A.shape
    v, dt, omega, cdt, ddt = par[0], par[1], par[2], par[3], par[4]
    h, off, R, area = par[5], par[6], par[7], par[8]
    two_pi = 2.0 * np.pi
    one = s0.shape[0] == 1
    full = out.shape[2] == 4
    any_ok = False
    for c in range(C):
        r = 0 if one else c
        x, y, phi, gam = s0[r, 0], s0[r, 1], s0[r, 2], s0[r, 3]
        inside = True
        fuel = True
        for t in range(T):
            a = A[c, t]
            a = a + 3 if a < 0 else a  # dynamics.TURN[a], numpy's indexing
            if a == 0:
                turn = 0.0
            elif a == 1:
                turn = -1.0
            elif a == 2:
                turn = 1.0
            else:
                raise IndexError("action index out of range (expected 0, 1 or 2)")
            phi = phi + turn * omega * dt
            phi = np.pi - (np.pi - phi) % two_pi  # angles.wrap
            x = x + math.cos(phi) * v * dt  # eq. 2 on the new heading
            y = y + math.sin(phi) * v * dt
            gam = gam - cdt - ddt * abs(turn)
            out[c, t, 0] = x
            out[c, t, 1] = y
            out[c, t, 2] = phi
            if full:
                out[c, t, 3] = gam
            inside = inside & (abs(x) <= area) & (abs(y) <= area)
            fuel = fuel & (gam >= 0.0)
            if mode == 2:
                ok[c, t] = inside & fuel
        if mode != 1:
            continue
        fits = False  # a left or a right turn circle from the last state fits inside
        if inside & fuel:
            for sign in (-1.0, 1.0):
                th = phi + sign * omega * dt
                cos, sin = math.cos(th), math.sin(th)
                cx = x + h * cos - sign * off * sin
                cy = y + h * sin + sign * off * cos
                fits = fits | ((abs(cx) + R <= area) & (abs(cy) + R <= area))
        ok[c, 0] = fits
        any_ok = any_ok | fits
    if mode == 1 and not any_ok:  # none safe: those inside at every step, else all
        for c in range(C):
            inside = True
            for t in range(T):
                inside = inside & (abs(out[c, t, 0]) <= area) & (abs(out[c, t, 1]) <= area)
            ok[c, 0] = inside
            any_ok = any_ok | inside
        if not any_ok:
            ok[:] = True


#: the unused mask of a rollout without checks
_NO_MASK = np.empty((0, 0), dtype=np.bool_)


def _starts(s: np.ndarray, C: int) -> np.ndarray:
    """``s : (4,)`` as ``(1, 4)``, or ``(C, 4)`` (broadcast as the numpy path broadcasts, or
    raises), C-contiguous."""
    s0 = np.asarray(s, dtype=float)
    if s0.shape == (4,):
        return s0.reshape(1, 4)
    if s0.shape != (C, 4):
        s0 = np.broadcast_to(s0, (C, 4))
    return np.ascontiguousarray(s0)


def rollout(s: np.ndarray, A: np.ndarray, cfg: DynamicsConfig, poses: bool = False) -> np.ndarray:
    """`lmswarm.model.dynamics.rollout` compiled: ``(C, T, 4)`` from ``s : (4,)`` or
    ``(C, 4)`` and ``A : (C, T)``; with ``poses`` the poses only, ``(C, T, 3)``."""
    A = np.ascontiguousarray(np.atleast_2d(np.asarray(A, dtype=np.int64)))
    C, T = A.shape
    out = np.empty((C, T, 3 if poses else 4))
    _kernel(_starts(s, C), A, params(cfg), out, _NO_MASK, 0)
    return out


def step(s: np.ndarray, a: int, cfg: DynamicsConfig) -> np.ndarray:
    """`lmswarm.model.dynamics.step` of one state ``s : (4,)`` and one action: ``(4,)``."""
    out = np.empty((1, 1, 4))
    s0 = np.ascontiguousarray(s, dtype=float).reshape(1, 4)
    _kernel(s0, np.array([[a]], dtype=np.int64), params(cfg), out, _NO_MASK, 0)
    return out.reshape(4)


def safe_plans(s: np.ndarray, A: np.ndarray, cfg: DynamicsConfig) -> tuple[np.ndarray, np.ndarray]:
    """The states ``(C, T, 4)`` of ``A : (C, T)`` from ``s : (4,)`` and `candidate_plans`'
    mask ``(C,)`` (safe, else inside, else all)."""
    C, T = A.shape
    out = np.empty((C, T, 4))
    ok = np.empty((C, 1), dtype=np.bool_)
    _kernel(_starts(s, C), A, params(cfg), out, ok, 1)
    return out, ok.reshape(C)


def macro_states(
    s: np.ndarray, A: np.ndarray, cfg: DynamicsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The states ``(C, H, 4)`` of ``A : (C, H)`` int64 from ``s : (4,)`` and
    `search.macro_plans`' mask ``(C, H)`` (inside with fuel up to each step)."""
    C, H = A.shape
    out = np.empty((C, H, 4))
    mask = np.empty((C, H), dtype=np.bool_)
    _kernel(_starts(s, C), A, params(cfg), out, mask, 2)
    return out, mask


def warm() -> None:
    """Compile the kernels (or load them from numba's disk cache) with one tiny call each, on
    the argument types the planner passes (its candidate sequences, `dynamics.all_sequences`,
    are read-only)."""
    cfg = DynamicsConfig()
    s = np.array([0.0, 0.0, 0.0, cfg.fuel0])
    A = np.zeros((1, 1), dtype=np.int64)
    rollout(s, A, cfg)
    rollout(s, A, cfg, poses=True)
    step(s, 0, cfg)
    safe_plans(s, A, cfg)
    A.setflags(write=False)
    safe_plans(s, A, cfg)
    macro_states(s, A, cfg)
