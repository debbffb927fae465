"""The swarm off loopback: world and agents in separate network namespaces joined by veth
pairs and a bridge, with a tbf rate cap on one link (benchmarks/netns_swarm.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def test_swarm_across_namespaces_equals_the_loopback_run():
    from netns_radio import namespaces_permitted

    why = namespaces_permitted()
    if why:
        pytest.skip(why)
    from netns_swarm import bench

    r = bench(3, 6, 60, "1mbit")
    assert r["same_rmse"], r
    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=False)
    assert "lms" not in left.stdout  # every namespace deleted
