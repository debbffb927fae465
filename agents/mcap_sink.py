"""The world's live MCAP recording (``lmswarm world --mcap FILE``, ``lmswarm swarm --mcap``).

The world calls :meth:`McapSink.tick` once at the end of every tick, and :meth:`close` with
the run's result. Everything recorded comes from the world's own books, which only
authenticated reports fill (:class:`lmswarm.sim.record.Recorder`), and the world's view of
who is lost, back or silent. Each tick is logged at the wall clock when the world closed it
and flushed at once, so a world killed mid-run leaves every closed tick readable. The
channels are those of :mod:`lmswarm.viz.recording`; the final particle clouds come with the
last reports, at the end.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.sim.record import RunResult


class McapSink:
    """A live recording of one world run into ``path``; ``world`` is the run's
    :class:`lmswarm.model.world.World` (the emitter r and the seeker model for sqrt(CRB))."""

    def __init__(self, path: str | Path, sc, world, n: int):
        from lmswarm.viz.recording import Recording

        self.world, self.n = world, n
        self.rec = Recording(path, sc, world.r, n, "last", time.time_ns(), live=True)
        self.J = np.zeros((3, 3))  # Fisher information of the measurements so far
        self.lost: set[tuple[int, int, float]] = set()  # (agent, tick, after_s) logged
        self.rejoined: dict[int, int] = {}  # rejoins logged per agent
        self.silent: set[int] = set()
        self.recoveries = [0] * n

    def tick(self, run: Any) -> None:
        """Record tick ``run.k`` from the world's books (agents/world_proc.py ``_Run``)."""
        from lmswarm.estimation.metrics import crb_sqrt, fisher_information, gaussian_entropy

        k, r, books = run.k, self.world.r, run.rec
        t_ns = time.time_ns()
        est, cov = books.est[k], books.cov[k]
        err2 = np.sum((est - r[:2]) ** 2, axis=-1)
        ok = np.isfinite(err2)
        rmse = float(np.sqrt(err2[ok].mean())) if ok.any() else float("nan")
        finite = np.isfinite(cov).all(axis=(-2, -1))
        entropy = np.full(self.n, np.nan)
        if finite.any():
            entropy[finite] = gaussian_entropy(cov[finite])
        poses = books.states[k, :, :3]
        took = np.isfinite(poses).all(axis=-1)
        if k >= 1 and took.any():  # J_k = J_{k-1} + sum_i F(s_k^i), as Recorder.result
            self.J = self.J + fisher_information(self.world.model, r, poses[took]).sum(axis=0)
        K = books.K
        links: dict[str, int] = {}
        for c in run.links.values():
            for name, v in c.items():
                links[name] = links.get(name, 0) + int(v)
        counters = books.agent_counters
        missed = [counters.get(i, {}).get("missed_plans") for i in range(self.n)]
        self.rec.tick(
            k,
            t_ns,
            books.states[k],
            est,
            cov,
            books.outcomes[k],
            books.plans[k] if k < K else None,
            rmse,
            entropy,
            float(crb_sqrt(self.J)),
            books.decision_s[k] if k < K else None,
            {"links": links, "missed_plans": missed, "bytes_sent": None},
        )
        self._status(run, k, t_ns)

    def _status(self, run: Any, k: int, t_ns: int) -> None:
        """Log lines for what changed in tick k: agents lost, back, silent; re-seeds."""
        log = self.rec.log
        for i, v in sorted(run.lost.items()):
            if (i, v["tick"], v["after_s"]) not in self.lost:
                self.lost.add((i, v["tick"], v["after_s"]))
                log(t_ns, k, f"agent {i} lost at tick {v['tick']}", "warning")
        for i, events in sorted(run.rejoined.items()):
            for e in events[self.rejoined.get(i, 0) :]:
                log(t_ns, k, f"agent {i} rejoined at tick {e['tick']}", "info")
            self.rejoined[i] = len(events)
        for i in sorted(set(run.silent) - self.silent):
            log(t_ns, k, f"no report from agent {i} within the barrier timeout", "warning")
        self.silent = set(run.silent)
        for i, c in run.rec.agent_counters.items():
            v = int(c.get("recoveries", 0))
            if v > self.recoveries[i]:
                log(t_ns, k, f"agent {i} re-seeded its belief ({v} so far)", "warning")
                self.recoveries[i] = v

    def close(self, res: RunResult) -> None:
        """The end of the run: its status and warnings, the final clouds; the file's summary."""
        from lmswarm.viz.recording import end_logs, final_clouds, result_counters

        K = res.rmse.shape[0] - 1
        t_ns = time.time_ns()
        for level, msg in end_logs(res):
            self.rec.log(t_ns, K, msg, level)
        self.rec.counters.log({"tick": K, **result_counters(res)}, t_ns, K)
        self.rec.close(final_clouds(res))
