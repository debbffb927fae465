"""Random streams: one SeedSequence tree per run, keyed by role.

Every stream of a run is ``SeedSequence(seed, spawn_key=(run, role, ...))``, so a stream
depends only on the seed, the run index and who draws from it, never on scheduling:

* ``(run, WORLD, agent, tick)`` - the world's seeker noise for one measurement;
* ``(run, SCENARIO)`` - initial yaws;
* ``(run, AGENT, i, part)`` - agent i's prior, filter and planner streams;
* ``(run, LINK, i, j)`` - the link from agent i to agent j: :func:`link_seed` is the node
  that :class:`netem.Netem` spawns its links from;
* ``(run, SCORE)`` - the simulator's scoring of the swarm's plans (``score_plans``).
"""

from __future__ import annotations

import numpy as np

WORLD, SCENARIO, AGENT, LINK, SCORE = 0, 1, 2, 3, 4
PRIOR, FILTER, PLANNER = 0, 1, 2


def seed_seq(seed: int, *key: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))


def generator(seed: int, *key: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(seed_seq(seed, *key)))


def link_seed(seed: int, run: int) -> np.random.SeedSequence:
    """The root of run ``run``'s link streams, for ``netem.Netem(cfg, n, link_seed(seed, run))``
    (netem draws link i -> j from the key ``(run, LINK, i, j)``)."""
    return seed_seq(seed, run, LINK)
