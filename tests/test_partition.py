"""Real links between two network namespaces (benchmarks/netns_radio.py): partitions by
``ip link set down``/``up`` and ``tbf`` rate caps, with real processes and Zenoh sessions.

Side A holds the world and agents 0, 1; side B agents 2, 3. Skipped with the reason where
network namespaces cannot be made (not root, no ``ip``/``tc``, or not permitted); every
namespace is deleted whatever happens. Kept lean: 60 ticks (the faults at tick 25), 100
particles.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from netns_radio import (  # noqa: E402
    Fault,
    Sides,
    namespaces_permitted,
    run_swarm,
    tag_of_this_process,
    tick_ms,
)

N, STEPS = 4, 60
ARGS = ["--agents", str(N), "--steps", str(STEPS), "--particles", "100", "--seed", "0"]


@pytest.fixture(autouse=True)
def _netns():
    why = namespaces_permitted()
    if why:
        pytest.skip(why)
    yield
    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=False)
    assert tag_of_this_process() not in left.stdout  # this testbed's namespaces deleted


def _finished(s: dict) -> None:
    assert s["exit"] == 0 and s["status"] == "completed", s["stderr"]
    assert "finished_agents" not in s, s["stderr"]  # every agent reported the last tick
    assert math.isfinite(s["rmse"]) and math.isfinite(s["entropy"])
    assert "nan" not in s["stdout"].lower()


def test_a_partition_of_half_the_swarm_on_the_shared_link_is_survived():
    """Both planes on one veth pair, down for 5 s at tick 25: the world paces agents 0 and 1
    on its side, agents 2 and 3 are dropped (recorded cut off and back), rejoin with catch-up
    when the link heals (the last tick waits for them), and every agent finishes."""
    with Sides() as sides:
        clean = run_swarm(sides, N, ARGS, "none")
        s = run_swarm(sides, N, ARGS, "none", (Fault(25, 5.0),))
    _finished(clean)
    _finished(s)
    for i in ("2", "3"):
        spans = s["absent_agents"][i]
        assert spans[0]["from_tick"] >= 25 and spans[-1]["to_tick"] is not None, spans
    assert sum(s["caught_up"][2:]) > 0  # the rejoined agents fetched what they missed
    # the healthy side keeps its pace: agents 0 and 1 are never dropped, and the median tick
    # while 2 and 3 were cut off (two agents planning) is within 1.5x of the clean run's (four
    # agents). It stalled until the link came back while a Zenoh link's close blocked its RX
    # threads (SO_LINGER: agents/linger.py, benchmarks/zenoh_partition_stall.py)
    print({"clean": tick_ms(clean), "partition": tick_ms(s)})
    assert not {"0", "1"} & set(s["absent_agents"]), s["absent_agents"]
    during = tick_ms(s)["during_absence"]
    assert during is not None and during <= 1.5 * tick_ms(clean)["all"], (
        tick_ms(s),
        tick_ms(clean),
    )


def test_a_radio_outage_leaves_everyone_in_the_run():
    """The radio plane on its own veth pair, down for 5 s at tick 25, the control plane
    intact: the agents are out of radio range, not out of the run: all keep measuring, none
    is dropped, all finish."""
    with Sides(split=True) as sides:
        s = run_swarm(sides, N, ARGS, "tcp", (Fault(25, 5.0, "radio"),))
    _finished(s)
    assert any(s["missed_plans"]), s  # the packets across the cut link did not come
    assert not s["absent_agents"], s["absent_agents"]  # nobody dropped from the run


@pytest.mark.parametrize(
    "radio",
    [
        "tcp",
        "udp",
        # not strict: Zenoh's subscriber declarations looped in the group (docs/radio.md, "The
        # multicast flood") and 1 of 3 clean-clone CI runs failed; since each agent subscribes
        # in a spelling of its own it passed every time (session 8), kept non-strict until
        # it has passed in more CI runs
        pytest.param(
            "multicast", marks=pytest.mark.xfail(reason="multicast radio: flood fixed lately")
        ),
    ],
)
def test_a_20_kbit_radio_link_starts_and_finishes(radio):
    """The radio plane on a 20 kbit/s tbf link (queue 50 ms) on side B, the control plane on a
    second, unconstrained pair: the swarm starts and finishes (on one shared 20 kbit/s link
    it never started: the harness's traffic did not fit); the radio plane's bytes are the
    kernel's count of that veth. Over UDP multicast too (one group on both sides' veth; it
    did not start while Zenoh's multicast Join came less often than the lease)."""
    with Sides(split=True) as sides:
        sides.tbf("radio", "20kbit", "50ms")
        s = run_swarm(sides, N, ARGS[:-2] + ["--steps", "30"], radio)
    _finished(s)
    assert s["link"]["radio"]["tx_bytes"] > 0
    assert s["planes"]["radio"]["app_messages"] > 0


def test_both_planes_on_one_20_kbit_link_start_and_every_agent_finishes():
    """Both planes on one 20 kbit/s tbf link (queue 50 ms) on side B, at a 5 s control lease
    (`--lease 5`; at 1 s the lease expired when tbf dropped keep-alives in a burst and the
    swarm never started): it starts, and every agent finishes with its whole final cloud
    (200 particles, 7 pieces). The cloud in one final Report (7.2 KB from each of agents 2
    and 3 at once) overflowed tbf's queue, TCP's retransmissions held the keep-alives behind
    it past the lease, the world closed the links with the rest of the reports, and only
    agents 0 and 1 finished; it now goes in acknowledged pieces (agents/protocol.Cloud)."""
    args = ["--agents", str(N), "--steps", "30", "--seed", "0", "--lease", "5"]
    with Sides() as sides:
        sides.tbf("control", "20kbit", "50ms")
        s = run_swarm(sides, N, args, "none")
    _finished(s)
    assert s["reason"] == "" and s["unfinished_agents"] == [], s["reason"]
    assert s["cloud_wait"]["missing"] == [], s["cloud_wait"]
    assert s["cloud_pieces"] >= N * 7
    assert s["link"]["control"]["tx_bytes"] > 0  # it crossed the capped link
