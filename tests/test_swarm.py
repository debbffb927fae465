"""The real swarm: world and agent processes over Zenoh on 127.0.0.1 (no mocks)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from agents import protocol as P
from agents.commands import CLI, agent_cmd, free_ports, loopback, world_cmd
from agents.keys import write_key_file
from agents.launcher import process_alive
from agents.world_proc import format_run_counters
from agents.zconf import make_config
from lmswarm.config import Scenario
from lmswarm.sim.simulator import simulate
from lmswarm.wire.codec import Codec
from lmswarm.wire.packets import Psi

pytestmark = pytest.mark.zenoh
FAST = ["--particles", "60", "--quiet"]


def _children_of(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d.name))
    return kids


class Swarm:
    """World and agents started by hand, so a test can stall or kill one; all stopped at the
    end. ``key`` None runs ``--insecure``, else the key is written to a mode-600 file;
    ``tls_dir`` (the run's certificates) runs the hardened profile over tls/ endpoints."""

    def __init__(
        self,
        tmp: Path,
        n: int,
        args: list[str],
        swarm: str,
        start: bool = True,
        key: bytes | None = b"test swarm key 0123456789",
        world_opts: dict | None = None,
        tls_dir: Path | None = None,
    ):
        self.n, self.args, self.swarm = n, ["--agents", str(n), *args], swarm
        self.wiring = loopback(n, "tls" if tls_dir else "tcp")
        self.ep = [self.wiring.world, *self.wiring.agents]
        tmp.mkdir(parents=True, exist_ok=True)
        self.out = tmp / "out"
        self.key = key
        self.auth: dict = {"insecure": True}
        if key is not None:
            kf = tmp / f"{swarm}.key"
            write_key_file(kf, key)
            self.auth = {"key_file": kf, "hardened": tls_dir is not None, "tls_dir": tls_dir}
        self.errs = [tmp / f"{swarm}-agent{i}.err" for i in range(n)]
        self.world = subprocess.Popen(
            world_cmd(
                self.wiring,
                swarm,
                self.args,
                out=self.out,
                **self.auth,
                **(world_opts or {}),
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.agents: list[subprocess.Popen] = []
        self._files: list = []
        if start:
            self.start_agents()

    def start_agents(self) -> None:
        """Spawn the agents; the world ticks once they are all alive, so an observer
        subscribed before this call sees every tick."""
        for i in range(self.n):
            f = self.errs[i].open("w")
            self._files.append(f)
            self.agents.append(
                subprocess.Popen(
                    agent_cmd(self.wiring, i, self.swarm, self.args, **self.auth),
                    stdout=subprocess.DEVNULL,
                    stderr=f,
                )
            )

    def agent_errors(self) -> str:
        return "\n".join(
            f"agent {i}: {e.read_text()}" for i, e in enumerate(self.errs) if e.exists()
        )

    def wait(self, timeout: float = 90) -> tuple[int, str, str]:
        try:
            out, err = self.world.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.world.kill()
            out, err = self.world.communicate()
            raise AssertionError(f"the world hung: {err}\n{self.agent_errors()}") from None
        return self.world.returncode, out, err + self.agent_errors()

    def stop(self) -> None:
        for p in [self.world, *self.agents]:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
            for s in (p.stdout, p.stderr):
                if s:
                    s.close()
        for f in self._files:
            f.close()


@pytest.fixture
def swarm_factory(tmp_path):
    made = []

    def make(n, args, name, start=True, **kw):
        s = Swarm(tmp_path, n, args, name, start, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.stop()


def _observer(endpoint: str):
    import zenoh

    return zenoh.open(make_config(connect=[endpoint]))


def test_swarm_over_zenoh_equals_the_simulator(tmp_path):
    """perfect links + barrier pacing: identical trajectories and estimates."""
    out = tmp_path / "sw"
    r = subprocess.run(
        [*CLI, "swarm", "--agents", "3", "--steps", "6", *FAST, "--seed", "2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "final RMSE" in r.stdout
    assert "a hop between planners" in r.stdout  # the critical path line of a barrier run
    sim = simulate(
        Scenario().replace(scenario={"agents": 3, "n_steps": 6}, filter={"particles": 60}), 2
    )
    with np.load(out / "result.npz") as z:
        for k in ("states", "est", "cov", "plans", "outcomes", "particles"):
            np.testing.assert_array_equal(z[k], getattr(sim, k), err_msg=k)
        # normalized weights are recomputed in each process; SIMD sums may differ by an ulp
        np.testing.assert_allclose(z["weights"], sim.weights, rtol=1e-12)
    s = json.loads((out / "summary.json").read_text())
    assert s["links"]["lost"] == 0 and s["missed_plans"] == [0, 0, 0]


def test_agent_killed_mid_run_the_rest_finish(swarm_factory):
    """Started by hand (no launcher to say it exited): the last tick waits --wait s for the
    killed agent, as for one cut off, and the summary says so."""
    sw = swarm_factory(
        3, ["--steps", "40", *FAST], "killtest", start=False, world_opts={"wait": 15.0}
    )
    ticks = []
    seen = threading.Event()

    def on_tick(sample):
        k = P.Sealer(None).read(sample.payload.to_bytes(), (P.Tick,)).k
        ticks.append(k)
        if k >= 5:
            seen.set()

    with _observer(sw.ep[0]) as obs:
        sub = obs.declare_subscriber(P.key(sw.swarm, "tick"), on_tick)
        sw.start_agents()  # only now: a short run cannot end before the observer listens
        assert seen.wait(60), "the swarm never reached tick 5"
        sw.agents[1].send_signal(signal.SIGKILL)
        rc, _, err = sw.wait()
        sub.undeclare()
    assert rc == 0, err
    assert "agent 1 lost" in err
    s = json.loads((sw.out / "summary.json").read_text())
    lost = s["lost_agents"]["1"]
    assert lost["tick"] >= 5
    lw = s["last_tick_wait"]
    assert lw["ended"] == "timeout" and lw["not_back"] == [1] and lw["waited_s"] >= 15, lw
    assert "s for agents [1], who never came back" in format_run_counters(s)
    with np.load(sw.out / "result.npz") as z:
        assert np.isfinite(z["est"][-1, [0, 2]]).all()  # the others finished
        assert np.isnan(z["est"][-1, 1]).all()


def test_garbage_and_forged_packets_are_rejected(swarm_factory):
    sw = swarm_factory(2, ["--steps", "30", *FAST], "forgetest", start=False)
    forged_wrong_key = Codec(16, b"not the key")
    forged_no_key = Codec(16)
    started = threading.Event()

    def on_tick(sample):
        started.set()

    with _observer(sw.ep[0]) as obs:
        sub = obs.declare_subscriber(P.key(sw.swarm, "tick"), on_tick)
        sw.start_agents()
        assert started.wait(60)
        pubs = [obs.declare_publisher(P.key(sw.swarm, "psi", j)) for j in (0, 1, 9)]
        rng = np.random.default_rng(0)
        for n in range(40):
            for pub in pubs:
                pub.put(rng.bytes(int(rng.integers(0, 80))))
                psi = Psi(0, n, 5, (1.0, 2.0, 0.0, 100.0), (0, 0, 0))
                pub.put(forged_wrong_key.encode(psi))
                pub.put(forged_no_key.encode(psi))
            time.sleep(0.01)
        rc, out, err = sw.wait()
        for pub in pubs:
            pub.undeclare()
        sub.undeclare()
    assert rc == 0, err
    s = json.loads((sw.out / "summary.json").read_text())
    assert min(s["rejected"]) > 0  # both agents counted rejects and kept going
    assert "rejected packets per agent" in out


def test_world_reports_agents_that_never_appear(tmp_path):
    port = free_ports(1)[0]
    r = subprocess.run(
        [
            *CLI,
            "world",
            "--agents",
            "2",
            "--wait",
            "1",
            "--quiet",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--swarm",
            "nobody",
            "--insecure",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 1
    assert "agents never appeared" in r.stderr and "Traceback" not in r.stderr


def test_ctrl_c_to_the_process_group_is_one_line_leaves_no_process_and_writes(tmp_path):
    """SIGINT to the whole group, as a terminal's Ctrl-C: the launcher says one line, no
    child prints anything, the world writes its results (status interrupted), no orphans."""
    out = tmp_path / "o"
    p = subprocess.Popen(
        [*CLI, "swarm", "--agents", "2", "--steps", "500", *FAST, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 30
        kids: list[int] = []
        while time.monotonic() < deadline and len(kids) < 3:
            kids = _children_of(p.pid)
            time.sleep(0.1)
        assert len(kids) == 3, "world and 2 agents should be running"
        time.sleep(3.0)  # let them connect and start ticking
        os.killpg(p.pid, signal.SIGINT)
        rc = p.wait(timeout=30)
        err = p.stderr.read()
        assert rc == 130
        assert err.strip().splitlines() == [
            f"lmswarm swarm: interrupted; the world writes what it has to {out}"
        ], err
        time.sleep(0.2)
        assert not [k for k in kids if process_alive(k)], "children left behind"
        s = json.loads((out / "summary.json").read_text())
        assert s["status"] == "interrupted" and s["reason"].startswith("interrupted at tick")
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stderr.close()


def test_realtime_pacing_keeps_the_period(tmp_path):
    out = tmp_path / "rt"
    t0 = time.monotonic()
    r = subprocess.run(
        [
            *CLI,
            "swarm",
            "--agents",
            "2",
            "--steps",
            "8",
            *FAST,
            "--pace",
            "realtime",
            "--period",
            "0.3",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    # 8 ticks of 0.3 s, then the last one, which ends when its reports (the beliefs) are in
    assert 8 * 0.3 - 0.05 <= s["wall_s"] <= 9 * 0.3 + 2.0
    assert time.monotonic() - t0 < 60
    with np.load(out / "result.npz") as z:
        assert np.isfinite(z["est"][-1]).all()


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["swarm", "--seed", "-1"], "--seed must be an integer >= 0"),
        (["swarm", "--swarm", ""], "--swarm: swarm name ''"),
        (["swarm", "--swarm", "a/b"], "--swarm: swarm name 'a/b'"),
        (["swarm", "--swarm", "*"], "--swarm: swarm name '*'"),
        (["world", "--insecure", "--swarm", "x$"], "--swarm: swarm name 'x$'"),
        (["swarm", "--period", "0"], "--period must be a finite number > 0"),
        (["swarm", "--period", "nan"], "--period must be a finite number > 0"),
        (["swarm", "--wait", "-1"], "--wait must be a finite number >= 0"),
        (["agent", "--id", "0", "--insecure", "--connect-timeout", "0"], "--connect-timeout"),
        (["world"], "no swarm key: give --key-file FILE"),
        (["agent", "--id", "0"], "no swarm key"),
        (["swarm", "--insecure", "--key-file", "k"], "exclude each other"),
    ],
)
def test_bad_runtime_input_is_one_line_and_exit_2(argv, says, capsys):
    from lmswarm.cli import main

    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1, err


def test_key_file_must_be_private_and_long_enough(tmp_path, capsys):
    from lmswarm.cli import main

    kf = tmp_path / "k"
    kf.write_bytes(b"x" * 32)
    kf.chmod(0o644)
    assert main(["world", "--key-file", str(kf), "--quiet"]) == 2
    assert "accessible by others: chmod 600" in capsys.readouterr().err
    kf.chmod(0o600)
    kf.write_bytes(b"short\n")
    assert main(["world", "--key-file", str(kf), "--quiet"]) == 2
    assert "at least 16 bytes" in capsys.readouterr().err


def test_agent_gives_up_on_an_endpoint_where_nothing_listens():
    port = free_ports(1)[0]
    t0 = time.monotonic()
    r = subprocess.run(
        [*CLI, "agent", "--id", "0", "--insecure", "--connect", f"tcp/127.0.0.1:{port}"]
        + ["--connect-timeout", "1", "--quiet"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 1 and time.monotonic() - t0 < 30
    assert r.stderr.strip() == (
        f"lmswarm agent 0: no world of swarm 'default' reachable at tcp/127.0.0.1:{port} after 1 s"
    )


def test_realtime_period_shorter_than_the_chain_is_said_and_the_run_ends_finite(tmp_path):
    out = tmp_path / "rt"
    r = subprocess.run(
        [*CLI, "swarm", "--agents", "3", "--steps", "10", *FAST, "--pace", "realtime"]
        + ["--period", "0.005", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    assert "is shorter than the tick's chain measured at tick" in r.stderr
    assert "Traceback" not in r.stderr and "Warning" not in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["late_ticks"] > 0 and sum(s["skipped_ticks"]) > 0
    assert np.isfinite(s["rmse"]) and np.isfinite(s["entropy"])
    assert "finished_agents" not in s  # every agent reported the last tick


def test_free_ports_are_outside_the_ephemeral_range():
    """The children's listening ports avoid the range outgoing connections take their local
    ports from (a bind(0) port could be taken by a session connecting elsewhere before the
    child listened on it: "Address already in use", seen once in CI)."""
    from pathlib import Path

    from agents.commands import EPHEMERAL

    lo, hi = (int(v) for v in Path(EPHEMERAL).read_text().split())
    ports = free_ports(50)
    assert len(set(ports)) == 50
    assert all(not lo <= p <= hi for p in ports)
