"""Search when information is out of reach: the probability of a first detection.

Over a horizon of T steps of 30 units the seeker can only reach belief mass within about
range_max + T v of the agent; when the whole belief lies farther, every plan's information
is zero and the information objective cannot rank them. The search objective then looks
further, over *macro-actions* of ``H`` steps: turn one way for j steps (j = 0 .. a half
turn), then fly straight. Its value is the probability that the candidate makes a detection
the earlier agents' plans would not make (coordinate descent, as eq. 14, on a coverage
objective):

    V_c = sum_n W_n prod_{f in fixed} (1 - pd(r_n, f)) (1 - prod_{t in c} (1 - pd(r_n, t)))

with pd(r, pose) = P(detection | r) of the seeker (eq. 8: sum of the rss cells times sum of
the bearing cells), measurements independent given r. Non-detections already fused have
pushed W off the ground the swarm has covered, so the swarm spreads over unexplored prior
mass. Positions after a macro-action leaves the area are not counted.

``soonest`` (``planner.search = "soonest"``) values *when* the detection comes, not only
whether it comes within H steps: the swarm's expected number of steps of the horizon spent
after its first detection, the candidate's share of it, per step of the horizon,

    V_c = (1/H) sum_{t=1..H} sum_n W_n Q_{n,t} (1 - prod_{t' <= t in c} (1 - pd(r_n, t')))

with Q_{n,t} = prod_{f in fixed, t_f <= t} (1 - pd(r_n, f)) the fixed plans' no-detection
probability up to the same step: maximizing it minimizes the expected time to the first
detection (truncated at H), so an agent takes the nearer unexplored mass first and the
far mass its peers reach sooner is left to them.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from lmswarm import _jit
from lmswarm.config import DynamicsConfig
from lmswarm.model.dynamics import inside, rollout
from lmswarm.model.seeker import SeekerModel


def macro_plans(
    s: np.ndarray, H: int, cfg: DynamicsConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Macro-actions from ``s : (4,)``: ``A : (C, H)``, states ``(C, H, 4)``, mask ``(C, H)``.

    C = 1 + 2 J candidates: straight, and j = 1..J steps of a left or right turn then
    straight, J the steps of a half turn. ``mask`` is True up to the first position outside
    the area. The rollout and the mask are one compiled loop where ``_jit.enabled()``
    (:func:`lmswarm.model.dynamics_kernel.macro_states`: the same values).
    """
    A = _macro_actions(math.ceil(math.pi / (cfg.omega * cfg.dt)), H).copy()
    if _jit.enabled():
        from lmswarm.model import dynamics_kernel

        states, mask = dynamics_kernel.macro_states(s, A, cfg)
        return A, states, mask
    states = rollout(s, A, cfg)
    mask = np.cumprod(inside(states, cfg) & (states[..., 3] >= 0), axis=1).astype(bool)
    return A, states, mask


@lru_cache(maxsize=16)
def _macro_actions(J: int, H: int) -> np.ndarray:
    """:func:`macro_plans`' actions ``(1 + 2 J, H)`` int64 (read-only: callers get a copy)."""
    A = np.zeros((1 + 2 * J, H), dtype=np.int64)
    for k, a in enumerate((1, 2)):
        for j in range(1, J + 1):
            A[1 + k * J + j - 1, : min(j, H)] = a
    A.setflags(write=False)
    return A


def detection_probability(model: SeekerModel, X: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """P(detection | r_n) at each pose, ``(P, N)``, for ``X : (N, 3)`` and ``poses : (P, 3)``."""
    tab = model.tables()
    return 1.0 - tab.no_detection(tab.locate(X, np.asarray(poses, dtype=float).reshape(-1, 3)))


def _log_miss(model: SeekerModel, X: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """log P(no detection | r_n) at each pose, ``(P, N)``, the detection probability capped
    below 1 (a certain detection would give -inf): at the largest value below 1 of its own
    dtype (the tables' float32, where 1 - 1e-12 rounds to 1; ``log1p(-cap)`` is then -16.6)."""
    pd = detection_probability(model, X, poses)
    return np.log1p(-np.minimum(pd, np.nextafter(pd.dtype.type(1), pd.dtype.type(0))))


def prefix_keys(A: np.ndarray) -> np.ndarray:
    """``(C, H)`` int: the action prefix ``A[c, :t + 1]`` of every step of the macro-actions
    ``A : (C, H)`` as one number (digits a + 1 in base 4), so two steps with the same key
    are the same pose (rolled out from one state by the same actions)."""
    C, H = A.shape
    if H > 30:  # 4^31 overflows int64: no two keys equal
        return np.arange(C * H, dtype=np.int64).reshape(C, H)
    return np.cumsum((A.astype(np.int64) + 1) * 4 ** np.arange(H, dtype=np.int64), axis=1)


def _candidates_log_miss(
    model: SeekerModel,
    X: np.ndarray,
    poses: np.ndarray,
    mask: np.ndarray,
    keys: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`_log_miss` of candidates ``poses : (C, H, 3)``, ``(C, H, N)``, 0 (no
    measurement) where ``mask : (C, H)`` is False. With ``keys : (C, H)``
    (:func:`prefix_keys`) each distinct pose of the masked ones is computed once: the macro-
    actions turning j steps share their first j poses, a quarter of the poses of the paper's
    25 x 20 (the values are elementwise, so the same)."""
    C, H, _ = poses.shape
    if keys is None:
        lm = _log_miss(model, X, poses.reshape(-1, 3)).reshape(C, H, -1)
        return np.where(mask[..., None], lm, 0.0)
    on = np.flatnonzero(mask.ravel())
    _, first, inv = np.unique(keys.ravel().take(on), return_index=True, return_inverse=True)
    lm_on = _log_miss(model, X, poses.reshape(-1, 3)[on.take(first)])  # the tables' dtype
    lm = np.zeros((C * H, len(X)), dtype=lm_on.dtype)
    lm[on] = lm_on[inv.ravel()]
    return lm.reshape(C, H, -1)


def detection_value(
    model: SeekerModel,
    X: np.ndarray,
    W: np.ndarray,
    fixed: np.ndarray,
    poses: np.ndarray,
    mask: np.ndarray,
    keys: np.ndarray | None = None,
) -> np.ndarray:
    """V_c (module docstring) for candidates ``poses : (C, H, 3)`` with ``mask : (C, H)``.

    ``X : (N, 3)``, ``W : (N,)`` the belief, ``fixed : (F, 3)`` the earlier agents' poses;
    ``keys`` (:func:`prefix_keys`) names the poses that are one.
    """
    fixed = np.asarray(fixed, dtype=float).reshape(-1, 3)
    log_q = np.zeros(len(X))  # log P(no detection by the fixed poses | r_n)
    if fixed.shape[0]:
        log_q = _log_miss(model, X, fixed).sum(0)
    # (C, N): no detection along the candidate
    miss = np.exp(_candidates_log_miss(model, X, poses, mask, keys).sum(axis=1))
    return (1.0 - miss) @ (W * np.exp(log_q))


def detection_time_value(
    model: SeekerModel,
    X: np.ndarray,
    W: np.ndarray,
    fixed: np.ndarray,
    poses: np.ndarray,
    mask: np.ndarray,
    steps: int,
    keys: np.ndarray | None = None,
) -> np.ndarray:
    """V_c of ``soonest`` (module docstring) for ``poses : (C, H, 3)``, ``mask : (C, H)``.

    ``fixed : (F S, 3)`` the earlier agents' plans, ``steps`` = S <= H poses each in time
    order (none of them after step S).
    """
    H = poses.shape[1]
    fixed = np.asarray(fixed, dtype=float).reshape(-1, 3)
    log_q = np.zeros((H, len(X)))  # log Q_{n,t}
    if fixed.shape[0]:
        S = min(steps, H)
        lf = _log_miss(model, X, fixed).reshape(-1, steps, len(X))[:, :S]
        log_q[:S] = np.cumsum(lf.sum(0), axis=0)
        log_q[S:] = log_q[S - 1]
    # (C, H, N): none by step t
    miss = np.exp(np.cumsum(_candidates_log_miss(model, X, poses, mask, keys), axis=1))
    return np.einsum("ctn,tn->c", 1.0 - miss, W * np.exp(log_q)) / H


def plan_search(
    model: SeekerModel,
    X: np.ndarray,
    W: np.ndarray,
    s: np.ndarray,
    A: np.ndarray,
    fixed: np.ndarray,
    H: int,
    cfg: DynamicsConfig,
    tol: float = 1e-6,
    objective: str = "detection",
) -> int | None:
    """Index into the safe T-step candidates ``A : (C, T)`` whose macro-action from ``s``
    best raises the chance of a first detection (``objective`` "detection") or brings it
    soonest ("soonest"); None when no macro-action reaches any mass (value below ``tol``)
    or none starts with a safe plan. ``fixed`` holds H poses per earlier agent.
    """
    T = A.shape[1]
    M, states, mask = macro_plans(s, max(H, T), cfg)
    base = 3 ** np.arange(T)
    where = {int(k): i for i, k in enumerate(A @ base)}
    idx = np.array([where.get(int(k), -1) for k in M[:, :T] @ base])
    ok = idx >= 0
    if not ok.any():
        return None
    args = (model, X, W, fixed, states[ok][..., :3], mask[ok])
    keys = prefix_keys(M[ok])
    if objective == "detection":
        v = detection_value(*args, keys=keys)
    else:
        v = detection_time_value(*args, H, keys=keys)
    best = int(np.argmax(v))
    return int(idx[ok][best]) if v[best] > tol else None
