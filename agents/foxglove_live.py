"""``lmswarm watch --foxglove [HOST:]PORT``: the running swarm, live in Foxglove.

The watch hands every Zenoh event to :meth:`FoxgloveLive.feed`; a :class:`SwarmView` of its
own (the watch's class, the same key: what it shows is only what it authenticated) folds
them, and :meth:`publish` sends each tick once it is complete (every agent in its order
reported it, or ``GRACE_S`` after the next tick arrived) on the channels of
:mod:`lmswarm.viz.recording`, served by the Foxglove SDK's WebSocket server (protocol
``foxglove.sdk.v1``) on an internal loopback port behind the validating front of
:mod:`agents.foxglove_front` (which closes a client that sends junk), bound to 127.0.0.1
unless a host is given. Messages are logged at the
wall clock when the tick is published; the tick is in every JSON message and scene entity.
The emitter is the scenario's (``scenario.target``): the watch knows no secret of the world.
"""

from __future__ import annotations

import math
import time

import numpy as np

from agents.foxglove_front import Front
from agents.watch import GRACE_S, SwarmView
from lmswarm.config import Scenario
from lmswarm.wire.codec import Codec

LINGER_S = 0.5  # after the last tick, before the server stops: its queued messages go out


def parse_address(text: str) -> tuple[str, int]:
    """``PORT`` or ``HOST:PORT`` -> (host, port); host 127.0.0.1 by default. ValueError with
    one line for anything else."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--foxglove takes PORT or HOST:PORT (port 0..65535), not {text!r}")
    return host, int(port)


class FoxgloveLive:
    """The live view of ``swarm`` for ``n`` agents of scenario ``sc``, served at host:port
    (port 0: any free port, see :attr:`port`)."""

    def __init__(
        self,
        host: str,
        port: int,
        sc: Scenario,
        n: int,
        swarm: str,
        codec: Codec,
        key: bytes | None,
    ):
        import foxglove

        from lmswarm.model.world import World
        from lmswarm.viz.recording import Recording

        self.sc, self.n = sc, n
        self.world = World(sc, 0)  # only r (the scenario's target) and the seeker model
        self.view = SwarmView(swarm, codec, key)
        self.rec = Recording(None, sc, self.world.r, n, "last", time.time_ns())
        self.server = foxglove.start_server(  # internal: only the front connects to it
            name=f"lmswarm watch {swarm}", host="127.0.0.1", port=0, context=self.rec.ctx
        )
        try:
            self.front = Front(host, port, self.server.port)  # drops junk clients
        except BaseException:
            self.server.stop()
            raise
        self.port = self.front.port
        self.J = np.zeros((3, 3))
        self.published = 0

    def feed(self, ev: tuple) -> None:
        self.view.feed(*ev)

    def publish(self, now: float, grace: float = GRACE_S) -> None:
        """Send every tick that is due."""
        for k in self.view.due(now, grace):
            self._tick(k)
            self.view.shown(k)

    def _tick(self, k: int) -> None:
        from lmswarm.estimation.metrics import crb_sqrt, fisher_information, gaussian_entropy

        n, K, r = self.n, self.sc.scenario.n_steps, self.world.r
        states = np.full((n, 4), np.nan)
        est = np.full((n, 2), np.nan)
        cov = np.full((n, 2, 2), np.nan)
        outcomes = np.full(n, -1)
        T = self.sc.planner.horizon
        plans = np.full((n, T), -1)
        decision = np.full(n, np.nan)
        links: dict[str, int] = {}
        missed: list[int | None] = [None] * n
        for i in range(n):
            rep = self.view.agent(i).report_at(k)
            if rep is None or rep.k != k or rep.msg is None:
                continue
            m = rep.msg
            states[i], est[i], cov[i] = m.state, m.est, np.reshape(m.cov, (2, 2))
            outcomes[i] = m.outcome
            plans[i, : min(len(m.plan), T)] = m.plan[:T]
            decision[i] = m.decision_s
            for name, v in m.links:
                links[name] = links.get(name, 0) + int(v)
            missed[i] = dict(m.counters).get("missed_plans")
        err2 = np.sum((est - r[:2]) ** 2, axis=-1)
        ok = np.isfinite(err2)
        rmse = float(np.sqrt(err2[ok].mean())) if ok.any() else math.nan
        finite = np.isfinite(cov).all(axis=(-2, -1))
        entropy = np.full(n, np.nan)
        if finite.any():
            entropy[finite] = gaussian_entropy(cov[finite])
        took = np.isfinite(states[:, :3]).all(axis=-1)
        if k >= 1 and took.any():  # J_k = J_{k-1} + sum_i F(s_k^i), as Recorder.result
            F = fisher_information(self.world.model, r, states[took, :3])
            self.J = self.J + F.sum(axis=0)
        self.rec.tick(
            k,
            time.time_ns(),
            states,
            est,
            cov,
            outcomes,
            plans if k < K else None,
            rmse,
            entropy,
            float(crb_sqrt(self.J)),
            decision if k < K else None,
            {"links": links, "missed_plans": missed, "bytes_sent": None},
        )
        self.published += 1

    def close(self) -> None:
        """Send what is left (the last tick's trailing reports), then stop the server."""
        self.publish(math.inf, grace=0.0)
        time.sleep(LINGER_S)
        self.server.stop()
        self.front.close()
