"""Zenoh configuration for swarm processes: peer mode, explicit endpoints, no multicast;
optionally the hardened profile (:func:`harden`: mutual TLS and access control)."""

from __future__ import annotations

import atexit
import hashlib
import hmac
import ipaddress
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import zenoh

from agents import certs

BLOCK_MS = 250.0  # Zenoh's wait_before_close: the longest a blocking send may wait (ms)
# The radio plane's own session keeps its links up with a keep-alive every quarter lease when
# idle. At the control plane's 1 s lease that upkeep was about 1.1 kB/s per agent over TCP and
# 0.4 kB/s over UDP on the wire (docs/studies/radio-emulation), more than a 39 B Psi a tick and
# the floor below which a real capped radio never came up; the world and the agents learn who
# is gone from the control plane, so the radio's links may take 10 s to notice a dead peer.
RADIO_LEASE_MS = 10_000


def make_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
    lease_ms: int = 1000,
    multicast: bool = False,
    block_ms: float = BLOCK_MS,
    autoconnect: bool = True,
) -> zenoh.Config:
    """A peer-mode config; ``config_file`` (Zenoh JSON5) is the base when given.

    Swarm members are wired explicitly (every agent connects to the world and to the agents
    before it), so they do not connect to the peers gossip tells them of (the world and the
    agents pass ``autoconnect`` False): in Zenoh 1.10 that connection attempt runs on the
    thread that delivers the gossiping peer's messages, and towards a peer cut off by a
    partition it stalled every tick of the world for as long as the partition lasted. Gossip
    itself stays on, so an observer (``lmswarm watch``, a test's session) still finds every
    member."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "true" if multicast else "false")
    conf.insert_json5("scouting/delay", "0")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        conf.insert_json5(
            "connect/retry",
            '{"period_init_ms": 100, "period_max_ms": 200, "period_increase_factor": 2}',
        )
    if not autoconnect:
        conf.insert_json5("scouting/gossip/autoconnect", "[]")
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    # a multicast transport's peer is known by its Join messages: Zenoh's default interval
    # (2.5 s) is longer than the lease, and between namespaces a sender was forgotten between
    # Joins (1 of 20 puts delivered); a Join every quarter lease delivered 20 of 20
    conf.insert_json5("transport/multicast/join_interval", str(max(int(lease_ms) // 4, 50)))
    # a message that must not be dropped (declarations, gossip, liveliness) waits at most this
    # long for room on a link whose peer is unreachable, then the link is closed: Zenoh's
    # default (5 s) stalled the thread delivering the world's ticks behind a dead peer's link
    conf.insert_json5(
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        str(int(block_ms * 1000)),
    )
    return conf


MESSAGES = (  # every kind of message Zenoh's access control rules name
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)


def _rule(rid: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict:
    return {
        "id": rid,
        "flows": [flow],
        "messages": list(messages),
        "permission": "allow",
        "key_exprs": list(keys),
    }


PLANES = ("shared", "control", "radio")


def acl(swarm: str, n_agents: int, plane: str = "shared") -> dict:
    """Zenoh ``access_control`` for every member of the hardened profile (the same on each).

    Zenoh checks it on the node that holds it, per transport, against the remote end's
    subject (its certificate's common name): ``ingress`` is what that remote may send here,
    ``egress`` what this node may send it. Everything not allowed is denied; a session without
    a member's certificate matches no subject. Ingress per role, on the control plane:

    - ``world``: put ``tick``; declare and answer the queryable ``seeker/*``; its token
      ``alive/world``; subscribe to ``report/*`` and the agents' tokens;
    - ``agent<i>``: put ``report/i``; query ``seeker/i``; its token ``alive/agent/i``;
      subscribe to ``tick`` and every token;
    - ``watch``: subscribe to ``tick``, ``report/*``, ``psi/*`` and every token, nothing else;
    - ``launcher`` (``lmswarm swarm``'s): put ``exit`` (an agent's process exited), subscribe
      to ``tick`` (for the run's nonce); the world subscribes to ``exit``;

    on the radio plane (``agent<i>`` only: the world and the watch are not on it): put
    ``psi/i``; query the peers' ``history/*``; declare and answer ``history/i`` (catch-up);
    its radio token ``alive/radio/i``; subscribe to ``psi/*`` and the radio tokens. ``plane``
    ``shared`` (one session for both) allows both sets.

    Egress: any message on the swarm's keys to any member.
    """
    if plane not in PLANES:
        raise ValueError(f"plane must be one of {PLANES}, not {plane!r}")

    def k(*parts: object) -> str:
        return "/".join(["lmswarm", swarm, *(str(p) for p in parts)])

    control, radio = plane in ("shared", "control"), plane in ("shared", "radio")
    alive = k("alive", "**")
    watching = [
        _rule(
            "{}-sub",
            "ingress",
            ["declare_subscriber"],
            [k("tick"), k("report", "*"), k("psi", "*")],
        ),
        _rule("{}-live", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], [alive]),
    ]
    per_role: dict[str, list[dict]] = {}
    if control:
        per_role["world"] = [
            _rule("{}-put", "ingress", ["put"], [k("tick")]),
            _rule("{}-qbl", "ingress", ["declare_queryable", "reply"], [k("seeker", "*")]),
            _rule("{}-sub", "ingress", ["declare_subscriber"], [k("report", "*"), k("exit")]),
            _rule("{}-token", "ingress", ["liveliness_token"], [k("alive", "world")]),
            _rule(
                "{}-live",
                "ingress",
                ["declare_liveliness_subscriber", "liveliness_query"],
                [k("alive", "agent", "*")],
            ),
        ]
        per_role["watch"] = watching
        per_role["launcher"] = [
            _rule("{}-put", "ingress", ["put"], [k("exit")]),
            _rule("{}-sub", "ingress", ["declare_subscriber"], [k("tick")]),
        ]
    for i in range(n_agents):
        puts = [k("psi", i)] * radio + [k("report", i)] * control
        queries = [k("seeker", i)] * control + [k("history", "*")] * radio
        tokens = [k("alive", "agent", i)] * control + [k("alive", "radio", i)] * (plane == "radio")
        subs = [k("psi", "*")] * radio + [k("tick")] * control
        rules = [
            _rule("{}-put", "ingress", ["put"], puts),
            _rule("{}-query", "ingress", ["query"], queries),
        ]
        if radio:
            rules.append(
                _rule("{}-qbl", "ingress", ["declare_queryable", "reply"], [k("history", i)])
            )
        rules += [
            _rule("{}-token", "ingress", ["liveliness_token"], tokens),
            _rule("{}-sub", "ingress", ["declare_subscriber"], subs),
            watching[1],
        ]
        per_role[f"agent{i}"] = rules
    everything = list(MESSAGES)
    rules = [_rule("egress", "egress", everything, [k("**")])]
    subjects = [{"id": "members", "cert_common_names": list(per_role)}]
    policies = [{"rules": ["egress"], "subjects": ["members"]}]
    for role, role_rules in per_role.items():
        ids = []
        for r in role_rules:
            rid = r["id"].format(role)
            rules.append({**r, "id": rid})
            ids.append(rid)
        subjects.append({"id": role, "cert_common_names": [role]})
        policies.append({"rules": ids, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def harden(
    conf: zenoh.Config,
    role: str,
    n_agents: int,
    swarm: str,
    cert_dir: str | Path,
    plane: str = "shared",
) -> None:
    """The hardened profile for member ``role`` (``world``, ``agent<i>`` or ``watch``) on
    ``plane`` (:func:`acl`): mutual TLS with the run's certificates in ``cert_dir``
    (:mod:`agents.certs`; a session without a certificate signed by the run's CA is refused at
    the transport), and the access control of :func:`acl` (a member's certificate allows only
    its own role's messages). The endpoints must be ``tls/`` ones (checked by the caller)."""
    ca, pem, key = certs.paths(cert_dir, role)
    tls = {
        "root_ca_certificate": str(ca),
        "listen_private_key": str(key),
        "listen_certificate": str(pem),
        "connect_private_key": str(key),
        "connect_certificate": str(pem),
        "enable_mtls": True,
        # identity is the CA-signed common name, checked by the ACL; addresses vary by host
        "verify_name_on_connect": False,
    }
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    conf.insert_json5("access_control", json.dumps(acl(swarm, n_agents, plane)))


def radio_password(key: bytes, swarm: str, role: str) -> str:
    """Member ``role``'s password on a UDP radio plane: HMAC-SHA256 of the swarm key over the
    swarm and the role (hex), so every member derives every member's from the key alone."""
    return hmac.new(key, f"lmswarm radio {swarm} {role}".encode(), hashlib.sha256).hexdigest()


def udp_radio_acl(swarm: str) -> dict:
    """The access control of a hardened UDP radio plane: over UDP, in both directions, only
    the radio plane's messages (Psi ``psi/*``, catch-up ``history/*``, radio tokens
    ``alive/radio/*``); ticks, seeker and reports cannot go over it. The same for every
    member: Zenoh's user/password authentication proves only the connecting side's name to
    the listening side, so no rule per member can hold in both directions."""

    def k(*parts: str) -> str:
        return "/".join(["lmswarm", swarm, *parts])

    radio = [m for m in MESSAGES if m != "delete"]
    rule = {
        "id": "radio",
        "flows": ["ingress", "egress"],
        "messages": radio,
        "permission": "allow",
        "key_exprs": [k("psi", "*"), k("history", "*"), k("alive", "radio", "*")],
    }
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [rule],
        "subjects": [{"id": "udp", "link_protocols": ["udp"]}],
        "policies": [{"rules": ["radio"], "subjects": ["udp"]}],
    }


def harden_udp_radio(conf: zenoh.Config, role: str, n_agents: int, swarm: str, key: bytes) -> Path:
    """The hardened profile of a UDP radio plane (Zenoh has no TLS over UDP): Zenoh's
    user/password transport authentication, user ``role`` with :func:`radio_password`, the
    dictionary of every agent's in a private file (mode 600, removed at exit; returned), and
    :func:`udp_radio_acl`. A session without the swarm key cannot open a transport to a
    member's listening endpoint (refused at the handshake), and the plane carries only radio
    messages. Weaker than the mutual TLS of a ``tls/`` radio plane: the connecting side does
    not authenticate the side it connects to, every member knows every member's password (all
    derive from the one swarm key, as every member can already make every Psi's MAC), and no
    member is held to its own keys; the Psi MACs still authenticate every packet."""
    fd, name = tempfile.mkstemp(prefix="lmswarm-radio-", suffix=".txt")
    path = Path(name)
    atexit.register(path.unlink, True)
    users = [f"agent{i}" for i in range(n_agents)]
    with os.fdopen(fd, "w") as f:  # mkstemp: mode 600
        f.writelines(f"{u}:{radio_password(key, swarm, u)}\n" for u in users)
    auth = {"user": role, "password": radio_password(key, swarm, role), "dictionary_file": name}
    conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    conf.insert_json5("access_control", json.dumps(udp_radio_acl(swarm)))
    return path


def bad_endpoints(endpoints: Sequence[str]) -> list[str]:
    """The endpoints the hardened profile cannot use (all but ``tls/``)."""
    return [e for e in endpoints if not e.startswith("tls/")]


def radio_kind(endpoints: Sequence[str]) -> str:
    """What a hardened radio plane on ``endpoints`` runs on: ``tls`` (all ``tls/``), ``udp``
    (all unicast ``udp/``), else ValueError (one line: multicast, mixed or other schemes)."""
    kinds = {e.split("/", 1)[0] for e in endpoints}
    if kinds == {"udp"}:
        if any(is_multicast(e) for e in endpoints):
            raise ValueError(
                "a hardened radio plane cannot be UDP multicast (Zenoh's multicast transport "
                "authenticates no peer): use tls/ or unicast udp/ endpoints"
            )
        return "udp"
    if kinds == {"tls"}:
        return "tls"
    raise ValueError(
        "a hardened radio plane needs tls/ endpoints (mutual TLS) or unicast udp/ ones "
        f"(user/password from the swarm key), all of one kind, not {', '.join(endpoints)}"
    )


def is_multicast(endpoint: str) -> bool:
    """Whether ``endpoint`` (``udp/224.0.0.224:7450#iface=eth1``) is a multicast group."""
    host = endpoint.split("/", 1)[1].split("#", 1)[0].rsplit(":", 1)[0].strip("[]")
    try:
        return ipaddress.ip_address(host).is_multicast
    except ValueError:
        return False
