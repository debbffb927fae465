"""Running many tasks and reporting on them: processes (or a Dask cluster), a progress line,
atomic JSON.

Shared by every command that runs seeded tasks (Monte Carlo runs, study replicates):

* :func:`run_tasks` maps a worker over tasks in ``jobs`` processes, results handled in this
  process in completion order; the processes start with multiprocessing's default method
  (``fork`` on Linux before Python 3.14), or the one named by the environment variable
  ``LMSWARM_START_METHOD`` (``fork``, ``spawn`` or ``forkserver``);
* :class:`Progress` is a one-line progress bar on stderr;
* :func:`write_json` writes a result file atomically, as strict JSON.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

_PR_SET_PDEATHSIG = 1
#: the environment variable naming the worker processes' start method (default: Python's)
START_METHOD = "LMSWARM_START_METHOD"
#: BLAS / OpenMP pools read their size when numpy is first imported
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux ``prctl``),
    so a worker or child never outlives the command that started it."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, sig)


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler: SIGTERM ends it
    die_with_parent()
    # One BLAS thread per worker (runs are parallel by process, the matrices small). A fresh
    # interpreter (spawn, forkserver) that has not imported numpy yet reads the variables on
    # its first import; a forked one has the parent's pool, already sized (the CLI sets the
    # variables before numpy loads): threadpoolctl resizes it where installed.
    for v in _THREAD_VARS:
        os.environ.setdefault(v, "1")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(1)


def mp_context() -> multiprocessing.context.BaseContext:
    """The start method of the worker processes: :data:`START_METHOD`'s, else Python's default.

    A bad value is a :class:`lmswarm.config.ConfigError` (one line at the command line)."""
    method = os.environ.get(START_METHOD, "")
    if not method:
        return multiprocessing.get_context()
    valid = multiprocessing.get_all_start_methods()
    if method not in valid:
        from lmswarm.config import ConfigError

        raise ConfigError(f"{START_METHOD} must be one of {valid}, not {method!r}")
    return multiprocessing.get_context(method)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # SIGTERM stops the command like Ctrl-C (one line, no orphans)


def run_tasks(
    worker: Callable[[Any], Any],
    tasks: list,
    jobs: int,
    on_result: Callable[[Any], None],
    dask: str | None = None,
    dask_timeout: float | None = None,
) -> None:
    """``worker(t)`` for every task, in ``jobs`` processes (or on the Dask cluster whose
    scheduler is at ``dask``, reached within ``dask_timeout`` seconds, default
    :data:`lmswarm.experiments.cluster.CONNECT_TIMEOUT_S`); ``on_result`` runs in this process as
    each one finishes (in completion order). On an interrupt (Ctrl-C, or SIGTERM while tasks run)
    the pending ones are cancelled and the workers terminated at once; a worker whose parent dies
    (SIGKILL) gets the parent-death signal, so nothing outlives the command; finished results
    are kept.
    """
    if dask is not None:
        from lmswarm.experiments.cluster import CONNECT_TIMEOUT_S, run_tasks_dask

        timeout = CONNECT_TIMEOUT_S if dask_timeout is None else dask_timeout
        run_tasks_dask(worker, tasks, dask, on_result, timeout)
        return
    if jobs <= 1:
        for t in tasks:
            on_result(worker(t))
        return
    if not tasks:
        return
    ctx = mp_context()
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, _interrupt) if main else None
    ex = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init)
    try:
        pending = {ex.submit(worker, t) for t in tasks}
        while pending:
            fin, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in fin:
                on_result(f.result())
    except BaseException:
        # do not wait for the running tasks, nor for those already handed to the workers'
        # queue: stop the workers now (else the interpreter's exit waits for all of them)
        procs = list((getattr(ex, "_processes", None) or {}).values())
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        raise
    else:
        ex.shutdown()
    finally:
        if main:
            signal.signal(signal.SIGTERM, old)


class Progress:
    """A one-line progress bar on stderr with rate and time left."""

    def __init__(self, total: int, done: int = 0, label: str = "runs", quiet: bool = False):
        self.total, self.done, self.label, self.quiet = total, done, label, quiet
        self.t0, self.start_done = time.monotonic(), done
        self.tty = sys.stderr.isatty()
        self._last = -1.0

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.quiet:
            return
        now = time.monotonic()
        if not self.tty and self.done < self.total and now - self._last < 5.0:
            return
        self._last = now
        new = self.done - self.start_done
        el = now - self.t0
        eta = el / new * (self.total - self.done) if new else float("nan")
        w = 30
        fill = int(w * self.done / max(self.total, 1))
        bar = "#" * fill + "-" * (w - fill)
        msg = (
            f"[{bar}] {self.done}/{self.total} {self.label}  {el:6.0f}s elapsed"
            f"  ~{_fmt_s(eta)} left"
        )
        end = "\r" if self.tty and self.done < self.total else "\n"
        print(msg, end=end, file=sys.stderr, flush=True)


def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    return f"{s / 60:.1f} min" if s >= 90 else f"{s:.0f} s"


def _finite(v: Any) -> Any:
    """JSON has no inf or nan: write them as null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as strict JSON, atomically (non-finite floats become null)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({k: _finite(v) for k, v in data.items()}, indent=2) + "\n")
    tmp.replace(path)
