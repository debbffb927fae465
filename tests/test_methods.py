"""The method registry and the Belief protocol: a new method is one register() call."""

from __future__ import annotations

import numpy as np
import pytest

from lmswarm import _jit, config
from lmswarm.cli import main
from lmswarm.config import ConfigError, Scenario
from lmswarm.core.agent import AgentCore
from lmswarm.estimation.filter import ParticleFilter
from lmswarm.estimation.iekf import IEKF
from lmswarm.model.dynamics import rollout
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning import methods
from lmswarm.planning.methods import GAUSSIAN, PARTICLES, Belief, Context, Method, Plan
from lmswarm.sim.record import Recorder
from lmswarm.sim.simulator import simulate

SMALL = Scenario().replace(
    filter={"particles": 100}, planner={"plan_particles": 50}, scenario={"n_steps": 8}
)


def _straight(c) -> Plan:
    """The toy method: always straight on (action 0) for the whole horizon."""
    return Plan((0,) * c.sc.planner.horizon)


@pytest.fixture
def straight():
    m = methods.register(Method("straight", "straight on", _straight, PARTICLES))
    yield m
    methods.unregister("straight")


def test_a_registered_toy_method_flies_in_the_simulator(straight):
    assert "straight" in config.METHODS and config.METHODS[-1] == "straight"
    sc = SMALL.replace(planner={"method": "straight"})
    r = simulate(sc, 3)
    assert (r.plans == 0).all()
    # straight flight (eq. 2 with zero yaw rate): constant heading, x_k = x_0 + k v dt e(phi)
    dyn, s = sc.dynamics, r.states
    np.testing.assert_array_equal(s[:, :, 2], np.broadcast_to(s[0, :, 2], s[:, :, 2].shape))
    k = np.arange(s.shape[0])[:, None]
    dx = dyn.v * dyn.dt * np.stack([np.cos(s[0, :, 2]), np.sin(s[0, :, 2])], axis=-1)
    np.testing.assert_allclose(s[:, :, :2], s[0, :, :2] + k[..., None] * dx, atol=1e-9)
    assert np.isfinite(r.est[-1]).all() and np.isfinite(r.particles).all()
    assert simulate(sc, 3).est.tobytes() == r.est.tobytes()  # seeded like any method


def test_unregistered_method_is_a_config_error(straight):
    methods.unregister("straight")
    with pytest.raises(ConfigError, match=r"planner\.method must be one of .*'straight'"):
        SMALL.replace(planner={"method": "straight"})
    methods.register(straight)  # for the fixture's teardown


def test_a_method_names_its_belief_and_the_recorder_sizes_it():
    assert Recorder.of(SMALL, 2).particles.shape == (2, 100, 3)
    gauss = methods.register(Method("gauss-straight", "straight, Gaussian", _straight, GAUSSIAN))
    try:
        sc = SMALL.replace(planner={"method": gauss.name})
        assert Recorder.of(sc, 2).particles.shape == (2, 1, 3)
        r = simulate(sc, 1)
        assert np.isnan(r.particles).all() and np.isfinite(r.est[-1]).all()
    finally:
        methods.unregister(gauss.name)


def test_builtin_registry_is_table2():
    assert methods.names() == ("random", "coverage", "iekf", "proposed") == tuple(config.METHODS)
    assert methods.labels()["iekf"] == "Gaussian-noise IEKF"
    paper = methods.paper_table2()
    assert set(paper) == set(methods.names()) and paper["proposed"][2] == 145.4161
    assert [m.name for m in methods.REGISTRY.values() if m.search] == ["proposed"]
    assert methods.get("iekf").belief is GAUSSIAN
    with pytest.raises(ValueError, match="already registered"):
        methods.register(methods.get("random"))


def test_both_filters_are_beliefs():
    sc = SMALL
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(0))
    ek = IEKF(model, None, sc.prior, sc.dynamics.area, np.random.default_rng(0))
    assert isinstance(pf, Belief) and isinstance(ek, Belief)
    X, W = pf.particles()
    assert X.shape == (100, 3) and W.sum() == pytest.approx(1.0, abs=1e-12)
    assert ek.particles() is None
    assert {"floored", "recoveries", "unresolved", "resamples"} <= set(pf.counters())
    assert ek.counters()["measurements"] == 0
    # a filter from a given cloud keeps it (the decision benchmark's belief)
    rng = np.random.default_rng(1)
    Y = np.c_[rng.uniform(-50, 50, (20, 2)), rng.uniform(5, 50, 20)]
    V = rng.random(20)
    V /= V.sum()
    pf2 = ParticleFilter.from_cloud(model, sc.filter, sc.prior, 1000.0, rng, Y, V)
    np.testing.assert_array_equal(pf2.particles()[0], Y)
    np.testing.assert_allclose(pf2.particles()[1], V, rtol=1e-12)
    np.testing.assert_allclose(pf2.mean(), V @ Y[:, :2], rtol=1e-12)


def test_table2_takes_a_registered_method_with_its_label(straight, tmp_path, capsys):
    out = tmp_path / "t2"
    fast = ["--particles", "60", "--steps", "3", "--quiet", "--runs", "1", "--jobs", "1"]
    assert main(["table2", *fast, "--methods", "straight,random", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "lmswarm straight on" in text and "paper random" in text
    assert "paper straight" not in text  # no reference row: none in the registry


def test_the_agent_core_is_the_planners_context():

    s0 = {0: np.array([0.0, 0.0, 0.0, 200.0]), 1: np.array([80.0, 0.0, 0.0, 200.0])}
    ag = AgentCore(1, SMALL, s0[1], 0, [0, 1], 0, s0)
    ag.start_tick(0, None)
    assert set(Context.__annotations__) <= set(vars(ag))
    X, W = ag.planning_cloud()
    assert X.shape == (50, 3) and W.sum() == pytest.approx(1.0)  # plan_particles of 100
    T = SMALL.planner.horizon
    straight = rollout(s0[0], np.zeros((1, T), dtype=int), SMALL.dynamics)[0, :, :3]
    np.testing.assert_array_equal(ag.fixed_poses(count=False), straight)  # agent 0, predicted
    np.testing.assert_array_equal(ag.state_of(0), s0[0])
    np.testing.assert_array_equal(ag.initial_states(), np.stack([s0[0], s0[1]]))


class _Mean:
    """A context whose belief is only a mean (what the tie-break reads), counting reads."""

    def __init__(self, mean):
        self.reads = 0
        self.belief = self
        self._mean = np.asarray(mean, dtype=float)

    def mean(self):
        self.reads += 1
        return self._mean


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed")
def test_the_compiled_tie_break_chooses_the_numpy_paths_plan(monkeypatch):
    """The plan nearest the estimate among those within tie_tol of the best: the same index
    on both paths (exact ties, values on the threshold, one tied plan, a NaN mean), and the
    belief's mean is read only when more than one plan ties."""
    from lmswarm.planning.horizon import candidate_plans

    rng = np.random.default_rng(2)
    dyn, cases = Scenario().dynamics, 0
    for trial in range(300):
        s = np.array([*rng.uniform(-900, 900, 2), rng.uniform(-np.pi, np.pi), 200.0])
        A, states = candidate_plans(s, 1 + trial % 4, dyn)
        values = rng.choice([0.0, 1e-3, 2e-3, 0.5, rng.random()], len(A))
        if trial % 3 == 0:
            values[:] = 0.0  # every plan ties
        best, tol = int(np.argmax(values)), (1e-3, 0.0, 0.7)[trial % 3]
        mean = (rng.uniform(-1000, 1000, 2), states[0, -1, :2], [np.nan, 0.0])[trial % 7 % 3]
        got = {}
        for mode in ("numpy", "numba"):
            monkeypatch.setattr(_jit, "MODE", mode)
            c = _Mean(mean)
            got[mode] = (methods._tie_break(c, values, best, states, tol), c.reads)
        assert got["numba"] == got["numpy"]
        cases += got["numpy"][0] != best
    assert cases > 50  # the tie-break changed the plan often
