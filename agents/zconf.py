"""Zenoh configuration for swarm processes: peer mode, explicit endpoints, no multicast;
optionally the hardened profile (:func:`harden`: mutual TLS and access control)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import zenoh

from agents import certs

BLOCK_MS = 250.0  # Zenoh's wait_before_close: the longest a blocking send may wait (ms)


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
    # a message that must not be dropped (declarations, gossip, liveliness) waits at most this
    # long for room on a link whose peer is unreachable, then the link is closed: Zenoh's
    # default (5 s) stalled the thread delivering the world's ticks behind a dead peer's link
    conf.insert_json5(
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        str(int(block_ms * 1000)),
    )
    return conf


def _rule(rid: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict:
    return {
        "id": rid,
        "flows": [flow],
        "messages": list(messages),
        "permission": "allow",
        "key_exprs": list(keys),
    }


def acl(swarm: str, n_agents: int) -> dict:
    """Zenoh ``access_control`` for every member of the hardened profile (the same on each).

    Zenoh checks it on the node that holds it, per transport, against the remote end's
    subject (its certificate's common name): ``ingress`` is what that remote may send here,
    ``egress`` what this node may send it. Everything not allowed is denied; a session without
    a member's certificate matches no subject. Ingress per role:

    - ``world``: put ``tick``; declare and answer the queryable ``seeker/*``; its token
      ``alive/world``; subscribe to ``report/*`` and the agents' tokens;
    - ``agent<i>``: put ``psi/i`` and ``report/i``; query ``seeker/i`` and the peers'
      ``history/*``; declare and answer ``history/i`` (catch-up); its token ``alive/agent/i``;
      subscribe to ``psi/*``, ``tick`` and every token;
    - ``watch``: subscribe to ``tick``, ``report/*``, ``psi/*`` and every token, nothing else.

    Egress: any message on the swarm's keys to any member.
    """

    def k(*parts: object) -> str:
        return "/".join(["lmswarm", swarm, *(str(p) for p in parts)])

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
    per_role: dict[str, list[dict]] = {
        "world": [
            _rule("{}-put", "ingress", ["put"], [k("tick")]),
            _rule("{}-qbl", "ingress", ["declare_queryable", "reply"], [k("seeker", "*")]),
            _rule("{}-sub", "ingress", ["declare_subscriber"], [k("report", "*")]),
            _rule("{}-token", "ingress", ["liveliness_token"], [k("alive", "world")]),
            _rule(
                "{}-live",
                "ingress",
                ["declare_liveliness_subscriber", "liveliness_query"],
                [k("alive", "agent", "*")],
            ),
        ],
        "watch": watching,
    }
    for i in range(n_agents):
        per_role[f"agent{i}"] = [
            _rule("{}-put", "ingress", ["put"], [k("psi", i), k("report", i)]),
            _rule("{}-query", "ingress", ["query"], [k("seeker", i), k("history", "*")]),
            _rule("{}-qbl", "ingress", ["declare_queryable", "reply"], [k("history", i)]),
            _rule("{}-token", "ingress", ["liveliness_token"], [k("alive", "agent", i)]),
            _rule("{}-sub", "ingress", ["declare_subscriber"], [k("psi", "*"), k("tick")]),
            watching[1],
        ]
    everything = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "reply",
        "declare_queryable",
        "liveliness_token",
        "liveliness_query",
        "declare_liveliness_subscriber",
    ]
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


def harden(conf: zenoh.Config, role: str, n_agents: int, swarm: str, cert_dir: str | Path) -> None:
    """The hardened profile for member ``role`` (``world``, ``agent<i>`` or ``watch``): mutual
    TLS with the run's certificates in ``cert_dir`` (:mod:`agents.certs`; a session without a
    certificate signed by the run's CA is refused at the transport), and the access control of
    :func:`acl` (a member's certificate allows only its own role's messages). The endpoints
    must be ``tls/`` ones (checked by the caller)."""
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
    conf.insert_json5("access_control", json.dumps(acl(swarm, n_agents)))


def bad_endpoints(endpoints: Sequence[str]) -> list[str]:
    """The endpoints the hardened profile cannot use (all but ``tls/``)."""
    return [e for e in endpoints if not e.startswith("tls/")]
