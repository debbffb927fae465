"""The PettingZoo environment (lmswarm.envs): the API and seeding tests of PettingZoo, the
expert replay equal to ``simulate`` bit for bit, the action mask, the rewards."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test, parallel_seed_test

from lmswarm.config import ConfigError, Scenario
from lmswarm.envs import REWARDS, parallel_env
from lmswarm.model.dynamics import inside, step
from lmswarm.planning.policy import PolicyError
from lmswarm.sim.simulator import simulate

# small: few steps, few particles (the planner is the expert, so every step is a planned tick)
SMALL = {"filter": {"particles": 60}, "planner": {"plan_particles": 30, "mi_samples": 4}}


def small(n: int, steps: int, netem: str = "perfect") -> Scenario:
    return Scenario().replace(
        scenario={"agents": n, "n_steps": steps}, comms={"netem": netem}, **SMALL
    )


CASES = [pytest.param(4, "perfect", id="4-perfect"), pytest.param(8, "lossy-30", id="8-lossy-30")]


@pytest.mark.parametrize(("n", "netem"), CASES)
def test_parallel_api_and_seed(n, netem):
    sc = small(n, 3, netem)
    parallel_api_test(parallel_env(sc, seed=0), num_cycles=10)
    parallel_seed_test(lambda: parallel_env(sc, seed=0), num_cycles=10)


def _replay(sc: Scenario, seed: int):
    env = parallel_env(sc, seed=seed)
    obs, infos = env.reset(seed=seed)
    steps = 0
    while env.agents:
        for a in env.agents:
            assert env.observation_space(a).contains(obs[a]), a
        actions = {a: infos[a]["expert_action"] for a in env.agents}
        obs, _, term, trunc, infos = env.step(actions)
        steps += 1
    assert steps == sc.scenario.n_steps and all(trunc.values()) and not any(term.values())
    return env.sim.result()


@pytest.mark.parametrize("netem", ["perfect", "lossy-30"])
def test_expert_replay_is_simulate_bit_for_bit(netem):
    sc = small(4, 5, netem)
    ref, mine = simulate(sc, 3), _replay(sc, 3)
    for f in ("states", "est", "cov", "rmse", "entropy", "crb", "plans", "outcomes", "particles"):
        assert np.array_equal(getattr(ref, f), getattr(mine, f), equal_nan=True), f
    assert ref.counters["links"] == mine.counters["links"]
    if netem != "perfect":
        assert ref.counters["links"]["lost"] > 0  # the links did lose packets


def test_infos_are_what_the_run_records():
    sc = small(4, 3)
    env = parallel_env(sc, seed=1)
    _, infos = env.reset(seed=1)
    rmse, ent = [], []
    while env.agents:
        _obs, _, _, _, infos = env.step({a: infos[a]["expert_action"] for a in env.agents})
        rmse.append(infos["agent_0"]["rmse"])
        ent.append([infos[a]["entropy"] for a in env.possible_agents])
    res = env.sim.result()
    # steps k = 0..K-2 report tick k; the last step also runs the report tick K
    assert rmse == [*res.rmse[: sc.scenario.n_steps - 1], res.rmse[-1]]
    assert np.array_equal(np.array(ent), np.vstack([res.entropy[:-2], res.entropy[-1:]]))


def test_reset_reproducible_and_runs_differ():
    sc = small(4, 2)
    env = parallel_env(sc, seed=5)
    a, _ = env.reset(seed=5)
    b, _ = env.reset()  # the next run of seed 5
    c, _ = env.reset(seed=5)
    assert all(np.array_equal(a["agent_1"][f], c["agent_1"][f]) for f in a["agent_1"])
    assert not np.array_equal(a["agent_1"]["pose"], b["agent_1"]["pose"])  # other yaws


def test_deviating_agents_fly_what_they_are_asked():
    sc = small(4, 3)
    env = parallel_env(sc, seed=2)
    _, infos = env.reset(seed=2)
    while env.agents:
        k = env.sim.k
        acts = {}
        for a in env.agents:  # agent_0 flies another allowed action than its expert's
            m, e = infos[a]["action_mask"], infos[a]["expert_action"]
            other = [j for j in np.flatnonzero(m) if j != e]
            acts[a] = int(other[0]) if a == "agent_0" and other else e
        _obs, _, _, _, infos = env.step(acts)
        flown = env.sim.record.plans[k, :, 0]
        assert [int(flown[int(a[-1])]) for a in acts] == list(acts.values())


def edge_scenario() -> Scenario:
    # agent 0 near the west edge heading north-west: only the right turn (-w) keeps it safe
    sc = small(2, 3)
    yaw = [2 * np.pi / 3, 0.0]
    return sc.replace(scenario={"starts": [[-980.0, 0.0], [0.0, 0.0]], "yaw0": yaw})


def test_masked_out_action_refused_or_clipped():
    env = parallel_env(edge_scenario(), seed=0)
    _, infos = env.reset(seed=0)
    mask = infos["agent_0"]["action_mask"]
    assert mask.tolist() == [0, 1, 0]
    bad = 2
    with pytest.raises(PolicyError, match="masked out"):
        env.step({"agent_0": bad, "agent_1": 0})
    with pytest.raises(PolicyError, match="not 0, 1 or 2"):
        env.step({"agent_0": 7, "agent_1": 0})
    clip = parallel_env(edge_scenario(), seed=0, masked="clip")
    _, infos = clip.reset(seed=0)
    clip.step({"agent_0": bad, "agent_1": 0})
    assert clip.sim.record.plans[0, 0, 0] == infos["agent_0"]["expert_action"]


def test_masked_in_actions_stay_inside_for_the_episode():
    """From random starts, any sequence of masked-in actions stays safe under the planner's
    rule: inside the area, and some action is always allowed with no fallback (the mask is
    the first actions of feasible plans, whose last state leaves a turn circle inside)."""
    from lmswarm.model.dynamics import all_sequences, feasible, rollout

    sc = Scenario()
    dyn, T = sc.dynamics, sc.planner.horizon
    rng = np.random.default_rng(0)
    A = all_sequences(T)
    for _ in range(40):
        s = np.array([*rng.uniform(-700, 700, 2), rng.uniform(-np.pi, np.pi), dyn.fuel0])
        for _ in range(100):
            ok = feasible(rollout(s, A, dyn), dyn)
            assert ok.any()  # no fallback needed, ever
            allowed = np.unique(A[ok, 0])
            s = step(s, int(rng.choice(allowed)), dyn)
            assert inside(s, dyn)


def test_rewards():
    sc = small(4, 3)
    total = {}
    for reward in REWARDS:
        env = parallel_env(sc, seed=0, reward=reward)
        _, infos = env.reset(seed=0)
        rs = []
        while env.agents:
            _, r, _, _, infos = env.step({a: infos[a]["expert_action"] for a in env.agents})
            rs.append(r)
        total[reward] = rs
        res = env.sim.result()
    ent = res.entropy.mean(axis=1)
    # the team's entropy reduction: the returns telescope to the prior minus the final
    got = sum(r["agent_0"] for r in total["entropy"])
    assert got == pytest.approx(ent[0] - ent[-1], abs=1e-9)
    assert all(r["agent_2"] >= 0.0 for r in total["own"])  # a KL divergence
    assert [r["agent_0"] for r in total["rmse"]] == [0.0, 0.0, -res.rmse[-1]]


def test_options_checked():
    with pytest.raises(ConfigError, match="reward"):
        parallel_env(small(2, 2), reward="bogus")
    with pytest.raises(ConfigError, match="own"):
        parallel_env(small(2, 2).replace(planner={"method": "iekf"}), reward="own")
    with pytest.raises(ConfigError):
        parallel_env(small(2, 2), netem="no-such-preset")


def test_particles_option():
    sc = small(2, 2)
    env = parallel_env(sc, seed=0, particles=True)
    obs, _ = env.reset(seed=0)
    o = obs["agent_0"]
    assert o["particles"].shape == (60, 3) and o["weights"].sum() == pytest.approx(1.0)
    assert env.observation_space("agent_0").contains(o)


def test_import_without_the_extra_names_it():
    code = (
        "import sys; sys.modules['pettingzoo'] = None\n"
        "try:\n    import lmswarm.envs\nexcept ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert 'pip install "lmswarm[envs]"' in out.stdout and out.stdout.count("\n") == 1


def test_out_of_fuel_agents_leave():
    # 4 units of fuel, 1 per straight step: every agent is out of fuel after its 4th step
    sc = small(2, 6).replace(dynamics={"fuel0": 4.0})
    parallel_api_test(parallel_env(sc, seed=0), num_cycles=10)
    env = parallel_env(sc, seed=0)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, _, term, trunc, _infos = env.step({a: 0 for a in env.agents})
        steps += 1
    assert steps == 4 and all(term.values()) and not any(trunc.values())
