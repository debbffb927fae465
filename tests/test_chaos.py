"""Fault injection: the 4-agent swarm under stalls, kills and a foreign session's traffic.

Real processes, real Zenoh on 127.0.0.1 (multicast off), and an attacker that is a foreign
Zenoh session connected to the world: it holds no swarm key. Each test asserts that the run
completes, writes its results, counts what it refused, and, for every attack the key must stop,
ends with the clean run's final RMSE (the swarm equals the simulator, so the clean RMSE is the
simulator's).
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from agents import protocol as P
from agents.agent_proc import AgentProcess
from agents.commands import free_ports
from agents.zconf import make_config
from lmswarm.config import Scenario
from lmswarm.sim.simulator import simulate
from lmswarm.wire.codec import Codec
from lmswarm.wire.packets import Psi
from netem import NetemConfig
from tests.test_swarm import Swarm

pytestmark = pytest.mark.zenoh
N = 4
FAST = ["--particles", "60", "--seed", "0", "--quiet"]
READ = P.Sealer(None)


def clean_rmse(steps: int) -> float:
    sc = Scenario().replace(scenario={"agents": N, "n_steps": steps}, filter={"particles": 60})
    return float(simulate(sc, 0).rmse[-1])


class Attacker:
    """A foreign session connected to the world; it sees ticks and can put anything."""

    def __init__(self, sw: Swarm):
        self.sw = sw
        self.s = zenoh.open(make_config(connect=[sw.wiring.world]))
        self.k = -1
        self.cond = threading.Condition()
        self.captured: list[tuple[str, bytes]] = []
        self.capture = False
        self.subs = [
            self.s.declare_subscriber(P.key(sw.swarm, "tick"), self._on_tick),
            self.s.declare_subscriber(P.key(sw.swarm, "**"), self._on_any),
        ]

    def _on_tick(self, sample) -> None:
        try:
            k = READ.read(sample.payload.to_bytes(), (P.Tick,)).k
        except P.MessageError:
            return  # our own junk comes back to us
        with self.cond:
            self.k = max(self.k, k)
            self.cond.notify_all()

    def _on_any(self, sample) -> None:
        if self.capture:
            self.captured.append((str(sample.key_expr), sample.payload.to_bytes()))

    def wait_tick(self, k: int, timeout: float = 60.0) -> None:
        with self.cond:
            ok = self.cond.wait_for(lambda: self.k >= k, timeout)
        assert ok, f"the swarm never reached tick {k}\n{self.sw.agent_errors()}"

    def put(self, key: str, data: bytes) -> None:
        self.s.put(key, data)

    def close(self) -> None:
        if self.s is None:
            return
        for s in self.subs:
            s.undeclare()
        self.s.close()
        self.s = None


@pytest.fixture
def attack(tmp_path):
    made: list[Attacker] = []

    def make(steps: int, name: str, extra=(), **kw) -> tuple[Swarm, Attacker]:
        args = ["--steps", str(steps), *FAST, *extra]
        sw = Swarm(tmp_path / name, N, args, name, start=False, **kw)
        a = Attacker(sw)
        made.append(a)
        sw.start_agents()
        return sw, a

    make.tmp = tmp_path  # type: ignore[attr-defined]
    yield make
    for a in made:
        a.close()
        a.sw.stop()


def _summary(sw: Swarm) -> dict:
    return json.loads((sw.out / "summary.json").read_text())


@pytest.mark.slow
def test_stalled_agent_never_hangs_the_swarm_and_rejoins(attack):
    """SIGSTOP agent 1 for 3 s, then SIGCONT: the world goes on without it, takes it back at
    a later tick, records both, and the run ends normally with finite metrics."""
    sw, a = attack(150, "stall")
    a.wait_tick(5)
    sw.agents[1].send_signal(signal.SIGSTOP)
    time.sleep(3.0)
    sw.agents[1].send_signal(signal.SIGCONT)
    a.capture = True
    rc, _, err = sw.wait(120)
    assert rc == 0, err
    s = _summary(sw)
    # catch-up (window 0): agent 1 fused every peer measurement of the run, those sent while
    # it was away included; so its count equals a never-stalled agent's, but for the packet
    # of the tick it was stopped in: sent after SIGCONT, the peers refused it as stale
    final = {}
    for key, data in a.captured:
        if "/report/" in key:
            with contextlib.suppress(P.MessageError):
                m = READ.read(data, (P.Report,))
                if m.k == 150:
                    final[m.i] = dict(m.counters)
    assert final[1]["caught_up"] > 0 and final[0]["caught_up"] == 0
    assert 0 <= final[1]["fused"] - final[0]["fused"] <= 1, (final[0], final[1])
    assert s["missed_measurements"][1] == 0 and s["caught_up"][1] == final[1]["caught_up"]
    assert s["status"] == "completed"
    assert "1" in s["lost_agents"] and "1" in s["rejoined_agents"], err
    assert s["rejoined_agents"]["1"][0]["tick"] > s["lost_agents"]["1"]["tick"]
    assert s["silent_ticks"] == [0] * N  # no barrier waited for it: its token was gone
    print({k: s[k] for k in ("lost_agents", "rejoined_agents", "skipped_ticks", "missed_plans")})
    assert np.isfinite(s["rmse"]) and np.isfinite(s["entropy"])
    assert "Traceback" not in err
    for p in sw.agents:
        assert p.wait(timeout=20) == 0


def test_missed_measurements_take_the_agents_own_count():
    """The report of a stalled tick can be lost while the links come back: the world's record
    then lacks that own measurement, which the agent fused. Its ``measured`` counter is what
    ``missed_measurements`` subtracts from ``fused`` (the record's own, without it)."""
    from lmswarm.model.world import World
    from lmswarm.sim.record import Recorder, summary_json

    sc = Scenario().replace(scenario={"agents": 2, "n_steps": 3}, filter={"particles": 60})
    w = World(sc, 0)
    s0 = w.initial_states()
    missed = []
    for counters in ({"fused": 6}, {"fused": 6, "measured": 3}):
        rec = Recorder(2, 3, sc.planner.horizon, 60)
        for k in range(4):
            for i in range(2):
                if not (i == 1 and k == 2):  # agent 1's report of tick 2 lost
                    rec.measured(k, i, s0[i], 5 if k else None)
                    rec.estimated(k, i, w.r[:2], np.eye(2), (0.0, 0.0))
        rec.counted(1, counters)  # 3 own + agent 0's 3
        missed.append(
            summary_json(rec.result(w, 0, 0, sc, 1.0, {"links": {}}))["missed_measurements"]
        )
    assert missed == [[None, -1], [None, 0]]


def _joined(session, sc: Scenario, i: int, key: bytes, nonce: bytes) -> AgentProcess:
    """Agent i of a 2-agent swarm "dedupe" on ``session``, as after its join (the run's
    nonce in its sealer and its Psi codec)."""
    a = AgentProcess(session, sc, 0, i, 2, "dedupe", NetemConfig(), key)
    a.nonce = a.seal.nonce = nonce
    a.core.codec = P.psi_codec(a.core.model.L, key, "dedupe", nonce)
    return a


def _drain(a: AgentProcess, until, timeout: float = 10.0) -> None:
    """Handle a's inbox (and due deliveries) until ``until()`` or the timeout."""
    end = time.monotonic() + timeout
    while not until() and time.monotonic() < end:
        a._pump(a._now() + 0.05, until)


def test_a_packet_is_handed_to_the_core_once_across_live_and_catch_up():
    """Two agents on real sessions: agent 1 gets some of agent 0's packets live, catches up
    on all of them (twice), then gets every one live again: each (sender, tick) reaches the
    core once, so each measurement is fused once; the other copies are counted."""
    sc = Scenario().replace(scenario={"agents": 2, "n_steps": 10}, filter={"particles": 60})
    key, nonce = b"the swarm key of this test, long enough", b"n" * P.NONCE_LEN
    ep = f"tcp/127.0.0.1:{free_ports(1)[0]}"
    with zenoh.open(make_config(listen=[ep])) as s0, zenoh.open(make_config(connect=[ep])) as s1:
        a0 = _joined(s0, sc, 0, key, nonce)
        packets = {
            k: a0.core.codec.encode(Psi(0, k, k % 5, (1.0 * k, 2.0, 0.0, 100.0), (0,)))
            for k in range(1, 7)
        }
        for k, data in packets.items():
            a0._send(k, data)  # served on history/0 (published before agent 1 listens)
        a1 = _joined(s1, sc, 1, key, nonce)
        try:
            a1.k_world = 6
            ke = P.key("dedupe", "psi", 0)
            for k in (1, 2, 3):  # live first
                a1._admit(a1._now(), ke, packets[k])
            _drain(a1, lambda: not a1.due)
            for _ in range(2):  # a catch-up, then a second one (every reply a second copy)
                a1._catch_up(1, 6)
                _drain(a1, lambda: 0 not in a1.gaps)  # served to the end: the gap closed
                assert 0 not in a1.gaps
            assert a1.counts["caught_up"] == 3 and a1.counts["catchup_rejected"] == 0
            for data in packets.values():  # every packet again, live: a replay or a copy
                a1._admit(a1._now(), ke, data)
            _drain(a1, lambda: not a1.due)
            c = a1.core.counters()
            assert a1.counts["replayed"] == 3  # (0, 1..3) had taken their live slot
            assert c["duplicates"] == 3  # (0, 4..6) caught up, then live
            a1.core._fuse()
            assert a1.core.fused == 6  # each of agent 0's six measurements once
        finally:
            a0.close()
            a1.close()


WRONG = P.Sealer(b"not the swarm key, but long enough")


def _hostile_round(a: Attacker, rng: np.random.Generator, nonce: bytes, k: int) -> None:
    """Junk, truncated, wrong-type and forged messages on every key of the swarm."""
    sw = a.sw.swarm
    tick = P.Tick(k + 1, (0, 1, 2, 3), ((0, 0.0, 0.0),), True, nonce)  # a forged stop
    rep = P.Hello(0, 3)
    forged_psi = Psi(0, k + 1, 5, (1.0, 2.0, 0.0, 100.0), (0, 0, 0))
    codecs = (Codec(16), Codec(16, b"not the swarm key"))  # a valid CRC, a wrong tag
    for key, real in (
        (P.key(sw, "tick"), WRONG.seal(P.key(sw, "tick"), tick, nonce)),
        *(
            (P.key(sw, "report", i), WRONG.seal(P.key(sw, "report", i), rep, nonce))
            for i in (0, 3, 9)
        ),
        (P.key(sw, "report", "x"), b"\x93\x01\x02\x03"),
    ):
        a.put(key, rng.bytes(int(rng.integers(0, 80))))  # junk
        a.put(key, real[: int(rng.integers(1, len(real)))])  # truncated
        a.put(key, real)  # forged: a wrong tag
        a.put(key, P.Sealer(None).seal(key, P.Join(b"c" * 16)))  # the wrong type, no tag
    for j in (0, 1, 3, 9):
        key = P.key(sw, "psi", j)
        a.put(key, rng.bytes(int(rng.integers(0, 80))))
        for c in codecs:
            a.put(key, c.encode(forged_psi))
            a.put(key, c.encode(Psi(j, k + 500, 5, (1.0, 2.0, 0.0, 100.0), (0,))))  # future
    a.put(P.key(sw, "psi", "01"), codecs[0].encode(forged_psi))
    for i in (0, 2, 7):
        key = P.key(sw, "seeker", i)
        cloud = P.Cloud(i, 0, 2, bytes(24 * P.CLOUD_PIECE), bytes(8 * P.CLOUD_PIECE))
        for payload in (
            rng.bytes(20),
            WRONG.seal(key, P.Measure(k, (0.0, 0.0, 0.0)), nonce),
            WRONG.seal(key, cloud, nonce),  # a forged piece of a final cloud
            P.Sealer(None).seal(key, cloud),  # one without a tag
        ):
            a.s.get(key, lambda _r: None, payload=payload, timeout=0.5)


def test_hostile_traffic_on_every_key_changes_nothing(attack):
    """A foreign session without the key publishes on tick, report, psi, seeker and alive
    keys for the whole run: nothing crashes, everything is counted, the RMSE is the clean
    run's."""
    steps = 12
    sw, a = attack(steps, "hostile")
    a.wait_tick(0)
    tokens = [
        a.s.liveliness().declare_token(P.key(sw.swarm, "alive", "agent", t)) for t in ("9", "x")
    ]
    rng = np.random.default_rng(0)
    nonce_seen = {}

    def nonce_of_tick(sample) -> None:
        with contextlib.suppress(P.MessageError):
            nonce_seen["n"] = READ.read(sample.payload.to_bytes(), (P.Tick,)).nonce

    sub = a.s.declare_subscriber(P.key(sw.swarm, "tick"), nonce_of_tick)
    while sw.world.poll() is None:
        _hostile_round(a, rng, nonce_seen.get("n", b""), a.k)
        time.sleep(0.01)
    rc, _, err = sw.wait(60)
    sub.undeclare()
    for t in tokens:
        t.undeclare()
    assert rc == 0, err
    assert "Traceback" not in err
    s = _summary(sw)
    assert s["status"] == "completed"
    assert s["rmse"] == pytest.approx(clean_rmse(steps), rel=1e-9)
    wd = s["world_dropped"]
    assert wd["report"] > 0 and wd["seeker"] > 0 and wd["alive"] > 0
    for name in ("rejected", "foreign", "future", "dropped_tick"):
        assert min(s[name]) > 0, (name, s[name])
    assert s["replayed"] == [0] * N and s["links"]["sent"] == N * (N - 1) * (steps + 1)
    for p in sw.agents:
        assert p.wait(timeout=20) == 0


KEY = b"one key for two runs, 32 bytes.."


def test_replay_from_a_previous_run_with_the_same_key_is_rejected(attack):
    """Everything captured in run A (same key, same swarm name) is replayed into run B: the
    run nonce makes it foreign to B, which ends with the clean RMSE."""
    steps = 8
    sw, a = attack(steps, "replay", key=KEY)
    a.capture = True
    rc, _, err = sw.wait(60)
    a.capture = False
    assert rc == 0, err
    old = [m for m in a.captured if "/psi/" in m[0] or "/tick" in m[0] or "/report/" in m[0]]
    assert len(old) > N * steps
    a.close()
    sw.stop()
    sw2, b = attack(steps, "replay", key=KEY)
    b.wait_tick(0)
    while sw2.world.poll() is None:
        for key, data in old:
            b.put(key, data)
        time.sleep(0.02)
    rc, _, err = sw2.wait(60)
    assert rc == 0, err
    s = _summary(sw2)
    assert s["status"] == "completed"
    assert s["rmse"] == pytest.approx(clean_rmse(steps), rel=1e-9)
    assert min(s["rejected"]) > 0 and min(s["dropped_tick"]) > 0
    assert s["world_dropped"]["report"] > 0


def test_replay_within_the_run_takes_no_slot(attack):
    """A captured authentic packet of this run, put again: counted replayed, fused once."""
    steps = 10
    sw, a = attack(steps, "replayin")
    psis: list[tuple[str, bytes]] = []

    def grab(sample) -> None:
        psis.append((str(sample.key_expr), sample.payload.to_bytes()))

    sub = a.s.declare_subscriber(P.key(sw.swarm, "psi", "*"), grab)
    a.wait_tick(1)
    while sw.world.poll() is None:
        for key, data in psis[-8:]:
            a.put(key, data)
        time.sleep(0.005)
    rc, _, err = sw.wait(60)
    sub.undeclare()
    assert rc == 0, err
    s = _summary(sw)
    assert s["rmse"] == pytest.approx(clean_rmse(steps), rel=1e-9)
    assert sum(s["replayed"]) > 0 and s["duplicates"] == [0] * N


@pytest.mark.slow
def test_sigkilled_agent_leaves_finite_metrics_over_those_that_finished(attack):
    """SIGKILL agent 2; then a foreign session declares agent 2's liveliness token and replays
    its captured Hello and reports: a token is only a hint and none of these is a fresh,
    authenticated Back, so the world never waits for agent 2 again (no barrier timeout)."""
    sw, a = attack(40, "kill", world_opts={"wait": 15.0})  # the last tick waits for agent 2
    a.capture = True
    a.wait_tick(5)
    sw.agents[2].send_signal(signal.SIGKILL)
    a.wait_tick(8)  # the world has dropped it (its TCP transports closed at once)
    token = a.s.liveliness().declare_token(P.key(sw.swarm, "alive", "agent", 2))
    for key, data in [c for c in a.captured if c[0] == P.key(sw.swarm, "report", 2)]:
        a.put(key, data)
    rc, _, err = sw.wait(90)
    token.undeclare()
    assert rc == 0, err
    s = _summary(sw)
    assert s["status"] == "completed" and s["finished_agents"] == [0, 1, 3]
    assert np.isfinite(s["rmse"]) and np.isfinite(s["entropy"])
    assert "2" in s["lost_agents"] and "2" not in s["rejoined_agents"]
    assert s["token_hints"] >= 1 and s["silent_ticks"] == [0] * N, err


@pytest.mark.slow
def test_flood_on_a_psi_key_costs_time_not_results(attack):
    """4 s of forged and junk packets on psi/1 at about 20k per second (the issue's flood):
    the run completes with the clean RMSE; the refusals are counted."""
    steps = 30
    # the flood costs the agents CPU, so on a loaded machine a plan can miss the default 0.1 s
    # round deadline and be planned around (a changed result that is time, not the flood's
    # packets): a 2 s round keeps the schedule the simulator's, whatever the load
    toml = attack.tmp / "slow-rounds.toml"
    toml.write_text("[timing]\ndeadline_s = 2.0\n")
    sw, a = attack(steps, "flood", extra=["--scenario", str(toml)])
    a.wait_tick(1)
    key = P.key(sw.swarm, "psi", 1)
    pub = a.s.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
    forged = Codec(16, b"not the swarm key").encode(Psi(1, 2, 5, (1.0, 2.0, 0.0, 9.0), (0,)))
    t0 = time.monotonic()
    sent = 0
    while (dt := time.monotonic() - t0) < 4.0 and sw.world.poll() is None:
        while sent < 20000 * dt:
            pub.put(forged)
            pub.put(b"\x99junk")
            sent += 2
        time.sleep(0.001)
    pub.undeclare()
    rc, _, err = sw.wait(120)
    assert rc == 0, err
    s = _summary(sw)
    assert s["missed_plans"] == [0] * N
    assert s["rmse"] == pytest.approx(clean_rmse(steps), rel=1e-9)
    assert sum(s["rejected"]) + sum(s["stale"]) + sum(s["future"]) > sent // 10
    print(f"flood: {sent} packets put, run wall {s['wall_s']:.1f} s")


def test_insecure_mode_lets_a_stranger_forge_packets(attack):
    """What --insecure gives up: forged Psi packets with a valid CRC are fused (the RMSE moves
    away from the clean run's), and only strict decoding is left (junk is still dropped)."""
    steps = 8
    sw, a = attack(steps, "insecure", key=None)
    a.wait_tick(0)
    crc = Codec(16)
    while sw.world.poll() is None:
        k = max(a.k, 0)
        for j in range(N):
            for t in (k, k + 1):
                psi = Psi(j, t, 0, (float(j), 0.0, 0.0, 100.0), (0, 0, 0), seq=t)
                a.put(P.key(sw.swarm, "psi", j), crc.encode(psi))
            a.put(P.key(sw.swarm, "psi", j), b"\x99junk")
        time.sleep(0.002)
    rc, _, err = sw.wait(60)
    assert rc == 0, err
    s = _summary(sw)
    assert s["status"] == "completed" and s["authenticated"] is False
    assert s["rmse"] != pytest.approx(clean_rmse(steps), rel=1e-6)
    assert min(s["rejected"]) > 0
