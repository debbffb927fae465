"""Where a planning decision's CPU time goes, part by part (thread CPU time, per decision).

Runs paper replicates (``simulate(Scenario(), seed)``: 4 agents, 100 steps, 200 particles,
400 decisions) with the parts of the receding-horizon planner wrapped in thread CPU-time
counters (each counter costs about 2 us of its own a call, which its part is charged), then
prints one JSON line: for every part its CPU ms per decision (inclusive: a part's children
are inside it), the calls per decision, and the decisions counted. ``--bits K`` runs the
replicates at K bits; ``--kernels numpy|numba`` sets ``LMSWARM_KERNELS``::

    python benchmarks/profile_decision.py --seeds 0 1 2 3
"""

from __future__ import annotations

import argparse
import json
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from profile_replicate import _timed, clock  # noqa: E402  (this folder's: the same counters)

from lmswarm import _jit  # noqa: E402
from lmswarm.config import Scenario  # noqa: E402
from lmswarm.core import agent as agent_mod  # noqa: E402
from lmswarm.model import seeker  # noqa: E402
from lmswarm.planning import horizon, information, methods  # noqa: E402
from lmswarm.sim.simulator import simulate  # noqa: E402

#: (owner, attribute, part): the parts timed, outermost first
PARTS = [
    (agent_mod.AgentCore, "propose", "decision (AgentCore.propose)"),
    (agent_mod.AgentCore, "planning_cloud", "planning_cloud"),
    (agent_mod.AgentCore, "fixed_poses", "fixed_poses (peers' rollouts)"),
    (methods, "_plan_search", "detection search"),
    (horizon, "candidate_plans", "candidate_plans (rollout, feasible)"),
    (horizon, "rb_information", "rb_information"),
    (information, "systematic", "rb: ancestors (systematic)"),
    (information, "prefix_tree", "rb: prefix_tree"),
    (seeker.CellTables, "locate", "rb: CellTables.locate"),
    (seeker.CellTables, "sample", "rb: CellTables.sample"),
    (seeker.CellTables, "no_detection", "rb: CellTables.no_detection"),
    (information, "_rb_marginals", "rb: kernel _rb_marginals"),
    (information, "_rb_total", "rb: kernel _rb_total"),
]
for _name in ("_rb_prepare", "_rb_draws", "_rb_nodes"):  # the compiled path's steps, if any
    if hasattr(information, _name):
        PARTS.append((information, _name, f"rb: {_name}"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3])
    ap.add_argument("--bits", type=int, default=4)
    ap.add_argument("--kernels", choices=["numpy", "numba"])
    a = ap.parse_args()
    if a.kernels:
        _jit.MODE = a.kernels
    sc = Scenario().replace(quantizer={"bits": a.bits})
    simulate(sc.replace(scenario={"n_steps": 2}), seed=0)  # imports, tables, kernels
    acc = {p: 0.0 for *_, p in PARTS}
    cnt = {p: 0 for *_, p in PARTS}
    saved = [(o, n, getattr(o, n)) for o, n, _ in PARTS]
    for o, n, p in PARTS:
        setattr(o, n, _timed(getattr(o, n), acc, p, cnt))
    c0 = clock()
    try:
        for seed in a.seeds:
            simulate(sc, seed=seed)
    finally:
        for o, n, f in saved:
            setattr(o, n, f)
    total = clock() - c0
    d = max(cnt["decision (AgentCore.propose)"], 1)
    out = {
        "bench": "decision_parts",
        "bits": a.bits,
        "kernels": "numba" if _jit.enabled() else "numpy",
        "seeds": a.seeds,
        "decisions": d,
        "replicate_cpu_s": round(total / len(a.seeds), 3),
        "ms_per_decision": {p: round(acc[p] / d * 1e3, 4) for p in acc},
        "calls_per_decision": {p: round(cnt[p] / d, 2) for p in cnt},
        "load1": os.getloadavg()[0],
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
