"""Communication-degradation studies: factor grids over a base scenario, run into a store.

A study file (TOML)::

    methods = ["proposed"]            # optional factors (also accepted inside [study])
    coordination = ["sequential"]

    [study]
    name = "loss"
    seed = 0
    replicates = 20
    base = "../scenarios/paper.toml"  # optional, relative to this file
    radius = 10.0                     # optional: "localized" = RMSE stays within this
    baseline = { loss = 0.0, window = 0 }  # optional: a cell every cell is also paired with;
                                      # naming only some factors pairs each cell with its twin
                                      # (its own values of the others)
    references = ["perfect", "alone"] # optional: the reference arms (default both; [] none)
    plan_information = true           # optional: score the information of each tick's plans
                                      # (the plan_information metric; about doubles the cost)

    [base.scenario]                   # optional overrides, the sections of a scenario file
    n_steps = 60

    [netem]                           # optional base link model (else the scenario's comms.netem)
    link = { delay = 0.0 }

    [grid]                            # full factorial ...
    loss = [0.0, 0.1, 0.3]
    window = [0, 4]

    # ... or an explicit list instead of [grid]:
    # [[cells]]
    # loss = 0.1
    # window = 4

The factors and what each one sets are the table :data:`FACTORS`
(:mod:`lmswarm.experiments.study.factors`). Two reference arms are added to a study
(``references``): ``perfect`` (no impairment, sequential coordination) and ``alone`` (no
communication: every packet lost, independent planning). They are crossed with the study's
structural factors (:data:`STRUCTURAL`: method, agents, particles) when those vary, so each has its
references.

Seeds: the study's ``seed`` is the root of one SeedSequence tree and replicate r of *every*
cell is run as ``simulate(scenario, seed, r, netem=cfg)``, i.e. from the streams
``SeedSequence(seed, spawn_key=(r, ...))`` (common random numbers across cells), which is what
makes the report's paired comparisons valid.

Modules: :mod:`~lmswarm.experiments.study.factors` (the factor table),
:mod:`~lmswarm.experiments.study.spec` (the file, its cells), :mod:`~lmswarm.experiments.study.run`
(into the store), :mod:`~lmswarm.experiments.study.results` (per-replicate metrics),
:mod:`~lmswarm.experiments.study.report` and :mod:`~lmswarm.experiments.study.figures`.
"""

from typing import Any

from lmswarm.experiments.study.factors import FACTORS, STRUCTURAL, Factor, apply_factor
from lmswarm.experiments.study.run import run_replicate, run_study
from lmswarm.experiments.study.spec import REFERENCES, Cell, Study, cell_id


def __getattr__(name: str) -> Any:
    """``report_rows``, imported when first asked for: the report needs scipy.stats (about a
    second of CPU to import), which a run that writes no report (``montecarlo``,
    ``table2``) does not."""
    if name == "report_rows":
        from lmswarm.experiments.study.report import report_rows

        return report_rows
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "FACTORS",
    "REFERENCES",
    "STRUCTURAL",
    "Cell",
    "Factor",
    "Study",
    "apply_factor",
    "cell_id",
    "report_rows",
    "run_replicate",
    "run_study",
]
