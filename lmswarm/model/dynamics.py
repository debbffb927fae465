"""Agent kinematics (eq. 2), fuel, area bounds and plan feasibility.

An agent state is ``s = [x, y, phi, gamma]``; an action is an index into
``{0, -w, +w}`` (0: straight, 1: turn by -w, 2: turn by +w).
"""

from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

from lmswarm.config import DynamicsConfig
from lmswarm.model.angles import wrap

#: yaw rate of each action index, in units of w (eq. 2: U = {0, -w, +w})
TURN = np.array([0.0, -1.0, 1.0])


def step(s: np.ndarray, a: np.ndarray | int, cfg: DynamicsConfig) -> np.ndarray:
    """One step of eq. 2 for states ``s : (..., 4)`` and action indices ``a : (...)``.

    phi_{k+1} = phi_k + u dt; x_{k+1} = x_k + v cos(phi_{k+1}) dt (same with sin for y);
    gamma_{k+1} = gamma_k - c dt - |d| dt |u| / w.
    """
    s = np.asarray(s, dtype=float)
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
    own start, ``s : (C, 4)``): ``(C, T, 4)``."""
    A = np.atleast_2d(np.asarray(A, dtype=np.int64))
    C, T = A.shape
    out = np.empty((C, T, 4))
    cur = np.broadcast_to(np.asarray(s, dtype=float), (C, 4))
    for t in range(T):  # loop over the horizon only (T <= 6), vectorized over candidates
        cur = step(cur, A[:, t], cfg)
        out[:, t] = cur
    return out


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
    ok = np.zeros(s.shape[:-1], dtype=bool)
    for sign in (-1.0, 1.0):
        th = s[..., 2] + sign * cfg.omega * cfg.dt
        cx = s[..., 0] + h * np.cos(th) - sign * off * np.sin(th)
        cy = s[..., 1] + h * np.sin(th) + sign * off * np.cos(th)
        ok |= (np.abs(cx) + R <= cfg.area) & (np.abs(cy) + R <= cfg.area)
    return ok


def feasible(states: np.ndarray, cfg: DynamicsConfig) -> np.ndarray:
    """Safe plans among rolled-out ``states : (C, T, 4)``: ``(C,)`` bool.

    Safe = every planned position inside the area, fuel never negative, and a turn circle
    from the last state fits inside (`docs/model.md`, "Dynamics").
    """
    ok = inside(states, cfg).all(axis=1) & (states[..., 3] >= 0).all(axis=1)
    return ok & turn_circle_fits(states[:, -1], cfg)


def safe_actions(s: np.ndarray, cfg: DynamicsConfig) -> np.ndarray:
    """Indices of the actions from ``s : (4,)`` that keep the agent safe (one step)."""
    nxt = step(np.broadcast_to(s, (3, 4)), np.arange(3), cfg)
    ok = inside(nxt, cfg) & (nxt[:, 3] >= 0) & turn_circle_fits(nxt, cfg)
    return np.flatnonzero(ok)
