"""Ground truth: the emitter and the seeker noise, one seeded stream per (agent, tick).

The world answers "what does agent i measure at tick k from this pose" with a draw from
``SeedSequence(seed, spawn_key=(run, WORLD, i, k))``, so the answer does not depend on the
order in which agents ask (the same service backs the simulator and the world process).
"""

from __future__ import annotations

import numpy as np

from lmswarm.config import Scenario
from lmswarm.model import streams
from lmswarm.model.angles import wrap
from lmswarm.model.seeker import Measurement, SeekerModel


class World:
    def __init__(self, scenario: Scenario, seed: int, run: int = 0):
        self.sc = scenario
        self.seed, self.run = int(seed), int(run)
        self.model = SeekerModel(scenario.seeker, scenario.quantizer, scenario.prior)
        self.r = np.array([*scenario.scenario.target, scenario.scenario.alpha], dtype=float)

    def measure(self, agent: int, tick: int, pose: np.ndarray) -> Measurement:
        rng = streams.generator(self.seed, self.run, streams.WORLD, agent, tick)
        return self.model.sample(rng, np.asarray(pose, dtype=float)[:3], self.r)

    def initial_states(self) -> np.ndarray:
        """Initial agent states ``(n, 4)``: listed starts, yaw ~ U(0, 2 pi) unless given."""
        sc = self.sc.scenario
        starts = np.array(self.sc.agent_starts())
        n = len(starts)
        if sc.yaw0:
            yaw = np.array(sc.yaw0[:n], dtype=float)
        else:
            yaw = streams.generator(self.seed, self.run, streams.SCENARIO).uniform(0, 2 * np.pi, n)
        return np.column_stack([starts, wrap(yaw), np.full(n, self.sc.dynamics.fuel0)])
