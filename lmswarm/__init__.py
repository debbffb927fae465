"""lmswarm: cooperative emitter localization by a patrolling swarm over a lossy network.

The public surface, for ``import lmswarm as lm``::

    sc = lm.load_scenario("scenarios/paper.toml")   # or lm.Scenario() for the paper's defaults
    res = lm.simulate(sc, seed=0)                   # one run: a RunResult
    sim = lm.Simulation(sc, seed=0)                 # the same run, tick by tick
    for tick in sim: ...                            # inspect sim.belief(i), sim.plans()
    summary = lm.run_montecarlo(sc, runs=20, seed=0, jobs=2, out=Path("results/mc"))

Names are imported when first used (PEP 562), so ``import lmswarm`` and the command line stay
fast; :data:`__all__` lists them. Everything else lives in the layered subpackages
(``lmswarm.model``, ``estimation``, ``planning``, ``wire``, ``core``, ``sim``, ``experiments``,
``viz``, ``cli``: see ``docs/architecture.md``) and may change between versions.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from lmswarm._version import __version__  # a leaf: lmswarm.config stamps it in digests

#: public name -> the module that defines it
_PUBLIC: dict[str, str] = {
    # scenarios
    "Scenario": "lmswarm.config",
    "load_scenario": "lmswarm.config",
    "ConfigError": "lmswarm.config",
    # one run
    "simulate": "lmswarm.sim.simulator",
    "Simulation": "lmswarm.sim.simulator",
    "RunResult": "lmswarm.sim.record",
    # many runs
    "run_montecarlo": "lmswarm.experiments.montecarlo",
    "run_table2": "lmswarm.experiments.table2",
    "Study": "lmswarm.experiments.study",
    "run_study": "lmswarm.experiments.study",
    "report_rows": "lmswarm.experiments.study",
    # planning methods
    "Method": "lmswarm.planning.methods",
    "register_method": "lmswarm.planning.methods",
    "method_names": "lmswarm.planning.methods",
    # links
    "NetemConfig": "netem",
    "load_netem": "netem",
}
#: public names that are defined under another name
_ALIAS = {"register_method": "register", "method_names": "names"}

__all__ = [
    "ConfigError",
    "Method",
    "NetemConfig",
    "RunResult",
    "Scenario",
    "Simulation",
    "Study",
    "__version__",
    "load_netem",
    "load_scenario",
    "method_names",
    "register_method",
    "report_rows",
    "run_montecarlo",
    "run_study",
    "run_table2",
    "simulate",
]  # __version__ and the keys of _PUBLIC (tests/test_api.py checks)

if TYPE_CHECKING:
    from lmswarm.config import ConfigError, Scenario, load_scenario
    from lmswarm.experiments.montecarlo import run_montecarlo
    from lmswarm.experiments.study import Study, report_rows, run_study
    from lmswarm.experiments.table2 import run_table2
    from lmswarm.planning.methods import Method
    from lmswarm.planning.methods import names as method_names
    from lmswarm.planning.methods import register as register_method
    from lmswarm.sim.record import RunResult
    from lmswarm.sim.simulator import Simulation, simulate
    from netem import NetemConfig, load_netem


def __getattr__(name: str) -> Any:
    try:
        module = _PUBLIC[name]
    except KeyError:
        raise AttributeError(f"module 'lmswarm' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), _ALIAS.get(name, name))
    globals()[name] = value  # once imported, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
