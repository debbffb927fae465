"""Tests of the resampling schemes and the effective-sample-size helpers.

Every scheme is unbiased: the expected number of copies of particle i is N W_i. Systematic
resampling is also "minimal-variance": each count is floor(N W_i) or ceil(N W_i). Residual
resampling keeps floor(N W_i) copies deterministically and draws the rest multinomially.
"""

from __future__ import annotations

import numpy as np
import pytest

from lmswarm import _jit
from lmswarm.estimation.resampling import RESAMPLERS, ess_of, get_resampler, normalize


def dirichlet_weights(rng: np.random.Generator, N: int) -> np.ndarray:
    W = rng.dirichlet(np.full(N, 0.7))
    return W / W.sum()


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_returns_n_indices_in_range(name):
    f = get_resampler(name)
    assert f is RESAMPLERS[name]
    rng = np.random.default_rng(0)
    for N in (1, 2, 17, 200):
        W = dirichlet_weights(rng, N)
        idx = f(W, rng)
        assert idx.shape == (N,)
        assert np.issubdtype(idx.dtype, np.integer)
        assert idx.min() >= 0 and idx.max() < N
        # zero-weight particles are never picked
        W0 = W.copy()
        W0[::2] = 0.0
        if W0.sum() > 0:
            W0 /= W0.sum()
            assert np.all(W0[f(W0, rng)] > 0)
    # M different from N
    idx = f(dirichlet_weights(rng, 10), rng, 37)
    assert idx.shape == (37,) and idx.max() < 10


@pytest.mark.parametrize("name", sorted(RESAMPLERS))
def test_counts_are_unbiased(name):
    """Mean counts over R draws are within 5 multinomial standard errors of N W.

    The multinomial standard deviation sqrt(N W (1 - W)) bounds that of every scheme here,
    so 5 sqrt(N W (1 - W) / R) is a conservative per-particle tolerance.
    """
    f = RESAMPLERS[name]
    rng = np.random.default_rng(12345)
    N, R = 20, 3000
    W = dirichlet_weights(np.random.default_rng(99), N)
    counts = np.zeros(N)
    for _ in range(R):
        counts += np.bincount(f(W, rng), minlength=N)
    mean = counts / R
    tol = 5 * np.sqrt(N * W * (1 - W) / R) + 1e-12
    assert np.all(np.abs(mean - N * W) <= tol), np.max(np.abs(mean - N * W) / tol)


def test_systematic_counts_within_one():
    f = RESAMPLERS["systematic"]
    rng = np.random.default_rng(3)
    for N in (5, 50, 500):
        for _ in range(20):
            W = dirichlet_weights(rng, N)
            c = np.bincount(f(W, rng), minlength=N)
            assert c.sum() == N
            assert np.all(np.abs(c - N * W) < 1.0)


def test_residual_counts_keep_integer_parts():
    """floor(N W_i) copies are deterministic; the R = N - sum floor(N W) rest are random.

    Note: with a multinomial residual step a particle can receive more than one extra copy,
    so |count - N W| < 1 is *not* guaranteed (see `test_residual_extra_copies_can_exceed_one`).
    """
    f = RESAMPLERS["residual"]
    rng = np.random.default_rng(4)
    for N in (5, 50, 500):
        for _ in range(20):
            W = dirichlet_weights(rng, N)
            c = np.bincount(f(W, rng), minlength=N)
            fl = np.floor(N * W)
            R = N - fl.sum()
            assert c.sum() == N
            assert np.all(c >= fl)
            assert np.all(c - fl <= R)
            # an exactly integer N W is reproduced exactly
    W = np.array([0.5, 0.25, 0.25, 0.0])
    c = np.bincount(f(W, rng), minlength=4)
    np.testing.assert_array_equal(c, [2, 1, 1, 0])


def test_residual_extra_copies_can_exceed_one():
    """Documents the multinomial residual step: counts may exceed ceil(N W)."""
    f = RESAMPLERS["residual"]
    rng = np.random.default_rng(5)
    W = np.array([0.24, 0.24, 0.24, 0.28])  # floor(4 W) = [0, 0, 0, 1], three residual draws
    dev = max(np.max(np.bincount(f(W, rng), minlength=4) - 4 * W) for _ in range(200))
    assert dev > 1.0


def test_get_resampler_unknown_name():
    with pytest.raises(ValueError, match="nope") as e:
        get_resampler("nope")
    for name in RESAMPLERS:
        assert name in str(e.value)


# -- weights and ESS ---------------------------------------------------------------------


@pytest.mark.parametrize("N", [1, 7, 1000])
def test_ess_uniform_and_one_hot(N):
    lw = np.full(N, -3.2)
    assert ess_of(lw) == pytest.approx(N, rel=1e-12)
    np.testing.assert_allclose(normalize(lw), 1.0 / N, rtol=1e-12)
    one_hot = np.full(N, -np.inf)
    one_hot[N // 2] = 0.0
    assert ess_of(one_hot) == pytest.approx(1.0, rel=1e-12)
    assert normalize(one_hot)[N // 2] == 1.0


def test_ess_invariant_to_constant_and_handles_minus_inf():
    rng = np.random.default_rng(6)
    lw = rng.normal(0, 2, 300)
    lw[::7] = -np.inf
    ref = ess_of(lw)
    w = np.exp(lw)
    assert ref == pytest.approx(w.sum() ** 2 / np.sum(w * w), rel=1e-12)
    for c in (-1e4, -50.0, 0.5, 700.0, 1e5):
        assert ess_of(lw + c) == pytest.approx(ref, rel=1e-9)
        W = normalize(lw + c)
        assert 1.0 / np.dot(W, W) == pytest.approx(ref, rel=1e-9)
        assert W.sum() == pytest.approx(1.0, rel=1e-12)
        assert np.all(W[::7] == 0.0)
        np.testing.assert_allclose(W, w / w.sum(), rtol=1e-9)
    # batched along the last axis
    B = np.stack([lw, np.zeros(300), lw + 3.0])
    np.testing.assert_allclose(ess_of(B), [ref, 300.0, ref], rtol=1e-12)
    np.testing.assert_allclose(normalize(B)[1], 1.0 / 300, rtol=1e-12)
    np.testing.assert_allclose(normalize(B)[2], normalize(lw), rtol=1e-12)


def test_normalize_of_one_row_is_the_broadcast_form_bit_for_bit():
    """The one-row path (scalar max and sum, the division in place) gives what the
    broadcast form gives, bit for bit, with -inf log-weights and an all -inf row (NaN)."""
    rng = np.random.default_rng(4)
    for _ in range(300):
        N = int(rng.integers(1, 2000))
        lw = rng.normal(0.0, rng.uniform(0.01, 50.0), N) + rng.uniform(-1e3, 1e3)
        lw[rng.random(N) < 0.1] = -np.inf
        lw[int(rng.integers(N))] = 0.0
        np.testing.assert_array_equal(normalize(lw), normalize(lw[None, :])[0])
    with np.errstate(invalid="ignore"):
        bad = np.full(5, -np.inf)
        np.testing.assert_array_equal(normalize(bad), normalize(bad[None, :])[0])


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed")
def test_compiled_systematic_is_numpys_bit_for_bit(monkeypatch):
    """The compiled systematic scheme (one merge of the points (r + k) / M through the cdf)
    gives numpy's cumsum-and-searchsorted ancestors and leaves the generator where numpy's
    does: Dirichlet weights, weights with zeros, one-hot (first, last), equal, tiny, M above
    and below N, and weights whose running sum passes 1 before the last (numpy's own path
    then, as for a negative or NaN weight)."""
    from lmswarm.estimation import resampling

    rng = np.random.default_rng(21)
    cases = []
    for N in (1, 2, 3, 17, 200, 1000):
        W = dirichlet_weights(rng, N)
        Z = W.copy()
        Z[rng.random(N) < 0.5] = 0.0
        cases += [W, Z / Z.sum() if Z.sum() else W, np.full(N, 1.0 / N)]
        cases += [np.eye(N)[0], np.eye(N)[-1], np.full(N, 1e-300)]
    over = np.array([0.5, 0.5 + 2**-52, 0.0])  # a running sum above 1 before the last
    cases += [over, np.array([0.5, np.nan, 0.5]), np.array([0.7, -0.2, 0.5])]
    assert np.cumsum(over)[-2] > 1.0
    for W in cases:
        for M in (None, 1, 16, 2 * W.size + 1):
            seed = int(rng.integers(2**32))
            out = {}
            for mode in ("numpy", "numba"):
                monkeypatch.setattr(_jit, "MODE", mode)
                g = np.random.default_rng(seed)
                out[mode] = (resampling.systematic(W, g, M), g.bit_generator.state)
            np.testing.assert_array_equal(out["numba"][0], out["numpy"][0])
            assert out["numba"][0].dtype == out["numpy"][0].dtype
            assert out["numba"][1] == out["numpy"][1]
    # the compiled merge itself (not numpy's fallback) on the ordinary weights, at r near 1
    W = dirichlet_weights(rng, 200)
    for r in (0.0, 0.5, np.nextafter(1.0, 0.0)):
        expect = resampling._inverse_cdf((r + np.arange(200)) / 200, W)
        np.testing.assert_array_equal(resampling._systematic(W, r, 200), expect)
    assert resampling._systematic(over, 0.5, 10).size == 0  # numpy's path taken for these
