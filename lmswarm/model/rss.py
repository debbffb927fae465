"""The seeker's mean rss (eq. 4 with eq. 5's range) and its inverse: the one place they are
written (the seeker's likelihoods, the quantizer's rss scale, the IEKF's prediction and the
re-seed's range bands all call these)."""

from __future__ import annotations

import math

import numpy as np

_LN10 = math.log(10.0)


def mean_rss(g, alpha, mu: float):
    """Mean rss ``mu log10(1 + g / alpha)`` (eq. 4) of an emitter of parameter ``alpha`` at
    range ``g = max(range_max - d, 0)`` (eq. 5); arrays broadcast. Written ``mu log1p(g /
    alpha) / ln 10`` (log1p keeps the small-g digits)."""
    return mu * np.log1p(g / alpha) / _LN10


def rss_range(m, alpha, mu: float):
    """The inverse of :func:`mean_rss` in g: ``g = alpha (10^(m / mu) - 1)``."""
    return alpha * (10.0 ** (m / mu) - 1.0)
