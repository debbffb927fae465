"""The emulation-against-real study's driver (benchmarks/radio_emulation.py): its report of
runs with known outcomes (the runs themselves take minutes and namespaces: the study)."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import radio_emulation as study


def _run(arm: str, seed: int, final: float, missed: int) -> dict:
    curve = np.linspace(300.0, final, study.STEPS + 1)  # within 10 from the step it reaches 10
    rec = {"arm": arm, "rate_bps": 1000.0, "seed": seed, "status": "completed"}
    rec |= {"emulated_rate_bps": 1000.0 if arm == "sim" else None, "rmse_curve": list(curve)}
    rec |= {"missed_measurements": [missed] * 4, "missed_plans": [0, 1, 2, 3], "tick_ms": 2000.0}
    rec |= {"links": {"late": 8, "queue_dropped": 4}, "psi_bytes": 39 * 4 * 101}
    if arm == "tcp":
        rec["veth"] = {"radio": {"tx_bytes": 2 * 101 * 500}, "control": {"tx_bytes": 0}}
    return rec


def test_the_report_pairs_the_arms_by_seed(tmp_path):
    runs = [_run("sim", s, 2.0 + s, 30) for s in range(3)]
    runs += [_run("tcp", s, 3.0 + s, 150) for s in range(3)]  # 1 unit worse, half the packets
    runs.append({"arm": "udp", "rate_bps": 1000.0, "seed": 0, "status": "aborted"})
    (tmp_path / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in runs))
    study.cmd_report(argparse.Namespace(out=tmp_path, to=tmp_path / "rep"))
    with (tmp_path / "rep" / "replicates.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["arm"], r["seed"]) for r in rows][:4] == [
        ("sim", "0"),
        ("sim", "1"),
        ("sim", "2"),
        ("tcp", "0"),
    ]
    tcp = [r for r in rows if r["arm"] == "tcp"]
    assert float(tcp[0]["delivered_share"]) == pytest.approx(0.5)  # 150 of 300 missed
    assert float(tcp[0]["radio_veth_tx_B_per_agent_tick"]) == 500.0
    assert rows[-1]["status"] == "aborted" and rows[-1]["final_rmse"] == "nan"
    tables = (tmp_path / "rep" / "tables.md").read_text()
    assert "| tcp | sim | 1000 | 3 | 1 [1, 1] | 1 (1 to 1) | -40 [-40, -40] |" in tables
    assert (tmp_path / "rep" / "rmse.png").stat().st_size > 0


def test_the_overhead_factor_is_the_real_air_time_over_the_emulated():
    # 2 agents share the real cap, each 67 B a tick on it: as much as one emulated packet each
    assert study.overhead_factor(study.PSI_BYTES + study.OVERHEAD) == pytest.approx(2.0)


def test_a_run_done_again_replaces_the_first(tmp_path):
    first = {"arm": "tcp", "rate_bps": 1000.0, "seed": 0, "status": "error", "reason": "x"}
    runs = [first, _run("tcp", 0, 3.0, 150)]
    (tmp_path / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in runs))
    study.cmd_report(argparse.Namespace(out=tmp_path, to=tmp_path / "rep"))
    with (tmp_path / "rep" / "replicates.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["arm"], r["status"]) for r in rows] == [("tcp", "completed")]
