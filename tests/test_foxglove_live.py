"""The live Foxglove view: a plain WebSocket client (the ``websockets`` package, the
subprotocol ``foxglove.sdk.v1``) on a 10-tick loopback swarm sees the server info and the
advertised channels, subscribes, and receives one message per tick per channel, from
``watch --foxglove`` and from ``swarm --foxglove`` (its watch child ends with the run, also
when the launcher is killed); clients that send junk are closed (code 1008) by the front
while the good client keeps receiving every tick."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import struct
import subprocess
import threading
import time

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")
from test_swarm import Swarm, _children_of  # noqa: E402

from agents.commands import CLI, free_ports  # noqa: E402
from agents.launcher import process_alive  # noqa: E402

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


def test_front_takes_subscribe_and_unsubscribe_only():
    from agents.foxglove_front import junk

    ok = {"op": "subscribe", "subscriptions": [{"id": 0, "channelId": 3}]}
    assert junk(json.dumps(ok)) is None
    assert junk(json.dumps({"op": "unsubscribe", "subscriptionIds": [0, 1]})) is None
    for bad in (
        *JUNK,
        "[]",
        json.dumps({"op": "subscribe", "subscriptions": [{"id": -1, "channelId": 3}]}),
        json.dumps({"op": "subscribe", "subscriptions": [{"id": True, "channelId": 3}]}),
        json.dumps({"op": "unsubscribe", "subscriptionIds": "0"}),
        json.dumps({"op": "getParameters", "parameterNames": []}),
    ):
        assert junk(bad), bad


@pytest.mark.parametrize("address", ["x:99999", "busy"])
def test_swarm_foxglove_address_is_checked_before_anything_starts(address, capsys):
    from lmswarm.cli.app import main

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        if address == "busy":
            address = str(s.getsockname()[1])
        rc = main(["swarm", "--agents", "2", "--foxglove", address])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("lmswarm: error: --foxglove") and len(err.splitlines()) == 1


JUNK = (
    "this is not json {",
    b"\xff\x00junk" * 10,
    json.dumps({"op": "subscribe", "subscriptions": [{"id": 1}]}),
    json.dumps({"op": "advertise", "channels": []}),  # no capability to publish here
)


async def _junk(url: str) -> list[int]:
    """One client per junk frame, each during the run: the close code it gets."""
    codes = []
    for bad in JUNK:
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as junk:
            assert json.loads(await junk.recv())["op"] == "serverInfo"
            await junk.send(bad)
            with contextlib.suppress(websockets.ConnectionClosed):
                while True:
                    await asyncio.wait_for(junk.recv(), 10)
            codes.append(junk.close_code)
    return codes


async def _subscribe(ws, got: dict) -> None:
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


async def _receive(ws, url: str, got: dict, parent: int | None = None) -> None:
    """Every MessageData frame until the server stops, while junk clients come and go;
    ``parent``'s children when the first one came."""
    junk = asyncio.ensure_future(_junk(url))
    msgs: dict[int, list] = {n: [] for n in range(len(TOPICS))}
    with contextlib.suppress(websockets.ConnectionClosed):
        async for frame in ws:  # until the watch ends and its server stops
            if isinstance(frame, bytes) and frame[0] == 0x01:  # MessageData
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                msgs[sub].append((log_time, frame[13:]))
                if parent is not None and "kids" not in got:
                    got["kids"] = _children_of(parent)
    got["msgs"] = msgs
    got["junk"] = await junk


async def _client(url: str, started: threading.Event, go: threading.Event, got: dict) -> None:
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:
        await _subscribe(ws, got)
        started.set()
        await asyncio.get_running_loop().run_in_executor(None, go.wait)
        await _receive(ws, url, got)


def _check(got: dict, swarm: str, ticks: range) -> None:
    assert got["info"]["name"] == f"lmswarm watch {swarm}"
    ch = got["channels"]
    assert (
        ch["/metrics"]["encoding"] == "json" and ch["/metrics"]["schemaName"] == "lmswarm.Metrics"
    )
    assert ch["/agents/0/pose"]["schemaName"] == "foxglove.PoseInFrame"
    assert got["junk"] == [1008] * len(JUNK)  # each junk client closed: policy violation
    msgs = got["msgs"]
    seen = [json.loads(p)["tick"] for _t, p in msgs[0]]
    assert seen == list(ticks)  # every tick, in order, from authenticated reports
    assert all(json.loads(p)["rmse"] is not None for _t, p in msgs[0])
    times = [t for t, _p in msgs[0]]  # one log time per tick, shared by its messages
    for n, topic in enumerate(TOPICS[:-1]):
        assert [t for t, _p in msgs[n]] == times, topic  # one message per tick per channel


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
    _check(got, "fglive", range(K + 1))


def test_swarm_serves_its_run_live_and_ends_its_watch(tmp_path):
    """``swarm --foxglove PORT``: the launcher's watch child serves the run (the world starts
    once it serves, realtime ticks of 0.3 s give the client time to subscribe: every tick
    from the first one it saw to the last), and is gone when the run ends."""
    (port,) = free_ports(1)
    out = tmp_path / "o"
    p = subprocess.Popen(
        [*CLI, "swarm", "--agents", "2", "--steps", str(K), "--particles", "60", "--quiet"]
        + ["--pace", "realtime", "--period", "0.3", "--swarm", "fgswarm"]
        + ["--foxglove", str(port), "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    got: dict = {}
    try:

        async def client() -> None:
            url = f"ws://127.0.0.1:{port}"
            for _ in range(300):
                try:
                    ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"])
                    break
                except OSError:
                    await asyncio.sleep(0.05)
            async with ws:
                await _subscribe(ws, got)
                await _receive(ws, url, got, p.pid)

        asyncio.run(asyncio.wait_for(client(), 90))
        rc = p.wait(timeout=60)
        err = p.stderr.read()
        assert rc == 0, err
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        p.stderr.close()
    assert len(got["kids"]) == 4  # the watch, the world, 2 agents
    assert not [k for k in got["kids"] if process_alive(k)], "children left behind"
    assert "Foxglove live view at ws://127.0.0.1:" in err and "Traceback" not in err
    first = json.loads(got["msgs"][0][0][1])["tick"]
    assert first <= K // 2, first
    _check(got, "fgswarm", range(first, K + 1))
    assert (out / "result.npz").exists()


def test_swarm_killed_takes_its_watch_along(tmp_path):
    """SIGKILL to the launcher (a crash, or a test that gives up): its children, the live
    view's watch among them, get SIGTERM from the kernel and leave."""
    (port,) = free_ports(1)
    p = subprocess.Popen(
        [*CLI, "swarm", "--agents", "2", "--steps", "500", "--particles", "60", "--quiet"]
        + ["--foxglove", f"127.0.0.1:{port}", "--out", str(tmp_path / "o")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        kids: list[int] = []
        while time.monotonic() < deadline and len(kids) < 4:
            kids = _children_of(p.pid)
            time.sleep(0.1)
        assert len(kids) == 4, "watch, world and 2 agents should be running"
        with socket.create_connection(("127.0.0.1", port), timeout=30):
            pass  # the view serves
        p.kill()
        p.wait()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and [k for k in kids if process_alive(k)]:
            time.sleep(0.1)
        assert not [k for k in kids if process_alive(k)], "children left behind"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)  # whatever is left of this test's group
