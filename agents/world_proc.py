"""The world process: ground truth, the seeker service, the clock, and the run's record.

It serves each agent's measurement through a queryable (drawn from the world's stream for
that agent and tick, so arrival order does not matter), waits until every agent is alive and
sees all its peers, then publishes ticks: ``barrier`` pacing starts tick k+1 when every live
agent has reported tick k, ``realtime`` every ``period`` seconds. An agent whose liveliness
token disappears is dropped from the coordination order from the next tick on, and the time
and tick it was lost are recorded. At the end it writes the same results as the simulator.
"""

from __future__ import annotations

import contextlib
import queue
import sys
import time
from collections.abc import Callable

import numpy as np
import zenoh

from agents import protocol as P
from lmswarm.config import Scenario
from lmswarm.metrics import crb_sqrt, fisher_information, gaussian_entropy
from lmswarm.simulator import RunResult
from lmswarm.world import World


class WorldProcess:
    def __init__(
        self,
        session: zenoh.Session,
        sc: Scenario,
        seed: int,
        n_agents: int,
        swarm: str,
        run: int = 0,
    ):
        self.s, self.sc, self.seed, self.n, self.swarm = session, sc, seed, n_agents, swarm
        self.world = World(sc, seed, run)
        self.events: queue.Queue = queue.Queue()
        self.served = 0
        self.q = session.declare_queryable(P.key(swarm, "seeker", "*"), self._on_query)
        self.subs = [
            session.declare_subscriber(P.key(swarm, "report", "*"), self._on_report),
            session.liveliness().declare_subscriber(
                P.key(swarm, "alive", "agent", "*"), self._on_alive, history=True
            ),
        ]
        self.tick_pub = session.declare_publisher(P.key(swarm, "tick"))
        self.token = session.liveliness().declare_token(P.key(swarm, "alive", "world"))

    # -- callbacks (Zenoh threads) -------------------------------------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        i = P.agent_id_from_key(str(query.key_expr))
        try:
            k, x, y, phi = P.unpack(query.payload.to_bytes())
            if i is None or not 0 <= i < self.n:
                raise ValueError("unknown agent")
            z = self.world.measure(i, int(k), np.array([x, y, phi], dtype=float))
        except Exception as e:  # a malformed query gets an error reply, never a crash
            query.reply_err(P.pack(str(e)))
            return
        self.served += 1
        query.reply(query.key_expr, P.pack([z.detected, z.rss, z.bear]))

    def _on_report(self, sample: zenoh.Sample) -> None:
        self.events.put(("report", sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        i = P.agent_id_from_key(str(sample.key_expr))
        if i is not None:
            gone = sample.kind == zenoh.SampleKind.DELETE
            self.events.put(("gone" if gone else "alive", i))

    # -- the run -------------------------------------------------------------------------
    def run(
        self,
        pace: str = "barrier",
        period: float = 1.0,
        wait_s: float = 30.0,
        tick_timeout: float = 60.0,
        progress: Callable[[int, int], None] | None = None,
    ) -> RunResult:
        sc, n = self.sc, self.n
        K, T = sc.scenario.n_steps, sc.planner.horizon
        t_run = time.perf_counter()
        alive: set[int] = set()
        ready: set[int] = set()
        lost: dict[int, tuple[int, float]] = {}
        states = np.full((K + 1, n, 4), np.nan)
        est = np.full((K + 1, n, 2), np.nan)
        cov = np.full((K + 1, n, 2, 2), np.nan)
        plans = np.full((K, n, T), -1, dtype=np.int16)
        decision_s = np.zeros((K, n))
        fuse_s = np.zeros((K + 1, n, 2))
        timeline = np.full((K + 1, n, 6), np.nan)  # the agents' "timing" milestones
        tick_t = np.full(K + 1, np.nan)  # CLOCK_MONOTONIC when tick k was published
        outcomes = np.full((K + 1, n), -1, dtype=np.int32)
        N = 1 if sc.planner.method == "iekf" else sc.filter.particles  # a Gaussian: no cloud
        particles = np.full((n, N, 3), np.nan)
        weights = np.full((n, N), np.nan)
        counters: dict[int, dict] = {}
        s0 = self.world.initial_states()
        positions = {i: (float(s0[i, 0]), float(s0[i, 1])) for i in range(n)}

        deadline = time.monotonic() + wait_s
        k_now = -1
        reported: set[int] = set()

        def handle(ev) -> None:
            kind, val = ev
            if kind == "alive":
                alive.add(val)
            elif kind == "gone":
                if val in alive:
                    alive.discard(val)
                    lost[val] = (k_now, time.perf_counter() - t_run)
                    print(f"lmswarm world: agent {val} lost at tick {k_now}", file=sys.stderr)
            elif kind == "report":
                r = P.unpack(val)
                i = int(r["i"])
                if "hello" in r:
                    if r["hello"] >= n - 1:
                        ready.add(i)
                    return
                k = int(r["k"])
                states[k, i] = r["state"]
                est[k, i] = r["est"]
                cov[k, i] = np.reshape(r["cov"], (2, 2))
                outcomes[k, i] = r["outcome"]
                fuse_s[k, i] = r.get("fuse_s", (0.0, 0.0))
                timeline[k, i] = r.get("timing", np.nan)
                positions[i] = (r["state"][0], r["state"][1])
                if k < K:
                    plans[k, i, : len(r["plan"])] = r["plan"][:T]
                    decision_s[k, i] = r["decision_s"]
                else:
                    particles[i] = np.frombuffer(r["particles"], np.float64).reshape(N, 3)
                    weights[i] = np.frombuffer(r["weights"], np.float64)
                counters[i] = r["counters"]
                if k == k_now:
                    reported.add(i)

        # wait until every agent is alive and sees all its peers
        while not (len(ready) == n and len(alive) == n):
            left = deadline - time.monotonic()
            if left <= 0:
                raise RuntimeError(
                    f"agents never appeared: {len(alive)} of {n} alive, {len(ready)} ready "
                    f"after {wait_s:.0f} s"
                )
            with contextlib.suppress(queue.Empty):
                handle(self.events.get(timeout=min(left, 0.1)))
        for k in range(K + 1):
            k_now = k
            reported = set()
            order = sorted(alive)
            if not order:
                raise RuntimeError(f"every agent was lost by tick {k}")
            t_tick = tick_t[k] = time.monotonic()
            self.tick_pub.put(P.tick_msg(k, order, positions))
            end = t_tick + (period if pace == "realtime" else tick_timeout)
            while True:
                if pace == "barrier" and alive <= reported:
                    break
                left = end - time.monotonic()
                if left <= 0:
                    if pace == "barrier":
                        raise RuntimeError(f"tick {k}: no report from {sorted(alive - reported)}")
                    break
                with contextlib.suppress(queue.Empty):
                    handle(self.events.get(timeout=left))
            if progress is not None:
                progress(k, K)
        self.tick_pub.put(P.tick_msg(K + 1, [], positions, stop=True))
        record = {
            "states": states,
            "est": est,
            "cov": cov,
            "plans": plans,
            "decision_s": decision_s,
            "fuse_s": fuse_s,
            "outcomes": outcomes,
            "particles": particles,
            "weights": weights,
            "timeline": timeline,
            "tick_t": tick_t,
        }
        return self._result(record, counters, lost, time.perf_counter() - t_run)

    def _result(
        self,
        record: dict[str, np.ndarray],
        counters: dict[int, dict],
        lost: dict[int, tuple[int, float]],
        wall: float,
    ) -> RunResult:
        """The run as the simulator records it, from the agents' reports (``record``)."""
        sc, K = self.sc, self.sc.scenario.n_steps
        states, est, cov = record["states"], record["est"], record["cov"]
        r = self.world.r
        with np.errstate(invalid="ignore"):
            err2 = np.sum((est - r[:2]) ** 2, axis=-1)
            rmse = np.sqrt(np.nanmean(err2, axis=-1))
        poses = states[1:, :, :3]
        ok = np.isfinite(poses).all(axis=-1)
        J = np.zeros((K + 1, 3, 3))
        Jm = np.zeros((K, 3, 3))
        for k in range(K):  # per step, over the agents that measured (the dead did not)
            if ok[k].any():
                Jm[k] = fisher_information(self.world.model, r, poses[k][ok[k]]).sum(axis=0)
        J[1:] = np.cumsum(Jm, axis=0)
        covf = np.where(np.isfinite(cov), cov, np.eye(2))
        ent = np.where(np.isfinite(cov[..., 0, 0]), gaussian_entropy(covf), np.nan)
        links: dict[str, int] = {}
        for c in counters.values():
            for key, v in c["links"].items():
                links[key] = links.get(key, 0) + int(v)
        ids = range(self.n)
        return RunResult(
            seed=self.seed,
            run=0,
            scenario=sc,
            entropy=ent,
            rmse=rmse,
            crb=crb_sqrt(J),
            target=r,
            wall_s=wall,
            **record,
            counters={
                "links": links,
                "missed_plans": [counters.get(i, {}).get("missed_plans", 0) for i in ids],
                "missed_measurements": [
                    (self.n - 1) * K - (counters[i]["fused"] - K) if i in counters else None
                    for i in ids
                ],
                "recovered": [counters.get(i, {}).get("recovered", 0) for i in ids],
                "rejected": [counters.get(i, {}).get("rejected", 0) for i in ids],
                "duplicates": [counters.get(i, {}).get("duplicates", 0) for i in ids],
                "lost_agents": {
                    str(i): {"tick": t, "after_s": round(s, 3)} for i, (t, s) in lost.items()
                },
                "seeker_queries": self.served,
            },
        )

    def close(self) -> None:
        self.token.undeclare()
        self.q.undeclare()
        for s in self.subs:
            s.undeclare()
