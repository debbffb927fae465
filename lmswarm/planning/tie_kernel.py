"""The planner's tie-break as compiled loops (``lmswarm._jit``: numba).

Among the plans within ``planner.tie_tol`` nats of the best, `methods.plan_information` flies
the one ending nearest the estimate. On the numpy path that is ten calls on arrays of a few
dozen numbers (``flatnonzero``, a gather, ``norm``, ``argmin``); here it is two loops, the
first counting the tied plans (the belief's mean is read only when more than one ties), the
second the nearest of them. Their operations are the numpy path's: ``v >= v_best - tol``,
then ``sqrt(dx dx + dy dy)`` (``np.linalg.norm``'s own: the squares summed in order, IEEE
754's correctly rounded square root) and the first minimum, the first NaN if there is one
(``np.argmin``), so the choice is the numpy path's. ``tests/test_methods.py`` compares them.
"""

from __future__ import annotations

import math

import numpy as np

from lmswarm import _jit

__all__ = ["nearest_tied", "tied_count", "warm"]


@_jit.njit
def tied_count(values: np.ndarray, best: int, tol: float) -> int:
    """How many of ``values : (C,)`` are within ``tol`` of ``values[best]`` (``>=``)."""
    thr = values[best] - tol
    n = 0
    for v in values:
        n += v >= thr
    return n


@_jit.njit
def nearest_tied(
    values: np.ndarray, best: int, tol: float, states: np.ndarray, mean: np.ndarray
) -> int:
    """Of the plans tied with ``best`` (:func:`tied_count`), the one whose last position in
    ``states : (C, T, >=2)`` is nearest ``mean : (2,)`` (the first of equals; the first whose
    distance is NaN, as ``np.argmin``)."""
    thr = values[best] - tol
    last = states.shape[1] - 1
    k, dmin = -1, math.inf
    for c in range(values.shape[0]):
        if values[c] >= thr:
            dx = states[c, last, 0] - mean[0]
            dy = states[c, last, 1] - mean[1]
            d = math.sqrt(dx * dx + dy * dy)
            if math.isnan(d):
                return c
            if k < 0 or d < dmin:
                k, dmin = c, d
    return k


def warm() -> None:
    """Compile both loops (or load them from numba's disk cache) with one tiny call each, on
    the types `methods.plan_information` passes."""
    values, states = np.zeros(2), np.zeros((2, 1, 4))
    tied_count(values, 0, 1e-3)
    nearest_tied(values, 0, 1e-3, states, np.zeros(2))
