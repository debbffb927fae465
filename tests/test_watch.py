"""``lmswarm watch``: the view's bookkeeping, and a real watch of a real small swarm."""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

import pytest

from agents import protocol as P
from agents.commands import CLI, agent_cmd, loopback, world_cmd
from agents.keys import write_key_file
from agents.watch import SwarmView, render
from lmswarm.wire.codec import Codec
from lmswarm.wire.packets import Psi

SEAL = P.Sealer(b"k" * 16, b"n" * 16)  # the watch reads without checking the tag


def _report(i: int, k: int, plan=(0, 1, 2)) -> bytes:
    rep = P.Report(
        i=i,
        k=k,
        state=(10.0 * k, -5.0, 3.141592653589793 / 2, 100.0),
        outcome=-1,
        plan=tuple(plan),
        decision_s=0.0125,
        fuse_s=(0.0, 0.0),
        timing=(0.0,) * 6,
        est=(1.0, 2.0),
        cov=(9.0, 0.0, 0.0, 16.0),
        links=(("delivered", 3), ("lost", 1), ("late", 2)),
        counters=(("missed_plans", 4), ("rejected", 5)),
    )
    return SEAL.seal(f"lmswarm/s/report/{i}", rep)


def _tick(k: int, order, positions: dict, stop: bool = False) -> bytes:
    pos = tuple((i, x, y) for i, (x, y) in positions.items())
    return SEAL.seal("lmswarm/s/tick", P.Tick(k, tuple(order), pos, stop, b"n" * 16))


def _psi(codec: Codec, i: int, k: int) -> bytes:
    return codec.encode(Psi(i, k, None, (0.0, 0.0, 0.0, 100.0), (0,)))


def test_view_shows_a_tick_once_complete_even_if_the_next_tick_overtook_a_report():
    codec = Codec(16)
    v = SwarmView("s", codec)
    v.feed("alive", "lmswarm/s/alive/world", None, now=0.0)
    v.feed("alive", "lmswarm/s/alive/agent/0", None, now=0.0)
    v.feed("tick", "lmswarm/s/tick", _tick(0, [0, 1], {0: (1.0, 2.0), 1: (3.0, 4.0)}), 0.0)
    for i in (0, 1):
        v.feed("psi", f"lmswarm/s/psi/{i}", _psi(codec, i, 0), now=0.01)
    v.feed("psi", "lmswarm/s/psi/1", b"garbage", now=0.01)
    v.feed("report", "lmswarm/s/report/0", _report(0, 0), now=0.02)
    assert v.due(0.02, 0.25) == []  # agent 1 has not reported tick 0
    # the world's tick 1 arrives before agent 1's report of tick 0, then a tick 1 Psi
    v.feed("tick", "lmswarm/s/tick", _tick(1, [0, 1], {0: (5.0, 6.0)}), now=0.03)
    v.feed("psi", "lmswarm/s/psi/0", _psi(codec, 0, 1), now=0.04)
    v.feed("report", "lmswarm/s/report/1", _report(1, 0), now=0.05)
    assert v.due(0.05, 0.25) == [0]
    text = render(v, 0, now=0.05)
    assert "swarm s  tick 0  world alive yes  agents 2" in text
    row0, row1 = text.splitlines()[2:4]
    # agent alive rep x y hdg estx esty sd plan dec-ms d/l/l miss rej psi bytes bad
    f0, f1 = row0.split(), row1.split()
    assert f0[:11] == ["0", "yes", "0", "0.0", "-5.0", "90.0", "1.0", "2.0", "5.00", "012", "12.5"]
    assert f0[11:14] == ["3/1/2", "4", "5"]
    assert f0[14] == "1" and f0[16] == "0"  # the tick 1 Psi is not counted in tick 0's block
    assert f1[1] == "?" and f1[14] == "2" and f1[16] == "1"  # one undecodable Psi
    assert int(f1[15]) == len(_psi(codec, 1, 0)) + len(b"garbage")
    v.shown(0)
    assert v.due(0.06, 0.25) == []
    assert render(v, now=0.06).splitlines()[2].split()[14] == "2"  # the live view: all Psi
    v.feed("tick", "lmswarm/s/tick", _tick(2, [], {}, stop=True), now=0.1)
    assert v.stopped and v.due(0.2, 0.25) == [] and v.due(0.4, 0.25) == [1]  # after the grace
    v.feed("gone", "lmswarm/s/alive/agent/0", None, now=0.5)
    v.feed("tick", "lmswarm/s/tick", b"\xc1", now=0.5)
    last = render(v, now=0.5)
    assert "stopped after tick 1" in last and "unparsable tick/report messages: 1" in last
    assert last.splitlines()[2].split()[1] == "NO"


def test_keyed_view_shows_only_what_it_authenticated():
    """With the key: nothing is shown before the first authentic tick (counted unverified);
    forged ticks, reports and Psi (another key, another run's nonce, a replayed tick, a report
    on another agent's key) are counted, not shown."""
    key = b"k" * 16
    other = P.Sealer(b"x" * 16, b"n" * 16)
    v = SwarmView("s", Codec(16), key)
    v.feed("report", "lmswarm/s/report/0", _report(0, 0), now=0.0)  # before any tick
    v.feed("tick", "lmswarm/s/tick", other.seal("lmswarm/s/tick", P.Tick(0, (0,), (), False,
                                                 b"n" * 16)), now=0.0)  # fmt: skip
    assert v.unverified == 1 and v.rejected == 1 and v.k is None  # a forged tick: no nonce
    v.feed("tick", "lmswarm/s/tick", _tick(0, [0, 1], {0: (1.0, 2.0)}), now=0.0)
    assert v.nonce == b"n" * 16 and v.k == 0
    v.feed("tick", "lmswarm/s/tick", _tick(0, [0, 1], {}), now=0.01)  # a replay
    v.feed("report", "lmswarm/s/report/1", _report(0, 0), now=0.01)  # agent 0's on 1's key
    v.feed("report", "lmswarm/s/report/0", other.seal("lmswarm/s/report/0",
                                                      P.Hello(0, 1)), now=0.01)  # fmt: skip
    assert v.rejected == 4
    v.feed("report", "lmswarm/s/report/0", _report(0, 0), now=0.02)
    assert v.agent(0).report_at(0) is not None
    good = P.psi_codec(16, key, "s", b"n" * 16)
    v.feed("psi", "lmswarm/s/psi/1", _psi(good, 1, 0), now=0.02)
    v.feed("psi", "lmswarm/s/psi/1", _psi(Codec(16, key), 1, 0), now=0.02)  # no run binding
    assert v.agent(1).psi_at(0) == (2, 2 * len(_psi(good, 1, 0)), 1)
    assert "not shown: 4 tick/report messages rejected" in render(v, now=0.03)


def _wait_for(path: Path, text: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in path.read_text():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.zenoh
def test_watch_follows_a_real_swarm_and_exits_on_the_stop_tick(tmp_path):
    wiring = loopback(2)
    kf = tmp_path / "swarm.key"
    write_key_file(kf)
    common = ["--agents", "2", "--steps", "6", "--particles", "60"]
    procs: dict[str, subprocess.Popen] = {}
    files = []

    def spawn(name: str, argv: list[str]) -> tuple[Path, Path]:
        out, err = tmp_path / f"{name}.out", tmp_path / f"{name}.err"
        fo, fe = out.open("w"), err.open("w")
        files.extend((fo, fe))
        procs[name] = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe)
        return out, err

    try:
        spawn("world", world_cmd(wiring, "testwatch", common, quiet=True, key_file=kf))
        w_out, w_err = spawn(
            "watch",
            [*CLI, "watch", "--connect", wiring.world, "--swarm", "testwatch", "--timeout", "20"]
            + ["--key-file", str(kf)],
        )
        assert _wait_for(w_err, "is alive", 15), w_err.read_text()
        for i in (0, 1):
            spawn(f"agent{i}", agent_cmd(wiring, i, "testwatch", common, key_file=kf))
        rc = procs["watch"].wait(timeout=25)
        assert rc == 0, w_err.read_text()
        assert procs["world"].wait(timeout=10) == 0
        for i in (0, 1):
            assert procs[f"agent{i}"].wait(timeout=10) == 0
        text = w_out.read_text()
        assert {int(k) for k in re.findall(r"swarm testwatch  tick (\d+)", text)} == set(range(7))
        assert "stop: the world ended the run after tick 6" in text
        last = text.split("\n\n")[-2].splitlines()  # the block of tick 6
        rows = {int(r.split()[0]): r.split() for r in last[2:] if r[:5].strip().isdigit()}
        assert sorted(rows) == [0, 1]
        for f in rows.values():
            assert f[2] == "6"  # both reported the last tick
            assert int(f[14]) > 0 and f[16] == "0"  # Psi seen, all authentic
        # every tick and report was authentic; the hellos before the first tick (no nonce yet)
        # are not shown
        assert "not shown: 0 tick/report messages rejected" in last[-1]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
        for f in files:
            f.close()
    assert all(p.poll() is not None for p in procs.values())
