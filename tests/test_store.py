"""The one run store: Monte Carlo, Table 2 and studies resume through it, one code check, one
summary, one efficiency formula."""

from __future__ import annotations

import csv
import math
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
from lmswarm.estimation.metrics import efficiency
from lmswarm.experiments.montecarlo import CELL, run_montecarlo
from lmswarm.experiments.store import DB_NAME, Store, decode_curves, run_row, summarize
from lmswarm.experiments.study import Study, run_study
from lmswarm.experiments.table2 import run_table2
from lmswarm.sim.simulator import simulate

ROOT = Path(__file__).resolve().parents[1]
SMALL = Scenario().replace(
    filter={"particles": 60},
    planner={"plan_particles": 30},
    scenario={"n_steps": 5, "agents": 2},
)
#: runs of the killed Monte Carlo: enough that the kill after the first lands mid-way
KILL_RUNS = 24
TIMING = ("wall_s", "decision_ms", "cpu_s")  # the values that depend on the machine


def rows(out: Path) -> list[dict]:
    with Store(out) as st:
        got = st.rows()
    for r in got:
        for k in TIMING:
            r.pop(k)
    return got


def runs_csv(out: Path) -> list[list[str]]:
    """runs.csv but its timing columns (decision_ms, wall_s)."""
    return [r[:5] for r in csv.reader((out / "runs.csv").read_text().splitlines())]


def test_a_killed_montecarlo_resumes_to_the_uninterrupted_outputs(tmp_path):
    """SIGKILL after the first stored run, then the same call: the store rows, runs.csv,
    curves.npz and run arrays equal those of a run never interrupted. KILL_RUNS runs, so the kill
    lands mid-way however quick a run is (a run of this scenario is tens of ms; with 6, all
    were stored before the kill once the replicates got faster)."""
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    code = (
        "from lmswarm.config import Scenario; from lmswarm.experiments.montecarlo import "
        "run_montecarlo; from pathlib import Path; "
        "sc = Scenario().replace(filter={'particles': 60}, planner={'plan_particles': 30}, "
        "scenario={'n_steps': 5, 'agents': 2}); "
        f"run_montecarlo(sc, {KILL_RUNS}, 4, 1, Path({str(killed)!r}), quiet=True)"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT)
    db, stored, deadline = killed / DB_NAME, 0, time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None and stored < 1:
            if db.exists():
                try:
                    with sqlite3.connect(db, timeout=1) as con:
                        stored = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
                except sqlite3.OperationalError:
                    stored = 0
            time.sleep(0.02)
        assert proc.poll() is None, "the Monte Carlo finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    with Store(killed) as st:
        part = len(st.done_all())
    assert 1 <= part < KILL_RUNS
    s = run_montecarlo(SMALL, KILL_RUNS, 4, 2, killed, quiet=True)
    assert s["resumed"] == part and s["runs"] == KILL_RUNS
    ref = run_montecarlo(SMALL, KILL_RUNS, 4, 2, clean, quiet=True)
    assert rows(killed) == rows(clean)
    assert runs_csv(killed) == runs_csv(clean)
    for k in ("rmse_mean", "entropy_mean", "crb_sqrt_mean", "efficiency", "links"):
        np.testing.assert_equal(s[k], ref[k])  # NaN == NaN
    with np.load(killed / "curves.npz") as a, np.load(clean / "curves.npz") as b:
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k])
    with np.load(killed / "runs" / "run_0005.npz") as a, np.load(clean / "runs/run_0005.npz") as b:
        np.testing.assert_array_equal(a["est"], b["est"])


def test_a_run_is_reused_only_for_its_scenario_and_seed(tmp_path, capsys):
    out = tmp_path / "mc"
    a = run_montecarlo(SMALL, 2, 1, 1, out, quiet=True)
    b = run_montecarlo(SMALL, 2, 2, 1, out)  # another seed: rerun, replacing seed 1's rows
    assert b["resumed"] == 0 and b["rmse_mean"] != a["rmse_mean"]
    assert "2 runs in" in capsys.readouterr().err  # ... made with another ... seed: not reused
    with Store(out) as st:
        assert {r["seed"] for r in st.rows()} == {2}
    c = run_montecarlo(SMALL, 3, 2, 1, out, quiet=True)  # one more run, the two resumed
    assert c["resumed"] == 2 and c["runs"] == 3
    d = run_montecarlo(SMALL.replace(scenario={"n_steps": 4}), 3, 2, 1, out, quiet=True)
    assert d["resumed"] == 0  # another scenario: its cell replaced
    with Store(out) as st:
        assert len(st.rows(CELL)) == 3 and len(st.cell_factors()) == 1
    (out / "runs" / "run_0001.npz").unlink()  # a run whose arrays are gone is redone
    e = run_montecarlo(SMALL.replace(scenario={"n_steps": 4}), 3, 2, 1, out, quiet=True)
    assert e["resumed"] == 2 and (out / "runs" / "run_0001.npz").exists()


STUDY = """
[study]
name = "tiny"
seed = 3
replicates = 1
references = []

[base.scenario]
n_steps = 3
agents = 2

[base.filter]
particles = 40

[grid]
loss = [0.0]
"""


def test_one_code_identity_check_for_montecarlo_table2_and_studies(tmp_path):
    (tmp_path / "s.toml").write_text(STUDY)
    mc, t2, st = tmp_path / "mc", tmp_path / "t2", tmp_path / "st"
    run_montecarlo(SMALL, 1, 0, 1, mc, quiet=True)
    run_table2(SMALL, 1, 0, 1, t2, ("random",), quiet=True)
    study = Study.from_toml(tmp_path / "s.toml")
    assert run_study(study, st, progress=False) == 1
    for out in (mc, t2, st):
        with Store(out) as s:
            s.set_meta("code", "0123456789abcdef")  # as left by another lmswarm
    with pytest.raises(ConfigError, match="other lmswarm code"):
        run_montecarlo(SMALL, 1, 0, 1, mc, quiet=True)
    with pytest.raises(ConfigError, match="other lmswarm code"):
        run_table2(SMALL, 1, 0, 1, t2, ("random",), quiet=True)
    with pytest.raises(ConfigError, match="other lmswarm code"):
        run_study(study, st, progress=False)


def test_table2_is_a_study_over_method(tmp_path):
    out = tmp_path / "t2"
    s = run_table2(SMALL, 2, 0, 1, out, ("random", "proposed"), quiet=True)
    with Store(out) as st:
        assert set(st.cell_factors()) == {"random", "proposed"}
        assert {r["result"] for r in st.rows("random")} == {
            "random/runs/run_0000.npz",
            "random/runs/run_0001.npz",
        }
    for m in ("random", "proposed"):
        one = run_montecarlo(SMALL.replace(planner={"method": m}), 2, 0, 1, tmp_path / m, True)
        assert runs_csv(out / m) == runs_csv(tmp_path / m)  # each row is the method's MC
        assert s[m]["rmse_mean"] == one["rmse_mean"]


def test_one_efficiency_formula_and_one_summary(tmp_path):
    assert efficiency(2.0, 4.0) == 0.5
    assert math.isnan(efficiency(2.0, 0.0)) and math.isnan(efficiency(2.0, math.inf))
    res = [simulate(SMALL.replace(scenario={"n_steps": 30}), 5, r) for r in range(3)]
    got = [run_row(r, "c", {}) for r in res]
    for r, row in zip(res, got, strict=True):
        s = r.summary()
        np.testing.assert_equal(row["efficiency"], efficiency(s["rmse"], s["crb_sqrt"]))
        np.testing.assert_equal(row["efficiency"], s["efficiency"])
        np.testing.assert_array_equal(decode_curves(row["curves"])["rmse"], r.rmse)
    # stored as the store stores them: a non-finite bound (run 2 here) is NULL
    with Store(tmp_path) as st:
        for row in got:
            st.add(row)
        stored = st.rows("c")
    agg = summarize(stored)
    rm = np.array([r.summary()["rmse"] for r in res])
    cr = np.array([r.summary()["crb_sqrt"] for r in res])
    assert np.isfinite(cr).sum() == 2  # the RMS bound is over the runs with a finite one
    rms = float(np.sqrt(np.mean(rm**2)))
    fin = cr[np.isfinite(cr)]
    assert agg["efficiency"] == efficiency(rms, float(np.sqrt(np.mean(fin**2))))
    assert agg["crb_sqrt_mean"] == float(fin.mean())
    assert agg["links"]["sent"] == sum(r.counters["links"]["sent"] for r in res)


def test_curves_of_an_older_store_still_decode():
    """Stores written before held the curves as raw little-endian float32 (3, K+1)."""
    a = np.arange(12, dtype=float).reshape(3, 4) / 7
    old = decode_curves(a.astype("<f4").tobytes())
    np.testing.assert_allclose(old["crb"], a[2], rtol=1e-6)


def test_a_montecarlo_imports_its_outputs_modules_while_its_last_runs_run(tmp_path):
    """With 2 jobs the plot's modules (matplotlib) are imported once fewer runs are left than
    workers (a core idle), before the last run is stored, not after it: a fresh interpreter
    records at each stored run whether they are loaded; the outputs are those of 1 job."""
    code = (
        "import sys; from pathlib import Path; from lmswarm.config import Scenario; "
        "from lmswarm.experiments.montecarlo import run_montecarlo; "
        "sc = Scenario().replace(filter={'particles': 60}, planner={'plan_particles': 30}, "
        "scenario={'n_steps': 5, 'agents': 2}); seen = []; "
        "f = lambda d, n: seen.append('lmswarm.viz.plots' in sys.modules); "
        f"run_montecarlo(sc, 3, 4, 2, Path({str(tmp_path / 'two')!r}), quiet=True, "
        "on_progress=f); print(seen)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    assert out.stdout.split()[-3:] == ["[False,", "True,", "True]"]
    run_montecarlo(SMALL, 3, 4, 1, tmp_path / "one", quiet=True)
    assert rows(tmp_path / "two") == rows(tmp_path / "one")
