"""Test helpers for code that runs on the agent core (a method, a belief, a driver).

:class:`Lockstep` is a small in-memory swarm: the world and the n cores of a scenario, every
packet handed over as bytes the moment it is sent, no link model and no clock. It is the
reference the link-model simulator must equal on perfect links, and a harness for a test of
user code that wants a real run without timing::

    from lmswarm.sim.testing import Lockstep

    sim = Lockstep(scenario, seed=0)
    for tick in sim:                       # one Tick per k = 0..K
        assert sim.belief(0).mean.shape == (2,)
    res = sim.result()                     # a RunResult, as simulate() returns

``drop(sender, receiver, tick) -> bool`` loses chosen packets, deterministically.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from lmswarm.config import Scenario
from lmswarm.sim.simulator import Simulation
from netem import load_netem
from netem.link import COUNTER_NAMES


class Lockstep(Simulation):
    """A :class:`Simulation` with perfect, instantaneous communication, round by round.

    In each tick the agents decide in the rounds their cores schedule (for ``sequential``:
    one agent per round, in order), each holding every packet of the earlier rounds of the
    tick; after the last round every agent is handed the packets it has not yet got, then
    fuses (``end_tick``). Agents of one round do not see each other's packets before they
    decide. With ``drop`` a packet is lost on the way from ``sender`` to ``receiver``
    (counted as ``links.lost``). Virtual times are all the tick's start; ``tick_latency_s``
    is 0. On perfect links and ``sequential`` coordination the result equals
    :func:`lmswarm.sim.simulator.simulate`'s, array for array.
    """

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        run: int = 0,
        *,
        drop: Callable[[int, int, int], bool] | None = None,
        score_plans: bool = False,
    ):
        super().__init__(scenario, seed, run, netem=load_netem("perfect"), score_plans=score_plans)
        self._drop = drop
        self._links = dict.fromkeys(COUNTER_NAMES, 0)
        self._got: list[set[int]] = [set() for _ in range(self.n)]  # senders handed this tick
        self._tick_bytes: dict[int, bytes] = {}

    def _exchange(self, k: int, t0: float, actions: Mapping[int, int]) -> float:
        rec, agents, order = self.record, self.agents, self.order
        self._got = [set() for _ in range(self.n)]
        self._tick_bytes = {}
        rounds: dict[int, list[int]] = {}
        for i in order:
            rounds.setdefault(agents[i].round(), []).append(i)
        for r in sorted(rounds):
            for i in rounds[r]:
                self._catch_up(i, k, t0)
            for i in rounds[r]:
                ag = agents[i]
                if k < self.K:
                    psi, data = ag.decide(actions.get(i))
                    rec.planned(k, i, psi.plan, ag.decision_time)
                else:
                    psi, data = ag.report()
                self._put(t0, i, psi, data)
                self._tick_bytes[i] = data
        return t0

    def _deliver_rest(self, i: int, k: int, t_end: float) -> None:
        self._catch_up(i, k, k * self.scenario.timing.tick_s)

    def _catch_up(self, i: int, k: int, t: float) -> None:
        """Hand agent i, in order of senders, the tick's packets it has not got yet."""
        for j in self.order:
            if j == i or j not in self._tick_bytes or j in self._got[i]:
                continue
            self._got[i].add(j)
            self._links["sent"] += 1
            if self._drop is not None and self._drop(j, i, k):
                self._links["lost"] += 1
                continue
            self._links["delivered"] += 1
            self._hand(t, t, j, i, k, self._tick_bytes[j], False)

    def _link_totals(self) -> dict[str, int]:
        return dict(self._links)
