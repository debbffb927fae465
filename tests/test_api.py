"""The public surface: ``import lmswarm as lm`` gives what a user needs, lazily."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

import lmswarm as lm


def test_every_public_name_resolves_and_is_listed():
    for name in lm.__all__:
        assert getattr(lm, name) is not None, name
    assert sorted(dir(lm)) == sorted(lm.__all__)
    assert sorted(lm.__all__) == sorted(["__version__", *lm._PUBLIC])


def test_an_unknown_name_is_an_attribute_error():
    try:
        lm.no_such_name  # noqa: B018
    except AttributeError as e:
        assert "no_such_name" in str(e)
    else:
        raise AssertionError("no AttributeError")


def test_import_lmswarm_loads_no_numerics():
    code = "import sys, lmswarm; print('numpy' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_the_public_simulate_is_the_simulator():
    from lmswarm.sim.simulator import simulate

    sc = lm.Scenario().replace(scenario={"n_steps": 3}, filter={"particles": 50})
    a, b = lm.simulate(sc, 0), simulate(sc, 0)
    assert isinstance(a, lm.RunResult)
    assert np.array_equal(a.states, b.states)
    assert np.array_equal(a.est, b.est)


def test_the_public_simulation_steps_to_simulate():
    sc = lm.Scenario().replace(scenario={"n_steps": 3}, filter={"particles": 50})
    sim = lm.Simulation(sc, 0)
    ticks = [t.k for t in sim]
    assert ticks == sorted(ticks) and len(ticks) >= 3
    res, ref = sim.result(), lm.simulate(sc, 0)
    assert np.array_equal(res.states, ref.states)
    assert np.array_equal(res.est, ref.est)
