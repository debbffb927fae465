"""Agent kinematics (eq. 2), fuel, area bounds and plan feasibility.

An agent state is ``s = [x, y, phi, gamma]``; an action is an index into
``{0, -w, +w}`` (0: straight, 1: turn by -w, 2: turn by +w).
"""

from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

from lmswarm import _jit
from lmswarm.config import DynamicsConfig
from lmswarm.model.angles import wrap

#: yaw rate of each action index, in units of w (eq. 2: U = {0, -w, +w})
TURN = np.array([0.0, -1.0, 1.0])


def step(s: np.ndarray, a: np.ndarray | int, cfg: DynamicsConfig) -> np.ndarray:
    """One step of eq. 2 for states ``s : (..., 4)`` and action indices ``a : (...)``.

    phi_{k+1} = phi_k + u dt; x_{k+1} = x_k + v cos(phi_{k+1}) dt (same with sin for y);
    gamma_{k+1} = gamma_k - c dt - |d| dt |u| / w.

    One state and one action run compiled where ``_jit.enabled()``
    (:mod:`~lmswarm.model.dynamics_kernel`: the same values).
    """
    s = np.asarray(s, dtype=float)
    one = s.shape == (4,) and isinstance(a, (int, np.integer)) and not isinstance(a, bool)
    if one and _jit.enabled():
        from lmswarm.model import dynamics_kernel

        return dynamics_kernel.step(s, int(a), cfg)
    turn = TURN[np.asarray(a)]
    phi = wrap(s[..., 2] + turn * cfg.omega * cfg.dt)
    out = np.empty(np.broadcast_shapes(s.shape, turn.shape + (4,)))
    out[..., 0] = s[..., 0] + cfg.v * np.cos(phi) * cfg.dt
    out[..., 1] = s[..., 1] + cfg.v * np.sin(phi) * cfg.dt
    out[..., 2] = phi
    out[..., 3] = s[..., 3] - cfg.c * cfg.dt - abs(cfg.d) * cfg.dt * np.abs(turn)
    return out


def rollout(s: np.ndarray, A: np.ndarray, cfg: DynamicsConfig) -> np.ndarray:
    """States reached by action sequences ``A : (C, T)`` from ``s : (4,)`` (or each from its
    own start, ``s : (C, 4)``): ``(C, T, 4)``.

    Compiled where ``_jit.enabled()`` (:mod:`~lmswarm.model.dynamics_kernel`: the same
    values); below, the numpy path.
    """
    if _jit.enabled():
        from lmswarm.model import dynamics_kernel

        return dynamics_kernel.rollout(s, A, cfg)
    A = np.atleast_2d(np.asarray(A, dtype=np.int64))
    C, T = A.shape
    s0 = np.broadcast_to(np.asarray(s, dtype=float), (C, 4))
    # :func:`step`'s operations on the same values, with fewer numpy calls: the yaw and fuel
    # increments of every step at once (elementwise), the states component-major ``(4, T, C)``
    # so that cos and sin read and write contiguous rows, as they do in step (numpy's SIMD
    # loops, not its strided fallback), and the pose (x, y) updated as one (2, C) block
    turn = TURN.take(A.T)  # (T, C)
    dphi = turn * cfg.omega * cfg.dt
    dgam = abs(cfg.d) * cfg.dt * np.abs(turn)
    cdt, two_pi = cfg.c * cfg.dt, 2.0 * np.pi
    buf = np.empty((4, T, C))
    prev = s0.T  # (4, C): x, y, phi, gamma
    for t in range(T):  # loop over the horizon only (T <= 6), vectorized over candidates
        cur = buf[:, t]
        phi = cur[2]
        np.add(prev[2], dphi[t], out=phi)
        np.subtract(np.pi, phi, out=phi)  # wrap: pi - (pi - a) % 2 pi
        np.remainder(phi, two_pi, out=phi)
        np.subtract(np.pi, phi, out=phi)
        np.cos(phi, out=cur[0])
        np.sin(phi, out=cur[1])
        xy = cur[:2]
        xy *= cfg.v
        xy *= cfg.dt
        xy += prev[:2]  # x + v cos(phi) dt (an IEEE sum is commutative)
        np.subtract(prev[3], cdt, out=cur[3])
        cur[3] -= dgam[t]
        prev = cur
    return np.ascontiguousarray(buf.transpose(2, 1, 0))


def rollout_poses(s: np.ndarray, A: np.ndarray, cfg: DynamicsConfig) -> np.ndarray:
    """The poses (x, y, phi) of :func:`rollout`, a row per candidate and step: ``(C T, 3)``
    (compiled where ``_jit.enabled()``, the same values)."""
    if _jit.enabled():
        from lmswarm.model import dynamics_kernel

        return dynamics_kernel.rollout(s, A, cfg, poses=True).reshape(-1, 3)
    return rollout(s, A, cfg)[:, :, :3].reshape(-1, 3)


@lru_cache(maxsize=16)
def all_sequences(T: int) -> np.ndarray:
    """All 3^T action sequences, ``(3^T, T)`` int, lexicographic (straight first)."""
    A = np.array(list(itertools.product(range(3), repeat=T)), dtype=np.int64).reshape(-1, T)
    A.setflags(write=False)
    return A


def inside(P: np.ndarray, cfg: DynamicsConfig) -> np.ndarray:
    """Whether positions ``P : (..., >=2)`` lie inside [-area, area]^2."""
    return (np.abs(P[..., 0]) <= cfg.area) & (np.abs(P[..., 1]) <= cfg.area)


def turn_circle_fits(s: np.ndarray, cfg: DynamicsConfig) -> np.ndarray:
    """Whether a constant left or right turn from ``s : (..., 4)`` stays inside forever.

    The vertices of a constant-turn path lie on a circle of radius R = v dt / (2 sin(w dt/2))
    centred at p + (v dt/2) e(theta) + R cos(w dt/2) n(theta), theta = phi +- w dt, n the
    normal on the turning side. A plan whose last state passes this test can always be
    continued, so the safe set never empties.
    """
    R = cfg.turn_radius
    h = 0.5 * cfg.v * cfg.dt
    off = R * np.cos(0.5 * cfg.omega * cfg.dt)
    s = np.asarray(s, dtype=float)
    # both turns at once, (2, ...) for sign -1, +1: the same operations as one sign at a time
    # (cos and sin on each sign's contiguous row, as before, each taken once)
    sign = np.array([-1.0, 1.0]).reshape((2,) + (1,) * (s.ndim - 1))
    th = s[..., 2] + sign * cfg.omega * cfg.dt
    cos, sin = np.empty_like(th), np.empty_like(th)
    for k in range(2):
        cos[k], sin[k] = np.cos(th[k]), np.sin(th[k])
    cx = s[..., 0] + h * cos - sign * off * sin
    cy = s[..., 1] + h * sin + sign * off * cos
    fits = (np.abs(cx) + R <= cfg.area) & (np.abs(cy) + R <= cfg.area)
    return fits[0] | fits[1]


def feasible(states: np.ndarray, cfg: DynamicsConfig) -> np.ndarray:
    """Safe plans among rolled-out ``states : (C, T, 4)``: ``(C,)`` bool.

    Safe = every planned position inside the area, fuel never negative, and a turn circle
    from the last state fits inside (`docs/model.md`, "Dynamics").
    """
    ok = (np.abs(states[..., :2]) <= cfg.area).all(axis=(1, 2))  # inside, every step
    ok &= (states[..., 3] >= 0).all(axis=1)
    ok &= turn_circle_fits(states[:, -1], cfg)
    return ok


def safe_actions(s: np.ndarray, cfg: DynamicsConfig) -> np.ndarray:
    """Indices of the actions from ``s : (4,)`` that keep the agent safe (one step)."""
    nxt = step(np.broadcast_to(s, (3, 4)), np.arange(3), cfg)
    ok = inside(nxt, cfg) & (nxt[:, 3] >= 0) & turn_circle_fits(nxt, cfg)
    return np.flatnonzero(ok)
