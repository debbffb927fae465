"""The swarm's live MCAP (the world writes it from authenticated reports as the run goes),
read back with the mcap package's reader: equal to result.npz, and readable up to the tick
a SIGKILL cut it."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import threading

import numpy as np
import pytest

pytest.importorskip("foxglove")
import mcap.decoder
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from test_swarm import Swarm, _observer

from agents import protocol as P
from agents.commands import CLI

pytestmark = pytest.mark.zenoh
FAST = ["--particles", "60", "--quiet"]


class JsonDecoder(mcap.decoder.DecoderFactory):
    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def test_swarm_mcap_equals_result_npz(tmp_path):
    out, rec = tmp_path / "sw", tmp_path / "sw.mcap"
    r = subprocess.run(
        [*CLI, "swarm", "--agents", "2", "--steps", "5", *FAST, "--seed", "3", "--out", str(out)]
        + ["--mcap", str(rec)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    z = dict(np.load(out / "result.npz"))
    s = json.loads((out / "summary.json").read_text())
    msgs: dict[str, list] = {}
    with open(rec, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoder()])
        topics = {c.topic for c in reader.get_summary().channels.values()}
        seq: dict[int, set] = {}  # log time -> the sequences of its messages
        for _s, c, m, dec in reader.iter_decoded_messages(log_time_order=True):
            msgs.setdefault(c.topic, []).append((m.log_time, dec))
            seq.setdefault(m.log_time, set()).add(m.sequence)
            if isinstance(dec, dict) and "tick" in dec:
                assert m.sequence == dec["tick"], c.topic
    assert {f"/agents/{i}/{c}" for i in (0, 1) for c in ("pose", "estimate", "particles")} <= topics
    K = 5
    metrics = [v for _t, v in msgs["/metrics"]]
    assert [v["tick"] for v in metrics] == list(range(K + 1))  # the tick in every message
    # every message of a tick (one wall-clock time) has the tick as its MCAP sequence
    assert [seq[t] for t, _v in msgs["/metrics"]] == [{k} for k in range(K + 1)]
    times = [t for t, _v in msgs["/metrics"]]
    assert times == sorted(times) and times[-1] - times[0] < 120e9  # wall clock, ns
    for i in (0, 1):
        poses = msgs[f"/agents/{i}/pose"]
        assert len(poses) == K + 1
        for k, (_t, m) in enumerate(poses):
            np.testing.assert_allclose(
                [m.pose.position.x, m.pose.position.y], z["states"][k, i, :2], rtol=1e-6
            )
        for k, (_t, m) in enumerate(msgs[f"/agents/{i}/estimate"]):
            meta = {kv.key: kv.value for kv in m.entities[0].metadata}
            assert int(meta["tick"]) == k
            np.testing.assert_allclose(
                [float(meta["x"]), float(meta["y"])], z["est"][k, i], rtol=1e-6
            )
        ((_t, pc),) = msgs[f"/agents/{i}/particles"]
        cloud = np.frombuffer(pc.data, "<f4").reshape(-1, 4)
        np.testing.assert_allclose(cloud[:, :3], z["particles"][i], rtol=1e-6)
    np.testing.assert_allclose([v["rmse"] for v in metrics], z["rmse"], rtol=1e-9)
    crb = [math.inf if v["crb_sqrt"] is None else v["crb_sqrt"] for v in metrics]
    np.testing.assert_allclose(crb, z["crb"], rtol=1e-9)
    assert math.isclose(metrics[-1]["rmse"], s["rmse"], rel_tol=1e-9)
    counters = [v for _t, v in msgs["/counters"]]
    assert counters[-1]["links"] == s["links"]
    assert msgs["/log"][-1][1].message.startswith(f"tick {K}: run completed")


def test_world_killed_mid_run_leaves_every_tick_before_the_kill(swarm_factory_mcap):
    sw, rec = swarm_factory_mcap
    seen, ticks = threading.Event(), []

    def on_tick(sample):
        k = P.Sealer(None).read(sample.payload.to_bytes(), (P.Tick,)).k
        ticks.append(k)
        if k >= 6:
            seen.set()

    with _observer(sw.ep[0]) as obs:
        sub = obs.declare_subscriber(P.key(sw.swarm, "tick"), on_tick)
        sw.start_agents()
        assert seen.wait(60), "the swarm never reached tick 6"
        sw.world.send_signal(signal.SIGKILL)
        sw.world.wait(timeout=10)
        sub.undeclare()
    k_seen = max(ticks)  # tick k_seen was published: ticks 0..k_seen-1 had closed
    got: dict[str, list[int]] = {}
    with open(rec, "rb") as f, pytest.raises(McapError):  # the torn tail: no footer
        for _s, c, m in NonSeekingReader(f).iter_messages(log_time_order=False):
            if c.topic == "/metrics":
                got.setdefault(c.topic, []).append(json.loads(m.data)["tick"])
            elif c.topic.endswith("/pose"):
                got.setdefault(c.topic, []).append(m.log_time)
    last = len(got["/metrics"])
    assert got["/metrics"] == list(range(last)) and last >= k_seen
    for i in range(2):
        assert len(got[f"/agents/{i}/pose"]) == last  # one per agent per tick


@pytest.fixture
def swarm_factory_mcap(tmp_path):
    rec = tmp_path / "live.mcap"
    sw = Swarm(
        tmp_path,
        2,
        ["--steps", "60", *FAST],
        "mcapkill",
        start=False,
        world_opts={"mcap": rec},
    )
    yield sw, rec
    sw.stop()
