"""Statistics of study replicates: time-resolved error metrics and paired comparisons.

Pure numpy/scipy, no IO. An error curve is the swarm RMSE at every step, ``err : (..., K+1)``
(step 0 is the prior). Intervals are two-sided at ``level`` (default 95 %):

* the mean: Student t on the values (on the per-replicate differences for a paired
  comparison: replicate r of every cell shares its seeds, so the differences are free of the
  between-replicate spread);
* the median: the distribution-free order-statistic interval [x_(l), x_(n+1-l)], l the largest
  integer with P(B <= l - 1) <= (1 - level) / 2 for B ~ Binomial(n, 1/2); its coverage is at
  least ``level`` whatever the distribution, so it suits heavy-tailed metrics such as RMSE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

LEVEL = 0.95
#: the steps at which the error is reported (and the final step)
STEPS = (25, 50, 75)


# -- time-resolved metrics ---------------------------------------------------------------------
def time_to_localize(err: np.ndarray, radius: float) -> np.ndarray:
    """First step k from which the error stays within ``radius``: err[j] <= radius for every
    j >= k. ``err : (..., K+1)`` -> ``(...)`` float; ``inf`` where the final error is outside."""
    err = np.asarray(err, dtype=float)
    inside = err <= radius
    # stays[..., k] = all(inside[..., k:])
    stays = np.flip(np.logical_and.accumulate(np.flip(inside, axis=-1), axis=-1), axis=-1)
    first = np.argmax(stays, axis=-1).astype(float)
    return np.where(stays[..., -1], first, np.inf)


def error_at(err: np.ndarray, steps: tuple[int, ...] = STEPS) -> np.ndarray:
    """``err : (..., K+1)`` at each of ``steps``: ``(..., len(steps))``, nan past step K."""
    err = np.asarray(err, dtype=float)
    K = err.shape[-1] - 1
    idx = np.asarray(steps)
    out = err[..., np.minimum(idx, K)]
    return np.where(idx <= K, out, np.nan)


def error_auc(err: np.ndarray) -> np.ndarray:
    """Area under the error curve, trapezoid rule over unit steps: ``(..., K+1)`` -> ``(...)``
    (units x steps; K times the time-averaged error)."""
    return np.trapezoid(np.asarray(err, dtype=float), axis=-1)


# -- intervals ---------------------------------------------------------------------------------
def _finite(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=float).ravel()
    return a[np.isfinite(a)]


def mean_interval(x: np.ndarray, level: float = LEVEL) -> tuple[float, float, float]:
    """(mean, low, high) of the finite values: the Student-t interval of the mean (nan bounds
    below two values; everything nan without any)."""
    a = _finite(x)
    if a.size == 0:
        return math.nan, math.nan, math.nan
    m = float(a.mean())
    if a.size < 2:
        return m, math.nan, math.nan
    h = float(stats.t.ppf(0.5 + level / 2, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size))
    return m, m - h, m + h


def median_rank(n: int, level: float = LEVEL) -> int:
    """The 1-based rank l of the order-statistic interval [x_(l), x_(n+1-l)] of the median;
    0 when n is too small for any such interval to reach ``level``."""
    alpha = (1 - level) / 2
    ks = np.arange(n + 1)
    ok = stats.binom.cdf(ks, n, 0.5) <= alpha  # P(B <= l - 1) <= alpha, with k = l - 1
    return int(ks[ok][-1] + 1) if ok.any() else 0


def median_interval(x: np.ndarray, level: float = LEVEL) -> tuple[float, float, float]:
    """(median, low, high) of the values that are not nan (``inf`` counts, as a value above
    every other): the order-statistic interval (nan bounds when n is too small)."""
    a = np.sort(np.asarray(x, dtype=float).ravel())
    a = a[~np.isnan(a)]
    if a.size == 0:
        return math.nan, math.nan, math.nan
    med = float(np.median(a))  # an inf value sorts above every other
    l = median_rank(a.size, level)
    if l == 0:
        return med, math.nan, math.nan
    return med, float(a[l - 1]), float(a[a.size - l])


def replicates_to_resolve(mean: float, sd: float, level: float = LEVEL) -> float:
    """The smallest n >= 2 at which a t interval of half-width t_{n-1} sd / sqrt(n) excludes a
    mean difference ``mean`` of spread ``sd``; ``inf`` for a zero mean (or an unknown one)."""
    if not (math.isfinite(mean) and math.isfinite(sd)) or mean == 0:
        return math.inf
    if sd == 0:
        return 2.0
    q = 0.5 + level / 2
    n = max(2, math.ceil((stats.norm.ppf(q) * sd / abs(mean)) ** 2))  # z start, t is wider
    while stats.t.ppf(q, n - 1) * sd / math.sqrt(n) >= abs(mean):
        n += 1
    return float(n)


@dataclass(frozen=True)
class Paired:
    """Paired comparison of a cell to a reference, over the replicates both have.

    ``d = x - y`` per replicate; ``mean`` with its t interval, ``median`` with its
    order-statistic interval, ``sd`` of the differences; ``resolved`` when the t interval
    excludes 0; ``n_needed``: the replicates a t interval would need at this mean and spread.
    """

    n: int
    mean: float
    lo: float
    hi: float
    median: float
    median_lo: float
    median_hi: float
    sd: float
    n_needed: float

    @property
    def resolved(self) -> bool:
        """The t interval of the mean difference excludes 0."""
        return bool(self.lo > 0 or self.hi < 0)

    @property
    def median_resolved(self) -> bool:
        """The order-statistic interval of the median difference excludes 0."""
        return bool(self.median_lo > 0 or self.median_hi < 0)


def paired(x: np.ndarray, y: np.ndarray, level: float = LEVEL) -> Paired:
    """Compare ``x`` to ``y`` (aligned by replicate, each ``(R,)``) on the replicates where both
    are finite."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    d = x[ok] - y[ok]
    m, lo, hi = mean_interval(d, level)
    med, mlo, mhi = median_interval(d, level)
    sd = float(d.std(ddof=1)) if d.size >= 2 else math.nan
    return Paired(int(d.size), m, lo, hi, med, mlo, mhi, sd, replicates_to_resolve(m, sd, level))
