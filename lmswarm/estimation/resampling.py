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
    M = W.size if M is None else M
    return _inverse_cdf((rng.random() + np.arange(M)) / M, W)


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
