"""Log-weights and resampling schemes, keyed by name.

:func:`normalize` is the one way log-weights ``lw`` become normalized weights ``W``, and
:func:`ess_of` their effective sample size. Every scheme maps normalized weights ``W : (N,)``
to ``M`` ancestor indices, drawing from the ``rng`` it is given.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lmswarm import _jit, registry
from lmswarm.model import fusion_kernel
from lmswarm.registry import Registry


def normalize(lw: np.ndarray) -> np.ndarray:
    """Normalized weights ``W = exp(lw) / sum exp(lw)`` of log-weights ``lw : (..., N)``, along
    the last axis; max-subtracted, so no overflow, and -inf log-weights give W = 0."""
    if type(lw) is np.ndarray and lw.ndim == 1:  # the same operations on one row, in place
        w = np.exp(lw - np.maximum.reduce(lw))
        w /= np.add.reduce(w)
        return w
    w = np.exp(lw - np.maximum.reduce(lw, axis=-1, keepdims=True))
    return w / np.add.reduce(w, axis=-1, keepdims=True)


def ess_of(lw: np.ndarray) -> float:
    """ESS of log-weights ``lw : (..., N)`` along the last axis (float for 1-D input);
    compiled (:func:`lmswarm.model.fusion_kernel.ess_line`) for 1-D input where
    ``_jit.enabled()``."""
    if lw.ndim == 1 and _jit.enabled():
        return fusion_kernel.ess_line(lw, lw, 0.0, 0.0, 0.0, 0)
    # the ufuncs' reductions directly (np.max, np.sum wrap them in Python; the filter's
    # tempering bisection calls this 30 times a stage)
    w = np.exp(lw - np.maximum.reduce(lw, axis=-1, keepdims=True))
    out = np.add.reduce(w, axis=-1) ** 2 / np.add.reduce(w * w, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def _inverse_cdf(u: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Ancestors for sorted uniforms ``u : (M,)`` under weights ``W : (N,)``; in one compiled
    loop (:func:`lmswarm.model.fusion_kernel.ancestors`, the same indices) where
    ``_jit.enabled()``."""
    if _jit.enabled() and (idx := fusion_kernel.ancestors(u, W)) is not None:
        return idx
    cdf = np.cumsum(W)
    cdf[-1] = 1.0
    return np.minimum(np.searchsorted(cdf, u, side="right"), W.size - 1)


def systematic(W: np.ndarray, rng: np.random.Generator, M: int | None = None) -> np.ndarray:
    """``M`` ancestors (default ``W.size``) at the sorted points ``(r + k) / M``, k < M, of one
    uniform r: each particle drawn floor(M W_n) or that plus one times. Compiled
    (:func:`_systematic`, the same ancestors) for float64 weights where ``_jit.enabled()``."""
    M = W.size if M is None else M
    r = rng.random()
    if W.dtype == np.float64 and W.ndim == 1 and W.size and _jit.enabled():
        out = _systematic(W, r, M)
        if out.size == M:
            return out
    return _inverse_cdf((r + np.arange(M)) / M, W)


@_jit.njit
def _systematic(W, r, M):
    """:func:`_inverse_cdf` of the points ``(r + k) / M`` in one pass, ``(M,)``: the cdf summed
    left to right as ``np.cumsum`` sums it, its last value set to 1, and each point's ancestor
    the number of cdf values at or below it (``np.searchsorted(side="right")``, capped at N -
    1), found by one merge as the points ascend: unique, so numpy's bisection's, for a cdf
    that does not descend (``N >= 1``). For one that does (a negative or NaN weight, or a sum
    above 1 before the last) returns an empty array, for the caller to take numpy's."""
    N = W.size
    cdf = np.empty(N)
    cdf[0] = W[0]
    for n in range(1, N):
        cdf[n] = cdf[n - 1] + W[n]
    cdf[N - 1] = 1.0
    for n in range(1, N):
        if not cdf[n] >= cdf[n - 1]:
            return np.empty(0, dtype=np.int64)
    out = np.empty(M, dtype=np.int64)
    n = 0
    for k in range(M):
        u = (r + np.float64(k)) / M
        while n < N and cdf[n] <= u:
            n += 1
        out[k] = min(n, N - 1)
    return out


def stratified(W: np.ndarray, rng: np.random.Generator, M: int | None = None) -> np.ndarray:
    M = W.size if M is None else M
    return _inverse_cdf((rng.random(M) + np.arange(M)) / M, W)


def multinomial(W: np.ndarray, rng: np.random.Generator, M: int | None = None) -> np.ndarray:
    M = W.size if M is None else M
    return _inverse_cdf(np.sort(rng.random(M)), W)


def residual(W: np.ndarray, rng: np.random.Generator, M: int | None = None) -> np.ndarray:
    M = W.size if M is None else M
    counts = np.floor(M * W).astype(np.int64)
    R = M - int(counts.sum())
    idx = np.repeat(np.arange(W.size), counts)
    if R > 0:
        res = M * W - counts
        res = res / res.sum()
        idx = np.concatenate([idx, _inverse_cdf(np.sort(rng.random(R)), res)])
    return np.sort(idx)


#: the schemes by name (``filter.resampler``): :data:`lmswarm.registry.RESAMPLERS` names the
#: functions above
RESAMPLERS: Registry[Callable[..., np.ndarray]] = registry.RESAMPLERS


def get_resampler(name: str) -> Callable[..., np.ndarray]:
    """The scheme ``name``; a ``ValueError`` listing the valid names for another."""
    return RESAMPLERS.get(name)
