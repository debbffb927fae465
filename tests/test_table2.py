"""`lmswarm table2`: every method on the same seeds, resumable, with its table and figures."""

from __future__ import annotations

import csv

from lmswarm.cli import main

FAST = ["--particles", "60", "--steps", "4", "--quiet", "--runs", "2", "--jobs", "1"]


def test_table2_writes_table_and_figures_and_resumes(tmp_path, capsys):
    out = tmp_path / "t2"
    args = ["table2", *FAST, "--methods", "random,proposed", "--out", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "lmswarm random" in text and "paper proposed" in text and "145.42" in text
    rows = list(csv.DictReader((out / "table2.csv").read_text().splitlines()))
    assert {(r["source"], r["method"]) for r in rows} >= {
        ("lmswarm", "random"),
        ("lmswarm", "proposed"),
        ("paper", "random"),
    }
    for f in ("fig2.png", "fig3.png"):
        assert (out / f).read_bytes()[:4] == b"\x89PNG"
    first = (out / "table2.csv").read_text()
    assert main(args) == 0  # everything resumed: the same numbers
    assert (out / "table2.csv").read_text().splitlines()[1:] == first.splitlines()[1:]


def test_table2_rejects_unknown_methods(capsys):
    assert main(["table2", *FAST, "--methods", "random,bogus"]) == 2
    assert "bogus" in capsys.readouterr().err
