"""Command line: outputs, and one clear line (exit 2) for every user mistake."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.launcher import process_alive
from lmswarm import config
from lmswarm.cli import flags, main, make_parser
from lmswarm.experiments.store import Store
from lmswarm.sim.record import AGGREGATE_KEYS

FAST = ["--particles", "60", "--steps", "4", "--quiet"]


def test_simulate_writes_summary_results_and_plot(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate", *FAST, "--seed", "3", "--out", str(out), "--plot"]) == 0
    text = capsys.readouterr().out
    assert "final RMSE" in text and "sqrt(CRB)" in text
    s = json.loads((out / "summary.json").read_text())
    for k in AGGREGATE_KEYS:
        assert k in s
    assert s["runs"] == 1 and s["particles"] == 60
    assert (out / "fig2.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "result.npz").stat().st_size > 0


def test_montecarlo_prints_table_row_beside_paper(tmp_path, capsys):
    out = tmp_path / "mc"
    assert (
        main(
            [
                "montecarlo",
                *FAST,
                "--runs",
                "2",
                "--jobs",
                "1",
                "--out",
                str(out),
                "--method",
                "random",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "lmswarm random" in text and "paper random" in text and "557.58" in text
    assert json.loads((out / "summary.json").read_text())["runs"] == 2


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ("[seeker]\nfoo = 1\n", "seeker.foo"),
        ("[nope]\na = 1\n", "[nope]"),
        ("[quantizer]\nbits = 9\n", "quantizer.bits"),
        ("[filter]\nparticles = 'many'\n", "filter.particles"),
        ("[scenario\n", "not valid TOML"),
    ],
)
def test_bad_scenario_file_is_one_line(tmp_path, capsys, toml, needle):
    p = tmp_path / "s.toml"
    p.write_text(toml)
    assert main(["simulate", "--scenario", str(p), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and err.startswith("lmswarm: error:")


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "--particles", "3"],
        ["simulate", "--scenario", "/no/such/file.toml"],
        ["montecarlo", "--runs", "0"],
        ["simulate", "--agents", "0"],
    ],
)
def test_bad_values_are_one_line(args, capsys):
    assert main([*args, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lmswarm: error:") and len(err.splitlines()) == 1


@pytest.mark.parametrize("module", ["lmswarm.cli", "lmswarm"])
def test_console_script_bad_option_has_no_traceback(module):
    r = subprocess.run(
        [sys.executable, "-m", module, "simulate", "--method", "bogus"],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "invalid choice" in r.stderr


def test_reader_closing_the_pipe_is_no_traceback():
    """`lmswarm simulate | head -1`: the reader leaves after the first line."""
    p = subprocess.Popen(
        [sys.executable, "-m", "lmswarm.cli", "simulate", "--steps", "2", "--particles", "20"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline().startswith("lmswarm simulate:")
    p.stdout.close()  # like head(1) exiting
    with p.stderr:
        err = p.stderr.read()
    assert p.wait(timeout=60) == 141
    assert "Traceback" not in err


def test_study_run_and_report(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(
        '[study]\nname = "t"\nseed = 1\nreplicates = 2\n'
        "[base.scenario]\nagents = 2\nn_steps = 4\n[base.filter]\nparticles = 40\n"
        "[base.planner]\nplan_particles = 20\n[grid]\nloss = [0.0, 0.5]\n"
    )
    out = tmp_path / "o"
    assert main(["study", "run", str(study), "--jobs", "1", "--out", str(out), "--quiet"]) == 0
    assert main(["study", "report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| loss |" in text and "perfect" in text and "alone" in text
    assert (out / "loss.png").read_bytes()[:4] == b"\x89PNG" and "![loss](loss.png)" in text
    study.write_text('[study]\nname = "t"\nbogus = 1\n')
    assert main(["study", "run", str(study), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "bogus" in err and len(err.splitlines()) == 1


def test_edited_netem_file_reruns_instead_of_resuming(tmp_path, capsys):
    """The run made with loss = 0 is not reused once the file says loss = 0.9."""
    net = tmp_path / "n.toml"
    net.write_text("[netem.link]\nloss = 0.0\n")
    out = tmp_path / "mc"
    args = ["montecarlo", *FAST, "--agents", "2", "--runs", "1", "--jobs", "1"]
    args += ["--netem", str(net), "--out", str(out)]
    assert main(args) == 0
    assert json.loads((out / "summary.json").read_text())["links"]["lost"] == 0
    assert main(args) == 0
    assert json.loads((out / "summary.json").read_text())["resumed"] == 1  # unchanged: resumed
    net.write_text("[netem.link]\nloss = 0.9\n")
    assert main(args) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed"] == 0 and s["links"]["lost"] > 0
    assert "(0 resumed)" in capsys.readouterr().out


def test_runs_of_other_code_are_refused_in_one_line(tmp_path, capsys):
    out = tmp_path / "mc"
    args = ["montecarlo", *FAST, "--agents", "2", "--runs", "1", "--jobs", "1", "--out", str(out)]
    assert main(args) == 0
    with Store(out) as st:  # as left by another lmswarm
        st.set_meta("code", "0123456789abcdef")
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "other lmswarm code" in err and len(err.splitlines()) == 1


def test_joint_coordination_of_four_agents_is_one_line(capsys):
    assert main(["simulate", "--coordination", "joint", *FAST]) == 2
    err = capsys.readouterr().err.strip()
    assert "joint_max_candidates" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "command",
    [
        ["simulate"],
        ["montecarlo", "--runs", "1"],
        ["table2", "--runs", "1"],
        ["swarm"],
        ["world"],
        ["agent", "--id", "0"],
    ],
)
def test_negative_seed_is_one_line_in_every_command(command, capsys):
    assert main([*command, "--seed", "-1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "lmswarm: error: --seed must be an integer >= 0, not -1"


SCENARIO_COMMANDS = (
    ["simulate"],
    ["montecarlo"],
    ["table2"],
    ["swarm"],
    ["world"],
    ["agent", "--id", "0"],
)


def test_every_flag_row_sets_a_scenario_value_and_reaches_every_command():
    """One table: each row names a real section.key, and every scenario command parses it."""
    ap = make_parser()
    for f in flags.FLAGS:
        if f.target is not None:
            section, key = f.target
            assert key in {x.name for x in dataclasses.fields(config.SECTIONS[section])}
        for cmd in SCENARIO_COMMANDS:
            value = f.choices[-1] if f.choices else "1" if f.type in (int, float) else "x"
            assert getattr(ap.parse_args([*cmd, f.flag, value]), f.dest) == f.type(value)
    by_flag = {f.flag: f for f in flags.FLAGS}
    assert by_flag["--method"].choices is config.METHODS  # choices are config's, not copies
    assert by_flag["--coordination"].choices is config.COORDINATION


def test_child_command_line_rebuilds_the_same_scenario():
    """What the swarm launcher passes to its children: the set flags, which parse back to the
    same scenario (floats exactly) and the same command line."""
    ap = make_parser()
    given = ["--seed", "7", "--method", "iekf", "--coordination", "independent"]
    given += ["--particles", "33", "--agents", "3", "--steps", "5", "--horizon", "2"]
    given += ["--fov", "47.1234567890123", "--bits", "3", "--netem", "bursty", "--window", "2"]
    a = ap.parse_args(["swarm", *given])
    child = flags.argv(a)
    assert sorted(zip(child[::2], child[1::2], strict=True)) == sorted(
        zip(given[::2], given[1::2], strict=True)
    )
    b = ap.parse_args(["agent", "--id", "1", *child])
    assert flags.scenario_from_args(b) == flags.scenario_from_args(a)
    assert flags.scenario_from_args(b).seeker.fov_deg == 47.1234567890123
    assert flags.argv(b) == child
    assert flags.argv(ap.parse_args(["swarm"])) == ["--seed", "0"]  # unset flags stay unset


def _children(pid: int) -> set[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return set()
    return {int(c) for c in text.split()}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stopped_montecarlo_leaves_no_workers(tmp_path, sig):
    """SIGTERM or Ctrl-C to `lmswarm montecarlo --jobs 2` mid-run: one line, and its pool
    workers end with it (they used to keep running, orphaned, after a SIGTERM)."""
    p = subprocess.Popen(
        [sys.executable, "-m", "lmswarm.cli", "montecarlo", "--runs", "8", "--jobs", "2"]
        + ["--steps", "60", "--quiet", "--out", str(tmp_path / "mc")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        end = time.monotonic() + 60
        while len(kids := _children(p.pid)) < 2 and time.monotonic() < end:
            time.sleep(0.05)
        assert len(kids) >= 2, "the pool never started"
        time.sleep(0.5)  # the workers are running their first task
        p.send_signal(sig)
        with p.stderr:
            err = p.stderr.read()
        assert p.wait(timeout=30) != 0
    finally:
        p.kill()
    end = time.monotonic() + 10
    while any(process_alive(k) for k in kids) and time.monotonic() < end:
        time.sleep(0.05)
    assert not any(process_alive(k) for k in kids), "orphaned workers"
    assert "Traceback" not in err and "interrupted" in err
