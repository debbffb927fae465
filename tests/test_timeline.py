"""The swarm's critical-path breakdown on synthetic timelines with known stretches, per
coordination mode, and the schedules a run's analysis recomputes against the simulator's own."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from agents.commands import CLI
from agents.timeline import (
    ALL_IN,
    HANDLED,
    MEASURED,
    READY,
    REPORTED,
    SENT,
    critical_path,
    format_path,
    run_schedules,
)
from lmswarm.config import Scenario
from lmswarm.planning.coordination import Schedule, schedule
from lmswarm.sim.simulator import simulate

MS = 1e-3


def synthetic(sch: Schedule, dec_ms: list[float], K: int = 4) -> tuple[np.ndarray, ...]:
    """K + 1 ticks of ``sch``: every agent has measured 0.3 ms after the tick, plans 1 ms of
    fusion and ``dec_ms`` of planning after the plans it waits for are in (2 ms after the last
    of them is sent; at 0.3 ms if it waits for nobody) and sends 0.5 ms later; everyone has the
    last packet 0.5 ms after it is sent, reports 3 ms later, and the next tick is 1 ms after."""
    n = len(dec_ms)
    decision = np.tile(np.asarray(dec_ms) * MS, (K, 1))
    fuse = np.zeros((K + 1, n, 2))
    fuse[:, :, 0] = 1 * MS
    tick_t = np.zeros(K + 1)
    tl = np.zeros((K + 1, n, 6))
    t = 100.0
    for k in range(K + 1):
        tick_t[k] = t
        tl[k, :, HANDLED] = t + 0.2 * MS
        tl[k, :, MEASURED] = t + 0.3 * MS
        for i in sorted(sch.order, key=sch.round_of):  # rounds in order
            waits = list(sch.waits_for(i))
            ready = max([t + 0.3 * MS, *(tl[k, waits, SENT] + 2 * MS)])
            tl[k, i, READY] = ready
            tl[k, i, SENT] = ready + (1 + dec_ms[i] + 0.5) * MS
        last = tl[k, :, SENT].max()
        tl[k, :, ALL_IN] = last + 0.5 * MS
        tl[k, :, REPORTED] = last + 3.5 * MS
        t = last + 4.5 * MS
    return tick_t, tl, decision, fuse


def path(sch: Schedule, dec_ms: list[float]) -> dict:
    return critical_path(*synthetic(sch, dec_ms), [sch] * 4)


def test_the_chain_is_n_rounds_of_one_planner_and_a_hop():
    p = path(schedule("sequential", range(3)), [10.0] * 3)
    assert p["rounds"] == 3
    assert p["planning_path"] == pytest.approx(30.0) == p["planning_sum"]
    assert p["fusion_path"] == pytest.approx(3.0) == p["fusion_before_planning_sum"]
    assert p["send_path"] == pytest.approx(1.5)
    assert p["hop_median"] == pytest.approx(2.0)
    assert p["hops_path"] == pytest.approx(4.0)
    assert p["to_first_plan"] == pytest.approx(0.3)
    assert p["tick_to_agent0"] == pytest.approx(0.2)
    assert p["last_sent_to_all_in"] == pytest.approx(0.5)
    assert p["all_in_to_reported"] == pytest.approx(3.0)
    assert p["reported_to_next_tick"] == pytest.approx(1.0)
    # the stretches add up to the tick
    assert p["tick"] == pytest.approx(0.3 + 3 * 11.5 + 2 * 2 + 4.5)
    assert p["round_mean"] == pytest.approx((0.3 + 3 * 11.5 + 2 * 2) / 3, abs=1e-3)  # 3 decimals
    assert p["rest"] == pytest.approx(p["tick"] - 33.0)
    line = format_path(p)
    assert "3 rounds of 12.9 ms" in line and "a hop between planners 2.00" in line


def test_jacobi_is_one_round_of_the_slowest_planner():
    p = path(schedule("jacobi", range(3), {0: (0, 0), 1: (1, 0), 2: (2, 0)}, 10.0), [10, 30, 20])
    assert p["rounds"] == 1
    assert p["planning_path"] == pytest.approx(30.0)  # the slowest of the three in parallel
    assert p["planning_sum"] == pytest.approx(60.0)
    assert p["fusion_path"] == pytest.approx(1.0)
    assert p["round_mean"] == pytest.approx(0.3 + 31.5)
    assert p["tick"] == pytest.approx(0.3 + 31.5 + 4.5)
    assert p["hops_path"] == 0.0 and p["hop_median"] is None
    line = format_path(p)
    assert "1 round of 31.8 ms" in line and "a hop between planners none" in line


def test_colored_rounds_follow_the_critical_agent_of_each_colour():
    # two interacting pairs (0-1, 2-3) far apart: colours 0, 1, 0, 1
    pos = {0: (0, 0), 1: (5, 0), 2: (100, 0), 3: (105, 0)}
    sch = schedule("colored", range(4), pos, 10.0)
    assert sch.rounds == (0, 1, 0, 1)
    p = path(sch, [10, 10, 20, 5])
    # round 0 ends with agent 2 at 21.8 ms; round 1 with agent 3 (waits for 2) at 30.3 ms
    assert p["rounds"] == 2
    assert p["planning_path"] == pytest.approx(20 + 5)
    assert p["fusion_path"] == pytest.approx(2.0)
    assert p["hops_path"] == pytest.approx(2.0)
    assert p["hop_median"] == pytest.approx(2.0)
    assert p["round_mean"] == pytest.approx(30.3 / 2)
    assert p["tick"] == pytest.approx(30.3 + 4.5)
    assert p["rest"] == pytest.approx(30.3 + 4.5 - 27.0)


def test_critical_path_needs_two_agents_and_two_ticks():
    tick_t, tl, decision, fuse = synthetic(schedule("sequential", [0]), [10.0])
    with pytest.raises(ValueError, match="2 agents"):
        critical_path(tick_t, tl, decision, fuse)


def test_run_schedules_are_the_cores_own():
    """Recomputed from a run's states, the schedules have the rounds the simulator's cores
    used (two clusters of three: three colours, as they drift)."""
    clusters = [[-600, -600], [-650, -600], [-600, -650], [600, 600], [650, 600], [600, 650]]
    sc = Scenario().replace(
        filter={"particles": 60},
        planner={"plan_particles": 30, "coordination": "colored"},
        scenario={"n_steps": 4, "agents": 6, "starts": clusters},
        seeker={"range_max": 200.0},
    )
    res = simulate(sc, 3)
    rounds = [s.n_rounds for s in run_schedules(res)]
    assert rounds == res.counters["rounds"]
    assert max(rounds) < 6  # the clusters plan in parallel


@pytest.mark.zenoh
def test_jacobi_swarm_equals_the_simulator_and_its_path_is_one_round(tmp_path):
    """perfect links + barrier pacing under jacobi: the processes plan at once, the tick is
    one round, and the trajectories and estimates are the simulator's."""
    out = tmp_path / "sw"
    argv = [*CLI, "swarm", "--agents", "3", "--steps", "6", "--particles", "60", "--quiet"]
    argv += ["--seed", "2", "--coordination", "jacobi", "--out", str(out)]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    assert "1 round of" in r.stdout and "a hop between planners none" in r.stdout
    sc = Scenario().replace(
        scenario={"agents": 3, "n_steps": 6},
        filter={"particles": 60},
        planner={"coordination": "jacobi"},
    )
    sim = simulate(sc, 2)
    with np.load(out / "result.npz") as z:
        # bit for bit, the estimates too: a peer's packet of a one-round tick that reaches an
        # agent before it plans is fused at the tick's end, as in the simulator (AgentCore)
        for k in ("states", "est", "plans", "outcomes"):
            np.testing.assert_array_equal(z[k], getattr(sim, k), err_msg=k)
    assert json.loads((out / "summary.json").read_text())["missed_plans"] == [0, 0, 0]
