"""Passive seeker (eqs. 4-8) and the likelihood of its K-bit quantized output (eqs. 20-21).

A measurement taken at pose ``[x, y, phi]`` of an emitter ``r = [x_T, y_T, alpha]`` is either
"no detection" or a detection ``(rss, bear)``. Broadcast and fused measurements are
quantized: one *outcome* integer per measurement,

    o = a * L + b   for a detection in rss cell a and relative-bearing cell b,
    o = L * L       (``NO_DET``) for no detection,

so a pose has ``L*L + 1`` outcomes. Their probabilities for N particles at P poses come from
two factor tables (rss and bearing are independent given r):

    P(o = a L + b | r) = Pr[a] * Pb[b],   P(NO_DET | r) = 1 - sum(Pr) * sum(Pb),

with ``Pr[a]`` the mass of rss cell a (zero beyond range_max under ``beyond_range="silent"``)
and ``Pb[b]`` the mass of bearing cell b of the wrapped mixture noise (eq. 7), the detection
conditions of eq. 8 folded in (rss >= 0, |bear - phi| <= phi_fov on the noisy values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.special import ndtr, stdtr

from lmswarm.angles import wrap
from lmswarm.config import PriorConfig, QuantizerConfig, SeekerConfig
from lmswarm.quantizer import Quantizer

_LN10 = math.log(10.0)


@dataclass(frozen=True, slots=True)
class Measurement:
    """A raw seeker reading: ``detected`` with ``rss`` and absolute bearing ``bear`` (rad)."""

    detected: bool
    rss: float = 0.0
    bear: float = 0.0


@lru_cache(maxsize=8)
def _wrapped_cdf_table(xi: float, df: float, scale: float, sd: float, n: int = 8193):
    """Grid and values of G on [-pi, pi]: the CDF of the bearing noise w wrapped to the circle.

    G(x) = sum_k F(x + 2 pi k) - F(-pi + 2 pi k), F the mixture CDF of eq. 7
    (xi * t_df(scale) + (1 - xi) * N(0, sd^2)); G(-pi) = 0, G(pi) = 1.
    """
    grid = np.linspace(-np.pi, np.pi, n)
    k = np.arange(-40, 41)[:, None] * 2 * np.pi

    def F(x):
        return xi * stdtr(df, x / scale) + (1 - xi) * ndtr(x / sd)

    G = (F(grid[None, :] + k) - F(-np.pi + k)).sum(axis=0)
    G = (G - G[0]) / (G[-1] - G[0])
    G.setflags(write=False)
    return grid, G


class SeekerModel:
    """Seeker sampling and quantized likelihoods, vectorized over particles and poses."""

    def __init__(self, seeker: SeekerConfig, quantizer: QuantizerConfig, prior: PriorConfig):
        self.cfg = seeker
        self.quantizer = q = Quantizer(quantizer, seeker, prior)
        self.L, self.NO_DET, self.n_outcomes = q.L, q.NO_DET, q.n_outcomes
        self.fov, self.rss_max = q.fov, q.rss_max
        self.rss_edges, self.bear_edges = q.rss_edges, q.bear_edges
        grid, G = _wrapped_cdf_table(seeker.xi, seeker.t_df, seeker.t_scale, seeker.gauss_sd)
        # the table extended by periodicity to [-3 pi, 3 pi] for branch-free interpolation
        n = grid.size - 1
        self._Gx = np.concatenate([G[:-1] - 1.0, G[:-1], G + 1.0])
        self._dGx = np.diff(self._Gx)
        self._inv_h = n / (2 * np.pi)
        assert self._Gx.size == 3 * n + 1
        self._silent = seeker.beyond_range == "silent"
        self._fast = None

    # -- noise ---------------------------------------------------------------------------
    def G(self, x: np.ndarray) -> np.ndarray:
        """Wrapped-noise CDF extended to the real line: G(x + 2 pi) = G(x) + 1.

        Linear interpolation in a uniform table over [-3 pi, 3 pi] (error < 1e-7), which
        covers every argument the likelihoods form; others are reduced by periodicity.
        """
        x = np.asarray(x, dtype=float)
        if x.size and np.max(np.abs(x)) >= 3 * np.pi:
            n = np.floor((x + np.pi) / (2 * np.pi))
            return n + self.G(x - 2 * np.pi * n)
        u = (x + 3 * np.pi) * self._inv_h
        i = u.astype(np.int64)
        np.clip(i, 0, self._Gx.size - 2, out=i)
        return np.take(self._Gx, i) + (u - i) * np.take(self._dGx, i)

    def sample_noise(self, rng: np.random.Generator, size=None) -> np.ndarray:
        """Bearing noise w of eq. 7: t_df with probability xi, else Gaussian."""
        c = self.cfg
        t = rng.standard_t(c.t_df, size=size) * c.t_scale
        g = rng.normal(0.0, c.gauss_sd, size=size)
        return np.where(rng.random(size=size) < c.xi, t, g)

    # -- geometry ------------------------------------------------------------------------
    def _geometry(self, X: np.ndarray, poses: np.ndarray):
        """Mean rss ``m``, in-range mask and relative true bearing for ``X:(N,3)``, ``poses:(P,3)``.

        Returns arrays of shape (P, N).
        """
        c = self.cfg
        dx = X[None, :, 0] - poses[:, None, 0]
        dy = X[None, :, 1] - poses[:, None, 1]
        dist = np.hypot(dx, dy)
        rng_ = np.maximum(c.range_max - dist, 0.0)  # eq. 5, max(range_max - dist, 0)
        m = c.mu * np.log1p(rng_ / X[None, :, 2]) / _LN10  # eq. 4 mean
        inr = dist < c.range_max if self._silent else np.ones_like(dist, dtype=bool)
        delta = np.arctan2(dy, dx) - poses[:, None, 2]  # eq. 6, relative to heading
        # both angles lie in (-pi, pi], so one shift wraps the difference
        delta -= (2 * np.pi) * (delta > np.pi)
        delta += (2 * np.pi) * (delta <= -np.pi)
        return m, inr, delta

    # -- sampling ------------------------------------------------------------------------
    def sample(self, rng: np.random.Generator, pose: np.ndarray, r: np.ndarray) -> Measurement:
        """Draw one raw measurement at ``pose : (3,)`` of the emitter ``r : (3,)`` (eqs. 4-8)."""
        pose = np.asarray(pose, dtype=float).reshape(1, 3)
        m, inr, delta = self._geometry(np.asarray(r, dtype=float).reshape(1, 3), pose)
        rss = float(m[0, 0] + self.cfg.sigma_rss * rng.standard_normal())  # eq. 4
        rel = float(wrap(delta[0, 0] + self.sample_noise(rng)))  # eqs. 6-7
        detected = bool(inr[0, 0]) and rss >= 0.0 and abs(rel) <= self.fov  # eq. 8
        if not detected:
            return Measurement(False)
        return Measurement(True, rss, float(wrap(rel + pose[0, 2])))

    def quantize(self, z: Measurement, phi: float) -> int:
        """Outcome index of ``z`` taken with heading ``phi`` (eq. 20)."""
        return self.quantizer.quantize(z.detected, z.rss, z.bear, phi)

    # -- likelihood tables ---------------------------------------------------------------
    def cell_probs(self, X: np.ndarray, poses: np.ndarray):
        """Factor tables of eq. 21 for particles ``X : (N, 3)`` at ``poses : (P, 3)``.

        Returns ``Pr : (P, N, L)`` (rss cell masses, zero out of range) and
        ``Pb : (P, N, L)`` (bearing cell masses). Outcome probabilities are
        ``Pr[..., a] * Pb[..., b]`` and ``1 - Pr.sum(-1) * Pb.sum(-1)`` for no detection.
        """
        m, inr, delta = self._geometry(X, np.atleast_2d(poses))
        s = self.cfg.sigma_rss
        # p(a | r) = F(q_{a+1}) - F(q_a) written as ndtr(m - q_a) - ndtr(m - q_{a+1}) (eq. 21)
        Fr = ndtr((m[..., None] - self.rss_edges) / s)
        Pr = (Fr[..., :-1] - Fr[..., 1:]) * inr[..., None]
        Gb = self.G(self.bear_edges - delta[..., None])
        Pb = np.diff(Gb, axis=-1)
        return np.maximum(Pr, 0.0), np.maximum(Pb, 0.0)

    def cell_probs_fast(self, X: np.ndarray, poses: np.ndarray, entropies: bool = False):
        """:meth:`cell_probs` by linear interpolation in tables over m and the relative bearing.

        Same shapes, float32; errors below 1e-6 per cell (tables of 17000 x L and 4097 x L).
        The planner evaluates thousands of poses per decision and uses this; the filter uses
        the exact :meth:`prob`. With ``entropies`` also returns ``Hr = -sum_a Pr log Pr`` and
        ``Hb = -sum_b Pb log Pb``, ``(P, N)`` each, from the same tables.
        """
        if self._fast is None:
            self._fast = self._build_fast_tables()
        hm, Tr, Tb = self._fast
        L = self.L
        m, inr, delta = self._geometry(X, np.atleast_2d(poses))
        u = m * (1.0 / hm)
        i = np.minimum(u.astype(np.int64), Tr.shape[0] - 2)
        f = (u - i).astype(np.float32)[..., None]
        R = (Tr[i] * (1 - f) + Tr[i + 1] * f) * inr[..., None]
        v = (delta + np.pi) * ((Tb.shape[0] - 1) / (2 * np.pi))
        j = np.minimum(v.astype(np.int64), Tb.shape[0] - 2)
        g = (v - j).astype(np.float32)[..., None]
        B = Tb[j] * (1 - g) + Tb[j + 1] * g
        if entropies:
            return R[..., :L], B[..., :L], R[..., L], B[..., L]
        return R[..., :L], B[..., :L]

    def _build_fast_tables(self):
        """Rows of cell masses, plus their entropy in the last column, over m and delta."""
        from scipy.special import xlogy

        s = self.cfg.sigma_rss
        hm = 0.01
        mg = np.arange(0.0, self.rss_max + 10 * s + 2 * hm, hm)
        Fr = ndtr((mg[:, None] - self.rss_edges) / s)
        Tr = np.maximum(Fr[:, :-1] - Fr[:, 1:], 0.0)
        dg = np.linspace(-np.pi, np.pi, 4097)
        Tb = np.maximum(np.diff(self.G(self.bear_edges - dg[:, None]), axis=-1), 0.0)
        Tr = np.column_stack([Tr, -xlogy(Tr, Tr).sum(-1)]).astype(np.float32)
        Tb = np.column_stack([Tb, -xlogy(Tb, Tb).sum(-1)]).astype(np.float32)
        return hm, Tr, Tb

    def outcome_probs(self, X: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Probabilities of every outcome, ``(P, N, L*L + 1)`` (the last is no detection)."""
        Pr, Pb = self.cell_probs(X, poses)
        P, N, L = Pr.shape
        out = np.empty((P, N, L * L + 1))
        out[..., :-1] = (Pr[..., :, None] * Pb[..., None, :]).reshape(P, N, L * L)
        out[..., -1] = np.clip(1.0 - Pr.sum(-1) * Pb.sum(-1), 0.0, 1.0)
        return out

    def prob(self, X: np.ndarray, poses: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """P(o_m | r_n, pose_m) for ``X : (N, 3)``, ``poses : (M, 3)``, ``outcomes : (M,)``.

        Returns ``(N, M)``. Computes only the cells observed, so the cost is O(N M).
        """
        poses = np.atleast_2d(poses)
        o = np.asarray(outcomes, dtype=np.int64).reshape(-1)
        m, inr, delta = self._geometry(X, poses)  # (M, N)
        s = self.cfg.sigma_rss
        det = o != self.NO_DET
        a = np.where(det, o // self.L, 0)
        b = np.where(det, o % self.L, 0)
        lo = np.where(det, self.rss_edges[a], 0.0)[:, None]
        hi = np.where(det, self.rss_edges[a + 1], np.inf)[:, None]
        blo = np.where(det, self.bear_edges[b], -self.fov)[:, None]
        bhi = np.where(det, self.bear_edges[b + 1], self.fov)[:, None]
        pr = ndtr((m - lo) / s) - ndtr((m - hi) / s)  # cell mass (all of rss >= 0 for NO_DET)
        pb = self.G(bhi - delta) - self.G(blo - delta)
        pdet = inr * pr * pb
        p = np.where(det[:, None], pdet, 1.0 - pdet)
        return np.clip(p, 0.0, 1.0).T

    def loglik(
        self, X: np.ndarray, poses: np.ndarray, outcomes: np.ndarray, floor: float = 0.0
    ) -> np.ndarray:
        """sum_m log max(P(o_m | r_n), floor) over measurements, ``(N,)`` (eqs. 19, 21)."""
        if len(outcomes) == 0:
            return np.zeros(len(X))
        p = self.prob(X, poses, outcomes)
        with np.errstate(divide="ignore"):
            return np.log(np.maximum(p, floor)).sum(axis=1)
