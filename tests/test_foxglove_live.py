"""``lmswarm watch --foxglove``: a plain WebSocket client (the ``websockets`` package, the
subprotocol ``foxglove.sdk.v1``) on a 10-tick loopback swarm sees the server info and the
advertised channels, subscribes, and receives one message per tick per channel; a client that
sends junk gets an error status for every bad frame (the Foxglove SDK's server has no way to
drop a client) without harming the view or the swarm."""

from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import threading

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")
from test_swarm import Swarm  # noqa: E402

from agents.commands import CLI, free_ports  # noqa: E402

pytestmark = pytest.mark.zenoh
K = 10
TOPICS = ("/metrics", "/agents/0/pose", "/agents/1/estimate", "/scene/routes", "/counters")


def test_parse_address():
    from agents.foxglove_live import parse_address

    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    for bad in ("", "host:", "x:99999", "port"):
        with pytest.raises(ValueError, match="--foxglove"):
            parse_address(bad)


async def _client(url: str, started: threading.Event, go: threading.Event, got: dict) -> None:
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        got["info"] = info
        channels: dict[str, dict] = {}
        while not set(TOPICS) <= set(channels):
            m = json.loads(await ws.recv())
            if m["op"] == "advertise":
                channels.update({c["topic"]: c for c in m["channels"]})
        got["channels"] = channels
        subs = [{"id": n, "channelId": channels[t]["id"]} for n, t in enumerate(TOPICS)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        # a client that sends junk: the SDK's server answers each bad frame with an error
        # status (it has no way to drop a client), and the view goes on for everyone else
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as junk:
            await junk.send("this is not json {")
            await junk.send(b"\xff\x00junk" * 10)
            await junk.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1}]}))
            statuses = []
            while len(statuses) < 3:
                m = json.loads(await asyncio.wait_for(junk.recv(), 10))
                if m["op"] == "status":
                    statuses.append(m)
            got["junk"] = statuses
        started.set()
        await asyncio.get_running_loop().run_in_executor(None, go.wait)
        msgs: dict[int, list] = {n: [] for n in range(len(TOPICS))}
        try:
            async for frame in ws:  # until the watch ends and its server stops
                if isinstance(frame, bytes) and frame[0] == 0x01:  # MessageData
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    msgs[sub].append((log_time, frame[13:]))
        except websockets.ConnectionClosed:
            pass
        got["msgs"] = msgs


def test_watch_serves_the_run_live(tmp_path):
    (port,) = free_ports(1)
    sw = Swarm(tmp_path, 2, ["--steps", str(K), "--particles", "60", "--quiet"], "fglive", False)
    watch = None
    try:
        watch = subprocess.Popen(
            [*CLI, "watch", "--swarm", "fglive", "--connect", sw.ep[0], "--agents", "2"]
            + ["--key-file", str(sw.auth["key_file"]), "--foxglove", f"127.0.0.1:{port}"]
            + ["--timeout", "60"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        line = watch.stderr.readline()
        assert f"ws://127.0.0.1:{port}" in line, line
        started, go, got = threading.Event(), threading.Event(), {}
        t = threading.Thread(
            target=lambda: asyncio.run(_client(f"ws://127.0.0.1:{port}", started, go, got))
        )
        t.start()
        assert started.wait(30), "the client never subscribed"
        sw.start_agents()  # only now: every tick comes after the subscription
        go.set()
        rc, _out, err = sw.wait()
        assert rc == 0, err
        assert watch.wait(timeout=60) == 0, watch.stderr.read()
        t.join(timeout=30)
        assert not t.is_alive()
    finally:
        if watch is not None and watch.poll() is None:
            watch.kill()
            watch.wait()
        if watch is not None:
            watch.stderr.close()
        sw.stop()
    assert got["info"]["name"] == "lmswarm watch fglive"
    ch = got["channels"]
    assert (
        ch["/metrics"]["encoding"] == "json" and ch["/metrics"]["schemaName"] == "lmswarm.Metrics"
    )
    assert ch["/agents/0/pose"]["schemaName"] == "foxglove.PoseInFrame"
    assert [m["level"] for m in got["junk"]] == [2, 2, 2]  # errors, to the junk client only
    msgs = got["msgs"]
    for n, topic in enumerate(TOPICS[:-1]):
        assert len(msgs[n]) == K + 1, (topic, len(msgs[n]))
    ticks = [json.loads(p)["tick"] for _t, p in msgs[0]]
    assert ticks == list(range(K + 1))  # every tick, in order, from authenticated reports
    assert all(json.loads(p)["rmse"] is not None for _t, p in msgs[0])
