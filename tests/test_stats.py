"""Study statistics on synthetic data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from lmswarm.experiments.stats import (
    error_at,
    error_auc,
    mean_interval,
    median_interval,
    median_rank,
    paired,
    replicates_to_resolve,
    time_to_localize,
)


def test_time_to_localize_is_the_first_step_it_stays_inside():
    err = np.array(
        [
            [50.0, 20.0, 8.0, 12.0, 9.0, 5.0, 4.0],  # inside at 2, out at 3, stays from 4
            [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0],  # always inside
            [50.0, 5.0, 5.0, 5.0, 5.0, 5.0, 11.0],  # leaves at the end: never localized
            [50.0, 40.0, 30.0, 20.0, 15.0, 12.0, 10.0],  # on the radius counts as inside
        ]
    )
    assert time_to_localize(err, 10.0).tolist() == [4.0, 0.0, math.inf, 6.0]
    assert time_to_localize(err[0], 10.0) == 4.0  # one curve
    assert time_to_localize(err[0], 4.5) == 6.0
    assert time_to_localize(np.stack([err, err]), 10.0).shape == (2, 4)


def test_error_at_steps_and_area():
    K = 60
    err = np.arange(K, -1, -1, dtype=float)  # K - k
    assert error_at(err, (25, 50, 75)).tolist()[:2] == [35.0, 10.0]
    assert math.isnan(error_at(err, (25, 50, 75))[2])  # past the run
    assert error_auc(err) == pytest.approx(K * K / 2)  # exact for a linear curve
    assert error_auc(np.ones((3, 11))).tolist() == [10.0] * 3


def test_mean_interval_is_the_t_interval():
    m, lo, hi = mean_interval([1.0, 2.0, 3.0, 4.0, 5.0, np.nan])
    h = sps.t.ppf(0.975, 4) * math.sqrt(2.5) / math.sqrt(5)  # sd of 1..5 is sqrt(2.5)
    assert (m, lo, hi) == pytest.approx((3.0, 3.0 - h, 3.0 + h))
    assert hi - lo == pytest.approx(3.9265, abs=1e-4)  # 2 x 2.7764 x 1.5811 / 2.2361
    assert math.isnan(mean_interval([2.0])[1])


def test_median_interval_order_statistics():
    # n = 20: P(B <= 5) = 0.0207 <= 0.025 < P(B <= 6) = 0.0577 -> [x_(6), x_(15)]
    assert median_rank(20) == 6
    x = np.random.default_rng(0).permutation(np.arange(1.0, 21.0))
    assert median_interval(x) == (10.5, 6.0, 15.0)
    assert median_rank(5) == 0  # 2 / 32 > 0.05: no 95 % interval from 5 values
    med, lo, hi = median_interval([3.0, 1.0, 2.0, 5.0, 4.0])
    assert med == 3.0 and math.isnan(lo) and math.isnan(hi)
    # never-localized (inf) replicates sort above the rest
    assert median_interval([1.0, 2.0, np.inf])[0] == 2.0
    assert median_interval(np.full(20, np.inf))[0] == math.inf


def test_median_interval_coverage_on_a_heavy_tail():
    rng = np.random.default_rng(1)
    x = rng.standard_cauchy((4000, 20)) + 7.0  # median 7, no mean
    lo = np.array([median_interval(r)[1] for r in x])
    hi = np.array([median_interval(r)[2] for r in x])
    cover = np.mean((lo <= 7.0) & (hi >= 7.0))
    # exact coverage 1 - 2 P(B <= 5) = 0.9586; 4000 draws: sd 0.003
    assert cover == pytest.approx(0.9586, abs=0.012)


def test_replicates_to_resolve_closed_form():
    # n = 7 is the first with t_{n-1} / sqrt(n) < 1: 2.447 / 2.646 = 0.925; n = 6: 1.050
    assert replicates_to_resolve(1.0, 1.0) == 7
    assert replicates_to_resolve(-1.0, 1.0) == 7
    assert replicates_to_resolve(0.0, 1.0) == math.inf
    n = replicates_to_resolve(0.1, 1.0)
    q = sps.t.ppf(0.975, [n - 2, n - 1])
    assert q[1] / math.sqrt(n) < 0.1 <= q[0] / math.sqrt(n - 1)


def test_paired_differences_cancel_the_shared_spread():
    rng = np.random.default_rng(2)
    common = rng.lognormal(1.0, 1.0, 20)  # heavy-tailed, shared by both arms (same seeds)
    x = common + 0.5 + rng.normal(0, 0.1, 20)
    p = paired(x, common)
    assert p.n == 20
    assert p.resolved and p.median_resolved
    assert p.lo < 0.5 < p.hi
    assert p.median_lo < 0.5 < p.median_hi
    assert p.n_needed <= 3
    # the unpaired intervals of the two arms overlap: the shared spread hides the shift
    assert mean_interval(x)[1] < mean_interval(common)[2]
    same = paired(common, common)
    assert (same.mean, same.sd, same.resolved, same.n_needed) == (0.0, 0.0, False, math.inf)


def test_paired_uses_replicates_both_arms_have():
    x = np.array([1.0, 2.0, np.nan, 4.0, np.inf])
    y = np.array([0.0, 1.0, 1.0, np.nan, 1.0])
    p = paired(x, y)
    assert p.n == 2 and p.mean == 1.0 and p.sd == 0.0
    assert p.n_needed == 2
