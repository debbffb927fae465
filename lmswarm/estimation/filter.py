"""Particle filter over the static emitter state r = [x_T, y_T, alpha] (eqs. 17-19).

Resample-move SMC:

* weights are log-weights; an update multiplies in the likelihood of every quantized
  measurement of the batch (eq. 19, fusion of several agents' measurements);
* when the ESS would fall below ``ess_threshold * N`` the update is *tempered*: the batch
  likelihood is brought in by powers phi_1 < phi_2 < ... < 1 chosen so that each stage keeps
  ESS = ess_threshold * N, with resampling and rejuvenation between stages (``tempering``);
* rejuvenation is a Metropolis-Hastings move (not a regularized jitter): random-walk proposals
  in (x, y, log alpha) with covariance h^2 * Cov(cloud), accepted against the prior times the
  *full* measurement history, so the target stays the exact posterior and the cloud keeps
  shrinking instead of collapsing onto a few duplicated points. The proposal scale h starts at
  the 3-D kernel optimum (4 / (5 N))^(1/7) and adapts between sweeps towards an acceptance
  rate of 0.4 (``bandwidth = 0``), or is fixed (``bandwidth > 0``).

Contradiction and recovery (issue 12). Moves only follow a resampling, and resampling only
follows a fall of the ESS, so a batch that lowers every particle's weight alike (a measurement
no particle can explain, floored at ``lik_floor`` for all of them) would leave the cloud frozen
where the data says the emitter is not. Every batch is therefore tested against the cloud's
predictive before it is fused: a measurement is *contradicting* when its predictive tail
probability P_pred(p_pred(O) <= p_pred(o)) is below ``recovery_p`` (a floored-for-all
measurement always is). A contradicted batch re-seeds the cloud: candidates are drawn from a
defensive mixture q of kernels around the particles at widening scales (1, 4, 16, 64 times the
move scale), the uniform prior and, for each contradicting detection, its range band (the
ground within range_max its rss cell allows, eqs. 4, 5, 8), weighted by prior * p(full
history) / q (importance sampling, so the target is still the exact posterior), then
resampled and moved. Counters:
``n_floored`` measurements floored for every particle, ``n_recoveries`` re-seeds,
``n_unresolved`` re-seeds after which a measurement still contradicted the cloud.

Cost (the swarm's round deadline): every log p(o | r) is <= 0, so the newest measurements
bound a log-likelihood from above; the re-seed scores the whole history only for the
candidates whose importance weight can matter (:meth:`ParticleFilter._importance`), and an MH
move stops scoring a proposal once it is below the acceptance bar. Neither changes a draw or
a decision.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from lmswarm import _jit
from lmswarm.config import FilterConfig, PriorConfig
from lmswarm.estimation.metrics import gaussian_entropy
from lmswarm.estimation.resampling import ess_of, get_resampler, normalize, systematic
from lmswarm.model import fusion_kernel
from lmswarm.model.rss import mean_rss, rss_range
from lmswarm.model.seeker import SeekerModel

_RESEED_SCALES = (1.0, 4.0, 16.0, 64.0)  # re-seeding kernels, in units of the move scale h
_RESEED_PRIOR = 0.05  # share of the re-seeding candidates drawn from the prior (defensive)
_RESEED_ROUNDS = 6  # population Monte Carlo rounds at most per re-seed
_RESEED_ANCHORS = 4  # contradicting detections at most whose range bands seed candidates
_RESEED_BAND = 4  # candidates from each detection's range band, in units of N
_PRUNE_NATS = 40.0  # a candidate this far below a scored one's log-weight has weight < 5e-18
_PRUNE_FIRST = 16  # newest measurements scored for every candidate before any is dropped
_PRUNE_GROWTH = 2.0  # each chunk of the re-seed's bounded log-likelihood twice the last
_MH_CHUNKS = (32, 2.0)  # first chunk and growth of the MH moves' bounded log-likelihood
_PRUNE_REF = 8  # candidates scored in full after each chunk, the pruning reference
_KERNEL_BLOCK = 1 << 20  # candidate-particle pairs per block of the kernel sums


def _newest_first(B: int, first: int, growth: float):
    """Slices of a history of ``B`` measurements, newest first: ``first`` of them, then
    chunks each ``growth`` times longer than the last (a bound is checked after each)."""
    hi, size = B, float(first)
    while hi > 0:
        yield slice(max(hi - int(size), 0), hi)
        hi, size = hi - int(size), size * growth


_MH_RIDGE = np.diag([1e-6, 1e-6, 1e-10])  # added to the MH moves' covariance


def _cov(U: np.ndarray) -> np.ndarray:
    """``np.cov(U.T)`` of the rows ``U : (N, 3)``, ``(3, 3)``: its operations (the mean as
    its sum over the same memory order divided by N, the centred product as one matrix
    product, times 1 / (N - 1)), so the same values bit for bit, without its argument
    handling (half its cost; an MH sweep calls it once)."""
    N = U.shape[0]
    D = U.T - (np.add.reduce(U.T, axis=1) / N)[:, None]
    return (D @ D.T) * (1.0 / (N - 1))


def _log_sum_exp(A: np.ndarray) -> np.ndarray:
    """log sum_j exp(A[:, j]) of ``A : (M, J)``, ``(M,)`` (rows of -inf give -inf)."""
    a = np.max(A, axis=1)
    a = np.where(np.isfinite(a), a, 0.0)
    with np.errstate(divide="ignore"):
        return np.log(np.exp(A - a[:, None]).sum(axis=1)) + a


class _Mixture(NamedTuple):
    """The re-seed's proposal q (:meth:`ParticleFilter._defensive_candidates`): distinct
    particles ``Zc : (K, 3)`` whitened (u - m) Linv^T and their copies, the whitening, the
    range-band anchors ``(D, 4)``, log shares ``log_c`` (scales, prior, bands) and each
    candidate's term of log q from its own kernel ``own : (M,)`` (-inf for the other
    components)."""

    Zc: np.ndarray
    copies: np.ndarray
    m: np.ndarray
    Linv: np.ndarray
    log_det: float
    anchors: np.ndarray
    log_c: np.ndarray
    own: np.ndarray


class _Read(NamedTuple):
    """What :meth:`ParticleFilter.update` reads of a batch first (:meth:`ParticleFilter._read`):
    the batch log-likelihood ``ll_new : (N,)``, the floored measurements and the predictive
    ``(B,)``, whether any measurement is a candidate for the predictive check, and (compiled
    path) the first tempering stage's log-weights and ESS and the history's sum ll + ll_new
    (None: formed where needed)."""

    ll_new: np.ndarray
    floored: np.ndarray
    pred: np.ndarray
    check: bool
    first: tuple[np.ndarray, float] | None
    ll_sum: np.ndarray | None


class ParticleFilter:
    """Belief of one agent: particles ``X : (N, 3)`` and log-weights ``lw : (N,)``."""

    def __init__(
        self,
        model: SeekerModel,
        cfg: FilterConfig,
        prior: PriorConfig,
        area: float,
        rng: np.random.Generator,
        N: int | None = None,
    ):
        self.model = model
        if _jit.enabled():  # the compiled likelihood loaded now, not in the first fusion
            fusion_kernel.warm(model)
        self.cfg = cfg
        self.prior = prior
        self.area = area
        self.rng = rng
        self.N = cfg.particles if N is None else N
        self._resample = get_resampler(cfg.resampler)
        self._la = (math.log(prior.alpha_min), math.log(prior.alpha_max))
        U = np.column_stack(
            [
                rng.uniform(-area, area, self.N),
                rng.uniform(-area, area, self.N),
                rng.uniform(*self._la, self.N),
            ]
        )
        self.X = self._from_u(U)
        self.lw = np.zeros(self.N)
        self.ll = np.zeros(self.N)  # log p(history | r_n), kept for the MH moves
        self._poses = np.empty((0, 3))
        self._outcomes = np.empty(0, dtype=np.int64)
        self.n_resample = 0
        # MH proposal scale in units of the cloud's sd: fixed, or adaptive from the 3-D optimum
        self.h = cfg.bandwidth or (4.0 / (5.0 * self.N)) ** (1.0 / 7.0)
        self.n_moves = 0
        self.accepted = 0.0  # running mean acceptance of the MH moves
        self.n_floored = 0  # measurements floored at lik_floor for every particle on arrival
        self.n_recoveries = 0  # contradicted batches that re-seeded the cloud
        self.n_unresolved = 0  # re-seeds after which the batch still contradicted the cloud

    # -- parametrization: u = (x, y, log alpha), uniform prior on a box --------------------
    @staticmethod
    def _from_u(U: np.ndarray) -> np.ndarray:
        X = U.copy()
        X[:, 2] = np.exp(U[:, 2])
        return X

    @staticmethod
    def _to_u(X: np.ndarray) -> np.ndarray:
        U = X.copy()
        U[:, 2] = np.log(X[:, 2])
        return U

    def _in_support(self, U: np.ndarray) -> np.ndarray:
        a = self.area
        return (
            (np.abs(U[:, 0]) <= a)
            & (np.abs(U[:, 1]) <= a)
            & (U[:, 2] >= self._la[0])
            & (U[:, 2] <= self._la[1])
        )

    # -- summaries -------------------------------------------------------------------------
    @property
    def W(self) -> np.ndarray:
        """Normalized weights ``(N,)``."""
        return normalize(self.lw)

    @property
    def n_measurements(self) -> int:
        return self._outcomes.size

    def mean(self) -> np.ndarray:
        """Weighted mean position ``(2,)``."""
        return self.W @ self.X[:, :2]

    def cov(self) -> np.ndarray:
        """Weighted covariance of position ``(2, 2)``."""
        W = self.W
        d = self.X[:, :2] - W @ self.X[:, :2]
        return (d * W[:, None]).T @ d

    def mean_cov(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`mean` and :meth:`cov` from one normalization of the weights and one mean
        (what each forms, so the same values)."""
        W = self.W
        m = W @ self.X[:, :2]
        d = self.X[:, :2] - m
        return m, (d * W[:, None]).T @ d

    def entropy(self) -> float:
        """Entropy of a Gaussian fitted to the weighted positions, in nats.

        H = 0.5 ln((2 pi e)^2 det Sigma_xy) (`docs/model.md`, "Metrics": entropy in Table 2).
        """
        return float(gaussian_entropy(self.cov()))

    def sample(self, M: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """``M`` equally weighted particles drawn from the belief (systematic), ``(M, 3)``."""
        return self.X[systematic(self.W, self.rng if rng is None else rng, M)]

    # -- the Belief protocol (lmswarm.planning.methods.Belief)
    # ------------------------------------------
    @classmethod
    def from_cloud(
        cls,
        model: SeekerModel,
        cfg: FilterConfig,
        prior: PriorConfig,
        area: float,
        rng: np.random.Generator,
        X: np.ndarray,
        W: np.ndarray,
    ) -> ParticleFilter:
        """A filter holding the cloud ``X : (N, 3)`` with weights ``W : (N,)`` and no
        measurement history (e.g. a saved run's final belief, to plan on)."""
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        pf = cls(model, cfg, prior, area, rng, N=X.shape[0])
        with np.errstate(divide="ignore"):
            pf.X, pf.lw = X.copy(), np.log(np.asarray(W, dtype=float).reshape(-1))
        return pf

    def particles(self) -> tuple[np.ndarray, np.ndarray]:
        """The cloud ``X : (N, 3)`` and normalized weights ``W : (N,)``."""
        return self.X, self.W

    def counters(self) -> dict[str, int | float]:
        """:meth:`health`, resamplings and the MH moves' running acceptance."""
        return {**self.health(), "resamples": self.n_resample, "mh_acceptance": self.accepted}

    # -- update ------------------------------------------------------------------------------
    def health(self) -> dict[str, int]:
        """The contradiction counters: floored measurements, re-seeds, unresolved re-seeds."""
        return {
            "floored": self.n_floored,
            "recoveries": self.n_recoveries,
            "unresolved": self.n_unresolved,
        }

    def update(self, poses: np.ndarray, outcomes: np.ndarray) -> None:
        """Fuse a batch of quantized measurements ``outcomes : (B,)`` taken at ``poses : (B, 3)``.

        w_n <- w_n * prod_b p(o_b | r_n)  (eqs. 19, 21), tempered and rejuvenated as needed; a
        batch that contradicts the cloud re-seeds it (:meth:`_reseed`).
        """
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        outcomes = np.asarray(outcomes, dtype=np.int64).reshape(-1)
        if outcomes.size == 0:
            return
        cfg = self.cfg
        ll_new, floored, pred, check, first, ll_sum = self._read(poses, outcomes)
        # the tail is at least p_pred(o) = sum_n W_n p(o | r_n): test only the unlikely ones
        if check:
            bad = floored | (pred < cfg.recovery_p)
            if bad.any():
                bad[bad] = self.predictive_tail(poses[bad], outcomes[bad]) < cfg.recovery_p
                bad |= floored
            if bad.any() and cfg.recovery_p > 0:
                self.ll = self.ll + ll_new if ll_sum is None else ll_sum
                self._poses = np.concatenate([self._poses, poses])
                self._outcomes = np.concatenate([self._outcomes, outcomes])
                self._reseed(self._anchors(poses[bad], outcomes[bad]))
                self.n_recoveries += 1
                if np.any(self.predictive_tail(poses[bad], outcomes[bad]) < cfg.recovery_p):
                    self.n_unresolved += 1
                return
        thr = cfg.ess_threshold * self.N
        phi = 0.0
        ess_final = None  # ESS of the final lw when the last stage computed it
        for _ in range(100):  # tempering stages; each keeps ESS at the threshold
            rest = 1.0 - phi
            if first is not None:  # the stage from phi = 0, rest = 1.0: formed above
                lw, ess = first
                first = None
            else:
                lw, ess = self.lw + rest * ll_new, None
            if not cfg.tempering or (ess_final := ess_of(lw) if ess is None else ess) >= thr:
                self.lw = lw
                phi = 1.0
                break
            ess_final = ll_sum = None
            delta = self._bisect(ll_new, rest, thr)
            self.lw = self.lw + delta * ll_new
            phi += delta
            ll_new = self._resample_move(ll_new, phi, poses, outcomes)
        if phi < 1.0:  # pathological: finish in one go
            self.lw = self.lw + (1.0 - phi) * ll_new
            ess_final = None
        self.ll = self.ll + ll_new if ll_sum is None else ll_sum
        self._poses = np.concatenate([self._poses, poses])
        self._outcomes = np.concatenate([self._outcomes, outcomes])
        if (ess_of(self.lw) if ess_final is None else ess_final) < thr:
            self._resample_move(np.zeros(self.N), 1.0, poses[:0], outcomes[:0])

    def _read(self, poses: np.ndarray, outcomes: np.ndarray) -> _Read:
        """The batch's log-likelihood, floored measurements and predictive (counting the
        floored ones), and on the compiled path the first tempering stage (phi = 0 -> 1)
        and the history's sum, formed in the same call (:func:`fusion_kernel.fuse_batch`)."""
        floor = self.cfg.lik_floor
        if _jit.enabled():
            ll_new, lw1, ll_sum, floored, pred, ess1, n_floored, check = fusion_kernel.fuse_batch(
                self.model,
                self.X,
                poses,
                outcomes,
                floor,
                self.W,
                self.lw,
                self.ll,
                self.cfg.recovery_p,
            )
            self.n_floored += n_floored
            return _Read(ll_new, floored, pred, check, (lw1, ess1), ll_sum)
        p = self.model.prob(self.X, poses, outcomes)  # (N, B)
        floored = np.all(p <= floor, axis=0)
        with np.errstate(divide="ignore"):
            ll_new = np.log(np.maximum(p, floor)).sum(axis=1)  # as SeekerModel.loglik
        pred = self.W @ p
        self.n_floored += int(floored.sum())
        return _Read(ll_new, floored, pred, True, None, None)

    def predictive_tail(self, poses: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """Tail probability of each outcome under the cloud's predictive, ``(B,)``.

        p_pred(o) = sum_n W_n p(o | r_n) over every outcome of each pose; the tail of o_b is
        the predictive mass of the outcomes no more probable than o_b, so a small value means
        the belief did not expect the measurement (a p-value of the predictive check).
        """
        P = np.einsum("n,bno->bo", self.W, self.model.outcome_probs(self.X, poses))
        p_obs = np.take_along_axis(P, np.asarray(outcomes)[:, None], axis=1)
        return np.sum(P * (p_obs * (1.0 + 1e-9) >= P), axis=1)

    def _anchors(self, poses: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """The contradicting *detections* of a batch as rows ``(D, 4)``: x, y of the pose and
        the band [m_lo, m_hi] of mean rss their rss cell allows (the cell widened by 3 sigma_rss,
        eq. 4). None under the ``noise`` reading (a detection from anywhere, eq. 8)."""
        if self.model.cfg.beyond_range != "silent":
            return np.empty((0, 4))
        det = outcomes != self.model.NO_DET
        e, w = self.model.rss_edges, 3.0 * self.model.cfg.sigma_rss
        a = outcomes[det] // self.model.L
        band = np.column_stack([np.maximum(e[a] - w, 0.0), e[a + 1] + w])
        return np.column_stack([poses[det, :2], band])[:_RESEED_ANCHORS]

    def _band_alpha(self, anchor: np.ndarray) -> float:
        """The largest log alpha at which the anchor's band is reachable: m(0) = mu log10(1 +
        range_max / alpha) >= m_lo (eq. 4 next to the emitter)."""
        mu, R = self.model.cfg.mu, self.model.cfg.range_max
        g = rss_range(anchor[2], 1.0, mu)  # the range per unit alpha at which m = m_lo
        return self._la[1] if g <= 0 else min(self._la[1], math.log(R / g))

    def _range_band(self, anchor: np.ndarray, n: int) -> np.ndarray:
        """``n`` candidates ``(n, 3)`` in u-space from the range band of a detection: log alpha
        uniform where the band is reachable (:meth:`_band_alpha`), mean rss m uniform on the
        band cut at m(0), the distance range_max - alpha (10^(m / mu) - 1) it means (eqs. 4,
        5), the direction uniform (the bearing noise of eq. 7 is too wide to trust)."""
        mu, R = self.model.cfg.mu, self.model.cfg.range_max
        la = self.rng.uniform(self._la[0], self._band_alpha(anchor), n)
        al = np.exp(la)
        top = np.minimum(anchor[3], mean_rss(R, al, mu))
        m = anchor[2] + (top - anchor[2]) * self.rng.random(n)
        d = R - rss_range(m, al, mu)
        th = self.rng.uniform(-np.pi, np.pi, n)
        return np.column_stack([anchor[0] + d * np.cos(th), anchor[1] + d * np.sin(th), la])

    def _log_range_band(self, anchor: np.ndarray, C: np.ndarray) -> np.ndarray:
        """log q of :meth:`_range_band` at ``C : (M, 3)`` (u-space): q(log alpha) q(m | alpha)
        |dm/dd| / (2 pi d), with |dm/dd| = mu / (ln 10 (alpha + range_max - d)) (eq. 4)."""
        mu, R = self.model.cfg.mu, self.model.cfg.range_max
        la_hi = self._band_alpha(anchor)
        al = np.exp(C[:, 2])
        d = np.hypot(C[:, 0] - anchor[0], C[:, 1] - anchor[1])
        top = np.minimum(anchor[3], mean_rss(R, al, mu))
        with np.errstate(divide="ignore", invalid="ignore"):
            m = mean_rss(np.maximum(R - d, 0.0), al, mu)
            ok = (d < R) & (d > 0) & (m >= anchor[2]) & (m <= top) & (C[:, 2] <= la_hi)
            log_q = (
                -math.log(la_hi - self._la[0])
                - np.log(top - anchor[2])
                + math.log(mu / math.log(10.0))
                - np.log(al + R - d)
                - np.log(2 * np.pi * d)
            )
        return np.where(ok, log_q, -np.inf)

    def _reseed(self, anchors: np.ndarray | None = None) -> None:
        """Replace the cloud by adaptive importance sampling from widened defensive mixtures.

        Each round draws candidates from the mixture q(u) = sum_j c_j q_j(u) of: kernels
        N(u; u_n, (f_s h)^2 Sigma) around the current particles u_n (N candidates for each
        ``f_s`` in ``_RESEED_SCALES``), the uniform prior (a share ``_RESEED_PRIOR``), and for
        each of the ``anchors : (D, 4)`` (the contradicting detections, :meth:`_anchors`) its
        range band (:meth:`_range_band`, ``_RESEED_BAND`` N candidates each), the only ground
        a detection leaves the emitter (eqs. 5, 8), which the cloud may not reach at all
        (issue 12: a first detection after a cloud has gathered where the swarm never flew).
        c_j is component j's share of the candidates. Candidates are weighted w = prior *
        p(full history) / q (self-normalized importance sampling: the target stays the exact
        posterior; :meth:`_importance`) and N of them resampled (population Monte Carlo).
        Rounds repeat, up to ``_RESEED_ROUNDS``, until the candidates' ESS reaches
        ``ess_threshold * N``; MH moves at the normal scale follow. The smallest scale
        reproduces the cloud, the widest reaches a few hundred units when the cloud is a few
        units wide.
        """
        anchors = np.empty((0, 4)) if anchors is None else np.asarray(anchors).reshape(-1, 4)
        for _ in range(_RESEED_ROUNDS):
            C, mix = self._defensive_candidates(anchors)
            llC, lw = self._importance(C, mix)
            self.X, self.ll, self.lw = self._from_u(C), llC, lw
            done = ess_of(self.lw) >= self.cfg.ess_threshold * self.N
            idx = self._resample(self.W, self.rng, self.N)
            self.X, self.ll, self.lw = self.X[idx], self.ll[idx], np.zeros(self.N)
            if done:
                break
        self._resample_move(np.zeros(self.N), 1.0, self._poses[:0], self._outcomes[:0])

    def _defensive_candidates(self, anchors: np.ndarray) -> tuple[np.ndarray, _Mixture]:
        """Candidates ``C : (M, 3)`` in u-space from the mixture q of :meth:`_reseed`, and q."""
        N, rng, a = self.N, self.rng, self.area
        U = self._to_u(self.X)
        Lc = np.linalg.cholesky(_cov(U) + np.diag([1e-2, 1e-2, 1e-6]))
        S = len(_RESEED_SCALES)
        n_prior = max(1, round(_RESEED_PRIOR * N * S / (1.0 - _RESEED_PRIOR)))
        E = [rng.standard_normal(U.shape) for _ in _RESEED_SCALES]  # whitened kernel steps
        kern = [U + f * self.h * e @ Lc.T for f, e in zip(_RESEED_SCALES, E, strict=True)]
        prior_u = np.column_stack(
            [
                rng.uniform(-a, a, n_prior),
                rng.uniform(-a, a, n_prior),
                rng.uniform(*self._la, n_prior),
            ]
        )
        bands = [self._range_band(c, _RESEED_BAND * N) for c in anchors]
        C = np.concatenate([*kern, prior_u, *bands])
        ok = self._in_support(C)
        counts = np.array([N] * S + [n_prior] + [_RESEED_BAND * N] * len(anchors), dtype=float)
        # the kernels around copies of one particle are one kernel, weighted by the copies
        Uc, n_copies = np.unique(U, axis=0, return_counts=True)
        Linv = np.linalg.inv(Lc)
        m = Uc.mean(axis=0)
        log_det = float(np.log(np.diag(Lc)).sum()) + 1.5 * math.log(2 * math.pi)
        log_c = np.log(counts / counts.sum())
        # each kernel candidate's term of log q from the one particle it was drawn around:
        # c_s / N N(c; u_n, (f_s h)^2 Sigma), whose whitened distance is f_s h |e|
        own = np.full(len(C), -np.inf)
        own[: S * N] = np.concatenate(
            [
                lc - 0.5 * np.einsum("nk,nk->n", e, e) - 3 * math.log(f * self.h)
                for lc, f, e in zip(log_c[:S], _RESEED_SCALES, E, strict=True)
            ]
        )
        own[: S * N] -= log_det + math.log(N)
        mix = _Mixture(
            Zc=(Uc - m) @ Linv.T,
            copies=n_copies.astype(float),
            m=m,
            Linv=Linv,
            log_det=log_det,
            anchors=anchors,
            log_c=log_c,
            own=own[ok],
        )
        return C[ok], mix

    def _log_q(self, C: np.ndarray, mix: _Mixture, exact: bool = True) -> np.ndarray:
        """log q(C) of the re-seed's mixture at ``C : (M, 3)`` (u-space), ``(M,)``; with
        ``exact=False`` a lower bound that skips the kernels' O(M N) sum but for each kernel
        candidate's own kernel (``mix.own``)."""
        S, la = len(_RESEED_SCALES), self._la
        log_prior = -math.log(la[1] - la[0]) - math.log((2 * self.area) ** 2)
        comp = [np.full(len(C), mix.log_c[S] + log_prior)]  # the uniform prior
        bands = zip(mix.log_c[S + 1 :], mix.anchors, strict=True)
        comp += [lc + self._log_range_band(c, C) for lc, c in bands]
        if not exact:
            comp.append(mix.own)
            return _log_sum_exp(np.column_stack(comp))
        Z = (C - mix.m) @ mix.Linv.T  # whitened, (M, 3)
        zz, zc = np.einsum("mk,mk->m", Z, Z), np.einsum("nk,nk->n", mix.Zc, mix.Zc)
        kern = np.empty((len(C), S))  # log sum_u copies_u exp(-d2 / (2 s2)) per scale
        step = max(1, _KERNEL_BLOCK // max(1, len(zc)))
        for i in range(0, len(C), step):  # blocks of candidates: (block, K) arrays at most
            # A = -(d2 - d2min) <= 0, d2 the squared Mahalanobis distance to each distinct
            # particle and d2min the nearest's (the shift keeps the largest term at 1)
            A = Z[i : i + step] @ mix.Zc.T
            A *= 2.0
            A -= zc
            A -= zz[i : i + step, None]
            d2min = -A.max(axis=1)
            A += d2min[:, None]
            np.minimum(A, 0.0, out=A)
            E = np.empty_like(A)
            for j, f in enumerate(_RESEED_SCALES):
                np.exp(np.multiply(A, 0.5 / (f * self.h) ** 2, out=E), out=E)
                kern[i : i + step, j] = np.log(E @ mix.copies) - 0.5 * d2min / (f * self.h) ** 2
        for j, (lc, f) in enumerate(zip(mix.log_c[:S], _RESEED_SCALES, strict=True)):
            # c_s sum_u (copies_u / N) N(u; u_n, (f_s h)^2 Sigma)
            comp.append(lc + kern[:, j] - 3 * math.log(f * self.h) - mix.log_det - math.log(self.N))
        return _log_sum_exp(np.column_stack(comp))

    def _importance(self, C: np.ndarray, mix: _Mixture) -> tuple[np.ndarray, np.ndarray]:
        """log p(history | C) and the importance log-weights lw = log p(history | C) - log q(C)
        of candidates ``C : (M, 3)`` (the prior is flat on the support: a constant), ``(M,)``
        each; -inf for the candidates whose weight is provably below e^-``_PRUNE_NATS`` of a
        scored candidate's (their log-likelihood is then partial).

        Every log p(o | r) is <= 0, so the history's newest measurements bound a candidate's
        weight from above, with a lower bound of log q (:meth:`_log_q`, ``exact=False``): the
        bound is tightened chunk by chunk (newest first, :func:`_newest_first`); after each
        chunk the ``_PRUNE_REF`` best-bounded candidates get the whole history and the exact
        log q (the reference: the best full log-weight so far), and a candidate is dropped as
        soon as its bound falls ``_PRUNE_NATS`` below the reference. Only survivors get the
        whole history and the exact O(M N) log q.
        """
        X, P, O, floor = self._from_u(C), self._poses, self._outcomes, self.cfg.lik_floor
        lq_lo = self._log_q(C, mix, exact=False)
        ll = np.zeros(len(C))
        alive = np.ones(len(C), dtype=bool)
        done = np.zeros(len(C), dtype=bool)  # ll is the whole history's
        lw_ref = -np.inf  # the best full log-weight so far
        for ch in _newest_first(O.size, _PRUNE_FIRST, _PRUNE_GROWTH):
            if not np.any(run := alive & ~done):
                break
            ll[run] += self.model.loglik(X[run], P[ch], O[ch], floor)
            # the best-bounded running candidates get the whole history: the reference
            top = np.flatnonzero(run)[np.argsort(lq_lo[run] - ll[run])[:_PRUNE_REF]]
            ll[top] += self.model.loglik(X[top], P[: ch.start], O[: ch.start], floor)
            done[top] = True
            lw_ref = max(lw_ref, float(np.max(ll[top] - self._log_q(C[top], mix))))
            alive &= ll - lq_lo >= lw_ref - _PRUNE_NATS
        lw = np.full(len(C), -np.inf)
        lw[alive] = ll[alive] - self._log_q(C[alive], mix)
        return ll, lw

    def _history_loglik(self, X: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """sum_m log max(p(o_m | r_n), floor) over the history for ``X : (n, 3)``, newest
        first in chunks (:func:`_newest_first`), and which rows kept it at or above
        ``t : (n,)``: each term is <= 0, so a row is dropped (its sum left partial,
        an upper bound of the full one) once its partial sum falls below its ``t``."""
        P, O, floor = self._poses, self._outcomes, self.cfg.lik_floor
        if _jit.enabled():  # the same sums and stops, in one compiled loop
            chunks = list(_newest_first(O.size, *_MH_CHUNKS))
            return fusion_kernel.pair_loglik(self.model, X, P, O, floor, chunks, t)
        ll, alive = np.zeros(len(X)), np.ones(len(X), dtype=bool)
        for ch in _newest_first(O.size, *_MH_CHUNKS):
            if not alive.any():
                break
            ll[alive] += self.model.loglik(X[alive], P[ch], O[ch], floor)
            alive &= ll >= t
        return ll, alive

    def _bisect(self, ll_new: np.ndarray, hi: float, thr: float) -> float:
        """Largest delta in (0, hi] with ESS(lw + delta ll_new) >= thr (bisection); the 30
        steps in one compiled loop where ``_jit.enabled()``."""
        if _jit.enabled():
            return max(fusion_kernel.ess_line(self.lw, ll_new, 0.0, hi, thr, 30), 1e-6)
        lo = 0.0
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if ess_of(self.lw + mid * ll_new) >= thr:
                lo = mid
            else:
                hi = mid
        return max(lo, 1e-6)

    def _resample_move(
        self, ll_new: np.ndarray, phi: float, poses: np.ndarray, outcomes: np.ndarray
    ) -> np.ndarray:
        """Resample, then MH-move against prior * p(history) * p(batch)^phi.

        Returns the batch log-likelihood of the moved particles.
        """
        idx = self._resample(self.W, self.rng, self.N)
        self.X, self.ll, ll_new = self.X[idx], self.ll[idx], ll_new[idx]
        self.lw = np.zeros(self.N)
        self.n_resample += 1
        U = self._to_u(self.X)
        floor = self.cfg.lik_floor
        if compiled := _jit.enabled():  # the batch and the history read once for the sweeps
            batch = fusion_kernel.history(self.model, poses, outcomes)
            hist = self._history_tables()
            box = np.array([self.area, *self._la])  # _in_support's bounds
        for _ in range(self.cfg.moves):
            h = self.h
            Sig = _cov(U) + _MH_RIDGE
            try:
                Lc = np.linalg.cholesky(Sig)
            except np.linalg.LinAlgError:
                Lc = np.diag(np.sqrt(np.maximum(np.diag(Sig), 1e-12)))
            Up = U + h * self.rng.standard_normal(U.shape) @ Lc.T
            if compiled:  # the support, the scores and the moves in one call
                Xp = self._from_u(Up)
                log_u = np.log(self.rng.random(self.N))
                n_acc = fusion_kernel.mh_sweep(
                    self.model, U, Up, Xp, self.ll, ll_new, log_u, phi, box, batch, hist, floor
                )
                self._adapt(n_acc / self.N)  # acc.mean(): the count over N
                continue
            ok = self._in_support(Up)
            Xp = self._from_u(Up)
            log_u = np.log(self.rng.random(self.N))
            llp = np.full(self.N, -np.inf)
            llnp = np.zeros(self.N)
            acc = np.zeros(self.N, dtype=bool)
            if ok.any():
                Xo = Xp[ok]
                if outcomes.size:
                    llnp[ok] = self.model.loglik(Xo, poses, outcomes, self.cfg.lik_floor)
                # MH test (symmetric proposal): accept when log u < (llp + phi llnp) - (ll +
                # phi ll_new); llp only falls as measurements add up, so a proposal below
                # the bar is rejected before the whole history is scored
                t = log_u + self.ll + phi * (ll_new - llnp)
                llp[ok], acc[ok] = self._history_loglik(Xo, t[ok])
                acc &= llp > t
            U[acc], self.ll[acc], ll_new[acc] = Up[acc], llp[acc], llnp[acc]
            self._adapt(float(acc.mean()))
        self.X = self._from_u(U)
        return ll_new

    def _adapt(self, rate: float) -> None:
        """Count a sweep of acceptance ``rate``; adapt the scale between sweeps towards
        acceptance 0.4 (each sweep, with its h fixed, leaves the posterior invariant)."""
        self.n_moves += 1
        self.accepted += (rate - self.accepted) / self.n_moves
        if self.cfg.bandwidth == 0.0:  # np.clip's value on a number: min(max(h, lo), hi)
            self.h = float(min(max(self.h * np.exp(rate - 0.4), 0.05), 2.0))

    def _history_tables(self):
        """:func:`~lmswarm.model.fusion_kernel.history` of the measurement history, made
        once per history (the compiled MH sweeps read it)."""
        cached = self.__dict__.get("_hist")
        if cached is None or cached[0] is not self._outcomes:
            chunks = list(_newest_first(self._outcomes.size, *_MH_CHUNKS))
            tables = fusion_kernel.history(self.model, self._poses, self._outcomes, chunks)
            cached = self._hist = (self._outcomes, tables)
        return cached[1]
