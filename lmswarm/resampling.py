"""Log-weights and resampling schemes, keyed by name.

Every scheme maps normalized weights ``W : (N,)`` to ``M`` ancestor indices, drawing
from the ``rng`` it is given.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp


@dataclass(frozen=True, slots=True)
class Weights:
    """Normalized view of log-weights ``lw : (N,)`` (max-subtracted, logsumexp)."""

    lw: np.ndarray

    @property
    def log_W(self) -> np.ndarray:
        return self.lw - logsumexp(self.lw)

    @property
    def W(self) -> np.ndarray:
        W = np.exp(self.log_W)
        return W / W.sum()

    @property
    def ess(self) -> float:
        """Effective sample size 1 / sum W^2."""
        W = self.W
        return float(1.0 / np.dot(W, W))


def ess_of(lw: np.ndarray) -> float:
    """ESS of log-weights ``lw : (..., N)`` along the last axis (float for 1-D input)."""
    lw = lw - np.max(lw, axis=-1, keepdims=True)
    w = np.exp(lw)
    out = w.sum(axis=-1) ** 2 / np.sum(w * w, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def _inverse_cdf(u: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Ancestors for sorted uniforms ``u : (M,)`` under weights ``W : (N,)``."""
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


RESAMPLERS: dict[str, Callable[..., np.ndarray]] = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
    "residual": residual,
}


def get_resampler(name: str) -> Callable[..., np.ndarray]:
    try:
        return RESAMPLERS[name]
    except KeyError:
        raise ValueError(
            f"unknown resampler {name!r}; valid: {', '.join(sorted(RESAMPLERS))}"
        ) from None
