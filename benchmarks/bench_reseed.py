"""CPU cost of the filter's fusion and re-seed (issue 12: the re-seed against the deadline).

Prints one JSON object per line, every time in process CPU time (the machine is shared):

* ``{"bench": "simulate", ...}``: ``lmswarm simulate`` of the scenario (paper by default)
  at ``--seed``, every ``ParticleFilter.update`` timed: the worst update of any agent and
  tick (``worst_update_cpu_s``, the fusion the swarm's deadline has to hold), and one line
  ``{"bench": "reseed", ...}`` per re-seed (agent, tick's history size, contradicting
  detections, CPU s). The agents' own wall-time record ``fuse_s`` is printed beside it.
* ``{"bench": "reseed_vs_N", "particles": N, ...}`` for each ``--particles``: the batches
  agent ``--agent`` fused in that run, replayed into a filter of N particles drawn from the
  agent's own stream, then re-seeded on the batch that re-seeded the first time at the
  scenario's N (forced, so every N re-seeds the same data; median and max of ``--reps``
  re-seeds from the same state, with each one's population Monte Carlo rounds) and whether
  ``update`` re-seeded by itself at N.

BLAS runs one thread, as in ``lmswarm`` runs.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from lmswarm.config import Scenario  # noqa: E402
from lmswarm.core.agent import AgentCore  # noqa: E402
from lmswarm.estimation.filter import ParticleFilter  # noqa: E402
from lmswarm.model import streams  # noqa: E402
from lmswarm.model.seeker import SeekerModel  # noqa: E402
from lmswarm.sim.simulator import simulate  # noqa: E402


def _load(path: str | None) -> Scenario:
    return Scenario() if path is None else Scenario.from_toml(path)


def timed_run(sc: Scenario, seed: int) -> tuple[dict, list[dict], dict[int, list]]:
    """Simulate with every filter update timed; the summary, the re-seeds and, per agent, its
    batches ``[(poses, outcomes), ...]`` in fusion order."""
    cores: list[AgentCore] = []
    init, update = AgentCore.__init__, ParticleFilter.update
    log: dict[int, list] = {}  # id(filter) -> [(poses, outcomes, cpu_s, reseeded, history)]

    def core_init(self, *a, **kw):
        init(self, *a, **kw)
        cores.append(self)

    def timed_update(self, poses, outcomes):
        n0, c0 = self.n_recoveries, time.process_time()
        update(self, poses, outcomes)
        dt = time.process_time() - c0
        row = (np.array(poses), np.array(outcomes), dt, self.n_recoveries > n0, self._outcomes.size)
        log.setdefault(id(self), []).append(row)

    AgentCore.__init__, ParticleFilter.update = core_init, timed_update
    try:
        res = simulate(sc, seed)
    finally:
        AgentCore.__init__, ParticleFilter.update = init, update
    batches, reseeds, worst = {}, [], (0.0, -1)
    for core in cores:
        rows = log.get(id(core.belief), [])
        batches[core.id] = [(P, O) for P, O, *_ in rows]
        for j, (_, O, dt, rs, hist) in enumerate(rows):
            worst = max(worst, (dt, core.id))
            if rs:
                reseeds.append(
                    {
                        "bench": "reseed",
                        "agent": core.id,
                        "update": j,
                        "history": hist,
                        "detections": int(np.sum(O != core.model.NO_DET)),
                        "cpu_s": round(dt, 4),
                    }
                )
    summary = {
        "bench": "simulate",
        "seed": seed,
        "particles": sc.filter.particles,
        "worst_update_cpu_s": round(worst[0], 4),
        "worst_agent": worst[1],
        "worst_fuse_wall_s": round(float(res.fuse_s.max()), 4),
        "reseeds": len(reseeds),
        "final_rmse": round(float(res.rmse[-1]), 3),
    }
    return summary, reseeds, batches


def reseed_vs_n(sc: Scenario, seed: int, agent: int, batches: list, j: int, N: int, reps: int):
    """Replay ``batches[:j]`` into an N-particle filter, then re-seed it on batch ``j`` (forced,
    whether or not the N-particle cloud is contradicted) ``reps`` times from copies of that
    state, each with its own stream: median and max CPU s of the re-seed, and how many of
    the replays' ``update`` on that batch re-seeded by themselves."""
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    rng = streams.generator(seed, 0, streams.AGENT, agent, streams.FILTER)
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, rng, N=N)
    for P, O in batches[:j]:
        pf.update(P, O)
    P, O = batches[j]
    times, rounds, reseeded = [], [], 0
    for r in range(reps):
        q = copy.deepcopy(pf)
        q.rng = np.random.default_rng(r)
        q.update(P, O)
        reseeded += q.n_recoveries > pf.n_recoveries
        q = copy.deepcopy(pf)
        q.rng = np.random.default_rng(r)
        q._poses, q._outcomes = np.concatenate([q._poses, P]), np.concatenate([q._outcomes, O])
        n, importance = [0], q._importance

        def counted(C, mix, n=n, importance=importance):
            n[0] += 1
            return importance(C, mix)

        q._importance = counted  # one call per population Monte Carlo round
        c0 = time.process_time()
        q._reseed(q._anchors(P, O))
        times.append(time.process_time() - c0)
        rounds.append(n[0])
    return {
        "bench": "reseed_vs_N",
        "particles": N,
        "agent": agent,
        "update": j,
        "history": int(q._outcomes.size),
        "median_cpu_s": round(float(np.median(times)), 4),
        "max_cpu_s": round(max(times), 4),
        "rounds": rounds,
        "update_reseeded": f"{reseeded}/{reps}",
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", help="scenario TOML (default: the paper's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--particles", type=int, nargs="*", default=[100, 200, 500, 1000])
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)
    sc = _load(args.scenario)
    summary, reseeds, batches = timed_run(sc, args.seed)
    for row in [summary, *reseeds]:
        print(json.dumps(row), flush=True)
    if not reseeds or not args.particles:
        return
    first = reseeds[0]
    for N in args.particles:
        row = reseed_vs_n(
            sc, args.seed, first["agent"], batches[first["agent"]], first["update"], N, args.reps
        )
        print(json.dumps({**row, "load1": round(os.getloadavg()[0], 2)}), flush=True)


if __name__ == "__main__":
    main()
