"""The tick's critical path in the real swarm, from the processes' own timestamps.

Agents report their milestones of each tick on CLOCK_MONOTONIC (one clock for every process on
a host) and the world records when it published each tick (``RunResult.timeline``,
``RunResult.tick_t``); this splits a barrier-paced tick into planning, fusion and the rest.
"""

from __future__ import annotations

import numpy as np


def critical_path(
    tick_t: np.ndarray, tl: np.ndarray, decision_s: np.ndarray, fuse_s: np.ndarray
) -> dict:
    """Median over planning ticks of each stretch of the tick's critical path, in ms, from the
    world's tick publication times ``tick_t`` (K+1,) and the agents' milestones ``tl``
    (K+1, n, 6: tick handled, measured, earlier plans in, sent, all in, reported), all on one
    CLOCK_MONOTONIC (sequential order 0..n-1, no agent lost)."""
    K, n = decision_s.shape
    if K < 2 or n < 2:
        raise ValueError("the critical path needs 2 planning ticks and 2 agents")
    k = np.arange(K - 1)  # ticks k with a next tick k + 1 to end them
    t = tl[k]
    hops = t[:, 1:, 2] - t[:, :-1, 3]  # agent q-1 sent -> agent q has the earlier plans
    # decide() beyond its fusion and planning: building, encoding and putting the packet
    send = t[:, :, 3] - t[:, :, 2] - decision_s[k] - fuse_s[k, :, 0]
    parts = {
        "tick_to_agent0": t[:, 0, 0] - tick_t[k],
        "agent0_measure_and_fuse": t[:, 0, 2] - t[:, 0, 0],
        "planning_sum": decision_s[k].sum(axis=1),
        "fusion_before_planning_sum": fuse_s[k, :, 0].sum(axis=1),
        "send_sum": send.sum(axis=1),
        "hops_sum": hops.sum(axis=1),
        "last_sent_to_all_in": t[:, :, 4].max(axis=1) - t[:, -1, 3],
        "all_in_to_reported": t[:, :, 5].max(axis=1) - t[:, :, 4].max(axis=1),
        "end_fusion_max": fuse_s[k, :, 1].max(axis=1),
        "reported_to_next_tick": tick_t[k + 1] - t[:, :, 5].max(axis=1),
        "tick": tick_t[k + 1] - tick_t[k],
    }
    # what is neither planning nor fusion before planning, tick by tick
    parts["rest"] = parts["tick"] - parts["planning_sum"] - parts["fusion_before_planning_sum"]
    out = {name: round(float(np.median(v)) * 1e3, 3) for name, v in parts.items()}
    out["hop_median"] = round(float(np.median(hops)) * 1e3, 3)
    return out


def format_path(p: dict) -> str:
    """One line for the run summary from :func:`critical_path`."""
    return (
        f"tick {p['tick']:.1f} ms (medians over ticks): planning {p['planning_sum']:.1f}, "
        f"fusion before planning {p['fusion_before_planning_sum']:.1f}, the rest "
        f"{p['rest']:.1f} (a hop between planners {p['hop_median']:.2f}, last packet to all "
        f"{p['last_sent_to_all_in']:.1f}, end-of-tick fusion and reports "
        f"{p['all_in_to_reported']:.1f}, barrier {p['reported_to_next_tick']:.1f})"
    )
