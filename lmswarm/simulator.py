"""In-process swarm simulation: a world and N agent cores in lockstep, perfect communication.

Tick k = 0..n_steps: every agent measures at s_k (from k = 1), then the agents decide in
coordination order, each receiving the packets of the agents before it first (eq. 13); the
remaining packets of the tick are delivered, every agent fuses, metrics are recorded, and
the agents fly their first actions. The last tick only exchanges measurements, so a run of
n_steps steps has n_steps decisions and n_steps measurements per agent.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.agent import AgentCore
from lmswarm.config import Scenario
from lmswarm.metrics import crb_sqrt, fisher_information, gaussian_entropy, swarm_rmse
from lmswarm.world import World


@dataclass
class RunResult:
    """Per-step record of one run (tick 0 is the prior, before any measurement).

    states : (K+1, n, 4) s_k; est : (K+1, n, 2); cov : (K+1, n, 2, 2); entropy : (K+1, n);
    rmse : (K+1,); crb : (K+1,) sqrt(CRB) of the measurements so far; plans : (K, n, T) int
    (-1 padded); decision_s : (K, n); outcomes : (K+1, n) (-1 where none); particles :
    (n, N, 3) and weights (n, N) at the end; target : (3,).
    """

    seed: int
    run: int
    scenario: Scenario
    states: np.ndarray
    est: np.ndarray
    cov: np.ndarray
    entropy: np.ndarray
    rmse: np.ndarray
    crb: np.ndarray
    plans: np.ndarray
    decision_s: np.ndarray
    outcomes: np.ndarray
    particles: np.ndarray
    weights: np.ndarray
    target: np.ndarray
    wall_s: float
    counters: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        rm, cr = float(self.rmse[-1]), float(self.crb[-1])
        return {
            "seed": self.seed,
            "run": self.run,
            "rmse": rm,
            "entropy": float(self.entropy[-1].mean()),
            "crb_sqrt": cr,
            "efficiency": rm / cr if np.isfinite(cr) and cr > 0 else float("nan"),
            "decision_ms_median": float(np.median(self.decision_s) * 1e3),
            "wall_s": self.wall_s,
            **self.counters,
        }

    def save(self, path: str | Path) -> None:
        """Write every array to ``path`` (``.npz``) atomically."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        arrays = {
            k: getattr(self, k)
            for k in (
                "states",
                "est",
                "cov",
                "entropy",
                "rmse",
                "crb",
                "plans",
                "decision_s",
                "outcomes",
                "particles",
                "weights",
                "target",
            )
        }
        np.savez_compressed(
            tmp,
            seed=self.seed,
            run=self.run,
            wall_s=self.wall_s,
            digest=self.scenario.digest(),
            **arrays,
        )
        tmp.replace(path)


def simulate(
    scenario: Scenario, seed: int, run: int = 0, progress: Callable[[int, int], None] | None = None
) -> RunResult:
    """Run one seeded mission; same (scenario, seed, run) gives identical results."""
    t_start = time.perf_counter()
    sc = scenario
    world = World(sc, seed, run)
    s0 = world.initial_states()
    n, K, T = len(s0), sc.scenario.n_steps, sc.planner.horizon
    order = list(range(n))
    init = {i: s0[i] for i in range(n)}
    agents = [AgentCore(i, sc, s0[i], seed, order, run, init) for i in range(n)]

    states = np.zeros((K + 1, n, 4))
    est = np.zeros((K + 1, n, 2))
    cov = np.zeros((K + 1, n, 2, 2))
    plans = np.full((K, n, T), -1, dtype=np.int16)
    decision_s = np.zeros((K, n))
    outcomes = np.full((K + 1, n), -1, dtype=np.int32)
    J = np.zeros((K + 1, 3, 3))

    for k in range(K + 1):
        for i, ag in enumerate(agents):
            states[k, i] = ag.s
            ag.start_tick(k, world.measure(i, k, ag.s) if k >= 1 else None)
            if ag.outcome is not None:
                outcomes[k, i] = ag.outcome
        sent = []
        for i in order:  # coordinate descent: i hears 1..i-1 before it plans (eq. 14)
            for psi in sent:
                agents[i].receive(psi)
            psi = agents[i].decide() if k < K else agents[i].report()
            if k < K:
                plans[k, i, : len(psi.plan)] = psi.plan[:T]
                decision_s[k, i] = agents[i].decision_time
            sent.append(psi)
        for i in order:  # the rest of the tick's packets
            for psi in sent[order.index(i) + 1 :]:
                agents[i].receive(psi)
            agents[i].end_tick()
            est[k, i], cov[k, i] = agents[i].estimate()
        if progress is not None:
            progress(k, K)

    # CRB of the measurements actually taken (ticks 1..K, every agent), at the true emitter
    meas_poses = states[1:, :, :3].reshape(-1, 3)
    Jm = fisher_information(world.model, world.r, meas_poses).reshape(K, n, 3, 3).sum(axis=1)
    J[1:] = np.cumsum(Jm, axis=0)
    entropy = gaussian_entropy(cov)
    return RunResult(
        seed=int(seed),
        run=int(run),
        scenario=sc,
        states=states,
        est=est,
        cov=cov,
        entropy=entropy,
        rmse=swarm_rmse(est, world.r),
        crb=crb_sqrt(J),
        plans=plans,
        decision_s=decision_s,
        outcomes=outcomes,
        particles=np.stack([a.pf.X for a in agents]),
        weights=np.stack([a.pf.W for a in agents]),
        target=world.r,
        wall_s=time.perf_counter() - t_start,
        counters={
            "resamples": int(sum(a.pf.n_resample for a in agents)),
            "mh_acceptance": float(np.mean([a.pf.accepted for a in agents])),
        },
    )
