"""A stranger's decoder: every key of a live 4-agent swarm, decoded from `docs/wire.md` alone.

The decoding code below uses only msgpack, the standard library and the layout that
`docs/wire.md` documents: no lmswarm import. lmswarm's command-line builders only start the
world and the agents on 127.0.0.1 (with a key file the observer also holds, so it checks every
tag), and zenoh only subscribes and queries. If this test fails after a change to the wire,
`docs/wire.md` no longer tells a stranger the truth: mend the document with the code. A key
this decoder does not know fails the test, so a new key is documented before it lands.
"""

from __future__ import annotations

import hashlib
import hmac
import itertools
import json
import math
import os
import struct
import subprocess
import threading
import time

import msgpack
import pytest
import zenoh

from agents.commands import agent_cmd, loopback, world_cmd

pytestmark = pytest.mark.zenoh

N, STEPS, PARTICLES, WINDOW, HORIZON, BITS = 4, 8, 60, 2, 3, 4
AREA, FUEL0 = 1000.0, 200.0  # the paper scenario: [-1000, 1000]^2, gamma_0 = 200
ARGS = ["--agents", str(N), "--steps", str(STEPS), "--particles", str(PARTICLES)]
ARGS += ["--window", str(WINDOW), "--seed", "3", "--quiet"]
KEY = b"a stranger's swarm key 0123456789"

# ---------------------------------------------------------------------------------------------
# The decoder: docs/wire.md, sections "Conventions", "Tags", "Psi packets" and "Messages".
DOMAIN = b"lmswarm/1\0"
L = 2**BITS
NO_DETECTION = -1
KINDS = {  # kind: (name, field names in order)
    1: ("Tick", ("k", "order", "positions", "stop", "nonce")),
    2: ("Hello", ("i", "peers")),
    3: (
        "Report",
        (
            "i",
            "k",
            "state",
            "outcome",
            "plan",
            "decision_s",
            "fuse_s",
            "timing",
            "est",
            "cov",
            "links",
            "counters",
            "particles",
            "weights",
        ),
    ),
    4: ("Join", ("challenge",)),
    5: ("Welcome", ("challenge", "nonce")),
    6: ("Measure", ("k", "pose")),
    7: ("Reading", ("k", "detected", "rss", "bear")),
    8: ("Catchup", ("i", "k_from", "k_to")),
    9: ("Back", ("i", "k")),
    10: ("Exited", ("i", "code")),
}


def tag(key: bytes, nonce: bytes, keyexpr: str, body: bytes, n: int) -> bytes:
    """HMAC-SHA256(key, DOMAIN | nonce | 0 | keyexpr | 0 | body), first n bytes."""
    msg = DOMAIN + nonce + b"\0" + keyexpr.encode() + b"\0" + body
    return hmac.new(key, msg, hashlib.sha256).digest()[:n]


def open_message(data: bytes, keyexpr: str, nonce: bytes) -> tuple[str, dict]:
    """A message: msgpack [1, kind, *fields] followed by a 16-byte tag."""
    body, mac = data[:-16], data[-16:]
    assert hmac.compare_digest(mac, tag(KEY, nonce, keyexpr, body, 16)), keyexpr
    version, kind, *values = msgpack.unpackb(body, raw=False)
    assert version == 1
    name, names = KINDS[kind]
    assert len(values) == len(names), name
    return name, dict(zip(names, values, strict=True))


def seal_message(kind: int, values: list, keyexpr: str, nonce: bytes) -> bytes:
    body = msgpack.packb([1, kind, *values], use_bin_type=True)
    return body + tag(KEY, nonce, keyexpr, body, 16)


def open_psi(data: bytes, swarm: str, nonce: bytes) -> dict:
    """A Psi packet: msgpack [1, sender, tick, seq, z, state, plan, window, check]."""
    assert len(data) <= 512
    arr = msgpack.unpackb(data, raw=False)
    assert type(arr) is list and len(arr) == 9 and arr[0] == 1
    context = DOMAIN + nonce + b"\0" + f"lmswarm/{swarm}/psi".encode() + b"\0"
    first8 = msgpack.packb(arr[:8], use_bin_type=True)
    want = hmac.new(KEY, context + first8, hashlib.sha256).digest()[:8]
    assert hmac.compare_digest(arr[8], want)
    _, sender, tick, seq, z, state, plan, window = arr[:8]
    x, y, phi, gamma = struct.unpack("<4f", state)
    win = [(t, wz, struct.unpack("<3f", pose)) for t, wz, pose in window]
    return dict(sender=sender, tick=tick, seq=seq, z=z, pose=(x, y, phi), fuel=gamma,
                plan=plan, window=win)  # fmt: skip


def quantize(detected: bool, rss: float, bear: float, phi: float) -> int:
    """The wire's z of a seeker reading (docs/model.md, Quantization; paper scenario)."""
    if not detected:
        return NO_DETECTION
    rss_max = 66.8 * math.log10(1 + 600 / 5)  # mu log10(1 + range_max / alpha_min)
    fov = math.radians(60)
    a = min(max(math.floor(rss / rss_max * L), 0), L - 1)
    rel = math.remainder(bear - phi, 2 * math.pi)
    b = min(max(math.floor((rel + fov) / (2 * fov) * L), 0), L - 1)
    return a * L + b


# ---------------------------------------------------------------------------------------------
def inside(x: float, y: float) -> bool:
    return abs(x) <= AREA and abs(y) <= AREA


def check_pose(x: float, y: float, phi: float) -> None:
    assert inside(x, y) and -math.pi - 1e-6 <= phi <= math.pi + 1e-6


def test_a_stranger_decodes_every_key_of_a_live_swarm(tmp_path):
    swarm = f"stranger{os.getpid()}"
    key_file = tmp_path / "swarm.key"
    fd = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(KEY)
    wiring = loopback(N)
    # realtime pacing: ticks of 0.4 s leave the observer time to query during the run (and the
    # agents, on a loaded machine, time to finish every tick)
    opts = {"key_file": key_file, "pace": "realtime", "period": 0.4}
    procs = [subprocess.Popen(world_cmd(wiring, swarm, ARGS, **opts), stdout=subprocess.DEVNULL)]
    samples: list[tuple[str, bytes]] = []
    tokens: list[tuple[str, str]] = []
    lock, started = threading.Lock(), threading.Event()

    def on_sample(s) -> None:
        with lock:
            samples.append((str(s.key_expr), s.payload.to_bytes()))
        if str(s.key_expr).endswith("/tick"):
            started.set()

    def on_token(s) -> None:
        with lock:
            tokens.append((str(s.key_expr), str(s.kind)))

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([wiring.world]))
    prefix = f"lmswarm/{swarm}"
    try:
        with zenoh.open(conf) as obs:
            subs = [
                obs.declare_subscriber(f"{prefix}/**", on_sample),
                obs.liveliness().declare_subscriber(f"{prefix}/alive/**", on_token, history=True),
            ]
            time.sleep(0.3)  # the subscription reaches the world before the run can start
            for i in range(N):
                procs.append(subprocess.Popen(agent_cmd(wiring, i, swarm, ARGS, key_file=key_file)))
            assert started.wait(30), "no tick within 30 s"
            # the run's nonce, from a tick (its tag binds that same nonce)
            with lock:
                first = next(d for k, d in samples if k.endswith("/tick"))
            nonce = msgpack.unpackb(first[:-16], raw=False)[6]
            assert len(nonce) == 16
            while not any(k.endswith("/psi/3") and open_psi(d, swarm, nonce)["tick"] >= 2
                          for k, d in list(samples)):  # fmt: skip
                time.sleep(0.05)
            with lock:
                snapshot = list(samples)
            replies = query_the_queryables(obs, prefix, swarm, nonce, snapshot)
            for p in procs:
                assert p.wait(timeout=30) == 0
            for s in subs:
                s.undeclare()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()

    with lock:
        seen = list(samples)
    check_all(seen, tokens, replies, swarm, prefix, nonce)


def query_the_queryables(obs, prefix: str, swarm: str, nonce: bytes, seen: list) -> dict:
    """seeker/<i>: Join -> Welcome (sealed with an empty nonce), Measure -> Reading;
    history/<j>: Catchup -> the Psi packets j sent."""
    out: dict = {"challenge": os.urandom(16), "readings": {}, "history": []}
    ke = f"{prefix}/seeker/0"
    payload = seal_message(4, [out["challenge"]], ke, b"")
    out["welcome"] = [
        open_message(r.ok.payload.to_bytes(), ke, b"")
        for r in obs.get(ke, payload=payload, timeout=5)
        if r.ok is not None
    ]
    # Measure: tick 1 from each agent's tick-1 pose (the world's draw depends only on the
    # agent and the tick, so the reading is the one the agent quantized into its z)
    for ke_psi, data in seen:
        if "/psi/" in ke_psi and (p := open_psi(data, swarm, nonce))["tick"] == 1:
            ke = f"{prefix}/seeker/{p['sender']}"
            payload = seal_message(6, [1, list(p["pose"])], ke, nonce)
            for r in obs.get(ke, payload=payload, timeout=5):
                if r.ok is not None:
                    out["readings"][p["sender"]] = open_message(r.ok.payload.to_bytes(), ke, nonce)
    ke = f"{prefix}/history/1"
    payload = seal_message(8, [0, 0, 2], ke, nonce)  # agent 0 asks agent 1 for ticks 0..2
    for r in obs.get(ke, payload=payload, timeout=5, consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is not None:
            out["history"].append((str(r.ok.key_expr), r.ok.payload.to_bytes()))
    return out


def check_all(seen, tokens, replies, swarm, prefix, nonce) -> None:
    ticks, psi, reports = by_key(seen, swarm, prefix, nonce)
    check_ticks(ticks)
    for i in range(N):
        check_psi([p for p, _ in psi[i]])
        check_reports(reports[i], [p for p, _ in psi[i]])
    check_queries(replies, psi, swarm, prefix, nonce)
    # alive/**: the world's token and each agent's
    put = {k.removeprefix(prefix + "/") for k, kind in tokens if "PUT" in kind}
    assert put == {"alive/world", *(f"alive/agent/{i}" for i in range(N))}


def by_key(seen, swarm, prefix, nonce) -> tuple[list, dict, dict]:
    """Every sample decoded by its key: tick, psi/<i>, report/<i>; any other key fails."""
    ticks, psi, reports = [], {i: [] for i in range(N)}, {i: [] for i in range(N)}
    for ke, data in seen:
        rest = ke.removeprefix(prefix + "/")
        if rest == "tick":
            name, m = open_message(data, ke, nonce)
            assert name == "Tick" and m["nonce"] == nonce
            ticks.append(m)
        elif rest.startswith("psi/"):
            i = int(rest.split("/")[1])
            p = open_psi(data, swarm, nonce)
            assert p["sender"] == i
            psi[i].append((p, data))
        elif rest == "exit":  # lmswarm swarm's launcher: an agent's process exited
            name, m = open_message(data, ke, nonce)
            assert name == "Exited" and 0 <= m["i"] < N and 0 <= m["code"] <= 255
        elif rest.startswith("report/"):
            i = int(rest.split("/")[1])
            name, m = open_message(data, ke, nonce)
            assert name in ("Hello", "Report", "Back") and m["i"] == i
            reports[i].append((name, m))
        else:
            raise AssertionError(f"a key docs/wire.md does not describe: {ke}")
    return ticks, psi, reports


def check_ticks(ticks: list[dict]) -> None:
    # tick: k = 0..STEPS in order, then the stop tick STEPS + 1
    assert [t["k"] for t in ticks] == [*range(STEPS + 1), STEPS + 1]
    assert [t["stop"] for t in ticks] == [False] * (STEPS + 1) + [True]
    for t in ticks[:-1]:
        assert sorted(t["order"]) == list(range(N))
        for i, x, y in t["positions"]:
            assert 0 <= i < N and inside(x, y)


def check_psi(ps: list[dict]) -> None:
    # psi/<i>: one packet per tick, seq and tick increasing, poses inside, plans of T actions
    assert [p["tick"] for p in ps] == list(range(STEPS + 1))
    assert all(a["seq"] < b["seq"] for a, b in itertools.pairwise(ps))
    assert ps[0]["z"] is None  # no measurement at tick 0
    for p in ps:
        check_pose(*p["pose"])
        assert 0 < p["fuel"] <= FUEL0
        assert p["z"] is None or -1 <= p["z"] < L * L
        assert all(a in (0, 1, 2) for a in p["plan"])
        assert len(p["plan"]) == (HORIZON if p["tick"] < STEPS else 0)
        assert len(p["window"]) <= WINDOW
        for t, wz, pose in p["window"]:
            assert t < p["tick"] and -1 <= wz < L * L
            check_pose(*pose)
    # the window repeats the sender's own earlier measurements
    by_tick = {p["tick"]: p for p in ps}
    for p in ps:
        for t, wz, pose in p["window"]:
            assert wz == by_tick[t]["z"]
            assert pose == pytest.approx(by_tick[t]["pose"])


def check_reports(reports: list[tuple[str, dict]], ps: list[dict]) -> None:
    # report/<i>: Hello until the run starts, then one Report per tick
    names = [n for n, _ in reports]
    first = names.index("Report")
    assert set(names[:first]) == {"Hello"} and set(names[first:]) == {"Report"}
    reps = [m for n, m in reports if n == "Report"]
    # the final Report comes again, the same, when the world's Got of the cloud's last piece
    # says it has none (docs/wire.md, Cloud): it went on another path than the queries
    while len(reps) > STEPS + 1 and reps[-1]["k"] == reps[-2]["k"] == STEPS:
        assert reps.pop() == reps[-1]
    assert [r["k"] for r in reps] == list(range(STEPS + 1))
    for r, p in zip(reps, ps, strict=True):
        assert r["state"][:2] == pytest.approx(p["pose"][:2], abs=1e-3)  # float32 on psi
        # the report's outcome is the filter's index: -1 none, L*L no detection
        assert r["outcome"] == {None: -1, -1: L * L}.get(p["z"], p["z"])
        assert len(r["timing"]) == 6 and len(r["est"]) == 2 and len(r["cov"]) == 4
        assert dict(r["links"])["sent"] >= 0
    # the final cloud goes to the world in Cloud pieces on seeker/<i> (queries, which an
    # observer's subscriber does not see), not in the final Report
    assert all(r["particles"] == b"" and r["weights"] == b"" for r in reps)


def check_queries(replies, psi, swarm, prefix, nonce) -> None:
    # seeker: the Welcome returns our challenge and the run's nonce
    (name, w), = replies["welcome"]  # fmt: skip
    assert name == "Welcome" and w["challenge"] == replies["challenge"] and w["nonce"] == nonce
    # seeker: the world's reading of tick 1 from each agent's pose is that agent's z of tick 1
    assert sorted(replies["readings"]) == list(range(N))
    for i, (name, r) in replies["readings"].items():
        assert name == "Reading" and r["k"] == 1
        z1 = psi[i][1][0]
        assert quantize(r["detected"], r["rss"], r["bear"], z1["pose"][2]) == z1["z"]
    # history/1: agent 1's packets of ticks 0..2, byte for byte as it sent them on psi/1
    sent = {open_psi(d, swarm, nonce)["tick"]: d for _, d in psi[1]}
    got = replies["history"]
    assert [k for k, _ in got] == [f"{prefix}/history/1"] * 3
    assert sorted(open_psi(d, swarm, nonce)["tick"] for _, d in got) == [0, 1, 2]
    assert all(d == sent[open_psi(d, swarm, nonce)["tick"]] for _, d in got)
