"""Run metrics: swarm RMSE and entropy, the Cramér-Rao bound of the realized run, health.

* error of a run at a step: root mean square over agents of each agent's weighted-mean
  position error; entropy: mean over agents of the Gaussian-fit position entropy;
* CRB: Fisher information of the *quantized* seeker model about r = [x, y, alpha], detections
  and non-detections both, summed over every measurement the swarm took, evaluated at the
  true emitter: J = sum_m sum_o (d p_o)(d p_o)^T / p_o. The position bound is the (x, y) block
  of J^-1 (alpha is a nuisance); sqrt(CRB) = sqrt(trace) bounds the RMS position error of an
  unbiased estimator *when the likelihood is regular*: under ``beyond_range="noise"`` it is.
  Under the default ``"silent"`` the detection probability jumps to zero at range_max, a jump
  the Fisher information does not see: sqrt(CRB) is then no bound (estimators routinely beat
  it by a factor 2-3) and RMSE / sqrt(CRB) is not comparable across scenarios. The figure
  that is a bound under both readings is the exact posterior's spread on the run's data
  (:mod:`lmswarm.estimation.reference`, docs/estimation.md);
* filter health counters and warnings (:data:`HEALTH`), and the coverage of credible
  regions (Gaussian ellipse, particles' highest-posterior-density region).
"""

from __future__ import annotations

import math

import numpy as np

from lmswarm.model.seeker import SeekerModel

LOG_2PIE = math.log(2 * math.pi * math.e)  # ln(2 pi e), per dimension of a Gaussian's entropy


def swarm_rmse(est: np.ndarray, target: np.ndarray) -> np.ndarray:
    """RMS over agents of the position error, for ``est : (..., n_agents, 2)``: ``(...)``,
    over the agents with a finite estimate (NaN where none has one, e.g. agents lost)."""
    err2 = np.sum((est - np.asarray(target)[:2]) ** 2, axis=-1)  # (..., n)
    ok = np.isfinite(err2)
    cnt = ok.sum(axis=-1)
    out = np.full(err2.shape[:-1], np.nan)
    np.sqrt(np.where(ok, err2, 0.0).sum(axis=-1) / np.maximum(cnt, 1), out=out, where=cnt > 0)
    return out


def efficiency(rmse: float, crb_sqrt: float) -> float:
    """RMSE / sqrt(CRB), the estimator's efficiency against the bound (NaN when the bound is
    not finite and positive). A run's error and bound, or a Monte Carlo's RMS error over runs
    and RMS bound: the one formula of every summary."""
    rmse, crb_sqrt = float(rmse), float(crb_sqrt)
    return rmse / crb_sqrt if math.isfinite(crb_sqrt) and crb_sqrt > 0 else float("nan")


def gaussian_entropy(cov: np.ndarray) -> np.ndarray:
    """0.5 ln((2 pi e)^2 det Sigma) for ``cov : (..., 2, 2)`` (the position entropy of Table 2;
    det floored at 1e-300, so a collapsed belief gives a large negative value, not -inf)."""
    det = np.maximum(np.linalg.det(cov), 1e-300)
    return 0.5 * (2 * LOG_2PIE + np.log(det))


def belief_entropy(cov: np.ndarray) -> np.ndarray:
    """:func:`gaussian_entropy` of ``cov : (..., 2, 2)``, NaN where a covariance is not finite
    (a value never recorded)."""
    finite = np.isfinite(cov).all(axis=(-2, -1))
    return np.where(
        finite, gaussian_entropy(np.where(finite[..., None, None], cov, np.eye(2))), np.nan
    )


def fisher_information(model: SeekerModel, r: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Fisher information of each quantized measurement about r: ``(M, 3, 3)``.

    The outcome probabilities factor (eq. 21): a detection in rss cell a and bearing cell b
    has P_ab = Pr_a Pb_b, no detection P_0 = 1 - Sr Sb (Sr, Sb the sums over cells). So the sum
    of dP dP^T / P over the L^2 detections splits into sums over L cells,

        Sb Jr + Sr Jb + dSr dSb^T + dSb dSr^T,   Jr = sum_a dPr_a dPr_a^T / Pr_a (Jb alike),

    plus dP_0 dP_0^T / P_0: O(L) per pose instead of O(L^2) (65,537 outcomes at K = 8).
    Derivatives by central differences (steps 1e-3 units in x, y and 1e-5 relative in alpha).
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    r = np.asarray(r, dtype=float)
    steps = np.array([1e-3, 1e-3, 1e-5 * r[2]])
    Rs = np.repeat(r[None], 7, axis=0)
    for k in range(3):
        Rs[1 + 2 * k, k] += steps[k]
        Rs[2 + 2 * k, k] -= steps[k]
    Pr, Pb = model.cell_probs(Rs, poses)  # (M, 7, L) each
    P0 = np.clip(1.0 - Pr.sum(-1) * Pb.sum(-1), 0.0, 1.0)  # (M, 7)

    def d(A: np.ndarray) -> np.ndarray:  # central differences over r: (M, 7, ...) -> (M, ..., 3)
        return np.stack(
            [(A[:, 1 + 2 * k] - A[:, 2 + 2 * k]) / (2 * steps[k]) for k in range(3)], -1
        )

    def J(p: np.ndarray, dp: np.ndarray) -> np.ndarray:  # sum_c dp_c dp_c^T / p_c, (M, 3, 3)
        ok = p > 1e-14
        return np.einsum("mc,mci,mcj->mij", np.where(ok, 1.0 / np.where(ok, p, 1.0), 0.0), dp, dp)

    pr, pb, dpr, dpb = Pr[:, 0], Pb[:, 0], d(Pr), d(Pb)
    Sr, Sb = pr.sum(-1)[:, None, None], pb.sum(-1)[:, None, None]
    dSr, dSb = dpr.sum(1), dpb.sum(1)  # (M, 3)
    cross = np.einsum("mi,mj->mij", dSr, dSb)
    p0, dp0 = P0[:, 0], d(P0)
    return (
        Sb * J(pr, dpr)
        + Sr * J(pb, dpb)
        + cross
        + cross.transpose(0, 2, 1)
        + J(p0[:, None], dp0[:, None])
    )


def crb_sqrt(J: np.ndarray) -> np.ndarray:
    """sqrt(trace of the position block of J^-1) for ``J : (..., 3, 3)``; inf where singular."""
    J = np.asarray(J, dtype=float)
    out = np.full(J.shape[:-2], np.inf)
    flat_J, flat_o = J.reshape(-1, 3, 3), out.reshape(-1)
    for n, Jn in enumerate(flat_J):
        if np.linalg.cond(Jn) < 1e12:
            C = np.linalg.inv(Jn)
            flat_o[n] = math.sqrt(max(C[0, 0] + C[1, 1], 0.0))
    return out


# -- filter health -------------------------------------------------------------------------
HEALTH = ("floored", "recoveries", "unresolved")
"""Per-agent filter counters (:meth:`lmswarm.estimation.filter.ParticleFilter.health`) a run
carries."""


def health_warnings(counters: dict) -> list[str]:
    """One line per agent whose cloud was contradicted by a measurement no particle explains."""
    out = []
    floored = counters.get("floored") or []
    rec = counters.get("recoveries") or [0] * len(floored)
    unres = counters.get("unresolved") or [0] * len(floored)
    for i, (f, r, u) in enumerate(zip(floored, rec, unres, strict=True)):
        if f or u:
            out.append(
                f"warning: agent {i}: {f} measurement(s) floored at lik_floor for every "
                f"particle; the cloud was re-seeded {r} time(s), {u} left contradicted"
            )
    return out


# -- credible regions --------------------------------------------------------------------
def ellipse_covers(est: np.ndarray, cov: np.ndarray, target: np.ndarray, level: float = 0.95):
    """Whether the Gaussian ``level`` ellipse of ``est : (..., 2)``, ``cov : (..., 2, 2)``
    holds the target: (r - m)^T Sigma^-1 (r - m) <= -2 ln(1 - level) (chi-square, 2 dof)."""
    d = np.asarray(target)[:2] - est
    m2 = np.einsum("...i,...ij,...j->...", d, np.linalg.inv(cov), d)
    return m2 <= -2.0 * math.log(1.0 - level)


def hpd_covers(X: np.ndarray, W: np.ndarray, target: np.ndarray, level: float = 0.95) -> bool:
    """Whether the highest-posterior-density ``level`` region of the particles holds the target.

    The position density is a weighted Gaussian kernel estimate over ``X : (N, >=2)`` with
    weights ``W : (N,)`` (bandwidth: Scott's factor n_eff^(-1/6) times the weighted
    covariance); the region is {r : p(r) >= t}, t the density at which the particles ranked
    by density reach ``level`` of the weight; the target is inside when p(target) >= t.
    """
    P = np.asarray(X)[:, :2]
    W = np.asarray(W, dtype=float) / np.sum(W)
    m = W @ P
    S = ((P - m) * W[:, None]).T @ (P - m)
    n_eff = 1.0 / float(W @ W)
    H = S * n_eff ** (-1.0 / 3.0) + 1e-12 * np.eye(2)  # (Scott factor)^2 times Sigma
    Li = np.linalg.inv(np.linalg.cholesky(H))

    def density(Q: np.ndarray) -> np.ndarray:
        Z = (Q[:, None, :] - P[None, :, :]) @ Li.T
        return np.exp(-0.5 * np.einsum("qnk,qnk->qn", Z, Z)) @ W

    d = density(P)
    order = np.argsort(-d)
    k = int(np.searchsorted(np.cumsum(W[order]), level))
    t = d[order[min(k, len(d) - 1)]]
    return bool(density(np.asarray(target, dtype=float)[None, :2])[0] >= t)
