"""Gaussian-noise iterated extended Kalman filter: the baseline of the paper's section 5.2.3.

The paper replaces its particle filter by "the iteration extended Kalman filtering in [10]":
a first-order linearization of the seeker model (eqs. 4-6) with the non-Gaussian bearing noise
of eq. 7 replaced by a wider Gaussian, w ~ N(0, pi^2/4), in the filter and in the planner
(`docs/model.md`, "Baselines"); the simulated noise stays the mixture. This module is that filter,
a drop-in for :class:`lmswarm.estimation.filter.ParticleFilter` (same constructor arguments; the
:class:`lmswarm.planning.methods.Belief` protocol), and its planning objective
:func:`iekf_information`.

State and prior
    The emitter ``r = [x_T, y_T, alpha]`` is carried as ``u = [x_T, y_T, log alpha]`` (better
    conditioned: rss depends on alpha through log(1 + g / alpha)). The prior is the Gaussian
    with the moments of the particle filter's prior: mean at the centre of the area and at the
    mean of log alpha, covariance ``diag(area^2/3, area^2/3, (log a_max - log a_min)^2/12)``
    (the variances of U(-area, area) and of the log-uniform alpha). ``mean()`` and ``cov()``
    report the position block, as the particle filter does.

Measurements (quantized, eqs. 20-21)
    A detection ``o = a L + b`` becomes ``z = (c_a, wrap(phi + c_b))``: the centre of rss cell a
    (the open top cell gets the width of the others) and the absolute bearing of the centre of
    relative-bearing cell b. Its noise is ``R = diag(sigma_rss^2 + w_r^2/12, bearing_sd^2 +
    w_b^2/12)``: eq. 4's rss noise, the Gaussian stand-in for eq. 7, each plus the variance of a
    uniform quantization error over its cell (width ``w_r = rss_max / L``, ``w_b = 2 fov / L``).
    The measurement function is eqs. 4-6 without noise,

        h(u) = [mu log10(1 + max(range_max - d, 0) / alpha), atan2(y_T - y, x_T - x)],

    bearing residuals wrapped to (-pi, pi]. **Non-detections carry no update** (``n_skipped``
    counts them): a Kalman filter has no likelihood for "not seen", which is the limitation this
    baseline shows, where the particle filter fuses P(no detection | r) (eq. 21).

Update (iterated EKF, Gauss-Newton form of Bell & Cathey)
    All detections of a batch are stacked into one measurement (eq. 19's fusion of several
    agents' measurements) and :func:`iekf_update` iterates the linearization point
    ``x_{i+1} = m + K_i (z - h(x_i) - H_i (m - x_i))`` with ``K_i = P H_i^T (H_i P H_i^T +
    R)^-1``, the Gauss-Newton iteration for the MAP of the Gaussian prior times the linearized
    likelihood.

Guards against divergence
    * iterations stop when the step, measured in the prior's standard deviations
      (``sqrt(dx^T P^-1 dx)``, a dimensionless relative step), is below ``tol``, or after
      ``max_iter`` iterations (``n_unconverged`` counts batches that hit the cap; their last
      iterate is kept);
    * every iterate is clipped to the prior box ``[-area, area]^2 x [log a_min, log a_max]``;
    * the covariance is updated in Joseph form ``(I - K H) P (I - K H)^T + K R K^T``,
      symmetrized, and its eigenvalues floored at ``eig_floor``, so it stays symmetric positive
      definite;
    * the Jacobian uses ``max(d, min_range)`` so a pose on top of the estimate gives no infinity;
    * an update whose result is not finite is rejected (state unchanged, ``n_rejected``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lmswarm.config import ConfigError, PriorConfig
from lmswarm.estimation.metrics import gaussian_entropy
from lmswarm.model.angles import wrap
from lmswarm.model.rss import mean_rss
from lmswarm.model.seeker import SeekerModel

_LN10 = math.log(10.0)
BLOCKS = ("position", "full")


@dataclass(frozen=True, slots=True)
class IEKFConfig:
    """Iterated EKF baseline (section 5.2.3)."""

    max_iter: int = 10  # Gauss-Newton iterations per update at most
    tol: float = 1e-4  # stop when the step is below tol prior standard deviations
    bearing_sd: float = math.pi / 2  # Gaussian stand-in for eq. 7: w ~ N(0, pi^2/4)
    eig_floor: float = 1e-9  # floor on the eigenvalues of P (in u = [x, y, log alpha] units)
    min_range: float = 1.0  # distance floor in the Jacobian (units)
    info_block: str = "position"  # iekf_information on the "position" block or the "full" P

    def __post_init__(self) -> None:
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ConfigError("iekf.max_iter must be an integer >= 1")
        if not self.tol > 0:
            raise ConfigError("iekf.tol must be > 0")
        if not self.bearing_sd > 0:
            raise ConfigError("iekf.bearing_sd must be > 0")
        if not self.eig_floor > 0:
            raise ConfigError("iekf.eig_floor must be > 0")
        if not self.min_range > 0:
            raise ConfigError("iekf.min_range must be > 0")
        if self.info_block not in BLOCKS:
            raise ConfigError(
                f"iekf.info_block must be one of {list(BLOCKS)}, not {self.info_block!r}"
            )


def spd(P: np.ndarray, floor: float) -> np.ndarray:
    """``P : (n, n)`` symmetrized, its eigenvalues raised to at least ``floor``: ``(n, n)``."""
    P = 0.5 * (P + P.T)
    w, V = np.linalg.eigh(P)
    if w[0] < floor:
        P = (V * np.maximum(w, floor)) @ V.T
        P = 0.5 * (P + P.T)
    return P


def iekf_update(
    m: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    h: Callable[[np.ndarray], np.ndarray],
    H: Callable[[np.ndarray], np.ndarray],
    R: np.ndarray,
    max_iter: int = 10,
    tol: float = 1e-4,
    *,
    angles: np.ndarray | None = None,
    clip: Callable[[np.ndarray], np.ndarray] | None = None,
    eig_floor: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """One iterated-EKF measurement update, generic over the measurement model.

    m : (n,) prior mean, P : (n, n) prior covariance (SPD), z : (p,) measurement,
    h : (n,) -> (p,) measurement function, H : (n,) -> (p, n) its Jacobian, R : (p, p)
    measurement noise covariance (or (p,) its diagonal).

    Gauss-Newton iterations from x_0 = m (Bell & Cathey's IEKF):

        K_i = P H_i^T (H_i P H_i^T + R)^-1,   x_{i+1} = m + K_i (z - h(x_i) - H_i (m - x_i)),

    with the components flagged by ``angles : (p,) bool`` of ``z - h(x_i)`` wrapped to
    (-pi, pi] and each iterate passed through ``clip`` (if given). Stops when the step
    ``sqrt(dx^T P^-1 dx)`` < ``tol`` (relative to the prior's spread) or after ``max_iter``.
    The covariance is the Joseph form at the final iterate x*,
    ``(I - K H*) P (I - K H*)^T + K R K^T``, symmetrized with eigenvalues floored at
    ``eig_floor``. For a linear h the first iterate is the Kalman filter's posterior and the
    second step is zero.

    Returns ``(mean (n,), cov (n, n), iterations, converged)``.
    """
    m = np.asarray(m, dtype=float)
    P = np.asarray(P, dtype=float)
    z = np.asarray(z, dtype=float)
    R = np.asarray(R, dtype=float)
    if R.ndim == 1:
        R = np.diag(R)
    n = m.size
    Lc = np.linalg.cholesky(0.5 * (P + P.T))

    def gain(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Hx = np.asarray(H(x), dtype=float).reshape(-1, n)
        S = Hx @ P @ Hx.T + R
        S = 0.5 * (S + S.T)
        return Hx, np.linalg.solve(S, Hx @ P).T  # K = P H^T S^-1 (S, P symmetric)

    x = m.copy()
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        Hx, K = gain(x)
        r = z - np.asarray(h(x), dtype=float)
        if angles is not None:
            r[angles] = wrap(r[angles])
        x_new = m + K @ (r - Hx @ (m - x))
        if clip is not None:
            x_new = clip(x_new)
        step = float(np.linalg.norm(np.linalg.solve(Lc, x_new - x)))
        x = x_new
        if not math.isfinite(step):
            break
        if step < tol:
            converged = True
            break
    Hx, K = gain(x)
    IKH = np.eye(n) - K @ Hx
    Pn = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form: symmetric PSD for any K
    if np.all(np.isfinite(Pn)):
        Pn = spd(Pn, eig_floor)
    return x, Pn, it, converged


class IEKF:
    """Gaussian belief ``N(u, P)`` over ``u = [x_T, y_T, log alpha]``, ``u : (3,)``, ``P : (3, 3)``.

    Mirrors :class:`lmswarm.estimation.filter.ParticleFilter`: ``update(poses, outcomes)``,
    ``mean()``, ``cov()`` (position block), ``entropy()``. Counters: ``n_measurements`` (every
    outcome passed in), ``n_detections`` (fused), ``n_skipped`` (non-detections, never fused),
    ``n_updates`` (IEKF corrections applied, one per batch holding a detection),
    ``n_rejected`` (corrections refused as non-finite), ``n_unconverged`` (corrections that
    hit ``max_iter``), ``n_iter`` (Gauss-Newton iterations in total).
    """

    def __init__(
        self,
        model: SeekerModel,
        cfg: IEKFConfig | None,
        prior: PriorConfig,
        area: float,
        rng: np.random.Generator,
    ):
        self.model = model
        self.cfg = cfg = IEKFConfig() if cfg is None else cfg
        self.prior = prior
        self.area = float(area)
        self.rng = rng
        self._la = (math.log(prior.alpha_min), math.log(prior.alpha_max))
        # Gaussian with the moments of the uniform prior (uniform area, log-uniform alpha)
        self.u = np.array([0.0, 0.0, 0.5 * (self._la[0] + self._la[1])])
        self.P = np.diag(
            [self.area**2 / 3, self.area**2 / 3, (self._la[1] - self._la[0]) ** 2 / 12]
        )
        # quantized measurement -> z and its noise (eqs. 20-21 cells, section 5.2.3 noise)
        L = model.L
        self._w_r = model.rss_max / L  # the open top cell gets the others' width
        self._w_b = 2.0 * model.fov / L
        self._rss_c = model.rss_edges[:L] + 0.5 * self._w_r
        self._bear_c = 0.5 * (model.bear_edges[:-1] + model.bear_edges[1:])
        self.R_diag = np.array(
            [
                model.cfg.sigma_rss**2 + self._w_r**2 / 12.0,
                cfg.bearing_sd**2 + self._w_b**2 / 12.0,
            ]
        )
        self.n_measurements = 0
        self.n_detections = 0
        self.n_skipped = 0
        self.n_updates = 0
        self.n_rejected = 0
        self.n_unconverged = 0
        self.n_iter = 0

    # -- summaries -------------------------------------------------------------------------
    def mean(self) -> np.ndarray:
        """Estimated emitter position ``(2,)``."""
        return self.u[:2].copy()

    def cov(self) -> np.ndarray:
        """Covariance of the position ``(2, 2)``."""
        return self.P[:2, :2].copy()

    @property
    def alpha(self) -> float:
        """exp of the log-alpha estimate."""
        return float(math.exp(self.u[2]))

    def entropy(self) -> float:
        """Gaussian entropy of the position, 0.5 ln((2 pi e)^2 det cov), in nats (Table 2)."""
        return float(gaussian_entropy(self.cov()))

    def sample(self, M: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """``M`` draws of ``r = [x, y, alpha]`` from the Gaussian, clipped to the box, ``(M, 3)``.

        For callers that want samples of the belief (e.g. plotting); not used by the filter.
        """
        g = self.rng if rng is None else rng
        U = g.multivariate_normal(self.u, self.P, size=M, method="cholesky")
        U = self._clip(U)
        U[:, 2] = np.exp(U[:, 2])
        return U

    def particles(self) -> None:
        """No particle cloud (:class:`lmswarm.planning.methods.Belief`)."""
        return None

    def counters(self) -> dict[str, int]:
        """Measurements seen, detections fused, non-detections skipped, updates made,
        rejected and unconverged, and Gauss-Newton iterations."""
        return {
            "measurements": self.n_measurements,
            "detections": self.n_detections,
            "skipped": self.n_skipped,
            "updates": self.n_updates,
            "rejected_updates": self.n_rejected,
            "unconverged": self.n_unconverged,
            "iterations": self.n_iter,
        }

    # -- model -------------------------------------------------------------------------------
    def _clip(self, u: np.ndarray) -> np.ndarray:
        """Clip states ``(..., 3)`` to the prior box [-area, area]^2 x [log a_min, log a_max]."""
        lo = np.array([-self.area, -self.area, self._la[0]])
        hi = np.array([self.area, self.area, self._la[1]])
        return np.clip(u, lo, hi)

    def predict(self, u: np.ndarray, poses: np.ndarray):
        """Noise-free seeker model at state ``u : (3,)`` for ``poses : (..., 3)`` (eqs. 4-6).

        Returns ``hr (...)`` mean rss (eq. 4 with eq. 5's range), ``hb (...)`` absolute bearing
        (eq. 6), their Jacobians w.r.t. u ``Hr, Hb : (..., 3)``, and ``seen (...)``: a
        detection is predicted (in range, eq. 8's ``d < range_max``, and the bearing within
        the field of view of the pose's heading).
        """
        c = self.model.cfg
        k = c.mu / _LN10
        dx = u[0] - poses[..., 0]
        dy = u[1] - poses[..., 1]
        d = np.hypot(dx, dy)
        ds = np.maximum(d, self.cfg.min_range)
        g = np.maximum(c.range_max - d, 0.0)  # eq. 5
        alpha = math.exp(u[2])
        hr = mean_rss(g, alpha, c.mu)  # eq. 4
        inr = d < c.range_max
        drdg = np.where(inr, k / (alpha + g), 0.0)  # d rss / d g; g = 0 flat beyond range
        Hr = np.stack([-drdg * dx / ds, -drdg * dy / ds, -k * g / (alpha + g)], axis=-1)
        hb = np.arctan2(dy, dx)  # eq. 6
        Hb = np.stack([-dy / ds**2, dx / ds**2, np.zeros_like(d)], axis=-1)
        seen = inr & (np.abs(wrap(hb - poses[..., 2])) <= self.model.fov)
        return hr, hb, Hr, Hb, seen

    def measurement(self, poses: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """``z : (D, 2)`` (rss cell centre, absolute bearing) of detections ``outcomes : (D,)``."""
        a, b = np.divmod(np.asarray(outcomes, dtype=np.int64), self.model.L)
        return np.column_stack([self._rss_c[a], wrap(poses[:, 2] + self._bear_c[b])])

    # -- update ------------------------------------------------------------------------------
    def update(self, poses: np.ndarray, outcomes: np.ndarray) -> None:
        """Fuse quantized measurements ``outcomes : (B,)`` taken at ``poses : (B, 3)``.

        The batch's detections are stacked, z = [rss_1..rss_D, bear_1..bear_D], R diagonal,
        and fused by one iterated update (:func:`iekf_update`); non-detections are skipped.
        """
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        o = np.asarray(outcomes, dtype=np.int64).reshape(-1)
        if o.size != poses.shape[0]:
            raise ValueError("poses and outcomes must have the same length")
        if o.size and (o.min() < 0 or o.max() > self.model.NO_DET):
            raise ValueError(f"outcomes must lie in 0..{self.model.NO_DET}")
        self.n_measurements += o.size
        det = o != self.model.NO_DET
        self.n_skipped += int(o.size - det.sum())
        if not det.any():
            return  # section 5.2.3: a Kalman filter has no update for "no detection"
        p = poses[det]
        D = p.shape[0]
        zz = self.measurement(p, o[det])
        z = np.concatenate([zz[:, 0], zz[:, 1]])
        R = np.repeat(self.R_diag, D)
        angles = np.repeat([False, True], D)

        def h(u):
            hr, hb, _, _, _ = self.predict(u, p)
            return np.concatenate([hr, hb])

        def H(u):
            _, _, Hr, Hb, _ = self.predict(u, p)
            return np.concatenate([Hr, Hb])

        try:
            u, P, it, ok = iekf_update(
                self.u,
                self.P,
                z,
                h,
                H,
                R,
                self.cfg.max_iter,
                self.cfg.tol,
                angles=angles,
                clip=self._clip,
                eig_floor=self.cfg.eig_floor,
            )
        except np.linalg.LinAlgError:  # cannot happen with R > 0 and P SPD; guarded anyway
            self.n_rejected += 1
            return
        self.n_iter += it
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(P))):
            self.n_rejected += 1
            return
        self.u, self.P = u, P
        self.n_updates += 1
        self.n_detections += D
        self.n_unconverged += not ok

    # -- planning ----------------------------------------------------------------------------
    def information_matrix(self, poses: np.ndarray) -> np.ndarray:
        """Fisher information of predicted detections, linearized at the mean: ``(..., 3, 3)``.

        ``poses : (..., M, 3)``; sums H^T R^-1 H over the M poses at which a detection is
        predicted at the mean (in range and within the field of view), zero elsewhere.
        """
        _, _, Hr, Hb, seen = self.predict(self.u, poses)
        wr = seen / self.R_diag[0]
        wb = seen / self.R_diag[1]
        J = (Hr * wr[..., None])[..., :, None] * Hr[..., None, :]
        J = J + (Hb * wb[..., None])[..., :, None] * Hb[..., None, :]
        return J.sum(axis=-3)


def iekf_information(filt: IEKF, fixed: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Predicted information gain the candidates add to the fixed poses, ``(C,)`` nats.

    ``fixed : (F, 3)`` poses of the plans of earlier agents, ``poses : (C, M, 3)`` each
    candidate's measurement poses. With P the current covariance and ``J(.)`` the linearized
    Fisher information of the predicted detections (:meth:`IEKF.information_matrix`; a pose
    contributes only when a detection is predicted at the mean, since non-detections carry no
    update), P_after(S) = (P^-1 + J(S))^-1 and the gain of a pose set S is
    ``G(S) = 0.5 (logdet B(P) - logdet B(P_after(S)))``, B the position block (or P itself,
    ``cfg.info_block = "full"``). Returned: ``G(fixed + candidate) - G(fixed)``, the EKF's
    counterpart of eq. 12's conditional information I(R; Z^i | Z^1..Z^{i-1}) (section 5.2.3:
    "planning maximizes the EKF's predicted information gain"). >= 0; exactly 0 for a candidate
    with no predicted detection. Computed in the whitened form ``P_after = Lc (I + Lc^T J
    Lc)^-1 Lc^T`` with ``P = Lc Lc^T``, vectorized over candidates.
    """
    fixed = np.asarray(fixed, dtype=float).reshape(-1, 3)
    poses = np.asarray(poses, dtype=float)
    C = poses.shape[0]
    Jf = filt.information_matrix(fixed[None])[0]  # (3, 3)
    _, _, _, _, seen = filt.predict(filt.u, poses)
    Jc = filt.information_matrix(poses)  # (C, 3, 3)
    J = np.concatenate([Jf[None], Jf[None] + Jc])  # row 0: the fixed poses alone
    Lc = np.linalg.cholesky(filt.P)
    Yw = np.eye(3) + Lc.T @ J @ Lc  # whitened posterior information, SPD
    if filt.cfg.info_block == "full":
        # logdet P_after = logdet P - logdet Yw
        ld = -np.linalg.slogdet(Yw)[1]
    else:
        Pa = Lc @ np.linalg.solve(Yw, np.broadcast_to(Lc.T, Yw.shape))
        ld = np.linalg.slogdet(Pa[:, :2, :2])[1]
    gain = 0.5 * (ld[0] - ld[1:])
    gain[~seen.reshape(C, -1).any(axis=1)] = 0.0
    return np.maximum(gain, 0.0)
