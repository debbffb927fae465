"""The hardened profile, layer by layer, with a foreign Zenoh session as the attacker: refused at
the transport (no certificate of the run's CA), denied by the access control (a member's
certificate used for another member's keys), rejected by the MAC (a member's certificate on its
own key, without the swarm key). Certificates are made on the spot (agents.certs, openssl).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from agents import certs
from agents import protocol as P
from agents.commands import free_ports
from agents.zconf import acl, harden, make_config
from lmswarm.wire.codec import Codec, PacketError
from lmswarm.wire.packets import Psi
from tests.test_chaos import FAST, clean_rmse
from tests.test_swarm import Swarm

pytestmark = [
    pytest.mark.zenoh,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command"),
]
SW = "acl"


@pytest.fixture(scope="module")
def tls(tmp_path_factory):
    """The run's certificates (4 agents), and a second CA's, as a stranger would make."""
    d = tmp_path_factory.mktemp("tls")
    return certs.generate(d / "run", certs.roles(4)), certs.generate(d / "other", certs.roles(4))


def _session(role: str | None, folder, listen=(), connect=(), rules=True) -> zenoh.Session:
    """A session with ``role``'s certificate; ``rules`` False drops its own access control
    (an attacker's, so that what is denied is denied by the receiver)."""
    conf = make_config(listen, connect)
    if role is not None:
        harden(conf, role, 4, SW, folder)
        if not rules:
            conf.insert_json5("access_control", '{"enabled": false}')
    return zenoh.open(conf)


def test_certificates_per_member_and_no_ca_key(tls):
    run, _ = tls
    names = sorted(p.name for p in run.iterdir())
    assert "ca.key" not in names  # nobody can sign a member after the run's start
    assert names == sorted(
        ["ca.pem", *(f"{r}.{e}" for r in certs.roles(4) for e in ("pem", "key"))]
    )
    assert (run / "agent0.key").stat().st_mode & 0o077 == 0
    with pytest.raises(certs.CertError, match=r"no agent9\.pem"):
        certs.paths(run, "agent9")


def test_acl_allows_each_role_only_its_own_keys():
    a = acl(SW, 2)
    assert a["default_permission"] == "deny" and a["enabled"] is True
    by_id = {r["id"]: r for r in a["rules"]}
    put = {p["subjects"][0]: [k for r in p["rules"] if "put" in by_id[r]["messages"]
                              and by_id[r]["flows"] == ["ingress"] for k in by_id[r]["key_exprs"]]
           for p in a["policies"][1:]}  # fmt: skip
    assert put == {
        "world": [f"lmswarm/{SW}/tick"],
        "watch": [],
        "launcher": [f"lmswarm/{SW}/exit"],
        "agent0": [f"lmswarm/{SW}/psi/0", f"lmswarm/{SW}/report/0"],
        "agent1": [f"lmswarm/{SW}/psi/1", f"lmswarm/{SW}/report/1"],
    }
    json.dumps(a)  # what Zenoh is given


def test_each_layer_refuses_the_foreign_session(tls):
    """A hardened member (agent 0) listening; foreign sessions connect and put on psi/0,
    psi/1, tick and report/0. Without a certificate (plain tcp, or one of another CA) nothing
    arrives; with agent 1's certificate only psi/1 and report/1 arrive (the rules deny the
    rest), and the MAC rejects the Psi forged without the swarm key; with the world's only
    tick."""
    run, other = tls
    port = free_ports(1)[0]
    got: list[str] = []
    lock = threading.Lock()
    nonce = b"n" * P.NONCE_LEN
    codec = P.psi_codec(16, b"the swarm key, 16+ bytes", SW, nonce)  # agent 0's
    forged = P.psi_codec(16, b"not the swarm key, 16+", SW, nonce).encode(
        Psi(1, 3, 5, (1.0, 2.0, 0.0, 100.0), (0, 0, 0))
    )
    mac_rejected: list[str] = []

    def on(sample) -> None:
        k = str(sample.key_expr).split("/", 2)[2]
        if k.startswith("psi/"):
            try:
                codec.decode(sample.payload.to_bytes())
            except PacketError:
                mac_rejected.append(k)
        with lock:
            got.append(k)

    keys = ["psi/0", "psi/1", "tick", "report/0", "report/1"]
    cases = [
        ("no certificate", None, run, "tcp", []),
        ("another CA's agent 1", "agent1", other, "tls", []),
        ("agent 1", "agent1", run, "tls", ["psi/1", "report/1"]),
        ("the world", "world", run, "tls", ["tick"]),
        ("the observer", "watch", run, "tls", []),
    ]
    seen = {}
    with _session("agent0", run, listen=[f"tls/127.0.0.1:{port}"]) as s0:
        subs = [s0.declare_subscriber(P.key(SW, k), on) for k in ("psi/*", "tick", "report/*")]
        for label, role, folder, scheme, _ in cases:
            with lock:
                got.clear()
            ep = f"{scheme}/127.0.0.1:{port}"
            with _session(role, folder, connect=[ep], rules=False) as s1:
                time.sleep(0.5)  # the transport is up (or refused) by then
                for k in keys:
                    s1.put(P.key(SW, k), forged if k.startswith("psi/") else b"x")
                time.sleep(0.3)
            with lock:
                seen[label] = sorted(got)
        for s in subs:
            s.undeclare()
    assert seen == {label: sorted(want) for label, _, _, _, want in cases}
    assert mac_rejected == ["psi/1"]  # the one forgery that passed the rules failed the MAC


@pytest.mark.slow
def test_hardened_swarm_under_attack_ends_as_the_clean_run(tls, tmp_path):
    """The 4-agent hardened swarm (processes, tls/, ACL) while a stranger without a
    certificate and a session with agent 1's certificate (but not the swarm key) attack:
    the stranger delivers nothing; agent 1's certificate on psi/0, tick and report/0 is denied
    (nothing arrives, nothing is counted). The run ends with the clean run's RMSE."""
    run, _ = tls
    steps = 40
    sw = Swarm(tmp_path, 4, ["--steps", str(steps), *FAST], SW, start=False, tls_dir=run)
    ticks: list[int] = []

    def on_tick(sample) -> None:
        with contextlib.suppress(P.MessageError):
            m = P.Sealer(None).read(sample.payload.to_bytes(), (P.Tick,))
            if m.nonce:  # the world's, not our own forgeries (which come back to us)
                ticks.append(m.k)

    try:
        stranger = zenoh.open(make_config(connect=[sw.wiring.world.replace("tls/", "tcp/")]))
        sw.start_agents()
        time.sleep(1.0)  # the agents listen: connect to each, not through gossip
        member = _session("agent1", run, connect=sw.ep, rules=False)
        end = time.monotonic() + 10
        while len(list(member.info.peers_zid())) < 5 and time.monotonic() < end:
            time.sleep(0.05)
        assert len(list(member.info.peers_zid())) == 5  # the world and every agent
        sub = member.declare_subscriber(P.key(SW, "tick"), on_tick)
        forge = Codec(16, b"a key that is not the swarm key")
        wrong = P.Sealer(b"a key that is not the swarm key")
        n = 0
        while sw.world.poll() is None:
            k = max(ticks, default=0)
            for j in (0, 1):
                psi = forge.encode(Psi(j, k + 1, 5, (1.0, 2.0, 0.0, 100.0), (0, 0, 0)))
                member.put(P.key(SW, "psi", j), psi)
                stranger.put(P.key(SW, "psi", j), psi)
            for s in (member, stranger):
                s.put(P.key(SW, "tick"), wrong.seal("x", P.Tick(k + 1, (0,), (), True, b"")))
                s.put(P.key(SW, "report", 0), b"junk")
            n += 1
            time.sleep(0.01)
        rc, _, err = sw.wait(60)
        sub.undeclare()
        member.close()
        stranger.close()
    finally:
        sw.stop()
    assert rc == 0, err
    s = json.loads((sw.out / "summary.json").read_text())
    assert s["status"] == "completed" and n > 50
    assert s["dropped_tick"] == [0] * 4  # denied: neither session's ticks arrived
    assert s["world_dropped"].get("report", 0) == 0  # denied on report/0
    assert s["rejected"][1] == 0  # agent 1 never saw the forgeries on psi/0
    # what does arrive (agent 1's certificate on psi/1) the MAC rejects, as in
    # test_each_layer_refuses_the_foreign_session; how much arrives varies from run to run
    # (see docs/security.md), so it is not asserted here
    assert s["foreign"] == [0] * 4 and s["future"] == [0] * 4
    assert s["rmse"] == pytest.approx(clean_rmse(steps), rel=1e-9)
    assert np.isfinite(s["entropy"])


@pytest.mark.slow
def test_hardened_stall_rejoins_and_catches_up_through_the_rules(tls, tmp_path):
    """SIGSTOP agent 1 for 3 s in the hardened swarm: its Back (report/1) and catch-up
    queries (history/j, answered on history/j) pass the rules; it fuses every peer
    measurement. The observer's certificate is enough to follow the ticks."""
    run, _ = tls
    sw = Swarm(tmp_path, 4, ["--steps", "150", *FAST], SW, start=False, tls_dir=run)
    ticks: list[int] = []
    try:
        watcher = _session("watch", run, connect=[sw.wiring.world])
        sub = watcher.declare_subscriber(P.key(SW, "tick"), lambda s: ticks.append(1))
        sw.start_agents()
        end = time.monotonic() + 60
        while len(ticks) < 5 and time.monotonic() < end:
            time.sleep(0.01)
        sw.agents[1].send_signal(signal.SIGSTOP)
        time.sleep(3.0)
        sw.agents[1].send_signal(signal.SIGCONT)
        rc, _, err = sw.wait(120)
        sub.undeclare()
        watcher.close()
    finally:
        sw.stop()
    assert rc == 0, err
    s = json.loads((sw.out / "summary.json").read_text())
    assert s["status"] == "completed" and "1" in s["rejoined_agents"], err
    assert s["caught_up"][1] > 0 and s["missed_measurements"][1] == 0
    assert s["silent_ticks"] == [0] * 4


def test_the_access_rules_per_plane():
    """On a radio plane of its own an agent may put only its Psi, on the control plane only
    its report; the world and the observer are not on the radio plane; shared is both."""

    def puts(a: dict) -> dict:
        by_id = {r["id"]: r for r in a["rules"]}
        return {
            p["subjects"][0]: [
                k
                for r in p["rules"]
                if "put" in by_id[r]["messages"] and by_id[r]["flows"] == ["ingress"]
                for k in by_id[r]["key_exprs"]
            ]
            for p in a["policies"][1:]
        }

    k = f"lmswarm/{SW}"
    assert puts(acl(SW, 2, "radio")) == {"agent0": [f"{k}/psi/0"], "agent1": [f"{k}/psi/1"]}
    control = puts(acl(SW, 2, "control"))
    assert control == {
        "world": [f"{k}/tick"],
        "watch": [],
        "launcher": [f"{k}/exit"],
        "agent0": [f"{k}/report/0"],
        "agent1": [f"{k}/report/1"],
    }
    with pytest.raises(ValueError, match="plane"):
        acl(SW, 2, "air")


def test_a_hardened_udp_radio_plane_admits_only_the_swarm():
    """Agent 0's hardened UDP radio plane listening (user/password from the swarm key, only
    radio keys): a session without credentials, or with agent 1's password of another key,
    delivers nothing; agent 1's, derived from the swarm key, delivers psi/1 but not a tick."""
    from agents.zconf import harden_udp_radio

    key, other = b"the swarm key, 16+ bytes", b"not the swarm key, 16+"
    ep = f"udp/127.0.0.1:{free_ports(1)[0]}"
    got: list[str] = []
    lock = threading.Lock()

    def on(sample) -> None:
        with lock:
            got.append(str(sample.key_expr).split("/", 2)[2])

    cases = [("no credentials", None, []), ("another key", other, []), ("agent 1", key, ["psi/1"])]
    seen = {}
    c0 = make_config([ep], autoconnect=False)
    harden_udp_radio(c0, "agent0", 2, SW, key)
    with zenoh.open(c0) as s0:
        subs = [s0.declare_subscriber(P.key(SW, k), on) for k in ("psi/*", "tick")]
        for label, k1, _ in cases:
            with lock:
                got.clear()
            c1 = make_config([], [ep], autoconnect=False)
            if k1 is not None:
                harden_udp_radio(c1, "agent1", 2, SW, k1)
                c1.insert_json5("access_control", '{"enabled": false}')  # the receiver's rules
            with zenoh.open(c1) as s1:
                time.sleep(0.5)  # the transport is up (or refused) by then
                for k in ("psi/1", "tick"):
                    s1.put(P.key(SW, k), b"x")
                time.sleep(0.3)
            with lock:
                seen[label] = sorted(set(got))
        for s in subs:
            s.undeclare()
    assert seen == {label: want for label, _, want in cases}


@pytest.mark.parametrize("radio", ["tcp", "udp"])
def test_the_hardened_swarm_runs_with_a_radio_plane_of_its_own(radio, tmp_path):
    """lmswarm swarm --hardened --radio tcp (the radio plane over mutual TLS, its own access
    rules) or udp (user/password from the swarm key): the run ends as the simulator's."""
    import subprocess

    from agents.commands import CLI
    from lmswarm.config import Scenario
    from lmswarm.sim.simulator import simulate

    out = tmp_path / radio
    argv = ["--agents", "3", "--steps", "8", "--particles", "60", "--seed", "0"]
    r = subprocess.run(
        [*CLI, "swarm", *argv, "--hardened", "--radio", radio, "--quiet", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and "finished_agents" not in s
    assert s["planes"]["radio"]["app_messages"] >= 3 * 9
    sc = Scenario().replace(scenario={"agents": 3, "n_steps": 8}, filter={"particles": 60})
    assert s["rmse"] == pytest.approx(float(simulate(sc, 0).rmse[-1]), rel=1e-9)
