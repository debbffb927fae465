"""Mutual information between planned quantized measurements and the emitter (eqs. 9, 12, 15).

The planning objective of agent i is the information its plan adds given the plans of the
agents before it (chain rule as `READING.md` corrects eq. 12):

    I(R; Z^i | Z^1..Z^{i-1}) = I(R; Z^1..Z^i) - I(R; Z^1..Z^{i-1}),

where each Z is a horizon of quantized measurements (``L*L + 1`` outcomes each) taken at
poses known from the plans. Both estimators take a particle belief ``X : (N, 3)``,
``W : (N,)``, the *fixed* poses of the earlier agents' plans ``(F, 3)`` and candidate pose
sequences ``(C, M, 3)``, and return the added information for each candidate, in nats.

* :func:`exact_information` enumerates every joint outcome: exact for the particle belief,
  tractable only for one or two symbols.
* :func:`rb_information` is the Rao-Blackwellized estimator: the chain rule over the
  candidate's symbols, I = sum_j E[I(R; Z_j | Z_<j)], each symbol's conditional information
  computed exactly by summing over its outcomes, only the conditioning symbols sampled
  (``S`` draws from the belief's predictive), with common random numbers across candidates
  and the sums shared along the prefix tree of the candidates' action sequences.
"""

from __future__ import annotations

import numpy as np
from scipy.special import xlogy

from lmswarm.resampling import systematic
from lmswarm.seeker import SeekerModel


def _outcome_entropy(Pr: np.ndarray, Pb: np.ndarray, Hr: np.ndarray, Hb: np.ndarray) -> np.ndarray:
    """Entropy of each particle's outcome distribution, ``(..., N)``.

    H = -sum_ab Pr_a Pb_b log(Pr_a Pb_b) - p_nd log p_nd = Hr sum(Pb) + Hb sum(Pr) + h(p_nd),
    with ``Hr = -sum_a Pr_a log Pr_a`` and ``Hb = -sum_b Pb_b log Pb_b``, ``(..., N)``.
    """
    sr, sb = Pr.sum(-1), Pb.sum(-1)
    nd = np.clip(1.0 - sr * sb, 0.0, 1.0)
    return Hr * sb + Hb * sr - xlogy(nd, nd)


def _marginal_entropy(W: np.ndarray, Pr: np.ndarray, Pb: np.ndarray) -> np.ndarray:
    """Entropy of the outcome marginal under weight rows ``W : (P, S, N)``: ``(P, S)``.

    p(a, b) = sum_n W_n Pr[n, a] Pb[n, b] as one batched matrix product per pose, in float32
    (probabilities need no more; the entropies are summed in float64). rss cells with mass
    below 1e-10 under every particle and pose are left out of the product (a concentrated
    belief reaches only a few of them); the no-detection mass is computed exactly.
    """
    keep = Pr.max(axis=(0, 1)) > 1e-10
    W32 = W.astype(np.float32, copy=False)
    nd = np.clip(np.matmul(W, (1.0 - Pr.sum(-1) * Pb.sum(-1))[..., None])[..., 0], 0.0, 1.0)
    Pr32 = Pr[..., keep].astype(np.float32, copy=False)
    Pb32 = Pb.astype(np.float32, copy=False)
    P, N, La = Pr32.shape
    Q = (Pr32[:, :, :, None] * Pb32[:, :, None, :]).reshape(P, N, La * Pb.shape[-1])
    M = np.matmul(W32, Q)  # (P, S, La*L)
    mlogm = M * np.log(np.maximum(M, np.float32(1e-30)))
    return -(mlogm.sum(-1, dtype=np.float64) + xlogy(nd, nd))


def _sample_outcomes(Pr: np.ndarray, Pb: np.ndarray, U: np.ndarray, L: int) -> np.ndarray:
    """Outcomes drawn from per-row tables ``Pr, Pb : (..., L)`` with uniforms ``U : (..., 3)``.

    Detection with probability sum(Pr) sum(Pb); then the rss and bearing cells independently
    by inverse CDF. Returns int outcomes ``(...)`` (``L*L`` for no detection).
    """
    sr, sb = Pr.sum(-1), Pb.sum(-1)
    det = U[..., 0] < sr * sb
    cr = np.cumsum(Pr, -1) / np.maximum(sr, 1e-30)[..., None]
    cb = np.cumsum(Pb, -1) / np.maximum(sb, 1e-30)[..., None]
    a = np.minimum((cr < U[..., 1:2]).sum(-1), L - 1)
    b = np.minimum((cb < U[..., 2:3]).sum(-1), L - 1)
    return np.where(det, a * L + b, L * L)


def _outcome_lik(Pr: np.ndarray, Pb: np.ndarray, o: np.ndarray, L: int) -> np.ndarray:
    """p(o_s | r_n) for tables ``Pr, Pb : (P, N, L)`` and outcomes ``o : (P, S)``: ``(P, S, N)``."""
    det = o < L * L
    a = np.where(det, o // L, 0)
    b = np.where(det, o % L, 0)
    pa = np.take_along_axis(Pr.transpose(0, 2, 1), a[:, :, None], axis=1)  # (P, S, N)
    pb = np.take_along_axis(Pb.transpose(0, 2, 1), b[:, :, None], axis=1)
    nd = 1.0 - Pr.sum(-1) * Pb.sum(-1)  # (P, N)
    return np.where(det[:, :, None], pa * pb, nd[:, None, :])


def _normalize_rows(lw: np.ndarray) -> np.ndarray:
    w = np.exp(lw - lw.max(axis=-1, keepdims=True))
    return w / w.sum(axis=-1, keepdims=True)


def rb_information(
    model: SeekerModel,
    X: np.ndarray,
    W: np.ndarray,
    fixed: np.ndarray,
    keys: np.ndarray,
    poses: np.ndarray,
    S: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Rao-Blackwellized estimate of I(R; Z_cand | Z_fixed) for each candidate, ``(C,)``.

    X : (N, 3) particles, W : (N,) weights, fixed : (F, 3) poses of earlier agents' plans,
    keys : (C, M) action indices identifying each candidate's prefixes (equal prefixes must
    have equal poses), poses : (C, M, 3) the candidate's measurement poses, S samples.
    """
    L = model.L
    C, M = keys.shape
    anc = systematic(W, rng, S)  # particles the conditioning symbols are drawn from
    fixed = np.asarray(fixed, dtype=float).reshape(-1, 3)
    # conditioning log-weights, one row per sample; with nothing fixed the rows are equal
    lw = np.log(np.maximum(W, 1e-300))[None, :]
    if fixed.shape[0]:
        lw = np.repeat(lw, S, axis=0)
        Prf, Pbf = model.cell_probs_fast(X, fixed)  # (F, N, L)
        zf = _sample_outcomes(Prf[:, anc], Pbf[:, anc], rng.random((fixed.shape[0], S, 3)), L)
        lik = _outcome_lik(Prf, Pbf, zf, L)  # (F, S, N)
        with np.errstate(divide="ignore"):
            lw += np.log(lik).sum(axis=0)
    # prefix tree over the candidates: node ids per step, parents, node values
    total = np.zeros(C)
    node_lw = lw[None]  # (1, S, N): the root
    parent_of = np.zeros(C, dtype=np.int64)
    prev_z = prev_Pr = prev_Pb = None
    for j in range(M):
        uniq, first, inv = np.unique(
            keys[:, : j + 1], axis=0, return_index=True, return_inverse=True
        )
        inv = inv.reshape(-1)
        par = parent_of[first]  # parent node of each new node
        Pr, Pb, Hr, Hb = model.cell_probs_fast(X, poses[first, j], entropies=True)  # (n, N, L)
        if j == 0:
            lwj = np.broadcast_to(node_lw, (uniq.shape[0], *node_lw.shape[1:]))
        else:
            lik = _outcome_lik(prev_Pr[par], prev_Pb[par], prev_z[par], L)
            with np.errstate(divide="ignore"):
                lwj = node_lw[par] + np.log(lik)
        Wj = _normalize_rows(lwj)  # p(r | z_<j) for each sample
        Hc = _outcome_entropy(Pr, Pb, Hr, Hb)  # (n, N)
        mi = _marginal_entropy(Wj, Pr, Pb) - np.einsum("psn,pn->ps", Wj, Hc)
        total += mi.mean(axis=1)[inv]
        if j + 1 < M:
            U = rng.random((S, 3))  # common random numbers across the nodes of step j
            prev_z = _sample_outcomes(
                Pr[:, anc], Pb[:, anc], np.broadcast_to(U, (Pr.shape[0], S, 3)), L
            )
            prev_Pr, prev_Pb, node_lw = Pr, Pb, lwj
            parent_of = inv
    return np.maximum(total, 0.0)


def exact_information(
    model: SeekerModel,
    X: np.ndarray,
    W: np.ndarray,
    fixed: np.ndarray,
    poses: np.ndarray,
    max_cells: float = 3e7,
) -> np.ndarray:
    """I(R; Z_cand | Z_fixed) by enumerating all joint outcomes, ``(C,)``.

    Exact for the particle belief. Outcomes impossible under every particle are pruned;
    raises ValueError when N times the joint outcome count exceeds ``max_cells``.
    """
    fixed = np.asarray(fixed, dtype=float).reshape(-1, 3)
    poses = np.asarray(poses, dtype=float)
    base = _joint_information(model, X, W, fixed, max_cells) if fixed.shape[0] else 0.0
    out = np.empty(poses.shape[0])
    for c in range(poses.shape[0]):
        out[c] = (
            _joint_information(model, X, W, np.concatenate([fixed, poses[c]]), max_cells) - base
        )
    return out


def _joint_information(
    model: SeekerModel, X: np.ndarray, W: np.ndarray, poses: np.ndarray, max_cells: float
) -> float:
    """I(R; Z_1..Z_m) = H(Z_1..Z_m) - sum_j H(Z_j | R) (measurements independent given r)."""
    P = model.outcome_probs(X, poses)  # (m, N, O)
    Hcond = float(np.sum(W * -xlogy(P, P).sum(-1)))
    J = W[:, None]
    for j in range(P.shape[0]):
        Pj = P[j][:, P[j].max(axis=0) > 1e-15]  # prune impossible outcomes
        if J.shape[1] * Pj.shape[1] * X.shape[0] > max_cells:
            raise ValueError("exact information is intractable here; use the rb estimator")
        J = (J[:, :, None] * Pj[:, None, :]).reshape(X.shape[0], -1)
    pz = J.sum(axis=0)
    return float(-xlogy(pz, pz).sum() - Hcond)
