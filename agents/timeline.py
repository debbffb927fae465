"""The tick's critical path in the real swarm, from the processes' own timestamps.

Agents report their milestones of each tick on CLOCK_MONOTONIC (one clock for every process on
a host) and the world records when it published each tick (``RunResult.timeline``,
``RunResult.tick_t``); this splits a barrier-paced tick into its coordination rounds
(:mod:`lmswarm.planning.coordination`), the planning and fusion on the critical path, and the rest.

A tick of R rounds: round r ends when the last of its agents has sent its packet (the round's
critical agent e_r); round r lasts from the end of round r - 1 (round 0: from the tick's
publication) to then, i.e. e_r's wait for what it plans given (a hop, or the tick and its
measurement in round 0), its fusion, planning and send. The sequential chain has N rounds of
one agent each, ``jacobi`` and ``independent`` one round of every agent.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from lmswarm.config import Scenario
from lmswarm.planning.coordination import Schedule, schedule, tick_schedule
from lmswarm.sim.record import RunResult

# milestones of an agent's tick (RunResult.timeline's last axis)
HANDLED, MEASURED, READY, SENT, ALL_IN, REPORTED = range(6)


def schedules_of(sc: Scenario, states: np.ndarray) -> list[Schedule]:
    """Each planning tick's schedule of scenario ``sc`` (K,), recomputed from the agents'
    ``states`` (K, n, 4) at the ticks as their cores compute it
    (:func:`lmswarm.planning.coordination.tick_schedule`, order 0..n-1). Under perfect links every
    core knows every state and computes exactly this; under loss a core may place itself otherwise
    (it predicts its peers' positions from older packets)."""
    order = range(states.shape[1])
    return [tick_schedule(sc, order, {i: s[i, :2] for i in order}) for s in states]


def run_schedules(res: RunResult) -> list[Schedule]:
    """:func:`schedules_of` a run's scenario and states at its K planning ticks."""
    return schedules_of(res.scenario, res.states[: res.decision_s.shape[0]])


def path_parts(
    tick_t: np.ndarray,
    tl: np.ndarray,
    decision_s: np.ndarray,
    fuse_s: np.ndarray,
    schedules: Sequence[Schedule] | None = None,
) -> dict[str, np.ndarray]:
    """Each stretch of the critical path of every planning tick with a next tick, in s, (K-1,)
    arrays, from the world's tick publication times ``tick_t`` (K+1,), the agents' milestones
    ``tl`` (K+1, n, 6: tick handled, measured, plans waited for in, sent, all in, reported),
    all on one CLOCK_MONOTONIC, ``decision_s`` (K, n), ``fuse_s`` (K+1, n, 2) and each tick's
    ``schedules`` (K,) over ids 0..n-1 (default: the sequential chain 0..n-1); no agent lost.
    ``hops`` is every waiting agent's wait from the last plan it waited for being sent (flat)."""
    K, n = decision_s.shape
    if K < 2 or n < 2:
        raise ValueError("the critical path needs 2 planning ticks and 2 agents")
    if schedules is None:
        schedules = [schedule("sequential", range(n))] * K
    dec, fuse0 = decision_s, fuse_s[:, :, 0]
    names = ("rounds", "round_mean", "planning_path", "fusion_path", "send_path", "hops_path")
    names += ("to_first_plan", "rounds_end")
    parts = {name: np.zeros(K - 1) for name in names}
    hops: list[float] = []
    for k in range(K - 1):  # ticks k with a next tick k + 1 to end them; over ticks and rounds
        t, sch = tl[k], schedules[k]
        rounds = np.empty(n, dtype=np.int64)
        rounds[list(sch.order)] = sch.rounds
        end = tick_t[k]
        for r in range(sch.n_rounds):
            members = np.flatnonzero(rounds == r)
            e = members[np.argmax(t[members, SENT])]  # the round's critical agent
            parts["planning_path"][k] += dec[k, e]
            parts["fusion_path"][k] += fuse0[k, e]
            # decide() beyond its fusion and planning: building, encoding, putting the packet
            parts["send_path"][k] += t[e, SENT] - t[e, READY] - dec[k, e] - fuse0[k, e]
            # e_r's wait for the plans it plans given (round 0: the tick and its measurement)
            parts["hops_path" if r else "to_first_plan"][k] += t[e, READY] - end
            end = t[e, SENT]
        for i in sch.order:
            waited = list(sch.waits_for(i))
            if waited:
                hops.append(t[i, READY] - t[waited, SENT].max())
        parts["rounds"][k] = sch.n_rounds
        parts["round_mean"][k] = (end - tick_t[k]) / sch.n_rounds
        parts["rounds_end"][k] = end
    k = np.arange(K - 1)
    t = tl[k]
    parts |= {
        "tick_to_agent0": t[:, 0, HANDLED] - tick_t[k],
        "agent0_measure_and_fuse": t[:, 0, READY] - t[:, 0, HANDLED],
        "planning_sum": dec[k].sum(axis=1),
        "fusion_before_planning_sum": fuse0[k].sum(axis=1),
        "last_sent_to_all_in": t[:, :, ALL_IN].max(axis=1) - parts.pop("rounds_end"),
        "all_in_to_reported": t[:, :, REPORTED].max(axis=1) - t[:, :, ALL_IN].max(axis=1),
        "end_fusion_max": fuse_s[k, :, 1].max(axis=1),
        "reported_to_next_tick": tick_t[k + 1] - t[:, :, REPORTED].max(axis=1),
        "tick": tick_t[k + 1] - tick_t[k],
    }
    # what is neither planning nor fusion before planning on the critical path, tick by tick
    parts["rest"] = parts["tick"] - parts["planning_path"] - parts["fusion_path"]
    parts["hops"] = np.array(hops)
    return parts


def critical_path(
    tick_t: np.ndarray,
    tl: np.ndarray,
    decision_s: np.ndarray,
    fuse_s: np.ndarray,
    schedules: Sequence[Schedule] | None = None,
) -> dict:
    """Median over ticks of each stretch of :func:`path_parts`, in ms (``rounds`` a count);
    ``hop_median`` the median hop (None when nobody waits: ``jacobi``, ``independent``)."""
    parts = path_parts(tick_t, tl, decision_s, fuse_s, schedules)
    hops = parts.pop("hops")
    hops = hops[np.isfinite(hops)]
    # ticks with an absent agent (cut off, stalled) have no milestones from it: the medians
    # are over the ticks where every stretch is known
    whole = np.all([np.isfinite(v) for v in parts.values()], axis=0)
    out = {
        name: round(float(np.median(v[whole])) * (1 if name == "rounds" else 1e3), 3)
        if whole.any()
        else None
        for name, v in parts.items()
    }
    out["ticks"] = int(whole.sum())
    out["hop_median"] = round(float(np.median(hops)) * 1e3, 3) if hops.size else None
    return out


def run_path(res: RunResult) -> dict:
    """:func:`critical_path` of a real swarm's run, with its schedules (:func:`run_schedules`)."""
    return critical_path(res.tick_t, res.timeline, res.decision_s, res.fuse_s, run_schedules(res))


def format_path(p: dict) -> str:
    """One line for the run summary from :func:`critical_path` (None: no tick had every
    agent's milestones)."""
    if p["tick"] is None:
        return "tick: no tick with every agent's milestones (the critical path is unknown)"
    r = p["rounds"]
    hop = "none" if p["hop_median"] is None else f"{p['hop_median']:.2f}"
    return (
        f"tick {p['tick']:.1f} ms (medians over ticks): {r:g} round{'s' * (r != 1)} of "
        f"{p['round_mean']:.1f} ms, planning {p['planning_path']:.1f} and fusion before "
        f"planning {p['fusion_path']:.1f} on the critical path (all agents' planning "
        f"{p['planning_sum']:.1f}), the rest {p['rest']:.1f} (a hop between planners {hop}, "
        f"last packet to all {p['last_sent_to_all_in']:.1f}, end-of-tick fusion and reports "
        f"{p['all_in_to_reported']:.1f}, barrier {p['reported_to_next_tick']:.1f})"
    )
