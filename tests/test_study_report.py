"""The study report, generated from a tiny study run here: provenance, paired tables, curves."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lmswarm.experiments import stats
from lmswarm.experiments.store import Store, decode_curves
from lmswarm.experiments.study import Study, report_rows, run_study
from lmswarm.experiments.study.results import compare, load

ROOT = Path(__file__).resolve().parents[1]

TINY = """
[study]
name = "tiny"
seed = 5
replicates = 6
radius = 150.0
baseline = { loss = 0.6 }
plan_information = true

[base.scenario]
n_steps = 30
agents = 2
[base.filter]
particles = 50
[base.planner]
plan_particles = 40

[grid]
loss = [0.0, 0.6]
"""


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    (d / "study.toml").write_text(TINY)
    run_study(Study.from_toml(d / "study.toml"), d / "out", jobs=1, progress=False)
    return d / "out"


def test_per_replicate_metrics_come_from_the_stored_curves(out):
    report_rows(out)
    with Store(out) as st:
        stored = {(r["cell"], r["replicate"]): r for r in st.rows()}
    with open(out / "replicates.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(stored) == 4 * 6
    for row in table:
        err = decode_curves(stored[(row["cell"], int(row["replicate"]))]["curves"])["rmse"]
        assert float(row["t_localize"]) == stats.time_to_localize(err, 150.0)
        assert float(row["err_25"]) == pytest.approx(err[25])
        assert math.isnan(float(row["err_50"]))  # a 30-step run
        assert float(row["err_auc"]) == pytest.approx(np.trapezoid(err))
        assert float(row["rmse"]) == pytest.approx(err[-1], rel=1e-6)


def test_report_pairs_cells_with_perfect_and_the_baseline(out):
    rows = report_rows(out)
    text = (out / "report.md").read_text()
    res = load(out)
    by = {c.id: c for c in res.cells}
    # loss 0 is the perfect arm replicate by replicate (same seeds, same links)
    assert "identical in every replicate: `loss=0.0`" in text
    p = compare(res, by["loss=0.6"], by["perfect"], "rmse")
    expect = stats.paired(by["loss=0.6"].values["rmse"], by["perfect"].values["rmse"])
    assert p == expect and p.n == 6
    assert f"| `loss=0.6` | 6 | {p.mean:.3g} [{p.lo:.3g}, {p.hi:.3g}]" in text
    assert "## Paired differences to the baseline `loss=0.6`" in text
    assert "| `loss=0.0` | 6 | " in text.split("baseline `loss=0.6`")[1]
    d = next(r for r in rows if r["cell"] == "alone")
    assert d["delivered_mean"] == 0.0 and d["lost_mean"] == 1.0
    assert d["rmse_median_lo"] <= d["rmse_median"] <= d["rmse_median_hi"] or d["n"] < 6
    for name in ("loss.png", "curves-loss.png", "replicates.csv"):
        assert (out / name).stat().st_size > 0
    assert "![curves-loss](curves-loss.png)" in text


def test_plan_information_is_stored_and_reported(out):
    """Each replicate stores the information its swarm's plans added (the simulator's
    ``plan_information`` summed over the ticks, on its own stream: the other metrics are those
    of a run without it); the report shows it and pairs it."""
    from lmswarm.sim.simulator import simulate

    res = load(out)
    cell = res.by_id("loss=0.0")
    assert np.all(cell.values["plan_information"] > 0)
    st = Study.from_toml(out.parent / "study.toml")
    c = next(c for c in st.cells() if c.id == "loss=0.0")
    plain = simulate(c.scenario, st.seed, 2, netem=c.netem)
    scored = simulate(c.scenario, st.seed, 2, netem=c.netem, score_plans=True)
    np.testing.assert_array_equal(plain.rmse, scored.rmse)
    assert cell.values["plan_information"][2] == pytest.approx(
        sum(scored.counters["plan_information"])
    )
    report_rows(out)
    text = (out / "report.md").read_text()
    assert "### plan information (nat)" in text and "| plan information |" in text


def test_store_made_before_a_column_gains_it(tmp_path):
    import sqlite3

    from lmswarm.experiments import store

    old = [c for c in store._RUNS if c[0] != "plan_information"]
    con = sqlite3.connect(tmp_path / store.DB_NAME)
    con.execute(f"CREATE TABLE runs({', '.join(f'{n} {k}' for n, k in old)})")
    con.execute("INSERT INTO runs(cell, replicate, rmse) VALUES ('a', 0, 1.5)")
    con.commit()
    con.close()
    with Store(tmp_path) as st:
        (row,) = st.rows()
    assert row["rmse"] == 1.5 and row["plan_information"] is None


def test_report_pairs_each_cell_with_its_twin(tmp_path):
    toml = TINY.replace("baseline = { loss = 0.6 }", 'baseline = { coordination = "sequential" }')
    toml = toml.replace(
        "replicates = 6",
        'replicates = 2\nreferences = []\ncoordination = ["sequential", "independent"]',
    )
    toml = toml.replace("n_steps = 30", "n_steps = 6")
    (tmp_path / "study.toml").write_text(toml)
    out = tmp_path / "out"
    run_study(Study.from_toml(tmp_path / "study.toml"), out, jobs=1, progress=False)
    report_rows(out)
    text = (out / "report.md").read_text()
    part = text.split(
        "## Paired differences to the baseline (each cell's twin with coordination = sequential)"
    )[1]
    assert "| `coordination=independent,loss=0.6` | 2 | " in part
    assert "`coordination=sequential,loss=0.6` |" not in part.split("##")[0]
    assert "- references: none" in text and "Paired differences to `perfect`" not in text
    assert "- final RMSE, paired against the baseline:" in text
    res = load(out)
    ind = res.by_id("coordination=independent,loss=0.6")
    assert res.twin(ind).id == "coordination=sequential,loss=0.6"


def test_report_states_command_code_version_and_seeds(out):
    r = subprocess.run(
        [sys.executable, "-m", "lmswarm.cli", "study", "report", str(out)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        cwd=ROOT,
        timeout=120,
        check=True,
    )
    text = (out / "report.md").read_text()
    assert r.stdout.strip() == text.strip()
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert head and f"code version `{head}" in text
    assert f"- report: `lmswarm study report {out.name}`" in text  # no machine path
    assert str(out.parent) not in text
    assert "- run: `" in text  # the run's own command line, recorded when it ran
    assert "24 replicates in " in text
    # the cost beside the wall time: the replicates' CPU time and the rate it allows
    res = load(out)
    assert res.n_cpu == 24 and 0 < res.cpu_s <= res.wall_s * 1.05
    rate = 24 / (res.cpu_s / 60)
    cost = f"CPU time {res.cpu_s / 60:.1f} CPU-minutes: {rate:.1f} replicates per CPU-minute"
    assert cost in text
    assert "study seed 5" in text and "SeedSequence(5, spawn_key=(r, ...))" in text
    assert "radius 150" in text


def test_report_of_a_study_with_a_one_level_factor(tmp_path):
    """A grid like bursty.toml's (loss = [0.3], a single level) gets its plots: the factor
    plot's band is a boolean mask over the levels (it was an integer array, so bands were
    drawn at the wrong levels on log axes and a single level raised IndexError)."""
    toml = TINY.replace("baseline = { loss = 0.6 }\n", "")  # 6 replicates: a median interval
    toml = toml.replace("n_steps = 30", "n_steps = 8").replace(
        "loss = [0.0, 0.6]", "loss = [0.3]\nwindow = [0, 2]"
    )
    (tmp_path / "study.toml").write_text(toml)
    out = tmp_path / "out"
    run_study(Study.from_toml(tmp_path / "study.toml"), out, jobs=1, progress=False)
    report_rows(out)
    for name in ("loss.png", "window.png", "curves-loss.png", "curves-window.png", "report.md"):
        assert (out / name).stat().st_size > 0, name


def test_recorded_commands_name_no_machine_path():
    """An absolute path in a recorded command line becomes relative to the checkout, or its
    last name outside it; relative paths and flags are kept."""
    from lmswarm.experiments.study.run import portable

    root = Path("/src/lmswarm")
    assert portable("/data/runs/study-loss", root) == "study-loss"
    assert portable("--out=/data/runs/x", root) == "--out=x"
    assert portable("/src/lmswarm/studies/loss.toml", root) == "studies/loss.toml"
    assert portable("studies/loss.toml", root) == "studies/loss.toml"
    assert portable("--jobs", root) == "--jobs"
