"""Policies as planning methods (lmswarm.planning.policy): ``policy:pkg.module:fn`` resolved
from a module path, flown by simulate and by montecarlo's worker processes."""

from __future__ import annotations

import json
import multiprocessing
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from lmswarm.config import ConfigError, Scenario
from lmswarm.planning import methods
from lmswarm.planning.policy import PolicyError, resolve

TOY = textwrap.dedent(
    """
    import numpy as np

    calls = []

    def first_allowed(observation, action_mask):
        calls.append(sorted(observation))
        return int(np.flatnonzero(action_mask)[0])

    def bogus(observation, action_mask):
        return 7

    def with_cloud(observation, action_mask):
        assert observation["particles"].shape[1] == 3
        return int(np.flatnonzero(action_mask)[-1])

    with_cloud.particles = True
    """
)


@pytest.fixture
def toy(tmp_path, monkeypatch):
    """A policy module ``toy_policy`` in a fresh folder on sys.path; its methods are removed
    from the registry afterwards."""
    (tmp_path / "toy_policy.py").write_text(TOY)
    monkeypatch.syspath_prepend(str(tmp_path))
    before = set(methods.names())
    yield tmp_path
    for name in set(methods.names()) - before:
        methods.unregister(name)
    sys.modules.pop("toy_policy", None)


def small(method: str, steps: int = 3) -> Scenario:
    return Scenario().replace(
        scenario={"n_steps": steps}, filter={"particles": 30}, planner={"method": method}
    )


def test_policy_method_flies_the_callable(toy):
    from lmswarm.sim.simulator import simulate

    res = simulate(small("policy:toy_policy:first_allowed"), 0)
    assert (res.plans[:, :, 1:] == -1).all()  # the plan sent is (a,)
    assert np.isin(res.plans[:, :, 0], [0, 1, 2]).all()
    import toy_policy

    assert len(toy_policy.calls) == 3 * 4  # one call per agent and decision tick
    assert "peer_plan" in toy_policy.calls[0] and "particles" not in toy_policy.calls[0]
    cloud = simulate(small("policy:toy_policy:with_cloud"), 0)
    assert cloud.rmse.shape == (4,)


def test_policy_errors_are_one_line(toy):
    with pytest.raises(ConfigError, match="cannot import no_such_module"):
        small("policy:no_such_module:fn")
    with pytest.raises(ConfigError, match="has no missing"):
        small("policy:toy_policy:missing")
    with pytest.raises(ConfigError, match=r"expected policy:pkg\.module:function"):
        small("policy:toy_policy")
    assert resolve("proposed") is False
    from lmswarm.sim.simulator import simulate

    with pytest.raises(PolicyError, match=r"tick 0\): action 7 is not 0, 1 or 2"):
        simulate(small("policy:toy_policy:bogus"), 0)


def _run_worker(args):
    from lmswarm.experiments.study.run import _worker

    return _worker(args)


def test_a_fresh_worker_process_imports_the_policy(toy):
    """A spawned worker (as a Dask worker: nothing inherited) resolves the policy itself."""
    from lmswarm.experiments.montecarlo import montecarlo_cell

    cell = montecarlo_cell(small("policy:toy_policy:first_allowed", steps=2))
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        row = pool.apply(_run_worker, ((cell, 0, 0, False, "run_0000.npz", str(toy)),))
    assert np.isfinite(row["rmse"])
    with np.load(toy / "run_0000.npz") as z:
        assert z["plans"].shape == (2, 4, 3)
        assert (z["plans"][:, :, 1:] == -1).all()  # the policy's plans (a,)


def test_montecarlo_jobs_2_from_the_command_line(toy):
    """`lmswarm montecarlo --method policy:... --jobs 2`, the module found in the working
    directory (-P: not on sys.path, as for the console script)."""
    name = "policy:toy_policy:first_allowed"
    cmd = [sys.executable, "-P", "-m", "lmswarm.cli", "montecarlo", "--method", name]
    cmd += ["--runs", "2", "--jobs", "2", "--steps", "2", "--particles", "30", "--quiet"]
    r = subprocess.run([*cmd, "--out", "mc"], cwd=toy, capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    s = json.loads((toy / "mc" / "summary.json").read_text())
    assert s["method"] == name and s["runs"] == 2
    bad = subprocess.run(
        [sys.executable, "-P", "-m", "lmswarm.cli", "simulate", "--method", "policy:nope:fn"],
        cwd=toy,
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 2 and "cannot import nope" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_a_study_takes_a_policy_method(toy):
    from lmswarm.experiments.study import Study, run_study

    spec = {
        "methods": ["random", "policy:toy_policy:first_allowed"],
        "study": {"name": "pol", "seed": 0, "replicates": 1, "references": []},
        "base": {"scenario": {"n_steps": 2}, "filter": {"particles": 30}},
    }
    study = Study.from_dict(spec)
    got = {c.scenario.planner.method for c in study.cells()}
    assert got == {"random", "policy:toy_policy:first_allowed"}
    assert run_study(study, toy / "study", jobs=1, progress=False) == 2  # replicates run
    with pytest.raises(ConfigError, match="cannot import nope"):
        Study.from_dict({**spec, "methods": ["policy:nope:fn"]})
