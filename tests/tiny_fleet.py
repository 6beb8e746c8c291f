"""A tiny SAC fleet with a filled replay, for the federation tests."""

from types import SimpleNamespace

import numpy as np

from learning.replay import FleetReplay
from learning.sac import FleetDiscreteSAC, SacConfig


def tiny_agent(n_agents: int, obs_dim: int, n_actions: int, seed: int = 0):
    """A SacAgent-shaped object (``learner``, ``replay``) with 20 random transitions per UAV."""
    sac = FleetDiscreteSAC(n_agents, obs_dim, n_actions, SacConfig(hidden=(8,)), seed=seed)
    replay = FleetReplay(n_agents, 64, obs_dim, seed=seed)
    g = np.random.default_rng(seed)
    u = n_agents
    for _ in range(20):
        replay.add(g.random((u, obs_dim)), g.integers(0, n_actions, u), g.random(u), g.random((u, obs_dim)),
                   np.zeros(u))
    return SimpleNamespace(learner=sac, replay=replay)
