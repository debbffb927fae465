"""The named-choice registries: names known without importing implementations, errors that
list the valid names, methods from an installed package's entry points (in spawned pool
workers too), and config as a leaf."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lmswarm import config, registry
from lmswarm.cli import main
from lmswarm.config import Scenario
from lmswarm.registry import Ref, Registry, UnknownName

ROOT = Path(__file__).resolve().parents[1]


def _module(root: Path, name: str, text: str) -> None:
    (root / f"{name}.py").write_text(text)


def _dist(root: Path, name: str, entry_points: str) -> None:
    """A distribution's metadata on ``root`` (what ``pip install`` leaves in site-packages):
    importlib.metadata finds it on sys.path without any installer."""
    info = root / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(entry_points)


def test_names_are_known_before_any_entry_is_imported(tmp_path, monkeypatch):
    _module(tmp_path, "reg_lazy_impl", "IMPORTED = True\nA = object()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    r = Registry("toy choice", {"a": Ref("reg_lazy_impl:A"), "b": "plain entry"})
    assert r.names() == ("a", "b") and "a" in r and "c" not in r and len(r) == 2
    assert list(r.choices) == ["a", "b"] and r.choices[-1] == "b" and "a" in r.choices
    assert "reg_lazy_impl" not in sys.modules  # validation imported nothing
    a = r.get("a")
    assert sys.modules["reg_lazy_impl"].A is a and r["a"] is a  # imported once, then kept
    assert r.get("b") == "plain entry"


def test_an_unknown_name_lists_the_valid_ones():
    r = Registry("toy choice", {"a": 1, "b": 2})
    with pytest.raises(UnknownName) as e:
        r.get("c")
    assert str(e.value) == "unknown toy choice 'c'; valid: a, b"
    assert isinstance(e.value, KeyError) and isinstance(e.value, ValueError)
    with pytest.raises(ValueError, match="unknown resampler 'x'; valid: systematic, strat"):
        from lmswarm.estimation.resampling import get_resampler

        get_resampler("x")


def test_register_adds_after_the_built_ins_and_unregister_removes_only_those():
    r = Registry("toy choice", {"a": 1})
    view = r.choices
    assert r.register("z", 26) == 26 and view[-1] == "z" and r.get("z") == 26  # live view
    with pytest.raises(ValueError, match="'a' is already registered"):
        r.register("a", 0)
    with pytest.raises(ValueError, match="not added by register"):
        r.unregister("a")
    r.unregister("z")
    assert "z" not in r and tuple(view) == ("a",)
    with pytest.raises(UnknownName):
        r.unregister("z")


def test_a_resolver_registers_the_names_of_its_prefix_when_first_asked(tmp_path, monkeypatch):
    _module(
        tmp_path,
        "reg_resolver",
        "from test_registry_target import R\n"
        "def resolve(name):\n"
        "    if name not in R:  # asks the registry itself: not yet known\n"
        "        R.register(name, name.upper())\n"
        "    return True\n",
    )
    r = Registry("toy choice", {"a": 1}, resolvers={"dyn:": Ref("reg_resolver:resolve")})
    target = type(sys)("test_registry_target")
    target.R = r  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "test_registry_target", target)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert r.names() == ("a",) and "other:x" not in r
    assert "dyn:x" in r and r.names() == ("a", "dyn:x")
    assert r.get("dyn:y") == "DYN:Y"  # get resolves too (a fresh worker asks only get)


def test_every_built_in_reference_resolves_to_its_named_object():
    from lmswarm.estimation import resampling
    from lmswarm.planning import methods

    for name in registry.METHODS.choices[:4]:
        m = methods.get(name)
        assert m.name == name and m is getattr(methods, name.upper())
    assert methods.names()[:4] == ("random", "coverage", "iekf", "proposed")
    for name in registry.RESAMPLERS:
        assert registry.RESAMPLERS.get(name) is getattr(resampling, name)
    from netem import PRESETS

    assert registry.NETEM_PRESETS.names() == tuple(PRESETS)
    assert registry.NETEM_PRESETS.get("bursty") is PRESETS["bursty"]


def test_config_names_are_the_registries_and_the_action_count_is_the_models():
    from lmswarm.model.dynamics import TURN

    assert len(TURN) == config.N_ACTIONS
    assert config.METHODS is registry.METHODS.choices
    assert config.COORDINATION is registry.COORDINATION.choices
    for section, key, names in (
        ("planner", "coordination", config.COORDINATION),
        ("comms", "predict", config.PREDICTORS),
        ("filter", "resampler", config.RESAMPLERS),
        ("seeker", "beyond_range", config.BEYOND_RANGE),
    ):
        says = f"{section}.{key} must be one of {list(names)}, not 'x'"
        with pytest.raises(config.ConfigError, match=re.escape(says)):
            Scenario().replace(**{section: {key: "x"}})


def _imported(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys, json; print(json.dumps(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    ).stdout
    return set(json.loads(out))


def test_config_and_the_command_line_import_no_implementation():
    """lmswarm.config is a leaf: its names come from lmswarm.registry; and the command line
    parses (``--help``, a bad flag) without numpy, scipy or any model code."""
    ours = {m for m in _imported("import lmswarm.config") if m.split(".")[0] == "lmswarm"}
    assert ours == {"lmswarm", "lmswarm._version", "lmswarm.config", "lmswarm.registry"}
    mods = _imported("import lmswarm.cli; lmswarm.cli.make_parser()")
    assert not {m for m in mods if m.split(".")[0] in ("numpy", "scipy", "matplotlib")}
    assert "importlib.metadata" not in mods  # entry points are read when names are listed
    assert not {m for m in mods if m.startswith(("lmswarm.planning", "lmswarm.estimation"))}


TOY = '''
import multiprocessing, os
from lmswarm.planning.methods import PARTICLES, Method, Plan


def _straight(c):
    """Straight on for the whole horizon; notes which process flew it, started how."""
    out = os.environ.get("TOY_PLANNER_OUT")
    if out:
        name = f"{os.getpid()}-{multiprocessing.get_start_method()}"
        open(os.path.join(out, name), "w").close()
    return Plan((0,) * c.sc.planner.horizon)


STRAIGHT = Method("toy-straight", "straight on (a separate package)", _straight, PARTICLES)
NOT_A_METHOD = 42
'''


@pytest.fixture
def toy_package(tmp_path):
    """A separately installed planner package: its module and its distribution metadata with
    an entry point of the group ``lmswarm.methods`` (and a broken one), on a folder of its
    own that the test puts on PYTHONPATH."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "toyplanner").mkdir()
    (site / "toyplanner" / "__init__.py").write_text(TOY)
    _dist(
        site,
        "toyplanner",
        "[lmswarm.methods]\ntoy-straight = toyplanner:STRAIGHT\n"
        "toy-bad = toyplanner:NOT_A_METHOD\ntoy-missing = toyplanner.nowhere:X\n",
    )
    return site


def test_an_entry_point_adds_a_method_without_importing_it(toy_package, monkeypatch):
    monkeypatch.syspath_prepend(str(toy_package))
    r = Registry("planning method", {"random": 0}, group="lmswarm.methods")
    assert r.names() == ("random", "toy-bad", "toy-missing", "toy-straight")  # then by name
    assert "toyplanner" not in sys.modules
    assert r.get("toy-straight").label == "straight on (a separate package)"


def test_a_method_from_an_installed_package_runs_in_spawned_workers(toy_package, tmp_path):
    """`lmswarm montecarlo --jobs 2` with the workers started by spawn (nothing inherited
    from the parent's imports) flies a method that only an entry point names."""
    flown = tmp_path / "flown"
    flown.mkdir()
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(toy_package), str(ROOT)]),
        "LMSWARM_START_METHOD": "spawn",
        "TOY_PLANNER_OUT": str(flown),
    }
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.pop(v, None)
    out = tmp_path / "mc"
    args = ["--method", "toy-straight", "--runs", "2", "--jobs", "2", "--steps", "4"]
    p = subprocess.run(
        [sys.executable, "-m", "lmswarm.cli", "montecarlo", *args, "--particles", "50"]
        + ["--quiet", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    assert "lmswarm toy-straight" in p.stdout
    assert json.loads((out / "summary.json").read_text())["runs"] == 2
    for run in sorted((out / "runs").glob("*.npz")):
        with np.load(run) as z:
            assert (z["plans"] == 0).all()  # straight on, every agent, every tick
    workers = {f.name.split("-")[0] for f in flown.iterdir()}
    methods = {f.name.split("-")[1] for f in flown.iterdir()}
    assert methods == {"spawn"} and len(workers) >= 1  # flown in spawned workers only


@pytest.mark.parametrize(
    ("name", "says"),
    [
        ("toy-bad", "'toy-bad' must be a lmswarm.planning.methods.Method named 'toy-bad', not 42"),
        ("toy-missing", "'toy-missing' (entry point 'toyplanner.nowhere:X' of lmswarm.methods)"),
    ],
)
def test_a_broken_entry_point_is_one_line_when_used(toy_package, name, says, tmp_path):
    """A method entry point naming something else, or not importable: one line (exit 2) when
    a run asks for it, and nothing at all for runs of other methods."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(toy_package), str(ROOT)])}
    cmd = [sys.executable, "-m", "lmswarm.cli", "simulate", "--steps", "2", "--particles", "50"]
    p = subprocess.run(
        [*cmd, "--method", name], capture_output=True, text=True, env=env, check=False
    )
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and says in p.stderr, p.stderr
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    assert p.returncode == 0, p.stderr


def test_a_bad_start_method_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("LMSWARM_START_METHOD", "vfork")
    args = ["montecarlo", "--runs", "2", "--jobs", "2", "--steps", "2", "--particles", "50"]
    assert main([*args, "--quiet", "--out", str(tmp_path / "mc")]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err.startswith("lmswarm: error: LMSWARM_START_METHOD must be one of [") and "\n" not in err
    )


def test_spawned_workers_run_numpy_on_one_thread_variable(monkeypatch):
    """The BLAS thread variables reach a spawned worker before its first numpy import."""
    from lmswarm.experiments.tasks import run_tasks

    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(v, raising=False)
    monkeypatch.setenv("LMSWARM_START_METHOD", "spawn")
    got: list = []
    run_tasks(os.getenv, ["OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"], 2, got.append)
    assert got == ["1", "1"]
    assert "OMP_NUM_THREADS" not in os.environ  # the caller's environment is left alone


def test_a_netem_file_is_relative_to_the_scenario_file(tmp_path, monkeypatch, capsys):
    """A scenario beside its netem file runs from any folder (it used to fail with "cannot
    read netem file" unless run from the scenario's own folder)."""
    mission = tmp_path / "mission"
    mission.mkdir()
    (mission / "link.toml").write_text("[link]\nloss = 0.25\n")
    (mission / "scenario.toml").write_text(
        '[comms]\nnetem = "link.toml"\n[scenario]\nn_steps = 3\n[filter]\nparticles = 50\n'
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    sc = config.load_scenario(Path("../mission/scenario.toml"))
    from netem import load_netem

    assert load_netem(sc.comms.netem).link.loss == 0.25
    assert main(["simulate", "--scenario", "../mission/scenario.toml", "--quiet"]) == 0
    monkeypatch.chdir(mission)  # the same scenario, the same digest, from its own folder
    assert config.load_scenario("scenario.toml").digest() == sc.digest()
    # a preset or an absolute path is left as it is
    (mission / "abs.toml").write_text(f'[comms]\nnetem = "{mission / "link.toml"}"\n')
    assert config.load_scenario("abs.toml").comms.netem == str(mission / "link.toml")
    (mission / "preset.toml").write_text('[comms]\nnetem = "bursty"\n')
    assert config.load_scenario("preset.toml").comms.netem == "bursty"


def test_the_coverage_planner_digests_its_scenario_once_per_run(monkeypatch):
    """No hidden IO per tick: the digest (which reads a netem file) is not asked every tick."""
    from lmswarm.sim.simulator import simulate

    calls = []
    digest = Scenario.digest
    monkeypatch.setattr(Scenario, "digest", lambda self: calls.append(1) or digest(self))
    for steps in (3, 12):
        calls.clear()
        sc = Scenario().replace(
            planner={"method": "coverage"},
            scenario={"n_steps": steps},
            filter={"particles": 50},
        )
        simulate(sc, 0)
        n = len(calls)
        assert n <= 2, n  # the planner's once, the recorder's once
    assert n == len(calls)


@pytest.mark.parametrize("command", ["world", "agent", "watch", "swarm"])
@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--insecure", "--key-file", "k"], "--insecure and --key-file exclude each other"),
        (["--insecure", "--hardened"], "--hardened needs a swarm key"),
    ],
)
def test_the_key_rules_are_the_same_in_every_command(command, flags, says, capsys):
    extra = ["--id", "0"] if command == "agent" else []
    assert main([command, *extra, *flags, *(["--quiet"] if command != "watch" else [])]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"lmswarm: error: {says}" + (
        " (it cannot go with --insecure)" if "hardened" in says else ""
    )
