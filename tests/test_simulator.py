"""Simulator and Monte Carlo: seeded determinism, jobs-independence, resume, run structure."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from lmswarm.config import Scenario
from lmswarm.core.agent import AgentCore
from lmswarm.experiments.montecarlo import run_montecarlo
from lmswarm.model.dynamics import inside
from lmswarm.sim.record import AGGREGATE_KEYS
from lmswarm.sim.simulator import simulate
from lmswarm.wire.packets import Psi

SMALL = Scenario().replace(
    filter={"particles": 100}, planner={"plan_particles": 50}, scenario={"n_steps": 8}
)


def _same(a, b):
    for k in ("states", "est", "cov", "plans", "outcomes", "particles", "weights"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


def test_same_seed_same_run_different_seed_different_run():
    a, b = simulate(SMALL, 5), simulate(SMALL, 5)
    _same(a, b)
    c = simulate(SMALL, 6)
    assert not np.array_equal(a.states, c.states)


@pytest.mark.parametrize("method", ["proposed", "random", "iekf"])
@pytest.mark.parametrize("coordination", ["sequential", "independent"])
def test_run_structure(method, coordination):
    sc = SMALL.replace(planner={"method": method, "coordination": coordination})
    r = simulate(sc, 1)
    K, n = sc.scenario.n_steps, sc.scenario.agents
    assert r.states.shape == (K + 1, n, 4)
    assert (r.outcomes[0] == -1).all() and (r.outcomes[1:] >= 0).all()  # one per agent-step
    assert inside(r.states, sc.dynamics).all()
    assert np.isfinite(r.rmse).all() and r.rmse.shape == (K + 1,)
    # the flown action is the first action of the plan broadcast
    turn = np.diff(np.unwrap(r.states[:, :, 2], axis=0), axis=0)
    a0 = r.plans[:, :, 0]
    expect = np.array([0.0, -1.0, 1.0])[a0] * sc.dynamics.omega
    np.testing.assert_allclose(turn, expect, atol=1e-9)


def test_coverage_agents_fly_the_offline_routes():
    """Every agent flies its part of the one GA plan, whatever it measures."""
    from lmswarm.model.world import World
    from lmswarm.planning.coverage import mission_routes

    sc = SMALL.replace(planner={"method": "coverage"})
    r = simulate(sc, 3)
    routes = mission_routes(sc, 3, 0, World(sc, 3).initial_states())
    np.testing.assert_array_equal(r.plans[:, :, 0].T, routes)
    assert inside(r.states, sc.dynamics).all()


def test_joint_mode_runs_for_two_agents():
    sc = SMALL.replace(
        planner={"coordination": "joint", "horizon": 2}, scenario={"agents": 2, "n_steps": 3}
    )
    r = simulate(sc, 2)
    assert r.plans.shape == (3, 2, 2)


def test_duplicate_packets_are_fused_once():
    sc = SMALL
    ag = AgentCore(1, sc, np.array([0.0, 0.0, 0.0, 200.0]), seed=0, order=[0, 1])
    ag.start_tick(1, None)
    psi = Psi(0, 1, 256 - 17, (10.0, 0.0, 0.0, 199.0), (0, 0, 0))
    ag.receive(psi)
    ag.receive(psi)
    ag.decide()
    ag.end_tick()
    assert ag.fused == 1 and ag.duplicates == 1


def test_montecarlo_is_independent_of_jobs_and_resumes(tmp_path):
    sc = SMALL.replace(scenario={"n_steps": 4})
    s1 = run_montecarlo(sc, 3, 9, 1, tmp_path / "a", quiet=True)
    s2 = run_montecarlo(sc, 3, 9, 2, tmp_path / "b", quiet=True)
    # resume: 2 runs first, then all 3 in the same folder
    run_montecarlo(sc, 2, 9, 1, tmp_path / "c", quiet=True)
    s3 = run_montecarlo(sc, 3, 9, 2, tmp_path / "c", quiet=True)
    rows = [list(csv.reader((tmp_path / d / "runs.csv").read_text().splitlines())) for d in "abc"]
    cols = [0, 1, 2, 3]  # run, rmse, entropy, crb (not timings)
    strip = [[[r[c] for c in cols] for r in rs] for rs in rows]
    assert strip[0] == strip[1] == strip[2]
    for s in (s1, s2, s3):
        assert s["rmse_mean"] == s1["rmse_mean"]
    data = json.loads((tmp_path / "a" / "summary.json").read_text())
    for key in AGGREGATE_KEYS:
        assert key in data
    assert (tmp_path / "a" / "fig3.png").stat().st_size > 1000


def test_recorder_metrics_over_the_agents_that_finished():
    """An agent lost mid-run leaves NaN; the RMSE, entropy and CRB are those of the others."""
    from lmswarm.model.world import World
    from lmswarm.sim.record import Recorder, summary_json

    sc = SMALL.replace(scenario={"n_steps": 3, "agents": 3})
    w = World(sc, 0)
    rec = Recorder(3, 3, sc.planner.horizon, 1)
    s0 = w.initial_states()
    for k in range(4):
        for i in range(3):
            if i == 1 and k >= 2:
                continue  # agent 1 is lost after tick 1
            rec.measured(k, i, s0[i], 5 if k else None)
            rec.estimated(k, i, w.r[:2] + [3.0 * i, 4.0 * i], np.eye(2) * (k + 1), (0.0, 0.0))
        rec.counted(0, {"fused": 5, "rejected": 2})
    res = rec.result(w, 0, 0, sc, 1.0, {"links": {}})
    assert res.finished() == [0, 2]
    assert res.rmse[-1] == pytest.approx(np.sqrt((0 + 100.0) / 2))  # errors 0 and 10
    assert res.rmse[1] == pytest.approx(np.sqrt((0 + 25 + 100) / 3))
    s = summary_json(res)
    assert s["finished_agents"] == [0, 2] and np.isfinite(s["entropy_mean"])
    assert s["rejected"] == [2, None, None]
    assert s["missed_measurements"] == [2 * 3 - (5 - 3), None, None]  # 3 own measurements
    assert np.isfinite(res.crb[-1]) or res.crb[-1] == np.inf
    for key in AGGREGATE_KEYS:
        assert key in s
