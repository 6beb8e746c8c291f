"""A shard of a fleet: some of its UAVs, flown inside the whole fleet's environment.

Each UAV has an area of its own, so without federation what UAV j flies and
learns depends on its own area alone, except through the random streams: the
cities are drawn one after another, and the UEs of every area from one
stream per episode. A shard therefore runs the whole fleet's
:class:`~mjsim.env.FleetEnv` (cheap beside learning) with the UAVs outside it
staying where they start (no acceleration, from rest), and shows the learner only its own rows. Its UAVs
then see exactly the cities, UEs and tasks they see in the whole fleet.

:meth:`FleetShard.metrics` gives the shard's own figures, plus each UAV's
``parts``: the sums eqs. (13)-(16) are made of, from which the whole fleet's
figures are rebuilt to the last bit when the shards are merged
(:func:`fleet_metrics_from_parts`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from mjsim.actions import NO_ACCELERATION
from mjsim.env import FleetEnv

__all__ = ["FleetShard", "shard_range", "fleet_metrics_from_parts", "PARTS"]

#: Per-UAV sums of an episode a merge rebuilds the fleet's eqs. (13)-(16) from.
PARTS = ("processed_kb", "energy_j", "task_time_s", "covered_ues")


def shard_range(n_uavs: int, shard: int, shards: int) -> tuple[int, int]:
    """(first, count): the UAV rows of shard ``shard`` of ``shards`` near-equal consecutive parts of a fleet
    of ``n_uavs`` (the first ``n_uavs % shards`` shards one UAV larger)."""
    if not 1 <= int(shards) <= int(n_uavs):
        raise ValueError(f"shards must be in [1, {n_uavs}] (the fleet's UAVs), got {shards!r}")
    if not 0 <= int(shard) < int(shards):
        raise ValueError(f"shard must be in [0, {int(shards) - 1}], got {shard!r}")
    base, extra = divmod(int(n_uavs), int(shards))
    first = shard * base + min(shard, extra)
    return first, base + (1 if shard < extra else 0)


def fleet_metrics_from_parts(parts: dict[str, np.ndarray], n_ues: int, horizon_s: float) -> dict[str, float]:
    """eta, W_T and c_T of a fleet from its UAVs' (U,) :data:`PARTS`, with the arithmetic of
    :meth:`mjsim.mec.MecModel.metrics`, so that a merged fleet's figures equal a whole run's."""
    kb = np.asarray(parts["processed_kb"], np.float64)
    e = np.asarray(parts["energy_j"], np.float64)
    task_time = np.asarray(parts["task_time_s"], np.float64)
    cov = np.asarray(parts["covered_ues"], np.int64)
    total_e = float(e.sum())
    n = len(kb) * int(n_ues)
    return {"eta": float(kb.sum()) / total_e if total_e > 0 else 0.0,
            "waiting_time": (float(task_time.sum()) + horizon_s * (n - int(cov.sum()))) / n,
            "coverage": float(cov.sum()) / n}


class FleetShard(VectorEnv):
    """UAVs ``first .. first + count - 1`` of ``env``'s fleet as a fleet env (sub-env i: UAV first + i)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, env: FleetEnv, first: int, count: int):
        if not (count >= 1 and first >= 0 and first + count <= env.num_envs):
            raise ValueError(f"a shard of a {env.num_envs}-UAV fleet needs 0 <= first and first + count <= "
                             f"{env.num_envs}, count >= 1; got first={first!r}, count={count!r}")
        if getattr(env, "uavs_per_area", 1) > 1:
            raise ValueError("a shard cannot learn apart from its fleet when UAVs share areas (their users are "
                             f"shared): uavs_per_area={env.uavs_per_area}")
        self.fleet, self.first, self.count = env, int(first), int(count)
        self.rows = slice(self.first, self.first + self.count)
        self.num_envs = self.count
        self.horizon, self.layout, self.backend = env.horizon, env.layout, env.backend
        self.specs, self.cities = env.specs[self.rows], env.cities[self.rows]
        self.weights, self.action_table = env.weights, env.action_table
        self.single_observation_space = env.single_observation_space
        self.single_action_space = env.single_action_space
        low, high = env.observation_space.low[self.rows], env.observation_space.high[self.rows]
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.MultiDiscrete(env.action_space.nvec[self.rows])
        self._actions = np.full(env.num_envs, NO_ACCELERATION, np.int64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.fleet.reset(seed=seed, options=options)
        return obs[self.rows], self._mine(info)

    def step(self, actions):
        a = np.asarray(actions)
        if a.shape != (self.count,):
            raise ValueError(f"a shard of {self.count} UAVs takes ({self.count},) actions, got shape {a.shape}")
        self._actions[self.rows] = a
        obs, reward, terminated, truncated, info = self.fleet.step(self._actions)
        r = self.rows
        return obs[r], reward[r], terminated[r], truncated[r], self._mine(info)

    def _mine(self, info: dict) -> dict:
        return {k: v[self.rows] if isinstance(v, np.ndarray) and v.ndim >= 1 else v for k, v in info.items()}

    def metrics(self) -> dict:
        """The shard's eqs. (13)-(16) over its own UAVs, ``per_uav`` at its rows, ``parts`` (:data:`PARTS`)."""
        whole = self.fleet.metrics()
        per_uav = {k: np.asarray(v)[self.rows] for k, v in whole["per_uav"].items()}
        parts = {k: v[self.rows] for k, v in self.fleet.mec.episode_parts().items()}
        out = {**fleet_metrics_from_parts(parts, self.fleet.mec.n_ues, self.horizon * self.fleet.mec.dt),
               "per_uav": per_uav, "parts": parts}
        return out

    def agent_spec(self) -> dict[str, Any]:
        """The fleet's :meth:`FleetEnv.agent_spec` at the shard's rows, with ``fleet_rows`` saying which."""
        d = self.fleet.agent_spec()
        out = {k: (np.asarray(v)[self.rows] if k in _PER_UAV_SPEC else v) for k, v in d.items()}
        out["n_agents"] = self.count
        out["fleet_rows"] = {"total": self.fleet.num_envs, "first": self.first, "count": self.count}
        return out

    def airframe_features(self) -> np.ndarray:
        return self.fleet.airframe_features()[self.rows]

    def least_energy_speed(self) -> np.ndarray:
        return self.fleet.least_energy_speed()[self.rows]


#: agent_spec's entries with one row per UAV.
_PER_UAV_SPEC = ("airframes", "hover_energy_j", "velocity_unit", "least_energy_speed", "velocity_step", "area")
