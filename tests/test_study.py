"""Studies: parsing, factors, reference arms, the SQLite store, resume after a real SIGKILL."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lmswarm.config import ConfigError, Scenario
from lmswarm.experiments.store import DB_NAME, Store, decode_curves
from lmswarm.experiments.study import FACTORS, Study, apply_factor, report_rows, run_study
from netem import NetemConfig

ROOT = Path(__file__).resolve().parents[1]

TINY = """
[study]
name = "tiny"
seed = 3
replicates = 3

[base.scenario]
n_steps = 5
agents = 2
[base.filter]
particles = 50
[base.planner]
plan_particles = 40

[grid]
loss = [0.0, 0.5]
"""


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def key_rows(out: Path) -> list[tuple]:
    with Store(out) as st:
        return [(r["cell"], r["replicate"], r["rmse"], r["entropy"]) for r in st.rows()]


def full_rows(out: Path) -> list[dict]:
    with Store(out) as st:
        rows = st.rows()
    for r in rows:
        r.pop("wall_s")  # the values that depend on the machine: wall times
        r.pop("decision_ms")
        r.pop("cpu_s")
    return rows


# -- parsing -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[study]\nreplicates = 2\nbogus = 1\n", "study.bogus"),
        ("[study]\nreplicates = 2\n[grid]\nlos = [0.1]\n", "grid.los"),
        ("[study]\nreplicates = 2\n[base.filter]\nparticle = 5\n", "filter.particle"),
        ("[study]\nreplicates = 2\n[gird]\nloss = [0.1]\n", "gird"),
        ("[study]\nreplicates = 2\n[[cells]]\nwindw = 1\n", "cells[0].windw"),
        ("[study]\nreplicates = 2\n[grid]\nloss = [1.5]\n", "loss"),
        ("[study]\nreplicates = 0\n", "study.replicates"),
        ("[study]\nreplicates = 2\nmethods = ['best']\n", "methods"),
        ("[study]\nreplicates = 2\nreferences = ['ideal']\n", "study.references"),
        ("[study]\nreplicates = 2\nreferences = 'alone'\n", "study.references"),
        ("[study]\nreplicates = 2\nplan_information = 1\n", "study.plan_information"),
        (
            "[study]\nreplicates = 2\nbaseline = { window = 0 }\n[grid]\nloss = [0.1]\n",
            "study.baseline.window",
        ),
    ],
)
def test_malformed_study_is_one_config_error_naming_the_key(tmp_path, text, needle):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        Study.from_toml(p)
    msg = str(e.value)
    assert needle in msg
    assert str(p) in msg
    assert "\n" not in msg


def test_cells_grid_references_and_base_file(tmp_path):
    (tmp_path / "sc").mkdir()
    (tmp_path / "sc" / "base.toml").write_text("[scenario]\nn_steps = 7\n")
    p = write(
        tmp_path,
        "methods = ['proposed', 'random']\n"
        "[study]\nreplicates = 1\nbase = 'sc/base.toml'\n"
        "[base.quantizer]\nbits = 3\n[grid]\nwindow = [0, 4]\n",
    )
    st = Study.from_toml(p)
    cells = {c.id: c for c in st.cells()}
    assert set(cells) == {
        "method=proposed,window=0",
        "method=proposed,window=4",
        "method=random,window=0",
        "method=random,window=4",
        "perfect,method=proposed",
        "perfect,method=random",
        "alone,method=proposed",
        "alone,method=random",
    }
    c = cells["method=random,window=4"]
    assert c.scenario.scenario.n_steps == 7
    assert c.scenario.quantizer.bits == 3
    assert c.scenario.comms.window == 4
    assert c.scenario.planner.method == "random"
    alone = cells["alone,method=random"]
    assert alone.netem.link.loss == 1.0
    assert alone.scenario.planner.coordination == "independent"
    perfect = cells["perfect,method=proposed"]
    assert perfect.netem == NetemConfig()
    assert perfect.scenario.planner.coordination == "sequential"


def test_explicit_cells(tmp_path):
    p = write(
        tmp_path,
        "[study]\nreplicates = 1\n[[cells]]\nloss = 0.1\n[[cells]]\nge_p = 0.1\nge_r = 0.3\n",
    )
    ids = [c.id for c in Study.from_toml(p).cells()]
    assert ids == ["loss=0.1", "ge_p=0.1,ge_r=0.3", "perfect", "alone"]


def test_apply_factor_every_factor():
    sc, net = Scenario(), NetemConfig()
    values = {
        "loss": 0.2,
        "ge_p": 0.1,
        "ge_r": 0.4,
        "delay": 0.03,
        "jitter": 0.01,
        "deadline": 0.2,
        "rate_bps": 9600.0,
        "bits": 3,
        "window": 2,
        "range": 500.0,
        "agents": 3,
        "coordination": "joint",
        "neighbours": 3,
        "tail": 2,
        "method": "coverage",
        "particles": 60,
    }
    assert set(values) == set(FACTORS) - {"burst"}  # burst: its own test
    for k, v in values.items():
        sc, net = apply_factor(sc, net, k, v)
    assert net.link.loss == 0.0  # ge_* replaced Bernoulli loss
    assert (net.link.gemodel.p, net.link.gemodel.r) == (0.1, 0.4)
    assert (net.link.delay, net.link.jitter, net.rate_bps) == (0.03, 0.01, 9600.0)
    assert (net.range_model.loss_range, net.range_model.max_range) == (350.0, 500.0)
    assert sc.timing.deadline_s == 0.2
    assert sc.quantizer.bits == 3
    assert sc.comms.window == 2
    assert sc.scenario.agents == 3
    assert (sc.planner.coordination, sc.planner.method) == ("joint", "coverage")
    assert sc.planner.neighbours == 3
    assert sc.planner.tail == 2
    assert sc.filter.particles == 60
    with pytest.raises(ConfigError, match="unknown factor"):
        apply_factor(sc, net, "speed", 1.0)
    with pytest.raises(ConfigError, match="bits"):
        apply_factor(sc, net, "bits", 2.5)


@pytest.mark.parametrize(("loss", "burst"), [(0.3, 2.0), (0.3, 8.0), (0.5, 4.0), (0.1, 1.0)])
def test_burst_keeps_the_mean_loss(loss, burst):
    from lmswarm.model.streams import link_seed
    from netem import Netem

    _, net = apply_factor(*apply_factor(Scenario(), NetemConfig(), "loss", loss), "burst", burst)
    ge = net.link.gemodel
    assert net.link.loss == 0.0
    assert ge.r == pytest.approx(1 / burst)
    assert ge.p / (ge.p + ge.r) == pytest.approx(loss)  # stationary loss of the Gilbert chain
    # the link model's own draws: mean loss and mean burst length, 40000 packets on one link
    n = 40_000
    em = Netem(net, 2, link_seed(0, 0))
    lost = np.array([not em.send(float(t), 0, b"x", [1]) for t in range(n)])
    assert lost.mean() == pytest.approx(loss, abs=0.02)
    starts = np.flatnonzero(np.diff(np.r_[0, lost.astype(int)]) == 1)
    assert lost.sum() / starts.size == pytest.approx(burst, rel=0.1)
    # burst = 0 keeps Bernoulli loss; the order in a study does not matter (table order)
    _, same = apply_factor(*apply_factor(Scenario(), NetemConfig(), "loss", loss), "burst", 0.0)
    assert same.link.gemodel is None and same.link.loss == loss
    st = Study.from_dict({"study": {"replicates": 1}, "grid": {"burst": [burst], "loss": [loss]}})
    assert st.cells()[0].netem == net


def test_burst_too_short_for_the_loss_is_refused():
    with pytest.raises(ConfigError, match=r"at least 2\.33"):
        Study.from_dict({"study": {"replicates": 1}, "grid": {"loss": [0.7], "burst": [2.0]}})


def test_baseline_and_radius(tmp_path):
    extra = "replicates = 3\nradius = 25.0\nbaseline = { loss = 0.5 }"
    text = TINY.replace("replicates = 3", extra)
    st = Study.from_toml(write(tmp_path, text))
    assert (st.radius, st.baseline_id()) == (25.0, "loss=0.5")
    bad = TINY.replace("replicates = 3", "replicates = 3\nbaseline = { loss = 0.25 }")
    with pytest.raises(ConfigError, match=r"study\.baseline 'loss=0\.25' is not a cell"):
        Study.from_toml(write(tmp_path, bad))
    negative = TINY.replace("replicates = 3", "replicates = 3\nradius = -1")
    with pytest.raises(ConfigError, match=r"study\.radius"):
        Study.from_toml(write(tmp_path, negative))


def test_baseline_twins_and_chosen_references():
    """A baseline naming some factors pairs each cell with its twin (its own values of the
    others); ``references`` chooses the reference arms ([] for none)."""
    st = Study.from_dict(
        {
            "study": {
                "replicates": 1,
                "baseline": {"coordination": "sequential"},
                "references": ["alone"],
                "coordination": ["sequential", "jacobi"],
            },
            "grid": {"agents": [2, 3], "loss": [0.0, 0.3]},
        }
    )
    ids = [c.id for c in st.cells()]
    assert "coordination=jacobi,agents=3,loss=0.3" in ids
    assert st.twin_id({"coordination": "jacobi", "agents": 3, "loss": 0.3}) == (
        "coordination=sequential,agents=3,loss=0.3"
    )
    assert st.baseline_id() is None  # a twin per cell, not one baseline cell
    assert [i for i in ids if not i.startswith("coordination=")] == [
        "alone,agents=2",
        "alone,agents=3",
    ]
    none = Study.from_dict({"study": {"replicates": 1, "references": []}, "grid": {"loss": [0.1]}})
    assert [c.id for c in none.cells()] == ["loss=0.1"]
    with pytest.raises(ConfigError, match=r"study\.baseline 'coordination=sequential,loss=0\.3'"):
        Study.from_dict(
            {
                "study": {"replicates": 1, "baseline": {"coordination": "sequential"}},
                "cells": [{"coordination": "jacobi", "loss": 0.3}],
            }
        )


def test_shipped_studies_parse():
    files = sorted((ROOT / "studies").glob("*.toml"))
    assert {f.stem for f in files} >= {"loss", "bits-vs-loss", "delay-vs-deadline", "swarm-size"}
    for f in files:
        st = Study.from_toml(f)
        ids = [c.id for c in st.cells()]
        for ref in st.references:  # every study has both but coordination (its own perfect)
            assert any(i.startswith(ref) for i in ids)
        assert len(st.references) == 2 or f.stem == "coordination"


# -- running -------------------------------------------------------------------------------------
def test_tiny_study_runs_resumes_and_reports(tmp_path):
    st = Study.from_toml(write(tmp_path, TINY))
    out = tmp_path / "out"
    assert run_study(st, out, jobs=2, progress=False) == 4 * 3
    first = full_rows(out)
    assert {r["cell"] for r in first} == {"loss=0.0", "loss=0.5", "perfect", "alone"}
    assert len(first) == 12
    assert run_study(st, out, jobs=2, progress=False) == 0  # nothing new
    assert full_rows(out) == first
    # common random numbers: replicate r has the same seed in every cell; loss 0 == perfect
    assert {r["seed"] for r in first} == {3}
    by = {(r["cell"], r["replicate"]): r for r in first}
    for rep in range(3):
        assert by[("loss=0.0", rep)]["rmse"] == by[("perfect", rep)]["rmse"]
    r0 = by[("loss=0.5", 0)]
    curves = decode_curves(r0["curves"])
    assert curves["rmse"].shape == (6,)
    assert np.isclose(curves["rmse"][-1], r0["rmse"], rtol=1e-6)
    assert r0["bytes_per_agent_step"] > 0
    assert by[("alone", 0)]["links_json"].count('"delivered": 0') == 1
    with sqlite3.connect(out / DB_NAME) as con:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    rows = report_rows(out)
    assert [d["cell"] for d in rows] == ["loss=0.0", "loss=0.5", "perfect", "alone"]
    assert all(d["n"] == 3 for d in rows)
    assert rows[0]["rmse_lo"] <= rows[0]["rmse_mean"] <= rows[0]["rmse_hi"]
    text = (out / "report.md").read_text()
    assert "## Error and time to localize" in text
    assert "## Paired differences to `perfect`" in text
    assert "| perfect |" in text
    assert "| alone |" in text


def test_changed_cell_in_same_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    run_study(
        Study.from_toml(write(tmp_path, TINY.replace("replicates = 3", "replicates = 1"))),
        out,
        jobs=1,
        progress=False,
    )
    other = TINY.replace("n_steps = 5", "n_steps = 4")
    with pytest.raises(ConfigError, match="another configuration"):
        run_study(Study.from_toml(write(tmp_path, other, "b.toml")), out, progress=False)


def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    # 8 replicates a cell, 32 runs: the kill after the first stored lands mid-way however
    # quick a run is (test_store's 6 tiny runs were all stored before its kill once)
    text = TINY.replace("n_steps = 5", "n_steps = 6").replace("replicates = 3", "replicates = 8")
    path = write(tmp_path, text)
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    code = (
        "from lmswarm.experiments.study import Study, run_study; "
        f"run_study(Study.from_toml({str(path)!r}), {str(killed)!r}, jobs=1, progress=False)"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT)
    db = killed / DB_NAME
    stored = 0
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if db.exists():
                try:
                    with sqlite3.connect(db, timeout=1) as con:
                        stored = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
                except sqlite3.OperationalError:
                    stored = 0
                if stored >= 1:
                    break
            time.sleep(0.02)
        assert proc.poll() is None, "the runner finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    total = 4 * 8
    with Store(killed) as st:
        part = len(st.done_all())
    assert 1 <= part < total
    st = Study.from_toml(path)
    assert run_study(st, killed, jobs=2, progress=False) == total - part
    assert run_study(st, clean, jobs=2, progress=False) == total
    assert key_rows(killed) == key_rows(clean)
    assert full_rows(killed) == full_rows(clean)
    cells = {c for c, *_ in key_rows(killed)}
    assert {"perfect", "alone"} <= cells


# -- Dask ----------------------------------------------------------------------------------------
def test_dask_cluster_gives_the_rows_of_local_processes(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import lmswarm.experiments.cluster

    two = Study.from_toml(write(tmp_path, TINY.replace("replicates = 3", "replicates = 2")))
    one = Study.from_toml(
        write(tmp_path, TINY.replace("replicates = 3", "replicates = 1"), "1.toml")
    )
    local, mixed = tmp_path / "local", tmp_path / "mixed"
    assert run_study(two, local, jobs=2, progress=False) == 8
    assert run_study(one, mixed, jobs=1, progress=False) == 4  # replicate 0 here ...
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        addr = cluster.scheduler_address
        assert run_study(two, mixed, progress=False, dask=addr) == 4  # ... replicate 1 there
        assert run_study(two, mixed, progress=False, dask=addr) == 0
        # a worker with other code is refused before anything runs
        monkeypatch.setattr(lmswarm.experiments.cluster, "code_digest", lambda: "0" * 16)
        with pytest.raises(ConfigError, match="not this lmswarm"):
            run_study(two, tmp_path / "other", progress=False, dask=addr)
    assert full_rows(mixed) == full_rows(local)


def test_dask_unreachable_scheduler_is_one_config_error(tmp_path):
    pytest.importorskip("distributed")
    st = Study.from_toml(write(tmp_path, TINY.replace("replicates = 3", "replicates = 1")))
    with pytest.raises(ConfigError, match="cannot reach the Dask scheduler"):
        run_study(st, tmp_path / "o", progress=False, dask="tcp://127.0.0.1:9", dask_timeout=0.5)
