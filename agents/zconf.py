"""Zenoh configuration for swarm processes: peer mode, explicit endpoints, no multicast."""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh


def make_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
    lease_ms: int = 1000,
    multicast: bool = False,
) -> zenoh.Config:
    """A peer-mode config; ``config_file`` (Zenoh JSON5) is the base when given."""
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
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    return conf
