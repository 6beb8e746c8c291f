"""Gymnasium interfaces: the fleet as a native VectorEnv, and one UAV as an Env.

``FleetEnv`` steps all U heterogeneous UAVs in one physics call (one MuJoCo
model, or the kinematic backend), then the MEC model of all areas at once,
and returns per-UAV observations (eq. 18) and rewards (eq. 20).
``skyfed/UavMec-v0`` is one UAV of the fleet in its own area.

Cities are drawn once per environment from its construction seed (the
obstacles of a task area stay put); UEs, their tasks and motion are redrawn
at every reset from the reset seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from mjsim import actions as act
from mjsim.city import City, random_cities
from mjsim.fleet import UavSpec, paper_fleet
from mjsim.mec import KB, MecModel, uplink_rate
from mjsim.observation import ENERGY_SCALE, PROCESSED_SCALE_KB, BlockTracker, ObservationLayout, nearest_ues
from mjsim.sim import BACKENDS, SLOT, FleetSim

REWARD_TERMS = ("coverage", "efficiency", "waiting", "penalty")
"""Names of the eq. (20) terms reported in ``info`` as ``reward_<name>``."""


class FleetEnv(VectorEnv):
    """All UAVs of a fleet as one vectorised environment (sub-env j = UAV j)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        specs: Sequence[UavSpec] | None = None,
        backend: str = "mujoco",
        seed: int = 0,
        cities: Sequence[City] | None = None,
        n_ues: int = 100,
        horizon: int = 150,
        n_near: int = 10,
        coverage_weight: float = 0.003,
        efficiency_weight: float = 3.7,
        waiting_weight: float = 0.001,
        penalty_weight: float = 1.2,
        power_model: str | None = None,
    ):
        """
        Args:
            specs: the UAVs (default: the paper's 20-UAV fleet).
            backend: "mujoco" (rigid-body quadrotors) or "kinematic" (eqs. 4-6).
            seed: draws the cities (when ``cities`` is None) and the first episode.
            cities: one City per UAV (default: ``random_cities(seed, U)``).
            n_ues: UEs per area.
            horizon: slots per episode (T).
            n_near: nearest observed UEs in the observation.
            coverage_weight: phi_1, on the change of observed coverage.
            efficiency_weight: phi_2, on the slot's energy efficiency (KB/J).
            waiting_weight: phi_3, on the waiting added this slot by UEs full and unserved (s).
            penalty_weight: phi_4, on a constraint violation.
            power_model: the kinematic backend's eq. (7) constants, "paper" (default) or
                "physical"; the MuJoCo backend measures its power (physical airframes).
        """
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
        specs = list(paper_fleet(20) if specs is None else specs)
        if cities is None:
            cities = random_cities(seed, len(specs))
        for name, w in (("coverage_weight", coverage_weight), ("efficiency_weight", efficiency_weight),
                        ("waiting_weight", waiting_weight), ("penalty_weight", penalty_weight)):
            if not np.isfinite(w):
                raise ValueError(f"{name} must be finite, got {w!r}")
        self.specs, self.cities, self.backend = specs, list(cities), backend
        self.weights = {"coverage": float(coverage_weight), "efficiency": float(efficiency_weight),
                        "waiting": float(waiting_weight), "penalty": float(penalty_weight)}
        self.sim = FleetSim(specs, self.cities, backend=backend, power_model=power_model)
        self.mec = MecModel(specs, self.cities, n_ues=n_ues, horizon=horizon, dt=SLOT)
        self.horizon = int(horizon)
        self.layout = ObservationLayout(n_near=n_near)
        self.size = self.sim.size
        self.blocks = BlockTracker(self.size, np.array([s.coverage_radius for s in specs]))
        self.num_envs = len(specs)
        low, high = self.layout.bounds()
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Discrete(act.N_ACTIONS)
        self.observation_space = spaces.Box(np.tile(low, (self.num_envs, 1)), np.tile(high, (self.num_envs, 1)),
                                            dtype=np.float32)
        self.action_space = spaces.MultiDiscrete(np.full(self.num_envs, act.N_ACTIONS))
        self.action_table = act.ACTION_TABLE
        # UE features x, y, backlog, rate scaled by L, L, the cap and the best link
        # (right under the UAV).
        self._ue_scale = np.array([1 / self.size, 1 / self.size, 1 / self.mec.backlog_cap, 1 / uplink_rate(0.0)])
        # Episode seeds come from this stream unless reset() is given one.
        self._episodes = np.random.default_rng(seed)
        self._needs_reset = True
        self._state = None

    # ---------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._episodes = np.random.default_rng(seed)
        rng = np.random.default_rng(self._episodes.integers(2**63))
        self._state = self.sim.reset(int(rng.integers(2**31)))
        self.mec.reset(rng, self._state.position)
        self.blocks.reset()
        self._needs_reset = False
        return self._observe(), {}

    def step(self, actions):
        if self._needs_reset:
            obs, info = self.reset()
            zeros = np.zeros(self.num_envs)
            return obs, zeros, np.zeros(self.num_envs, bool), np.zeros(self.num_envs, bool), info
        state = self.sim.step(actions)  # validates the actions before any state changes
        mec = self.mec.step(state.position, state.energy)
        self._state = state
        processed_kb = mec["processed_bytes"] / KB
        self.blocks.update(state.position, processed_kb, SLOT)
        terms = {
            "coverage": self.weights["coverage"] * mec["delta_observed_coverage"],
            "efficiency": self.weights["efficiency"] * mec["delta_eta"],
            # Waiting added this slot by UEs sitting full and unserved (urgent ones).
            "waiting": -self.weights["waiting"] * mec["full_waiting"],
            "penalty": -self.weights["penalty"] * state.violated.astype(float),
        }
        reward = sum(terms.values())
        truncated = np.full(self.num_envs, self.mec.t >= self.horizon)
        terminated = np.zeros(self.num_envs, bool)
        info: dict[str, Any] = {f"reward_{k}": v for k, v in terms.items()}
        info.update(violated=state.violated.copy(), energy=state.energy.copy(),
                    processed_kb=processed_kb, observed_coverage=mec["observed_coverage"])
        if truncated[0]:
            self._needs_reset = True
            m = self.mec.metrics()
            info.update({f"episode_{k}": np.asarray(v) for k, v in m["per_uav"].items()
                         if k in ("eta", "waiting_time", "coverage")})
        return self._observe(), reward.astype(np.float64), terminated, truncated, info

    # -------------------------------------------------------------- internals
    def _raw_observation(self) -> np.ndarray:
        s, mec, lay = self._state, self.mec, self.layout
        L = self.size
        feats, count = nearest_ues(mec.ue_xy, mec.backlog_bytes, mec.rate, mec.observed, s.position,
                                   lay.n_near)
        feats = feats * self._ue_scale
        obs = np.empty((self.num_envs, lay.size), np.float32)
        obs[:, lay["position"]] = s.position / L
        obs[:, lay["velocity"]] = s.velocity / self.sim.max_speed[:, None]
        obs[:, lay["energy"]] = (mec.energy_j / ENERGY_SCALE)[:, None]
        obs[:, lay["ue_info"]] = feats.reshape(self.num_envs, -1)
        obs[:, lay["ue_count"]] = (count / mec.n_ues)[:, None]
        obs[:, lay["obstacles"]] = s.obstacle_ranges / self.sim.observe[:, None]
        obs[:, lay["dwell"]] = self.blocks.dwell / self.horizon
        obs[:, lay["covered"]] = self.blocks.covered
        obs[:, lay["processed"]] = self.blocks.processed_kb / PROCESSED_SCALE_KB
        return obs

    def _observe(self) -> np.ndarray:
        # The bounds leave room for the controller's small overshoot of V_max;
        # clipping only guards the Box contract.
        space = self.single_observation_space
        return np.clip(self._raw_observation(), space.low, space.high)

    def metrics(self) -> dict:
        """Eqs. (13)-(16) of the episode so far (see :meth:`MecModel.metrics`)."""
        return self.mec.metrics()

    @property
    def state(self):
        """The latest physics state (:class:`mjsim.sim.FleetState`)."""
        return self._state


class UavMecEnv(gym.Env):
    """One UAV of the fleet, alone in its own area (``skyfed/UavMec-v0``)."""

    metadata = {"render_modes": []}

    def __init__(self, backend: str = "kinematic", uav_index: int = 0, fleet: Sequence[UavSpec] | None = None,
                 seed: int = 0, **kwargs):
        """
        Args:
            backend: "mujoco" or "kinematic".
            uav_index: which UAV of ``fleet`` (0-based).
            fleet: the fleet the UAV belongs to (default: the paper's 20 UAVs).
            seed: draws the area's city; the default seed of the first reset.
            kwargs: passed to :class:`FleetEnv` (reward weights, n_ues, horizon, ...).
        """
        fleet = list(paper_fleet(20) if fleet is None else fleet)
        if isinstance(uav_index, bool) or not isinstance(uav_index, (int, np.integer)) \
                or not 0 <= uav_index < len(fleet):
            raise ValueError(f"uav_index must be an integer in [0, {len(fleet)}), got {uav_index!r}")
        self.uav_index = int(uav_index)
        # The same city UAV j flies in FleetEnv(fleet, seed=seed).
        city = random_cities(seed, len(fleet))[self.uav_index]
        self.fleet_env = FleetEnv([fleet[self.uav_index]], backend=backend, seed=seed, cities=[city], **kwargs)
        self.layout = self.fleet_env.layout
        self.observation_space = self.fleet_env.single_observation_space
        self.action_space = self.fleet_env.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, _ = self.fleet_env.reset(seed=seed)
        return obs[0], {}

    def step(self, action):
        a = act.check_actions(np.reshape(action, (1,)), 1)
        obs, r, term, trunc, info = self.fleet_env.step(a)
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), {k: v[0] for k, v in info.items()}
