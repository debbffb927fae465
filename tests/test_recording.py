"""MCAP recordings, read back with the mcap package's reader (and its protobuf decoder, from
the schemas in the file), never with lmswarm's writer."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("foxglove")
import mcap.decoder
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from lmswarm.cli import main

SC = ["--particles", "60", "--steps", "5", "--agents", "3", "--seed", "4"]
FAST = [*SC, "--quiet"]
N_AGENTS, K = 3, 5
PER_AGENT = ("pose", "plan", "estimate", "fov", "measurement")
SCHEMAS = {
    "pose": "foxglove.PoseInFrame",
    "plan": "foxglove.PosesInFrame",
    "estimate": "foxglove.SceneUpdate",
    "fov": "foxglove.SceneUpdate",
    "measurement": "lmswarm.Measurement",
    "particles": "foxglove.PointCloud",
}


class JsonDecoder(mcap.decoder.DecoderFactory):
    """JSON messages (the mcap package ships no JSON decoder)."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def decode_all(path):
    """topic -> [(log_time, decoded)], protobuf messages decoded from the file's own schemas;
    the schema name of every topic."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoder()])
        summary = r.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        for _s, channel, message, dec in r.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, dec))
    return out, schemas


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    rec, every = d / "run.mcap", d / "every.mcap"
    assert main(["simulate", *FAST, "--out", str(d / "out"), "--mcap", str(rec)]) == 0
    args = [*FAST, "--mcap", str(every), "--mcap-particles", "every"]
    assert main(["simulate", *args, "--out", str(d / "out2")]) == 0
    z = dict(np.load(d / "out" / "result.npz"))
    s = json.loads((d / "out" / "summary.json").read_text())
    return d, rec, every, z, s


def test_channels_and_schemas(run):
    _d, rec, _every, _z, _s = run
    msgs, schemas = decode_all(rec)
    want = {"/scene/area", "/scene/emitter", "/scene/routes", "/metrics", "/counters", "/log"}
    for i in range(N_AGENTS):
        want |= {f"/agents/{i}/{c}" for c in (*PER_AGENT, "particles")}
    assert set(schemas) == want
    for i in range(N_AGENTS):
        for c, name in SCHEMAS.items():
            assert schemas[f"/agents/{i}/{c}"] == name
    assert schemas["/metrics"] == "lmswarm.Metrics" and schemas["/log"] == "foxglove.Log"
    # one message per agent per tick (plans: ticks 0..K-1, the last tick only reports)
    for i in range(N_AGENTS):
        for c in ("pose", "estimate", "fov", "measurement"):
            assert len(msgs[f"/agents/{i}/{c}"]) == K + 1, c
        assert len(msgs[f"/agents/{i}/plan"]) == K
        assert len(msgs[f"/agents/{i}/particles"]) == 1  # the last tick by default
    assert len(msgs["/metrics"]) == K + 1 and len(msgs["/scene/routes"]) == K + 1


def test_every_message_has_its_tick_as_mcap_sequence(run):
    """The pose, plan and point-cloud schemas have no field for the tick: every message's
    MCAP ``sequence`` is its tick (tick k at k * tick_s of simulated time, tick_s = 1 s)."""
    _d, rec, every, _z, _s = run
    for path in (rec, every):
        n = 0
        with open(path, "rb") as f:
            r = make_reader(f)
            for _schema, channel, m in r.iter_messages():
                assert m.sequence == m.log_time // 1_000_000_000, channel.topic
                if channel.message_encoding == "json":
                    assert json.loads(m.data)["tick"] == m.sequence
                n += 1
        assert n > N_AGENTS * (K + 1) * len(PER_AGENT)


def test_values_equal_result_npz(run):
    _d, rec, _every, z, s = run
    msgs, _ = decode_all(rec)
    tick_ns = [round(k * 1.0 * 1e9) for k in range(K + 1)]  # the paper's tick_s = 1 s
    for i in range(N_AGENTS):
        poses = msgs[f"/agents/{i}/pose"]
        assert [t for t, _ in poses] == tick_ns  # simulated time
        for k, (_t, m) in enumerate(poses):
            p = m.pose.position
            np.testing.assert_allclose([p.x, p.y], z["states"][k, i, :2], rtol=1e-6)
            yaw = 2 * math.atan2(m.pose.orientation.z, m.pose.orientation.w)
            assert math.isclose(math.cos(yaw), math.cos(z["states"][k, i, 2]), abs_tol=1e-6)
        for k, (_t, m) in enumerate(msgs[f"/agents/{i}/estimate"]):
            meta = {kv.key: kv.value for kv in m.entities[0].metadata}
            assert int(meta["tick"]) == k
            np.testing.assert_allclose(
                [float(meta["x"]), float(meta["y"])], z["est"][k, i], rtol=1e-6
            )
            c = z["cov"][k, i]
            np.testing.assert_allclose(
                [float(meta[n]) for n in ("cov_xx", "cov_xy", "cov_yy")],
                [c[0, 0], c[0, 1], c[1, 1]],
                rtol=1e-6,
            )
            # the ellipse is the 95% contour: d^T Sigma^-1 d = chi2_2(0.95) on every point
            P = np.array([[q.x, q.y] for q in m.entities[0].lines[0].points]) - z["est"][k, i]
            q = np.einsum("pi,ij,pj->p", P, np.linalg.inv(c), P)
            np.testing.assert_allclose(q, 5.991464547107979, rtol=1e-6)
        for k, (_t, m) in enumerate(msgs[f"/agents/{i}/measurement"]):
            assert m["tick"] == k and m["agent"] == i and m["outcome"] == z["outcomes"][k, i]
        for k, (_t, m) in enumerate(msgs[f"/agents/{i}/plan"]):
            assert len(m.poses) == 1 + int((z["plans"][k, i] >= 0).sum())
        # the final cloud: x, y, alpha, weight as float32
        ((_t, pc),) = msgs[f"/agents/{i}/particles"]
        assert [f.name for f in pc.fields] == ["x", "y", "alpha", "weight"]
        cloud = np.frombuffer(pc.data, "<f4").reshape(-1, 4)
        np.testing.assert_allclose(cloud[:, :3], z["particles"][i], rtol=1e-6)
        np.testing.assert_allclose(cloud[:, 3], z["weights"][i], rtol=1e-5, atol=1e-9)
    m = [v for _t, v in msgs["/metrics"]]
    np.testing.assert_allclose([v["rmse"] for v in m], z["rmse"], rtol=1e-12)
    np.testing.assert_allclose(
        [v["crb_sqrt"] if v["crb_sqrt"] is not None else np.inf for v in m], z["crb"]
    )
    np.testing.assert_allclose([v["entropy"] for v in m], z["entropy"].mean(axis=1))
    assert math.isclose(m[-1]["rmse"], s["rmse"], rel_tol=1e-12)  # summary.json's final RMSE
    ((_t, c),) = msgs["/counters"]
    assert c["links"] == s["links"] and c["tick"] == K
    logs = [v.message for _t, v in msgs["/log"]]
    assert logs[-1].startswith(f"tick {K}: run completed")


def test_every_tick_particles(run):
    _d, rec, every, z, _s = run
    msgs, _ = decode_all(every)
    for i in range(N_AGENTS):
        clouds = msgs[f"/agents/{i}/particles"]
        assert len(clouds) == K + 1
        last = np.frombuffer(clouds[-1][1].data, "<f4").reshape(-1, 4)
        np.testing.assert_allclose(last[:, :3], z["particles"][i], rtol=1e-6)
    assert every.stat().st_size > rec.stat().st_size


def test_recording_leaves_the_run_identical(run):
    d, _rec, _every, z, _s = run
    z2 = np.load(d / "out2" / "result.npz")  # recorded every tick's clouds via observe
    for k in ("states", "est", "cov", "rmse", "plans", "particles", "weights"):
        np.testing.assert_array_equal(z[k], z2[k])


def test_export_mcap_equals_simulate(run, tmp_path, capsys):
    d, rec, _every, _z, _s = run
    out = tmp_path / "x.mcap"
    assert main(["export", "mcap", str(d / "out"), *SC, "--out", str(out)]) == 0
    a, _ = decode_all(out)
    b, _ = decode_all(rec)
    assert {t: len(v) for t, v in a.items()} == {t: len(v) for t, v in b.items()}
    assert [v for _t, v in a["/metrics"]] == [v for _t, v in b["/metrics"]]


def test_export_mcap_reads_the_saved_scenario(run, tmp_path, capsys):
    """``simulate --out`` saves scenario.toml beside result.npz: export needs no flags; a
    folder saved before it (no scenario.toml) takes the flags as before."""
    import shutil

    d, rec, *_ = run
    saved = (d / "out" / "scenario.toml").read_text()
    assert "particles = 60" in saved and "key" not in saved
    out = tmp_path / "x.mcap"
    assert main(["export", "mcap", str(d / "out"), "--out", str(out)]) == 0
    a, _ = decode_all(out)
    b, _ = decode_all(rec)
    assert [v for _t, v in a["/metrics"]] == [v for _t, v in b["/metrics"]]
    old = tmp_path / "old"
    shutil.copytree(d / "out", old)
    (old / "scenario.toml").unlink()
    assert main(["export", "mcap", str(old)]) == 2  # the paper's scenario: not the run's
    err = capsys.readouterr().err
    assert "digest" in err and err.count("\n") == 1
    assert main(["export", "mcap", str(old), *SC]) == 0


def test_a_netem_file_is_saved_beside_the_run(tmp_path, capsys):
    netem = tmp_path / "lossy.toml"
    netem.write_text("[netem.link]\nloss = 0.25\n")
    out = tmp_path / "out"
    assert main(["simulate", *FAST, "--netem", str(netem), "--out", str(out)]) == 0
    netem.unlink()  # the folder keeps the link model
    assert 'netem = "netem.toml"' in (out / "scenario.toml").read_text()
    assert main(["export", "mcap", str(out)]) == 0


def test_export_mcap_mistakes_are_one_line(run, tmp_path, capsys):
    d, *_ = run
    assert main(["export", "mcap", str(tmp_path)]) == 2
    assert "result.npz is missing" in capsys.readouterr().err
    # a scenario other than the run's (other particles): the digests differ
    assert main(["export", "mcap", str(d / "out"), "--particles", "61"]) == 2
    err = capsys.readouterr().err
    assert "digest" in err and err.count("\n") == 1


def test_killed_live_recording_reads_up_to_the_last_tick(tmp_path):
    """A live Recording flushes every tick: a process SIGKILLed mid-run leaves every tick
    before the kill to a reader that needs no summary section."""
    import subprocess
    import sys

    path = tmp_path / "live.mcap"
    code = f"""
import os, signal, numpy as np
from lmswarm.config import load_scenario
from lmswarm.viz.recording import Recording
sc = load_scenario(None)
rec = Recording({str(path)!r}, sc, np.zeros(3), 2, live=True)
for k in range(3):
    rec.tick(k, k * 10**9, np.zeros((2, 4)), np.zeros((2, 2)), np.tile(np.eye(2), (2, 1, 1)),
             np.full(2, -1), None, 1.0, np.zeros(2), float("inf"))
os.kill(os.getpid(), signal.SIGKILL)
"""
    p = subprocess.run([sys.executable, "-c", code], check=False)
    assert p.returncode == -9
    metrics = []
    with open(path, "rb") as f, pytest.raises(McapError):  # the torn tail: no footer
        for _s, c, m in NonSeekingReader(f).iter_messages(log_time_order=False):
            if c.topic == "/metrics":
                metrics.append(json.loads(m.data)["tick"])
    assert metrics == [0, 1, 2]


def test_layout_file_is_the_generated_one():
    from pathlib import Path

    from lmswarm.viz.layout import foxglove_layout

    doc = Path(__file__).parents[1] / "docs" / "foxglove-layout.json"
    layout = json.loads(doc.read_text())
    assert layout == json.loads(foxglove_layout())
    panels = layout["content"]["items"]
    assert panels[0]["content"]["panelType"] == "ThreeDee"
    kinds = [it["content"]["panelType"] for it in panels[1]["content"]["items"]]
    assert kinds == ["Plot", "Plot", "Log"]


def test_missing_extra_is_one_line(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "foxglove" else real(name, *a)
    )
    assert main(["simulate", *FAST, "--mcap", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert err == 'lmswarm: error: this needs foxglove: pip install "lmswarm[viz]"\n'
    assert not (tmp_path / "x.mcap").exists()


def test_json_messages_take_numpy_scalars_and_write_non_finite_as_null():
    from lmswarm.viz.recording import _json

    msg = {"a": np.int64(3), "b": [np.float32("nan"), 1.5, math.inf], "c": {"d": np.float64(2)}}
    assert json.loads(_json(msg)) == {"a": 3, "b": [None, 1.5, None], "c": {"d": 2.0}}
