"""Receding-horizon planning (MPC over 3^T yaw sequences) and swarm coordination (eqs. 9-14).

The optimizer is kept apart from the objective: an *objective* is any callable

    objective(fixed : (F, 3), keys : (C, M) int, poses : (C, M, 3)) -> (C,) values

giving the value each candidate adds on top of the fixed (already planned) poses. The
information objective (:func:`information_objective`) is one; tests plug in toy ones.

Coordination (``planner.coordination``, the modes named in :data:`lmswarm.config.COORDINATION`):
every mode but ``joint`` is a best response (:func:`best_response`) given the plans that
:mod:`lmswarm.planning.coordination` schedules this agent to condition on (``sequential``: the
paper's coordinate descent, the plans of agents 1..i-1, eqs. 10, 11, 14); ``joint`` is brute force
over all agents' joint plans (:func:`joint_optimum`, a reference for tiny swarms).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np

from lmswarm import _jit
from lmswarm.config import DynamicsConfig, PlannerConfig
from lmswarm.model.dynamics import all_sequences, feasible, inside, rollout, safe_actions
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning.information import exact_information, rb_information

Objective = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def candidate_plans(s: np.ndarray, T: int, cfg: DynamicsConfig) -> tuple[np.ndarray, np.ndarray]:
    """Safe action sequences from ``s : (4,)`` and their states: ``(C, T)``, ``(C, T, 4)``.

    Falls back to plans that merely stay inside (then to all plans) if none is safe, which
    only happens when a scenario starts an agent in an unsafe state. The rollout and the
    checks run as one compiled loop where ``_jit.enabled()``
    (:func:`lmswarm.model.dynamics_kernel.safe_plans`: the same values).
    """
    A = all_sequences(T)
    if _jit.enabled():
        from lmswarm.model import dynamics_kernel

        states, ok = dynamics_kernel.safe_plans(s, A, cfg)
        return A[ok], states[ok]
    states = rollout(s, A, cfg)
    ok = feasible(states, cfg)
    if not ok.any():
        ok = np.asarray(inside(states, cfg).all(axis=1))
    if not ok.any():
        ok[:] = True
    return A[ok], states[ok]


def with_tail(
    A: np.ndarray, states: np.ndarray, m: int, cfg: DynamicsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Candidates ``A : (C, T)``, ``states : (C, T, 4)`` continued by ``m`` steps of straight
    flight from each one's last state: keys ``(C, T + m)`` and states ``(C, T + m, 4)``.

    The terminal continuation (``planner.tail``): the objective scores a plan's T poses and the
    m poses it leaves the agent flying towards, so a plan's value includes where it ends. The
    continuation is the one the peers' plans are padded with (``fixed_poses(T + m)``); its
    keys are the actions (straight), so equal prefixes keep equal poses. ``m = 0`` returns the
    inputs.
    """
    if m == 0:
        return A, states
    keys = np.concatenate([A, np.zeros((len(A), m), dtype=A.dtype)], axis=1)
    tail = rollout(states[:, -1], keys[:, A.shape[1] :], cfg)
    return keys, np.concatenate([states, tail], axis=1)


def information_objective(
    model: SeekerModel, X: np.ndarray, W: np.ndarray, cfg: PlannerConfig, rng: np.random.Generator
) -> Objective:
    """The MI objective of eq. 14 on the belief ``X : (N, 3)``, ``W : (N,)``."""

    def objective(fixed: np.ndarray, keys: np.ndarray, poses: np.ndarray) -> np.ndarray:
        if cfg.estimator == "exact":
            return exact_information(model, X, W, fixed, poses)
        return rb_information(model, X, W, fixed, keys, poses, cfg.mi_samples, rng, tail=cfg.tail)

    return objective


def best_response(
    objective: Objective, fixed: np.ndarray, A: np.ndarray, states: np.ndarray
) -> tuple[int, np.ndarray]:
    """Index of the candidate maximizing the objective given fixed poses, and all values."""
    values = objective(fixed, A, states[..., :3])
    return int(np.argmax(values)), values


def joint_optimum(
    objective: Objective, candidates: Sequence[tuple[np.ndarray, np.ndarray]], max_candidates: int
) -> list[int]:
    """Brute force over the product of every agent's candidates (eq. 9). Returns choices."""
    sizes = [len(A) for A, _ in candidates]
    total = int(np.prod(sizes))
    if total > max_candidates:
        raise ValueError(
            f"joint coordination needs {total} joint plans (> planner.joint_max_candidates="
            f"{max_candidates}); use fewer agents or a shorter horizon"
        )
    combo = np.array(list(itertools.product(*[range(n) for n in sizes])), dtype=np.int64)
    keys = np.concatenate([candidates[i][0][combo[:, i]] for i in range(len(sizes))], axis=1)
    poses = np.concatenate(
        [candidates[i][1][combo[:, i], :, :3] for i in range(len(sizes))], axis=1
    )
    values = objective(np.empty((0, 3)), keys, poses)
    return [int(v) for v in combo[int(np.argmax(values))]]


def random_action(s: np.ndarray, cfg: DynamicsConfig, rng: np.random.Generator) -> int:
    """Random baseline (section 5.2.1): uniform among the actions that keep the agent safe."""
    ok = safe_actions(s, cfg)
    if ok.size == 0:
        ok = np.arange(3)
    return int(rng.choice(ok))
