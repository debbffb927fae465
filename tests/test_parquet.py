"""Parquet tables of a study and a Monte Carlo, read back with pyarrow and pandas (no lmswarm
code) and compared with the study's store and the Monte Carlo's run files."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pd = pytest.importorskip("pandas")
import pyarrow.parquet as pq  # noqa: E402

from lmswarm.cli import main  # noqa: E402
from lmswarm.experiments.store import Store, decode_curves  # noqa: E402

STUDY = """
[study]
name = "tiny"
seed = 0
replicates = 3
references = ["perfect"]

[base.scenario]
n_steps = 6
agents = 2

[base.filter]
particles = 60

[grid]
loss = [0.0, 0.5]
window = [0]
"""


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    (d / "tiny.toml").write_text(STUDY)
    out = d / "out"
    assert main(["study", "run", str(d / "tiny.toml"), "--jobs", "1", "--out", str(out)]) == 0
    assert main(["study", "export", str(out)]) == 0
    return out


def test_study_replicates_equal_the_store(study):
    t = pq.read_table(study / "replicates.parquet")
    df = pd.read_parquet(study / "replicates.parquet")
    with Store(study) as s:
        rows, factors = s.rows(), s.cell_factors()
    assert t.num_rows == len(rows) == len(df) == 9
    assert t.schema.field("rmse").type == pa.float64()
    for r, (_, got) in zip(rows, df.iterrows(), strict=True):
        assert (got["cell"], got["replicate"], got["seed"]) == (
            r["cell"],
            r["replicate"],
            r["seed"],
        )
        for m in ("rmse", "entropy", "crb_sqrt", "efficiency", "bytes_per_agent_step", "wall_s"):
            want = r[m]
            assert (math.isnan(got[m]) and want is None) or got[m] == want, m
        for k, v in factors[r["cell"]].items():
            assert got[k] == v
        for k, v in json.loads(r["links_json"]).items():
            assert got[f"links_{k}"] == v
    assert set(df["study"]) == {"tiny"}


def test_study_curves_equal_the_store(study):
    df = pd.read_parquet(study / "curves.parquet")
    with Store(study) as s:
        rows = s.rows()
    assert len(df) == len(rows) * 7  # K + 1 steps each
    for r in rows:
        c = decode_curves(r["curves"])
        got = df[(df.cell == r["cell"]) & (df.replicate == r["replicate"])].sort_values("step")
        assert list(got.step) == list(range(7))
        np.testing.assert_array_equal(got.rmse.to_numpy(np.float64), c["rmse"])
        np.testing.assert_array_equal(got.crb_sqrt.to_numpy(np.float64), c["crb"])
        np.testing.assert_array_equal(got.entropy.to_numpy(np.float64), c["entropy"])


def test_pandas_one_liner_reproduces_the_report_row(study):
    """docs/data.md's one-liner: n, median and mean of the final RMSE per cell, as the
    report's table prints them (3 significant digits)."""
    table = (
        pd.read_parquet(study / "replicates.parquet")
        .groupby("cell")
        .rmse.agg(["count", "median", "mean"])
    )
    report = (study / "report.md").read_text()
    row = re.search(r"^\| 0\.5 \| 0 \| (\d+) \| ([^ |]+) \| ([^ |]+) ", report, re.M)
    assert row is not None
    n, median, mean = row.groups()
    got = table.loc["loss=0.5,window=0"]
    assert int(got["count"]) == int(n)
    assert f"{got['median']:.3g}" == median and f"{got['mean']:.3g}" == mean


def test_study_export_mistake_is_one_line(tmp_path, capsys):
    assert main(["study", "export", str(tmp_path)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_montecarlo_writes_parquet(tmp_path, capsys):
    out = tmp_path / "mc"
    args = ["--particles", "60", "--steps", "4", "--agents", "2", "--quiet", "--seed", "2"]
    assert main(["montecarlo", *args, "--runs", "3", "--jobs", "1", "--out", str(out)]) == 0
    assert "replicates.parquet" in capsys.readouterr().out
    df = pd.read_parquet(out / "replicates.parquet")
    assert list(df.replicate) == [0, 1, 2]
    csv = pd.read_csv(out / "runs.csv")
    np.testing.assert_allclose(df.rmse, csv.rmse, rtol=1e-5)  # runs.csv keeps 6 digits
    for r in range(3):
        with np.load(out / "runs" / f"run_{r:04d}.npz") as z:
            assert df.rmse[r] == z["rmse"][-1]
            c = json.loads(str(z["counters_json"]))
            assert df.links_sent[r] == c["links"]["sent"]
            cur = pq.read_table(out / "curves.parquet").to_pandas()
            cur = cur[cur.replicate == r].sort_values("step")
            np.testing.assert_array_equal(cur.rmse, z["rmse"])
            np.testing.assert_array_equal(cur.entropy, z["entropy"].mean(axis=1))
    s = json.loads((out / "summary.json").read_text())
    assert math.isclose(df.rmse.mean(), s["rmse_mean"], rel_tol=1e-12)


def test_missing_pyarrow_is_one_line(tmp_path, capsys, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_pyarrow(name, *a, **k):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    (tmp_path / "study.sqlite").write_bytes(b"")
    assert main(["study", "export", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (
        'lmswarm: error: Parquet output needs pyarrow: pip install "lmswarm[data]"\n'
    )


def test_docs_one_liner_reproduces_the_published_row(monkeypatch):
    """docs/data.md's pandas line, run as written there on the committed
    docs/studies/loss/replicates.parquet, gives the row of the committed report.md: n, the
    median and the mean of the final RMSE (3 significant digits), and the mean's Student-t
    interval from the standard error."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)
    doc = (root / "docs" / "data.md").read_text()
    lines = [ln.strip()[4:] for ln in doc.splitlines() if ln.strip().startswith(">>> pd.")]
    (line,) = [ln for ln in lines if "docs/studies/loss/replicates.parquet" in ln]
    got = eval(line, {"pd": pd})  # the documented expression itself
    cell = re.search(r'\.loc\["([^"]+)"\]', line).group(1)
    loss, window = (float(v.split("=")[1]) for v in cell.split(","))
    report = (root / "docs" / "studies" / "loss" / "report.md").read_text()
    table = report.split("## Error and time to localize")[1].split("\n## ")[0]
    rows = [ln.strip("|").split("|") for ln in table.splitlines() if ln.startswith("| ")]
    head = [h.strip() for h in rows[0]]
    row = next(
        dict(zip(head, (c.strip() for c in r), strict=True))
        for r in rows[2:]
        if r[0].strip() not in ("perfect", "alone") and (float(r[0]), float(r[1])) == (loss, window)
    )
    assert int(got["count"]) == int(row["n"]) == 20
    median = row["final RMSE median"].split(" [")[0]
    mean, interval = row["final RMSE mean"].split(" [")
    assert f"{got['median']:.3g}" == median and f"{got['mean']:.3g}" == mean
    t = 2.0930240544083087  # t(0.975, 19)
    lo, hi = got["mean"] - t * got["sem"], got["mean"] + t * got["sem"]
    assert f"{lo:.3g}, {hi:.3g}]" == interval
