"""One run's record: per-tick values in (:class:`Recorder`), :class:`RunResult` and the
``summary.json`` schema out. The simulator and the world process both record through here,
so the run arrays, the end-of-run metrics and the counters are defined once.

A value never recorded stays NaN (-1 for plans and outcomes): an agent lost mid-run leaves
NaN behind, and the end-of-run metrics are computed over the agents that finished (finite
estimate at the last tick), which the summary names (``finished_agents``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.config import Scenario
from lmswarm.estimation.metrics import (
    HEALTH,
    belief_entropy,
    crb_sqrt,
    efficiency,
    fisher_information,
    health_warnings,
    swarm_rmse,
)
from lmswarm.planning import methods

# per-agent counters: one list over agent ids in the summary (None for an agent never heard)
PER_AGENT = (
    "missed_plans",  # earlier agents' plans not in hand when this agent planned
    "missed_plans_late",  # ... that came later in the tick (a deadline missed)
    "missed_plans_lost",  # ... whose sender's liveliness token was gone
    "missed_plans_absent",  # ... that never came (lost in transit, or the sender stalled)
    "measured",  # own measurements taken and fused (an agent process's count)
    "recovered",  # measurements fused from peers' redundancy windows
    "rejected",  # packets that failed to decode or authenticate
    "duplicates",  # packets seen before
    "foreign",  # packets on a key of no swarm member, or another member's
    "replayed",  # authentic packets for a (sender, tick) already received
    "future",  # packets for a tick after the receiver's window (dropped before the MAC)
    "stale",  # packets for a tick before the receiver's window (dropped before the MAC)
    "skipped_ticks",  # ticks never handled (a newer tick was waiting: late or stalled)
    "caught_up",  # peers' packets of skipped ticks fused from a catch-up query on rejoin
    "catchup_rejected",  # catch-up replies that failed to decode, authenticate or match
    "seeker_timeouts",  # ticks whose measurement the world did not answer in time
    "dropped_tick",  # tick messages dropped: malformed, forged, another run's or replayed
    "dropped_seeker",  # seeker answers dropped: malformed or forged
    *HEALTH,  # the belief's contradiction counters: floored, recoveries, unresolved
)
# the aggregate keys shared by a run's summary.json and a Monte Carlo summary.json
AGGREGATE_KEYS = (
    "runs",
    "rmse_mean",
    "rmse_sd",
    "entropy_mean",
    "entropy_sd",
    "crb_sqrt_mean",
    "efficiency",
    "wall_s",
)
STATUSES = ("completed", "aborted", "interrupted")


@dataclass
class RunResult:
    """Per-step record of one run (tick 0 is the prior, before any measurement).

    states : (K+1, n, 4) s_k; est : (K+1, n, 2); cov : (K+1, n, 2, 2); entropy : (K+1, n);
    rmse : (K+1,) over the agents with an estimate; crb : (K+1,) sqrt(CRB) of the measurements
    so far; plans : (K, n, T) int (-1 padded); decision_s : (K, n) planning wall time; fuse_s :
    (K+1, n, 2) wall time fusing before planning and at the end of the tick; outcomes : (K+1, n)
    (-1 where none); particles : (n, N, 3) and weights (n, N) at the end; target : (3,).
    ``status`` is one of STATUSES, ``reason`` says why when not "completed".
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
    fuse_s: np.ndarray | None = None  # (K+1, n, 2) s fusing before planning / at tick end
    # real swarm only (agents/): tick_t (K+1,) when the world published tick k, timeline
    # (K+1, n, 6) each agent's milestones in tick k (tick handled, measured, earlier plans in,
    # sent, all in, reported), all CLOCK_MONOTONIC seconds
    tick_t: np.ndarray | None = None
    timeline: np.ndarray | None = None
    status: str = "completed"
    reason: str = ""

    def finished(self) -> list[int]:
        """Agents with a finite estimate at the last tick."""
        return [int(i) for i in np.flatnonzero(np.isfinite(self.est[-1]).all(axis=-1))]

    def summary(self) -> dict[str, Any]:
        rm, cr = float(self.rmse[-1]), float(self.crb[-1])
        done = self.finished()
        ent = self.entropy[-1, done]
        dec = self.decision_s[np.isfinite(self.decision_s)]
        out = {
            "seed": self.seed,
            "run": self.run,
            "status": self.status,
            "reason": self.reason,
            "rmse": rm,
            "entropy": float(ent.mean()) if ent.size else float("nan"),
            "crb_sqrt": cr,
            "efficiency": efficiency(rm, cr),
            "decision_ms_median": float(np.median(dec) * 1e3) if dec.size else float("nan"),
            "wall_s": self.wall_s,
            **self.counters,
            "warnings": health_warnings(self.counters),
        }
        if len(done) < self.est.shape[1]:
            out["finished_agents"] = done
        return out

    def save(self, path: str | Path) -> None:
        """Write every array to ``path`` (``.npz``) atomically (:meth:`load` reads it)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        arrays = {k: getattr(self, k) for k in _ARRAYS if getattr(self, k) is not None}
        np.savez_compressed(
            tmp,
            seed=self.seed,
            run=self.run,
            wall_s=self.wall_s,
            digest=self.scenario.digest(),
            counters_json=json.dumps(self.counters),
            **arrays,
        )
        tmp.replace(path)

    @classmethod
    def load(
        cls, path: str | Path, scenario: Scenario, status: str = "completed", reason: str = ""
    ) -> RunResult:
        """The run :meth:`save` wrote to ``path``; ``scenario`` must be the one it was made
        with (ValueError naming both digests otherwise: the file keeps only the digest)."""
        path = Path(path)
        with np.load(path) as z:
            if str(z["digest"]) != scenario.digest():
                raise ValueError(
                    f"{path} was made with scenario digest {z['digest']}, this scenario's is "
                    f"{scenario.digest()}: give the run's --scenario and flags"
                )
            a: dict[str, Any] = {k: z[k] for k in z.files}
        arrays: dict[str, Any] = {k: a.get(k) for k in _ARRAYS}  # the optional ones None
        return cls(
            seed=int(a["seed"]),
            run=int(a["run"]),
            scenario=scenario,
            **arrays,
            wall_s=float(a["wall_s"]),
            counters=json.loads(str(a["counters_json"])) if "counters_json" in a else {},
            status=status,
            reason=reason,
        )


#: the arrays of a RunResult that :meth:`RunResult.save` writes (the optional ones when set)
_ARRAYS = (
    "states",
    "est",
    "cov",
    "entropy",
    "rmse",
    "crb",
    "plans",
    "decision_s",
    "fuse_s",
    "tick_t",
    "timeline",
    "outcomes",
    "particles",
    "weights",
    "target",
)


def summary_json(res: RunResult, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The summary.json of one run: AGGREGATE_KEYS (as a Monte Carlo of one run), the
    scenario's identity, then every value of :meth:`RunResult.summary`."""
    s = res.summary()
    sc = res.scenario
    return {
        "runs": 1,
        "rmse_mean": s["rmse"],
        "rmse_sd": 0.0,
        "entropy_mean": s["entropy"],
        "entropy_sd": 0.0,
        "crb_sqrt_mean": s["crb_sqrt"],
        "efficiency": s["efficiency"],
        "wall_s": s["wall_s"],
        "method": sc.planner.method,
        "coordination": sc.planner.coordination,
        "particles": sc.filter.particles,
        "scenario_digest": sc.digest(),
        **s,
        **(extra or {}),
    }


class Recorder:
    """Collects one run tick by tick; :meth:`result` computes the metrics once at the end.

    n agents, K steps, horizon T, N particles per agent (1 for a Gaussian belief);
    ``timeline`` allocates the real swarm's tick_t (K+1,) and timeline (K+1, n, 6).
    """

    def __init__(self, n: int, K: int, T: int, N: int, timeline: bool = False):
        self.n, self.K = n, K
        self.states = np.full((K + 1, n, 4), np.nan)
        self.est = np.full((K + 1, n, 2), np.nan)
        self.cov = np.full((K + 1, n, 2, 2), np.nan)
        self.plans = np.full((K, n, T), -1, dtype=np.int16)
        self.decision_s = np.zeros((K, n))
        self.fuse_s = np.zeros((K + 1, n, 2))
        self.outcomes = np.full((K + 1, n), -1, dtype=np.int32)
        self.particles = np.full((n, N, 3), np.nan)
        self.weights = np.full((n, N), np.nan)
        self.tick_t = np.full(K + 1, np.nan) if timeline else None
        self.timeline = np.full((K + 1, n, 6), np.nan) if timeline else None
        self.agent_counters: dict[int, dict[str, int]] = {}

    @classmethod
    def of(cls, sc: Scenario, n: int, timeline: bool = False) -> Recorder:
        """The recorder of a run of ``sc`` with ``n`` agents; N is the method's belief size
        (:class:`lmswarm.planning.methods.Filter`; 1 for a Gaussian belief, which keeps no
        cloud)."""
        N = methods.get(sc.planner.method).belief.size(sc)
        return cls(n, sc.scenario.n_steps, sc.planner.horizon, N, timeline)

    def measured(
        self, k: int, i: int, state: np.ndarray | Sequence[float], outcome: int | None
    ) -> None:
        """Agent i at s_k took measurement ``outcome`` (None: none this tick)."""
        self.states[k, i] = state
        if outcome is not None and outcome >= 0:
            self.outcomes[k, i] = outcome

    def planned(self, k: int, i: int, plan: Sequence[int], decision_s: float) -> None:
        T = self.plans.shape[2]
        self.plans[k, i, : min(len(plan), T)] = plan[:T]
        self.decision_s[k, i] = decision_s

    def estimated(
        self,
        k: int,
        i: int,
        est: np.ndarray | Sequence[float],
        cov: np.ndarray,
        fuse_s: Sequence[float],
    ) -> None:
        self.est[k, i] = est
        self.cov[k, i] = np.reshape(cov, (2, 2))
        self.fuse_s[k, i] = fuse_s

    def belief(self, i: int, X: np.ndarray | None, W: np.ndarray | None) -> None:
        """Agent i's final particles X (N, 3) and weights W (N,) (None: a Gaussian belief)."""
        if X is not None and X.shape == self.particles.shape[1:]:
            self.particles[i], self.weights[i] = X, W

    def counted(self, i: int, counters: Mapping[str, int]) -> None:
        """Agent i's counters so far (its latest values replace the earlier ones)."""
        self.agent_counters[i] = {str(k): int(v) for k, v in counters.items()}

    def result(
        self,
        world,
        seed: int,
        run: int,
        scenario: Scenario,
        wall_s: float,
        counters: Mapping[str, Any] | None = None,
        status: str = "completed",
        reason: str = "",
    ) -> RunResult:
        """The run's RunResult; ``world`` gives the model and target r; ``counters`` are the
        driver's own (links, bytes sent, lost agents...), merged with the per-agent ones."""
        if status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, not {status!r}")
        K, n, r = self.K, self.n, world.r
        rmse = swarm_rmse(self.est, r)  # (K+1,)
        # CRB of the measurements actually taken (ticks 1..K, the agents that measured)
        poses = self.states[1:, :, :3]
        took = np.isfinite(poses).all(axis=-1)
        J = np.zeros((K + 1, 3, 3))
        if K:
            F = fisher_information(
                world.model, r, np.where(took[..., None], poses, 0.0).reshape(-1, 3)
            )
            F = F.reshape(K, n, 3, 3) * took[..., None, None]
            J[1:] = np.cumsum(F.sum(axis=1), axis=0)
        ent = belief_entropy(self.cov)
        ids = range(n)
        own = (self.outcomes[1:] >= 0).sum(axis=0)  # each agent's own measurements
        per: dict[str, Any] = {}
        for name in PER_AGENT:
            if any(name in c for c in self.agent_counters.values()):
                per[name] = [
                    self.agent_counters[i].get(name, 0) if i in self.agent_counters else None
                    for i in ids
                ]
        # peers' measurements (ticks 1..K) never fused by the end of the run: of what it
        # fused, its own measurements are the agent's count when it reports one ("measured",
        # an agent process: a report lost on the way, e.g. after a stall, leaves its
        # measurement out of this record but not out of the agent's belief), else this record's
        c = self.agent_counters
        per["missed_measurements"] = [
            (n - 1) * K - (c[i]["fused"] - c[i].get("measured", int(own[i])))
            if "fused" in c.get(i, {})
            else None
            for i in ids
        ]
        return RunResult(
            seed=int(seed),
            run=int(run),
            scenario=scenario,
            states=self.states,
            est=self.est,
            cov=self.cov,
            entropy=ent,
            rmse=rmse,
            crb=crb_sqrt(J),
            plans=self.plans,
            decision_s=self.decision_s,
            fuse_s=self.fuse_s,
            outcomes=self.outcomes,
            particles=self.particles,
            weights=self.weights,
            target=r,
            wall_s=float(wall_s),
            counters={**(counters or {}), **per},
            tick_t=self.tick_t,
            timeline=self.timeline,
            status=status,
            reason=reason,
        )
