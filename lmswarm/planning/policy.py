"""Policies as planning methods: what a policy sees of the agent core, and the method that
asks it.

A *policy* is any callable ``policy(observation, action_mask) -> action``: ``observation`` the
dict of :func:`observe` (the fields of ``docs/envs.md``, the same the environment
:mod:`lmswarm.envs` gives), ``action_mask`` the ``(3,)`` int8 mask of :func:`action_mask`, the
action an index into U = {0, -w, +w} (eq. 2). The method ``policy:pkg.module:fn`` flies the
callable ``fn`` of module ``pkg.module`` (imported as ``python -m`` would: from ``sys.path``, then
from the working directory): :func:`resolve` registers it in :mod:`lmswarm.planning.methods`
under that name the first time the name is asked for (``lmswarm.config`` asks when it checks
``planner.method``), so ``--method``, ``table2 --methods`` and a study's ``method`` factor take
it like a built-in method. A callable with a true attribute ``particles`` also gets the belief's
cloud (``particles``, ``weights``).

The policy sees the agent at its decision (:meth:`lmswarm.core.agent.AgentCore.decide`: tick
k's own measurement and the packets that arrived before it planned are fused), flies the action
it returns and sends the plan ``(action,)`` (peers predict it continued straight, as a random
agent's). This module imports nothing of lmswarm at import time but the methods registry.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from lmswarm.planning.methods import PARTICLES, REGISTRY, Context, Method, Plan, register
from netem.validation import ConfigError

PREFIX = "policy:"
#: names of the actions, by index (eq. 2: U = {0, -w, +w})
ACTIONS = ("straight", "turn -w", "turn +w")

Policy = Callable[[dict[str, np.ndarray], np.ndarray], Any]


class PolicyError(ConfigError):
    """A policy that cannot be loaded, or an action it returned that cannot be flown (a
    :class:`netem.validation.ConfigError`: the command line reports it in one line)."""


# -- what a policy sees -----------------------------------------------------------------------
def action_mask(c: Context) -> np.ndarray:
    """``(3,)`` int8: 1 for each action that starts one of the receding-horizon planner's
    candidate plans from the agent's state (:func:`lmswarm.planning.horizon.candidate_plans`:
    every planned position inside the area, fuel >= 0 and a turn circle that fits at the end,
    with its fallbacks, so the mask is never all 0)."""
    from lmswarm.planning.horizon import candidate_plans

    A, _ = candidate_plans(c.s, c.sc.planner.horizon, c.sc.dynamics)
    mask = np.zeros(3, dtype=np.int8)
    mask[np.unique(A[:, 0])] = 1
    return mask


def observe(c: Context, particles: bool = False) -> dict[str, np.ndarray]:
    """The observation of agent ``c`` now (fields and shapes in ``docs/envs.md``).

    n agents, T the horizon, N particles: ``pose (3,)`` [x, y, phi]; ``fuel (1,)`` gamma;
    ``tick (1,)`` k; ``mean (2,)``, ``cov (2, 2)``, ``entropy (1,)`` (nats) and ``ess (1,)``
    (effective sample size / N; 1 for a belief with no cloud) of the belief's position;
    ``measurement (1,)`` this tick's quantized outcome (eq. 20; -1: none); and for each peer in
    id order (``n - 1`` rows): ``peer_state (n-1, 4)`` the state in its latest packet in hand
    (its initial state if none came), ``peer_plan (n-1, T)`` that packet's plan (-1 padded),
    ``peer_age (n-1,)`` ticks since that packet's tick (-1: never heard). With ``particles``,
    ``particles (N, 3)`` and ``weights (N,)``.
    """
    sc = c.sc
    T = sc.planner.horizon
    b = c.belief
    cloud = b.particles()
    if cloud is None:
        ess = 1.0
    else:
        W = cloud[1]
        ess = min(1.0, float(1.0 / np.dot(W, W) / W.size))
    outcome = getattr(c, "outcome", None)
    peers = [j for j in c.order if j != c.id]
    latest = c.latest()  # type: ignore[attr-defined]  # AgentCore.latest
    init = c.initial_states()
    m = len(peers)
    peer_state = np.empty((m, 4))
    peer_plan = np.full((m, T), -1, dtype=np.int64)
    peer_age = np.full(m, -1, dtype=np.int64)
    for row, j in enumerate(peers):
        psi = latest.get(j)
        if psi is None:
            peer_state[row] = init[j] if j < len(init) else np.nan
            continue
        peer_state[row] = psi.state
        plan = tuple(psi.plan)[:T]
        peer_plan[row, : len(plan)] = plan
        peer_age[row] = c.k - psi.tick
    obs = {
        "pose": np.array(c.s[:3], dtype=np.float64),
        "fuel": np.array(c.s[3:4], dtype=np.float64),
        "tick": np.array([c.k], dtype=np.int64),
        "mean": np.asarray(b.mean(), dtype=np.float64).reshape(2),
        "cov": np.asarray(b.cov(), dtype=np.float64).reshape(2, 2),
        "entropy": np.array([b.entropy()], dtype=np.float64),
        "ess": np.array([ess], dtype=np.float64),
        "measurement": np.array([-1 if outcome is None else int(outcome)], dtype=np.int64),
        "peer_state": peer_state,
        "peer_plan": peer_plan,
        "peer_age": peer_age,
    }
    if particles:
        if cloud is None:
            raise PolicyError(f"method {sc.planner.method!r} keeps no particle cloud")
        obs["particles"] = np.array(cloud[0], dtype=np.float64)
        obs["weights"] = np.array(cloud[1], dtype=np.float64)
    return obs


def checked_action(a: Any, mask: np.ndarray, who: str) -> int:
    """``a`` as an action index, or :class:`PolicyError` naming ``who`` when it is not one of
    0, 1, 2 or the mask leaves it out."""
    try:
        ok = float(a) == int(a)
        i = int(a)
    except (TypeError, ValueError):
        ok, i = False, -1
    if not ok or i not in (0, 1, 2):
        raise PolicyError(f"{who}: action {a!r} is not 0, 1 or 2 ({', '.join(ACTIONS)})")
    if not mask[i]:
        allowed = ", ".join(f"{j} ({ACTIONS[j]})" for j in np.flatnonzero(mask))
        raise PolicyError(
            f"{who}: action {i} ({ACTIONS[i]}) is masked out (no safe plan starts with it, "
            f"the planner's stay-inside rule); allowed: {allowed}"
        )
    return i


# -- the method -------------------------------------------------------------------------------
def load(spec: str) -> Policy:
    """The callable of ``"pkg.module:fn"`` (imported from ``sys.path``, then from the working
    directory, as ``python -m`` would), or :class:`PolicyError` in one line."""
    module, sep, attr = spec.rpartition(":")
    if not sep or not module or not attr:
        raise PolicyError(f"policy {spec!r}: expected policy:pkg.module:function")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name is None or not module.startswith(e.name) or os.getcwd() in sys.path:
            raise PolicyError(f"policy {spec!r}: cannot import {module}: {e}") from None
        sys.path.append(os.getcwd())  # not found: try the working directory, as python -m
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e2:
            raise PolicyError(f"policy {spec!r}: cannot import {module}: {e2}") from None
    except Exception as e:  # the user's module failed while importing
        raise PolicyError(f"policy {spec!r}: importing {module} failed: {e!r}") from None
    fn: object = mod
    for part in attr.split("."):
        fn = getattr(fn, part, None)
        if fn is None:
            raise PolicyError(f"policy {spec!r}: {module} has no {attr}")
    if not callable(fn):
        raise PolicyError(f"policy {spec!r}: {module}.{attr} is not callable")
    return fn


def policy_method(name: str, fn: Policy) -> Method:
    """The method ``name`` flying ``fn(observe(c), action_mask(c))`` on a particle belief."""
    particles = bool(getattr(fn, "particles", False))

    def plan(c: Context) -> Plan:
        mask = action_mask(c)
        a = fn(observe(c, particles), mask)
        return Plan((checked_action(a, mask, f"{name} (agent {c.id}, tick {c.k})"),))

    return Method(name, name.removeprefix(PREFIX), plan, PARTICLES)


def resolve(name: str) -> bool:
    """Register the method ``policy:pkg.module:fn`` if it is not yet (True once it is); False
    for a name that is not a policy's. A policy that cannot be loaded raises
    :class:`PolicyError` in one line."""
    if not name.startswith(PREFIX):
        return False
    if name not in REGISTRY:
        register(policy_method(name, load(name.removeprefix(PREFIX))))
    return True
