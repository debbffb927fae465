"""The environment's Gymnasium spaces: ``Discrete(3)`` actions, a ``Dict`` of ``Box`` observations.

The observation is :func:`lmswarm.planning.policy.observe`'s dict, field by field (n agents, T
the planning horizon, N particles, L the quantizer's levels per component, K the steps):

============  ===========  =======  ==========================================================
field         shape        dtype    meaning
============  ===========  =======  ==========================================================
pose          (3,)         float64  own x, y (units), yaw phi (rad, in (-pi, pi])
fuel          (1,)         float64  own fuel gamma (eq. 2)
tick          (1,)         int64    k, the tick of the decision (0..K; K in a final obs)
mean          (2,)         float64  belief's position mean (x_T, y_T)
cov           (2, 2)       float64  belief's position covariance
entropy       (1,)         float64  its Gaussian entropy, nats (Table 2's)
ess           (1,)         float64  effective sample size / N, in (0, 1] (1: no cloud)
measurement   (1,)         int64    this tick's quantized outcome (eq. 20): a * L + b for rss
                                    cell a and bearing cell b, L*L no detection, -1 none
peer_state    (n-1, 4)     float64  each peer's x, y, phi, gamma in its latest packet in
                                    hand (its initial state before any), peers in id order
peer_plan     (n-1, T)     int64    that packet's plan (action indices, -1 padded)
peer_age      (n-1,)       int64    ticks since that packet's tick (0: this tick; -1: none yet)
particles     (N, 3)       float64  with ``particles=True``: the cloud [x_T, y_T, alpha]
weights       (N,)         float64  ... and its normalized weights
============  ===========  =======  ==========================================================
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from lmswarm.config import Scenario
from lmswarm.model.seeker import SeekerModel

INF = np.inf


def action_space() -> spaces.Discrete:
    """``Discrete(3)``: 0 straight, 1 turn by -w, 2 turn by +w (eq. 2's U = {0, -w, +w})."""
    return spaces.Discrete(3)


def _box(low, high, shape, dtype=np.float64) -> spaces.Box:
    return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)


def observation_space(sc: Scenario, particles: bool = False) -> spaces.Dict:
    """The ``Dict`` space of one agent's observation in scenario ``sc`` (module docstring)."""
    n, T, K = sc.scenario.agents, sc.planner.horizon, sc.scenario.n_steps
    n_outcomes = SeekerModel(sc.seeker, sc.quantizer, sc.prior).n_outcomes
    pose_lo = np.array([-INF, -INF, -np.pi])
    pose_hi = np.array([INF, INF, np.pi])
    fields: dict[str, spaces.Space[Any]] = {
        "pose": spaces.Box(low=pose_lo, high=pose_hi, dtype=np.float64),
        "fuel": _box(-INF, INF, (1,)),
        "tick": _box(0, K, (1,), np.int64),
        "mean": _box(-INF, INF, (2,)),
        "cov": _box(-INF, INF, (2, 2)),
        "entropy": _box(-INF, INF, (1,)),
        "ess": _box(0.0, 1.0, (1,)),
        "measurement": _box(-1, n_outcomes - 1, (1,), np.int64),
        "peer_state": _box(-INF, INF, (n - 1, 4)),
        "peer_plan": _box(-1, 2, (n - 1, T), np.int64),
        "peer_age": _box(-1, K, (n - 1,), np.int64),
    }
    if particles:
        N = sc.filter.particles
        fields["particles"] = _box(-INF, INF, (N, 3))
        fields["weights"] = _box(0.0, 1.0, (N,))
    return spaces.Dict(fields)
