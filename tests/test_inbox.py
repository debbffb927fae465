"""The agent's inbox wakes its main thread only for an item that can end the current wait."""

from __future__ import annotations

import threading
import time

from agents.inbox import Inbox


def _put_later(box: Inbox, delay: float, *item) -> threading.Thread:
    th = threading.Thread(target=lambda: (time.sleep(delay), box.put(*item)))
    th.start()
    return th


def test_last_wanted_sender_wakes_others_only_queue():
    box = Inbox()
    th = _put_later(box, 0.05, "psi", "from 3", 3)
    t0 = time.monotonic()
    box.wait(0.4, {2, 3})
    assert time.monotonic() - t0 >= 0.35  # 3 arrived, 2 did not: slept to the timeout
    th.join()
    th = _put_later(box, 0.05, "psi", "from 2", 2)
    t0 = time.monotonic()
    box.wait(5.0, {2, 3})  # 3 is already queued, so 2 is the last one: wakes at once
    assert time.monotonic() - t0 < 1.0
    th.join()
    assert [p for _, p in box.drain()] == ["from 3", "from 2"]


def test_queued_items_count_and_ticks_always_wake():
    box = Inbox()
    box.put("psi", "a", 1)
    t0 = time.monotonic()
    box.wait(5.0, {1})  # already here: no sleep
    assert time.monotonic() - t0 < 0.5
    th = _put_later(box, 0.05, "tick", b"t")
    t0 = time.monotonic()
    box.wait(5.0, set())  # nothing wanted: only a tick ends it
    assert time.monotonic() - t0 < 1.0
    th.join()
    assert [k for k, _ in box.drain()] == ["psi", "tick"]
    th = _put_later(box, 0.05, "psi", "b", 4)
    t0 = time.monotonic()
    box.wait(0.3, set())  # a Psi does not wake a wait for nothing
    assert time.monotonic() - t0 >= 0.25
    th.join()
    assert [p for _, p in box.drain()] == ["b"]
