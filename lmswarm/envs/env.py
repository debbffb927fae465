"""The swarm as a PettingZoo ``ParallelEnv`` (``docs/envs.md``): the simulator, tick by tick.

One environment step is one decision tick k = 0..K-1 of a :class:`Simulation` (the same agent
cores, world and netem links as ``lmswarm simulate``); the last step also runs the report tick
K, after which every agent is truncated. Each agent observes at its own decision in tick k,
when the planner would plan (:func:`lmswarm.planning.policy.observe`: its own measurement of
tick k and the peers' packets that arrived in time are fused); ``infos[agent]`` carries the
action mask, the planner's own choice (``expert_action``) and the swarm's RMSE and the agent's
entropy as the run records them.

How a step flies the actions: the tick is first run on a copy of the simulation with every
agent on its own method (the scenario's ``planner.method``, ``proposed`` by default): that
copy gives the observations and the expert actions. If every agent then flies its expert
action the copy *is* the next state (so replaying ``expert_action`` is ``lmswarm simulate``,
bit for bit); otherwise the tick is run again with the deviating agents' actions overridden
(they send the plan ``(a,)``; :meth:`Simulation.step`), and any agent whose planner, given
those, would no longer pick the action asked of it is overridden too, until every agent flies
what it was asked. An agent left out of ``actions`` flies its planner's choice.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from lmswarm.config import ConfigError, Scenario
from lmswarm.envs.spaces import action_space, observation_space
from lmswarm.estimation.metrics import swarm_rmse
from lmswarm.planning.policy import ACTIONS, PolicyError, action_mask, checked_action, observe
from lmswarm.sim.simulator import Simulation

#: reward options: the swarm's entropy reduction (default), the information the agent's own
#: measurement added to its belief, or the negative final RMSE (docs/envs.md)
REWARDS = ("entropy", "own", "rmse")
MASKED = ("raise", "clip")


def parallel_env(scenario: Scenario | None = None, seed: int = 0, **options: Any) -> SwarmEnv:
    """The swarm environment of ``scenario`` (default: the paper's) from root seed ``seed``;
    ``options`` as :class:`SwarmEnv` takes them."""
    return SwarmEnv(scenario, seed, **options)


class SwarmEnv(ParallelEnv):
    """Agents ``agent_0..agent_{n-1}``; ``Discrete(3)`` actions; ``Dict`` observations
    (:func:`lmswarm.envs.spaces.observation_space`).

    Options: ``run`` the first episode's run index (its SeedSequence branch, as montecarlo's
    run r); ``netem`` a link preset or file replacing ``comms.netem``; ``reward`` one of
    :data:`REWARDS`; ``particles`` adds the belief's cloud to the observation; ``masked``
    ``"raise"`` (a masked-out action is a :class:`PolicyError`) or ``"clip"`` (it is replaced
    by the expert action, or the first allowed one when that is masked out too).

    ``reset(seed=s)`` starts run 0 of root seed s (bit for bit the same episode every time);
    ``reset()`` with no seed starts the next run of the current seed; ``options={"run": r}``
    picks run r (other option keys are ignored).
    """

    metadata = {"name": "lmswarm_swarm_v0", "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        scenario: Scenario | None = None,
        seed: int = 0,
        *,
        run: int = 0,
        netem: str | None = None,
        reward: str = "entropy",
        particles: bool = False,
        masked: str = "raise",
    ):
        sc = Scenario() if scenario is None else scenario
        if netem is not None:
            sc = sc.replace(comms={"netem": netem})
        if reward not in REWARDS:
            raise ConfigError(f"reward must be one of {list(REWARDS)}, not {reward!r}")
        if masked not in MASKED:
            raise ConfigError(f"masked must be one of {list(MASKED)}, not {masked!r}")
        if int(seed) < 0 or int(run) < 0:
            raise ConfigError(f"seed and run must be integers >= 0, not {seed!r}, {run!r}")
        from netem import load_netem

        load_netem(sc.comms.netem)  # a bad preset or file fails here, in one line
        self.scenario = sc
        self.reward, self.particles, self.masked = reward, bool(particles), masked
        self.seed, self.run = int(seed), int(run) - 1  # reset() starts run `run`
        n = sc.scenario.agents
        self.K = sc.scenario.n_steps
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space = observation_space(sc, self.particles)
        self._act_space = action_space()
        self.observation_spaces = dict.fromkeys(self.possible_agents, self._obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, self._act_space)
        self.sim: Simulation | None = None
        self._twin: Simulation | None = None
        self._seen: dict[int, tuple[dict[str, np.ndarray], np.ndarray]] = {}
        self._expert = np.zeros(n, dtype=np.int64)
        self._H = 0.0  # the swarm's mean entropy at the end of the last tick run (nats)
        if reward == "own" and not self._has_cloud():
            raise ConfigError(f"reward 'own' needs a particle belief, not {sc.planner.method!r}'s")

    # -- spaces ---------------------------------------------------------------------------------
    def observation_space(self, agent: str):  # the same object for an agent, always
        return self.observation_spaces[agent]

    def action_space(self, agent: str):
        return self.action_spaces[agent]

    # -- episodes -------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            if int(seed) < 0:
                raise ConfigError(f"reset: seed must be an integer >= 0, not {seed!r}")
            self.seed, self.run = int(seed), 0
        else:
            self.run += 1
        if options and "run" in options:
            self.run = int(options["run"])
        self.sim = sim = Simulation(self.scenario, self.seed, self.run)
        for ag in sim.agents:  # see what each agent knows when it decides (copies share it)
            ag.method = dataclasses.replace(ag.method, plan=self._watching(ag.method.plan))
        self.agents = list(self.possible_agents)
        H = [float(ag.belief.entropy()) for ag in sim.agents]  # the prior, before tick 0
        self._H = float(np.mean(H))
        rmse = float(swarm_rmse(np.array([ag.belief.mean() for ag in sim.agents]), sim.world.r))
        self._look_ahead()
        infos = {a: self._info(a, rmse, H[i]) for i, a in self._ids()}
        return {a: self._seen[i][0] for i, a in self._ids()}, infos

    def step(self, actions: dict[str, Any]):
        sim = self.sim
        if sim is None or not self.agents:
            raise RuntimeError("SwarmEnv.step(): the episode is over (or never began): reset()")
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise PolicyError(f"step: no agent {unknown[0]!r} (agents: {self.possible_agents})")
        k = sim.k
        want = {i: self._action(a, actions.get(a)) for i, a in self._ids()}
        before = self._clouds() if self.reward == "own" else None
        self.sim = sim = self._fly(want)
        info_own = self._own(before, k) if before is not None else None
        final = sim.k == self.K
        if final:  # the report tick K: the last measurements, no decision
            before_K = self._clouds() if self.reward == "own" else None
            sim.step()
            if before_K is not None:
                assert info_own is not None  # reward "own": before was taken too
                info_own = info_own + self._own(before_K, self.K)
        H = sim.entropy[-1]  # (n,) each agent's entropy at the end of the tick(s) just run
        rmse = float(sim.rmse[-1])
        live = self._ids()
        if self.reward == "entropy":
            r = self._H - float(np.mean(H))
            rewards = {a: r for _, a in live}
        elif self.reward == "own":
            assert info_own is not None  # the clouds before were taken
            rewards = {a: float(info_own[i]) for i, a in live}
        else:
            rewards = {a: -rmse if final else 0.0 for _, a in live}
        self._H = float(np.mean(H))
        dyn = self.scenario.dynamics
        fuel = np.array([ag.s[3] for ag in sim.agents])
        terminations = {a: bool(fuel[i] - dyn.c * dyn.dt < 0) and not final for i, a in live}
        truncations = {a: final for _, a in live}
        if final:
            seen = {i: self._final_obs(i) for i, _ in live}
        else:
            self._look_ahead()
            seen = self._seen
        observations = {a: seen[i][0] for i, a in live}
        infos = {a: self._info(a, rmse, float(H[i]), seen[i][1]) for i, a in live}
        self.agents = [a for _, a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def close(self) -> None:
        self.sim = self._twin = None

    # -- internals ------------------------------------------------------------------------------
    def _live(self) -> Simulation:
        """The episode's simulation (made by reset())."""
        assert self.sim is not None, "reset() first"
        return self.sim

    def _ids(self) -> list[tuple[int, str]]:
        return [(self._index[a], a) for a in self.agents]

    def _has_cloud(self) -> bool:
        from lmswarm.planning import methods

        return methods.get(self.scenario.planner.method).belief.name == "particles"

    def _watching(self, plan):
        """``plan`` that first records what the agent sees (its observation and mask)."""

        def watched(c):
            self._seen[c.id] = (observe(c, self.particles), action_mask(c))
            return plan(c)

        return watched

    def _look_ahead(self) -> None:
        """Run the next tick on a copy, every agent on its method: the observations at each
        agent's decision, the masks and the expert actions."""
        self._seen = {}
        self._twin = twin = self._live()._copy()
        k = twin.k
        twin.step()
        self._expert = twin.record.plans[k, :, 0].astype(np.int64)

    def _action(self, agent: str, a: Any) -> int:
        i = self._index[agent]
        mask = self._seen[i][1]
        if a is None:
            return int(self._expert[i])
        if self.masked == "clip":
            try:
                return _clip(int(a), mask, int(self._expert[i]))
            except (TypeError, ValueError):
                pass  # not an action at all: refused below
        return checked_action(a, mask, f"step: {agent} at tick {self._live().k}")

    def _fly(self, want: dict[int, int]) -> Simulation:
        """The simulation after this tick, every live agent flying ``want[i]``."""
        sim = self._live()
        k = sim.k
        over = {i: a for i, a in want.items() if a != self._expert[i]}
        if not over:
            assert self._twin is not None  # _look_ahead ran this tick
            return self._twin
        while True:
            trial = sim._copy()
            trial.step(over)
            flown = trial.record.plans[k, :, 0]
            more = {i: a for i, a in want.items() if i not in over and flown[i] != a}
            if not more:
                return trial
            over |= more

    def _clouds(self) -> list[tuple[np.ndarray, np.ndarray]]:
        out = []
        for ag in self._live().agents:
            cloud = ag.belief.particles()
            assert cloud is not None  # reward "own" needs a particle belief (__init__ checks)
            X, W = cloud
            out.append((np.copy(X), np.copy(W)))
        return out

    def _own(self, before: list[tuple[np.ndarray, np.ndarray]], k: int) -> np.ndarray:
        """Each agent's information from its own measurement of tick k, nats: KL(posterior ||
        prior) of that one measurement on its belief at the end of tick k - 1 (0: none)."""
        sim = self._live()
        rec, model = sim.record, sim.world.model
        out = np.zeros(len(before))
        for i, (X, W) in enumerate(before):
            o = int(rec.outcomes[k, i])
            if o < 0:
                continue
            p = model.prob(X, rec.states[k, i, None, :3], np.array([o]))[:, 0]
            post = W * p
            z = post.sum()
            if z <= 0:
                continue
            post /= z
            ok = post > 0
            out[i] = float(np.sum(post[ok] * (np.log(post[ok]) - np.log(W[ok]))))
        return out

    def _final_obs(self, i: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
        ag = self._live().agents[i]
        return observe(ag, self.particles), action_mask(ag)

    def _info(self, agent: str, rmse: float, entropy: float, mask=None) -> dict[str, Any]:
        i = self._index[agent]
        final = self._live().k > self.K
        return {
            "action_mask": self._seen[i][1] if mask is None else mask,
            "expert_action": -1 if final else int(self._expert[i]),
            "rmse": rmse,
            "entropy": entropy,
        }


def _clip(a: int, mask: np.ndarray, expert: int) -> int:
    """``a`` if allowed, else the expert action if allowed, else the first allowed one."""
    if a in (0, 1, 2) and mask[a]:
        return a
    if a not in (0, 1, 2):
        raise ValueError(f"{a} is not one of {ACTIONS}")
    return expert if mask[expert] else int(np.flatnonzero(mask)[0])
