"""The catch-up books (agents/catchup.py), sans-IO: who is asked for which ticks, and when."""

from __future__ import annotations

from agents.catchup import CATCHUP_GIVE_UP_S, CATCHUP_RETRY_S, Gaps


def test_a_gap_asks_every_peer_once_at_a_time():
    g = Gaps(me=1, n=3)
    g.open(4, 9, now=0.0)
    assert 1 not in g and 0 in g and 2 in g and len(g) == 2
    assert sorted(g.due(0.0)) == [(0, 4, 9), (2, 4, 9)]
    assert g.due(0.1) == []  # one query at a time per peer
    g.open(-3, 11, now=0.2)  # a second gap widens the first: one range from the oldest tick
    assert (g.get(0).lo, g.get(0).hi) == (0, 11)
    assert g.get(1) is None and g.get(None) is None  # not a peer


def test_silence_retries_then_gives_up():
    g = Gaps(0, 2)
    g.open(1, 5, now=0.0)
    assert g.due(0.0) == [(1, 1, 5)]
    g.ended(1, now=1.0)  # no reply: its route may not be back
    assert g.due(1.0 + CATCHUP_RETRY_S / 2) == []
    assert g.due(1.0 + CATCHUP_RETRY_S) == [(1, 1, 5)]
    g.ended(1, now=3.0)
    assert g.due(CATCHUP_GIVE_UP_S + 1.0) == [] and 1 not in g  # given up


def test_a_cut_off_stream_asks_for_the_rest_and_closes_when_served():
    g = Gaps(0, 2)
    g.open(1, 6, now=0.0)
    g.due(0.0)
    for k in (1, 2, 3):
        g.served(1, k)
    g.ended(1, now=0.5)  # the query's timeout cut the stream after tick 3
    assert g.due(0.5) == [(1, 4, 6)]  # at once, for the rest
    for k in (4, 5, 6):
        g.served(1, k)
    g.ended(1, now=0.6)
    assert 1 not in g


def test_a_peer_that_served_part_and_then_nothing_is_closed():
    g = Gaps(0, 2)
    g.open(1, 6, now=0.0)
    g.due(0.0)
    g.served(1, 2)
    g.ended(1, now=0.5)
    assert g.due(0.5) == [(1, 3, 6)]
    g.ended(1, now=0.7)  # nothing more to serve (it kept no later packet)
    assert 1 not in g
    g.ended(1, now=0.8)  # a late end of a closed gap changes nothing
    assert len(g) == 0
