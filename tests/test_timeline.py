"""The swarm's critical-path breakdown on a synthetic timeline with known stretches."""

from __future__ import annotations

import numpy as np
import pytest

from agents.timeline import critical_path, format_path


def synthetic(K: int = 4, n: int = 3) -> tuple[np.ndarray, ...]:
    """Ticks of 3 agents in sequence: measured 0.1 ms after the tick, each plans 10 ms after a
    1 ms fusion, a hop of 2 ms between planners, everyone has the last packet 0.5 ms after it
    is sent, reports 3 ms later, and the world publishes the next tick 1 ms after that."""
    ms = 1e-3
    decision = np.full((K, n), 10 * ms)
    fuse = np.zeros((K + 1, n, 2))
    fuse[:, :, 0] = 1 * ms
    tick_t = np.zeros(K + 1)
    tl = np.zeros((K + 1, n, 6))
    t = 100.0
    for k in range(K + 1):
        tick_t[k] = t
        tl[k, :, 0] = t + 0.2 * ms  # tick handled
        tl[k, :, 1] = t + 0.3 * ms  # measured
        ready = t + 0.3 * ms
        for q in range(n):
            tl[k, q, 2] = ready
            tl[k, q, 3] = ready + 11 * ms + 0.5 * ms  # fusion + planning + 0.5 ms to send
            ready = tl[k, q, 3] + 2 * ms
        last = tl[k, n - 1, 3]
        tl[k, :, 4] = last + 0.5 * ms
        tl[k, :, 5] = last + 3.5 * ms
        t = last + 4.5 * ms
    return tick_t, tl, decision, fuse


def test_critical_path_recovers_the_stretches():
    p = critical_path(*synthetic())
    assert p["planning_sum"] == pytest.approx(30.0)
    assert p["fusion_before_planning_sum"] == pytest.approx(3.0)
    assert p["send_sum"] == pytest.approx(1.5)
    assert p["hop_median"] == pytest.approx(2.0)
    assert p["hops_sum"] == pytest.approx(4.0)
    assert p["tick_to_agent0"] == pytest.approx(0.2)
    assert p["last_sent_to_all_in"] == pytest.approx(0.5)
    assert p["all_in_to_reported"] == pytest.approx(3.0)
    assert p["reported_to_next_tick"] == pytest.approx(1.0)
    # the stretches add up to the tick
    assert p["tick"] == pytest.approx(0.3 + 3 * 11.5 + 2 * 2 + 4.5)
    assert p["rest"] == pytest.approx(p["tick"] - 33.0)
    assert "a hop between planners 2.00" in format_path(p)


def test_critical_path_needs_two_agents_and_two_ticks():
    tick_t, tl, decision, fuse = synthetic(K=4, n=1)
    with pytest.raises(ValueError, match="2 agents"):
        critical_path(tick_t, tl, decision, fuse)
