"""The radio plane on a session of its own, what each plane carries, and a world that never
races ahead of absent agents: real processes and Zenoh sessions on 127.0.0.1."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from agents.commands import CLI
from agents.world_proc import format_planes
from tests.test_swarm import Swarm

pytestmark = pytest.mark.zenoh
ARGS = ["--steps", "8", "--particles", "60", "--seed", "0"]


def _run(out: Path, *flags: str) -> tuple[subprocess.CompletedProcess, dict]:
    """``lmswarm swarm`` of 3 agents (``ARGS``) with ``flags`` into ``out``: the finished
    process (exit 0) and its summary."""
    r = subprocess.run(
        [*CLI, "swarm", "--agents", "3", *ARGS, *flags, "--quiet", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    return r, json.loads((out / "summary.json").read_text())


def _swarm(tmp_path, radio: str) -> dict:
    r, s = _run(tmp_path / radio, "--radio", radio)
    assert s["status"] == "completed" and math.isfinite(s["rmse"])
    assert "per agent and tick: " in r.stdout
    return s


def test_a_tcp_radio_plane_is_counted_apart_from_the_control_plane(tmp_path):
    """--radio tcp: the Psi packets go over their own sessions; each plane's TCP payload is
    counted (the kernel's, per socket), and the radio plane's is above the Psi payload (the
    same packet goes to every peer, framed) but far below the control plane's."""
    pl = _swarm(tmp_path, "tcp")["planes"]
    radio, control = pl["radio"], pl["control"]
    assert radio["counted_on_wire"] and control["counted_on_wire"]
    assert radio["app_messages"] >= 3 * 9  # every agent's packet of every tick
    assert radio["app_bytes"] == pl["psi_bytes"] > 0
    assert pl["psi_bytes"] < radio["wire_bytes_sent"] < control["wire_bytes_sent"]
    assert pl["world_wire"]["bytes_sent"] > 0
    assert "radio" in format_planes(pl)


def test_a_udp_radio_plane_runs_and_says_what_it_cannot_count(tmp_path):
    s = _swarm(tmp_path, "udp")
    pl = s["planes"]
    assert not pl["radio"]["counted_on_wire"] and pl["radio"]["app_messages"] >= 3 * 9
    assert pl["control"]["counted_on_wire"]
    assert "not counted on the wire (UDP)" in format_planes(pl)


def test_the_shared_plane_is_counted_as_one(tmp_path):
    pl = _swarm(tmp_path, "shared")["planes"]
    assert pl["shared"]["wire_bytes_sent"] > 0 and "control" in pl and "radio" in pl
    assert pl["radio"]["app_bytes"] == pl["psi_bytes"]


@pytest.mark.slow
def test_the_world_never_races_when_no_agent_is_present(tmp_path):
    """Every agent stopped (SIGSTOP) mid-run: the world times them out, then waits with no
    agent present (it used to run the remaining ticks in no time and call the run complete)
    and aborts after --wait s (15 here), exit 1, the absences recorded."""
    log = tmp_path / "ticks"
    sw = Swarm(
        tmp_path,
        2,
        ["--steps", "200", "--particles", "60"],
        "norace",
        world_opts={"tick_timeout": 1.0, "wait": 15.0, "tick_log": log},
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and sw.world.poll() is None:
            if log.exists() and len(log.read_text().split()) >= 3:  # it is ticking
                break
            time.sleep(0.1)
        for a in sw.agents:
            a.send_signal(signal.SIGSTOP)
        rc, _, err = sw.wait(90)
        for a in sw.agents:
            a.send_signal(signal.SIGCONT)
        s = json.loads((sw.out / "summary.json").read_text())
    finally:
        sw.stop()
    assert rc == 1, err
    assert s["status"] == "aborted" and "no agent present" in s["reason"], s["reason"]
    assert set(s["absent_agents"]) == {"0", "1"}
    k = s["absent_agents"]["0"][0]["from_tick"]
    assert 0 < k < 200  # it stopped where the agents did, not at the end
    assert "nan" not in err.lower().replace("nonce", "")


def test_no_zenoh_tcp_link_lingers_on_close():
    """Zenoh 1.10 sets SO_LINGER 10 s on its TCP links, so the close of a link to a peer
    behind a partition blocked one of its two RX threads until the link came back (two such
    peers: no message from anyone was received). The world's and the agents' LingerOff turns
    it off on every TCP socket of the process as it appears, links made later included."""
    import os
    import socket
    import struct

    import zenoh

    from agents.commands import free_ports
    from agents.linger import LingerOff, clear_linger
    from agents.zconf import make_config

    def lingering() -> list[int]:
        out = []
        for fd in os.listdir("/proc/self/fd"):
            try:
                s = socket.socket(fileno=os.dup(int(fd)))
            except OSError:
                continue
            with s:
                if s.type == socket.SOCK_STREAM and s.family == socket.AF_INET:
                    opt = s.getsockopt(socket.SOL_SOCKET, socket.SO_LINGER, 8)
                    if struct.unpack("ii", opt)[0]:
                        out.append(int(fd))
        return out

    p1, p2, p3 = free_ports(3)
    ep1 = f"tcp/127.0.0.1:{p1}"
    with (
        zenoh.open(make_config([ep1])),
        zenoh.open(make_config([f"tcp/127.0.0.1:{p2}"], [ep1])),
    ):
        deadline = time.monotonic() + 5
        while len(lingering()) < 2 and time.monotonic() < deadline:  # both ends of the link
            time.sleep(0.02)
        assert len(lingering()) >= 2  # Zenoh's own setting, which this guards against
        assert clear_linger() >= 2 and not lingering()
        with (
            LingerOff(period_s=0.02) as guard,  # a link made while it runs
            zenoh.open(make_config([f"tcp/127.0.0.1:{p3}"], [ep1])),
        ):
            deadline = time.monotonic() + 5
            while guard.changed < 2 and time.monotonic() < deadline:
                time.sleep(0.02)
            assert guard.changed >= 2 and not lingering()


def _child(launcher: int, role: str, timeout: float = 60.0) -> tuple[int, list[str]]:
    """The pid and command line of the launcher's child ``role`` (``world`` or ``agent N``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError, ValueError, IndexError):
            for pid in Path(f"/proc/{launcher}/task/{launcher}/children").read_text().split():
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
                kind, _, i = role.partition(" ")
                if kind in argv and (not i or argv[argv.index("--id") + 1] == i):
                    return int(pid), argv
        time.sleep(0.05)
    raise AssertionError(f"no {role} among the launcher's children")


@pytest.mark.slow
def test_a_killed_agent_is_not_waited_for_when_the_launcher_knows(tmp_path):
    """lmswarm swarm, agent 1 SIGKILLed at tick 5 (a real process): the launcher tells the
    world (an authenticated Exited on the control plane), so the last tick does not wait
    --wait (60 s here) for it: the run ends at once, the others finished, the exit recorded."""
    import zenoh

    from agents import protocol as P
    from agents.zconf import make_config

    out = tmp_path / "out"
    argv = [*CLI, "swarm", "--agents", "3", "--steps", "30", "--particles", "60", "--seed", "0"]
    argv += ["--swarm", "killed", "--wait", "60", "--quiet", "--out", str(out)]
    seen = threading.Event()

    def on_tick(sample) -> None:
        if P.Sealer(None).read(sample.payload.to_bytes(), (P.Tick,)).k >= 5:
            seen.set()

    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as p:
        try:
            _, world = _child(p.pid, "world")
            victim, _ = _child(p.pid, "agent 1")
            ep = world[world.index("--listen") + 1]
            with zenoh.open(make_config(connect=[ep])) as obs:
                sub = obs.declare_subscriber(P.key("killed", "tick"), on_tick)
                assert seen.wait(90), "the swarm never reached tick 5"
                sub.undeclare()
            os.kill(victim, signal.SIGKILL)
            t_kill = time.monotonic()
            _, err = p.communicate(timeout=120)
        finally:
            if p.poll() is None:
                p.kill()
    assert time.monotonic() - t_kill < 30, err  # not the 60 s wait
    assert p.returncode == 1, err  # an agent failed: the launcher says so
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["finished_agents"] == [0, 2], err
    assert s["exited_agents"]["1"]["code"] == 128 + signal.SIGKILL, err
    assert s["last_tick_wait"].get("ended") in (None, "exited"), s["last_tick_wait"]
    assert "exited agents" in err or "exited" in err


@pytest.mark.parametrize("command", ["world", "agent", "swarm"])
@pytest.mark.parametrize("lease", ["0", "nan", "601", "-1"])
def test_a_bad_lease_is_one_line_and_exit_2(command, lease):
    argv = [*CLI, command, "--agents", "2", "--lease", lease, "--insecure"]
    argv += ["--id", "0"] if command == "agent" else []
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        "lmswarm: error: --lease must be a number of seconds in [0.1, 600]"
    ]


def test_the_barrier_timeout_is_never_shorter_than_two_leases():
    from agents.world_proc import barrier_timeout

    assert barrier_timeout([0.1] * 5, None) == 2.0  # the floor at the default 1 s lease
    assert barrier_timeout([0.1] * 5, None, lease_s=5.0) == 10.0
    assert barrier_timeout([3.0] * 5, None, lease_s=5.0) == 30.0  # 10 median ticks
    assert barrier_timeout([], None, lease_s=20.0) == 40.0  # before any tick: 30 s or more
    assert barrier_timeout([3.0], 1.5, lease_s=5.0) == 1.5  # --tick-timeout wins


def test_a_final_cloud_in_pieces_is_the_cloud_and_each_piece_is_a_small_message():
    import numpy as np

    from agents import protocol as P

    rng = np.random.default_rng(0)
    N = 200
    X, W = rng.normal(size=(N, 3)), rng.random(N)
    pieces = P.cloud_pieces(X.tobytes(), W.tobytes())
    assert len(pieces) == -(-N // P.CLOUD_PIECE) == 7
    assert b"".join(x for x, _ in pieces) == X.tobytes()
    assert b"".join(w for _, w in pieces) == W.tobytes()
    seal = P.Sealer(b"k" * 32, b"n" * 16)
    ke = "lmswarm/s/seeker/3"
    sizes = []
    for j, (x, w) in enumerate(pieces):
        data = seal.seal(ke, P.Cloud(3, j, len(pieces), x, w))
        sizes.append(len(data))
        assert seal.open(ke, data, (P.Cloud,)) == P.Cloud(3, j, len(pieces), x, w)
    assert max(sizes) <= 1100  # about 1.1 KB: two agents' pieces fit a 4 kB tbf bucket
    got = seal.seal(ke, P.Got(3, 6, True))
    assert seal.open(ke, got, (P.Got,)) == P.Got(3, 6, True)


def test_a_swarm_at_a_longer_lease_ends_with_every_final_cloud(tmp_path):
    """--lease reaches the world and the agents (lmswarm swarm passes it on); the final clouds
    come in pieces (60 particles: 2 per agent), whole, and the result holds them."""
    import numpy as np

    out = tmp_path / "lease"
    _, s = _run(out, "--lease", "3")
    assert s["status"] == "completed" and s["reason"] == "" and s["unfinished_agents"] == []
    assert s["cloud_wait"]["missing"] == [] and s["cloud_pieces"] == 3 * 2
    with np.load(out / "result.npz") as z:
        assert np.isfinite(z["particles"]).all() and np.allclose(z["weights"].sum(axis=1), 1)


class _NoSession:
    """Enough of a Zenoh session for a WorldProcess whose events a test feeds by hand."""

    def __getattr__(self, name):
        return lambda *a, **k: _NoSession()


def test_a_run_without_an_agents_final_report_or_cloud_says_so():
    """The world's books at the end: agent 1's final Report never came (not in the metrics),
    agent 2's came but its cloud never came whole; agent 0 sent both. The run completes with
    a reason that names them, and the summary lists them; agent 0's cloud is the one sent."""
    import numpy as np

    from agents import protocol as P
    from agents.world_proc import WorldProcess, _Run, format_run_counters
    from lmswarm.config import Scenario

    K, N = 3, 40
    sc = Scenario().replace(scenario={"agents": 3, "n_steps": K}, filter={"particles": N})
    w = WorldProcess(_NoSession(), sc, 0, 3, "s", None)
    run = _Run(w, "barrier", 1.0, None)
    run.k, run.alive, run.durations = K, {0, 1, 2}, [0.01] * 5
    rng = np.random.default_rng(1)
    X, W = rng.normal(size=(N, 3)), np.full(N, 1 / N)
    for i in (0, 2):
        rep = P.Report(
            i=i,
            k=K,
            state=(0.0, 0.0, 0.0, 200.0),
            outcome=-1,
            plan=(),
            decision_s=0.0,
            fuse_s=(0.0, 0.0),
            timing=(0.0,) * 6,
            est=(1.0, 2.0),
            cov=(1.0, 0.0, 0.0, 1.0),
            links=(),
            counters=(),
        )
        ke = P.key("s", "report", i)
        w.final_reports.add(i)  # as the report's Zenoh callback does
        run._report(ke, w.seal.seal(ke, rep))
    pieces = P.cloud_pieces(X.tobytes(), W.tobytes())
    for j, (x, wb) in enumerate(pieces):
        run._cloud(P.Cloud(0, j, len(pieces), x, wb))
    run._cloud(P.Cloud(2, 0, len(pieces), *pieces[0]))  # agent 2: one piece, never the rest
    run._wait_clouds()  # gives up on agent 2 after a barrier timeout without a piece (2 s)
    res = run.result()
    s = res.summary()
    assert res.status == "completed"
    assert res.reason == (
        "no final report from agents [1]: the metrics are over [0, 2] only; no whole final "
        "cloud (particles) from agents [2]"
    )
    assert s["unfinished_agents"] == [1] and s["cloud_wait"]["missing"] == [2]
    assert np.array_equal(res.particles[0], X) and np.array_equal(res.weights[0], W)
    assert np.isnan(res.particles[2]).all()
    assert "no whole final cloud from agents [2]" in format_run_counters(s)
