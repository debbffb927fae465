"""Scale-out: run tasks on an existing Dask distributed cluster (``--dask ADDRESS``).

The optional dependency is imported only here, and only when a cluster is asked for
(``pip install "lmswarm[dask]"``). Results come back to this process, which stores them, so a
study's store is the same whether its replicates ran in local processes or on a cluster; the
replicates themselves are seeded by (study seed, replicate), never by where they ran.

Every worker must run the same lmswarm code as this process: :func:`code_digest` of the
science packages is compared on every worker before anything is submitted.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lmswarm.config import ConfigError

#: packages whose source decides the numbers a replicate produces
_PACKAGES = ("lmswarm", "netem")
#: seconds to wait for the scheduler before giving up (a parameter of every function here)
CONNECT_TIMEOUT_S = 10.0


def code_digest() -> str:
    """SHA-256 (16 hex digits) over the source files of :data:`_PACKAGES`, in path order."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[2]
    for pkg in _PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _worker_digest() -> str:
    """Run on each worker (pickled by reference, so it is the worker's own code)."""
    return code_digest()


def connect(address: str, timeout: float = CONNECT_TIMEOUT_S) -> Any:
    """A ``distributed.Client`` for the scheduler at ``address`` (given ``timeout`` seconds to
    answer), checked for matching code.

    Raises :class:`ConfigError` (one line for the CLI) when Dask is not installed, the
    scheduler cannot be reached, it has no workers, or a worker runs other lmswarm code.
    """
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            '--dask needs the optional dependency: pip install "lmswarm[dask]"'
        ) from None
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise ConfigError(f"cannot reach the Dask scheduler at {address}: {e}") from None
    try:
        workers = client.scheduler_info().get("workers", {})
        if not workers:
            raise ConfigError(f"the Dask scheduler at {address} has no workers")
        mine = code_digest()
        got = client.run(_worker_digest, on_error="return")
        bad = {w: d for w, d in got.items() if d != mine}
        if bad:
            w, d = next(iter(bad.items()))
            what = f"code {d}" if isinstance(d, str) else f"no importable lmswarm ({d!r})"
            raise ConfigError(
                f"Dask worker {w} runs {what}, not this lmswarm (code {mine}); install the "
                f"same lmswarm on every worker ({len(bad)} of {len(got)} workers differ)"
            )
    except BaseException:
        client.close()
        raise
    return client


def run_tasks_dask(
    worker: Callable[[Any], Any],
    tasks: list,
    address: str,
    on_result: Callable[[Any], None],
    timeout: float = CONNECT_TIMEOUT_S,
) -> None:
    """``worker(t)`` for every task on the cluster at ``address`` (:func:`connect` with
    ``timeout``); ``on_result`` runs here, in completion order. On an interrupt or an error
    the pending tasks are cancelled.

    ``pure=False``: a task is a seeded simulation, so Dask must not merge or cache equal
    submissions from an earlier call.
    """
    if not tasks:
        return
    from distributed import as_completed

    client = connect(address, timeout)
    try:
        futures = [client.submit(worker, t, pure=False) for t in tasks]
        try:
            for _, result in as_completed(futures, loop=client.loop, with_results=True):
                on_result(result)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()
