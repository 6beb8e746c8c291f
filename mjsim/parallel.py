"""The fleet as a PettingZoo ``ParallelEnv``: every UAV an agent, for the multi-agent RL libraries that expect one.

    env = mjsim.parallel_env(backend="kinematic", seed=0)      # FleetEnv's arguments
    obs, infos = env.reset(seed=1)                             # {"uav_0": (D,) array, ...}
    obs, rewards, terminations, truncations, infos = env.step({a: 0 for a in env.agents})

One slot of :class:`~mjsim.env.FleetEnv` is one step of every agent: the
actions of all live agents are needed together (the fleet is one MuJoCo
model). Agent ``uav_j`` is sub-env j, the paper's UAV j + 1 of the fleet
given; its observation and action spaces are the fleet's per-UAV ones, its
reward eq. (20)'s (moved toward its area's mean under ``team_reward``), and
its info the fleet info's row j: every reward term by name (``reward_*``
weighted, ``raw_*`` as measured), the slot's and the episode's figures.
Every agent is truncated at the horizon, after which
``agents`` is empty until the next reset. ``FleetEnv`` stays the vector env
the project's own learners use; this wrapper changes nothing in it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mjsim.env import FleetEnv

__all__ = ["FleetParallelEnv", "parallel_env"]


class FleetParallelEnv(ParallelEnv):
    """A :class:`~mjsim.env.FleetEnv` with PettingZoo's parallel API; ``kwargs`` are FleetEnv's arguments."""

    metadata = {"name": "skyfed_fleet_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, **kwargs):
        self.fleet_env = FleetEnv(**kwargs)
        self.render_mode = None
        self.possible_agents = [f"uav_{j}" for j in range(self.fleet_env.num_envs)]
        self.agents: list[str] = []
        box, discrete = self.fleet_env.single_observation_space, self.fleet_env.single_action_space
        # One space object per agent: seeding one agent's space must not move another's samples.
        self.observation_spaces = {a: spaces.Box(box.low, box.high, dtype=box.dtype) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(discrete.n) for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """A new episode (``seed`` as FleetEnv's reset takes it): every agent's observation and an empty info."""
        obs, _ = self.fleet_env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return self._per_agent(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        """One slot: ``actions`` maps every live agent to its atomic action (0..16)."""
        if not self.agents:
            raise RuntimeError("step() called with no live agents: the episode ended; call reset() first")
        missing = [a for a in self.agents if a not in actions]
        unknown = sorted(set(actions) - set(self.agents))
        if missing or unknown:
            raise ValueError(f"step() needs an action for every live agent and for no other; missing {missing}, "
                             f"unknown {unknown}")
        obs, reward, terminated, truncated, info = self.fleet_env.step(
            np.array([actions[a] for a in self.possible_agents]))
        rows = [{k: v[j] for k, v in info.items()} for j in range(len(self.possible_agents))]
        out = (self._per_agent(obs), self._per_agent(reward.astype(float).tolist()),
               self._per_agent(terminated.tolist()), self._per_agent(truncated.tolist()), self._per_agent(rows))
        if terminated.any() or truncated.any():  # the whole fleet's episode ends at once
            self.agents = []
        return out

    def close(self) -> None:
        self.fleet_env.close()

    def _per_agent(self, rows) -> dict[str, Any]:
        return dict(zip(self.possible_agents, rows))


def parallel_env(**kwargs) -> FleetParallelEnv:
    """The fleet as a PettingZoo ``ParallelEnv`` (:class:`FleetParallelEnv`); ``kwargs`` go to FleetEnv."""
    return FleetParallelEnv(**kwargs)
