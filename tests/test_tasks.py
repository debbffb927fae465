"""run_tasks on an interrupt: the command ends at once, and no task handed to the workers'
queue runs after it (they used to: the interpreter's exit waited for every running and queued
task, 90 s for six 30-second tasks on 2 workers)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import os, sys, time
sys.path.insert(0, {root!r})
from lmswarm.experiments.tasks import run_tasks

def slow(t):
    open(os.path.join({out!r}, f"started-{{t}}"), "w").close()
    time.sleep(30)
    return t

if __name__ == "__main__":
    try:
        run_tasks(slow, list(range(6)), 2, print)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
"""


def _workers(pid: int) -> list[int]:
    kids = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(k) for k in kids.read_text().split()] if kids.exists() else []


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_workers_die_with_a_killed_parent(tmp_path):
    """SIGKILL to the parent (a crash): its workers get the parent-death signal and end (they
    used to catch it as a KeyboardInterrupt inside the task and then wait forever on their
    queue, orphaned)."""
    script = tmp_path / "run.py"
    script.write_text(SCRIPT.format(root=str(ROOT), out=str(tmp_path)))
    p = subprocess.Popen([sys.executable, str(script)], stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 60
        while len(list(tmp_path.glob("started-*"))) < 2 and time.monotonic() < end:
            time.sleep(0.05)
        kids = _workers(p.pid)
        assert len(kids) == 2
    finally:
        p.kill()
        p.wait()
    end = time.monotonic() + 10
    while any(_alive(k) for k in kids) and time.monotonic() < end:
        time.sleep(0.05)
    assert not any(_alive(k) for k in kids), "orphaned workers"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupt_stops_running_and_queued_tasks(tmp_path, sig):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT.format(root=str(ROOT), out=str(tmp_path)))
    p = subprocess.Popen([sys.executable, str(script)], stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 60
        while len(list(tmp_path.glob("started-*"))) < 2 and time.monotonic() < end:
            time.sleep(0.05)
        assert len(list(tmp_path.glob("started-*"))) == 2, "the workers never started"
        p.send_signal(sig)
        t0 = time.monotonic()
        assert p.wait(timeout=25) == 0  # the script catches the interrupt
        stopped = time.monotonic() - t0
        err = p.stderr.read()
    finally:
        p.kill()
        p.wait()
        p.stderr.close()
    assert "interrupted" in err and "Traceback" not in err
    assert stopped < 20  # not the 30 s of a running task
    time.sleep(0.5)
    assert len(list(tmp_path.glob("started-*"))) == 2  # no queued task ran
