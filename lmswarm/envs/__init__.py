"""A PettingZoo ``ParallelEnv`` over the swarm: the simulator's agents, world and links, one
decision tick per step, the paper's planner as the expert (``docs/envs.md``).

    from lmswarm.envs import parallel_env

    env = parallel_env(scenario=Scenario(), seed=0, netem="lossy-30")
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: infos[a]["expert_action"] for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Needs the ``envs`` extra (``pip install "lmswarm[envs]"``: PettingZoo, Gymnasium). A layer
above :mod:`lmswarm.sim` (it drives a :class:`lmswarm.sim.simulator.Simulation`); what a policy
sees is :func:`lmswarm.planning.policy.observe`, so a policy trained here flies as the method
``policy:pkg.module:fn`` in ``simulate``, ``montecarlo``, ``table2`` and studies.
"""

from __future__ import annotations

try:
    import gymnasium  # noqa: F401
    import pettingzoo  # noqa: F401
except ImportError as e:  # one line, naming the extra
    raise ImportError(
        f"lmswarm.envs needs PettingZoo and Gymnasium ({e.name} is missing): "
        'pip install "lmswarm[envs]"'
    ) from None

from lmswarm.envs.env import REWARDS, SwarmEnv, parallel_env
from lmswarm.envs.spaces import action_space, observation_space

__all__ = ["REWARDS", "SwarmEnv", "action_space", "observation_space", "parallel_env"]
