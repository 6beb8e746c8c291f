"""Gymnasium interfaces: the fleet as a native VectorEnv, and one UAV as an Env.

``FleetEnv`` steps all U heterogeneous UAVs in one physics call (one MuJoCo
model, or the kinematic backend), then the MEC model of all areas at once,
and returns per-UAV observations (eq. 18, :mod:`mjsim.observation`) and
rewards (eq. 20, :mod:`mjsim.reward`). ``skyfed/UavMec-v0`` is one UAV of the
fleet in its own area.

Cities are drawn once per environment from its construction seed (the
obstacles of a task area stay put); UEs, their tasks and motion are redrawn
at every reset from the reset seed.

``info`` (see :data:`INFO_KEYS`) holds per-UAV arrays ``(U,)`` (``(U, 25)``
for the dwell times): ``reward_<term>`` and ``raw_<term>`` of eq. (20),
``slot_*`` quantities of the slot just flown, and ``episode_*`` running
totals of the episode so far, given at every step (on the last slot they are
the episode's).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from mjsim import actions as act
from mjsim import areas, checks, power
from mjsim import sim as _sim
from mjsim.city import City, random_cities
from mjsim.constants import RAY_DIRECTIONS
from mjsim.fleet import UavSpec, airframe_features, paper_fleet
from mjsim.mec import KB, MecModel, uplink_rate
from mjsim.observation import BlockTracker, ObservationLayout, ObservationScale, nearest_teammates, nearest_ues
from mjsim.reward import REWARD_TERMS, TEAM_TERMS, RewardWeights, eq20_reward, slot_efficiency, team_share
from mjsim.sim import BACKENDS, SLOT, FleetSim
from mjsim.wind import WindConfig

__all__ = ["FleetEnv", "UavMecEnv", "INFO_KEYS", "OPTIONAL_INFO_KEYS", "REWARD_TERMS", "VIOLATIONS", "RewardWeights"]

VIOLATIONS: tuple[str, ...] = getattr(_sim, "VIOLATIONS", ("none", "violated"))
"""Names of the ``slot_violation`` codes (0 = none), as the physics reports them."""
HEADINGS = 72
"""Track directions (every 5 degrees) of ``route_spec()["cruise_by_heading"]``."""

INFO_KEYS: dict[str, str] = {
    **{f"reward_{k}": f"weighted, signed eq. (20) term {k!r} of the slot" for k in REWARD_TERMS},
    "raw_coverage": "change over the slot of covered / observed UEs (1)",
    "raw_efficiency": "KB processed / J spent in the slot, eq. (19) (KB/J)",
    "raw_waiting": "waiting added in the slot by UEs full and unserved (s)",
    "raw_penalty": "1 on a constraint violation in the slot, else 0",
    "slot_energy_j": "energy spent in the slot, flight and communication (J)",
    "slot_processed_kb": "tasks completed in the slot (KB)",
    "slot_violated": "the UAV violated a constraint in the slot and was rolled back (bool)",
    "slot_violation": "cause of the violation, a code into VIOLATIONS (0 = none) (int8)",
    "slot_ues_covered": "UEs strictly within R*_j at the slot end (count); in a shared area, those it serves",
    "slot_ues_observed": "UEs strictly within R_j at the slot end (count)",
    "slot_covered_over_observed": "slot_ues_covered / slot_ues_observed, 0 when none observed (1)",
    "slot_backlog_covered_bytes": "backlog of the UEs covered at the slot end, before the slot's uploads (bytes)",
    "slot_backlog_observed_bytes": "backlog of the UEs observed at the slot end, before the slot's uploads (bytes)",
    "episode_slots": "slots flown this episode (count)",
    "episode_energy_j": "energy spent this episode (J)",
    "episode_processed_kb": "tasks completed this episode (KB)",
    "episode_eta_kb_per_j": "eq. (13) energy efficiency so far, 0 before any energy is spent (KB/J)",
    "episode_waiting_time_s": "eq. (14) W_T so far; UEs not yet covered count the whole horizon (s)",
    "episode_coverage_fraction": "eq. (15)-(16) c_T so far: UEs ever covered / K (1)",
    "episode_blocks_covered": "5 x 5 blocks whose centre has been within R*_j (count)",
    "episode_block_dwell_s": "time spent in each of the 25 blocks, row-major (s), shape (U, 25)",
}
"""Every key of the ``info`` returned by :meth:`FleetEnv.step`, with its meaning and unit."""
OPTIONAL_INFO_KEYS: dict[str, str] = {
    "slot_wind": "mean horizontal wind met over the slot, (U, 2) (m/s); only in wind",
    "reward_team": "what the team reward moved to the UAV's reward, share x (area mean - own) of its coverage, "
                   "efficiency and waiting terms; only with team_reward > 0",
}
"""The keys :meth:`FleetEnv.step` adds to :data:`INFO_KEYS` only where they apply."""


def _violation_codes(state) -> np.ndarray:
    # The cause where the physics reports it; a state that only flags a
    # violation reads as code 1.
    codes = getattr(state, "violation", None)
    if codes is None:
        return state.violated.astype(np.int8)
    return np.asarray(codes, np.int8).copy()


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
        weights: RewardWeights | Mapping[str, float] | None = None,
        power_model: str | None = None,
        wind: WindConfig | None = None,
        observe_wind: bool = False,
        uavs_per_area: int = 1,
        area_size: float | None = None,
        teammates: int | None = None,
        team_reward: float = 0.0,
    ):
        """
        Args:
            specs: the UAVs (default: the paper's 20-UAV fleet).
            backend: "mujoco" (rigid-body quadrotors) or "kinematic" (eqs. 4-6).
            seed: draws the cities (when ``cities`` is None) and the first episode; >= 0.
            cities: one City per area (default: ``random_cities(seed, A)``); an area per UAV unless
                ``uavs_per_area`` says otherwise.
            n_ues: UEs per area (K >= 1).
            horizon: slots per episode (T >= 1).
            n_near: nearest observed UEs in the observation (>= 1).
            weights: phi_1..phi_4 of eq. (20), a :class:`RewardWeights` or a mapping
                naming some of coverage, efficiency, waiting, penalty (default: Table II's).
            power_model: the kinematic backend's eq. (7) constants, "paper" (default) or
                "physical"; the MuJoCo backend measures its power (physical airframes).
            wind: a mean wind with Dryden turbulence over every area (:class:`mjsim.wind.WindConfig`;
                default still air).
            observe_wind: append the UAV's wind estimate to the observation (``wind``: the mean wind it
                met over the last slot, as an autopilot estimates it; zero before the first slot and in
                still air; docs/physics.md#wind); default off, the paper's state.
            uavs_per_area: UAVs flying each area (>= 1, dividing the fleet; :mod:`mjsim.areas`): UAV j
                flies area j // uavs_per_area, the UAVs of an area share its users (docs/mec.md). 1, the
                paper's setting, is every output as it was.
            area_size: the side of the drawn cities' areas, m (default 500, the paper's); only without
                ``cities``.
            teammates: M, how many nearest UAVs of its area each UAV observes (``teammates`` part of the
                observation; default every other UAV of its area, so none with one UAV per area).
            team_reward: the share (0..1) of each UAV's coverage, efficiency and waiting terms moved to its area's
                mean, the penalty staying its own
                (:func:`mjsim.reward.team_share`; ``info["reward_team"]`` holds the move); default 0, each UAV
                its own eq. (20) reward, the paper's. Only with several UAVs per area.
        """
        checks.choice("backend", backend, BACKENDS)
        seed = checks.integer("seed", seed, minimum=0)
        n_ues = checks.integer("n_ues", n_ues, minimum=1)
        horizon = checks.integer("horizon", horizon, minimum=1)
        n_near = checks.integer("n_near", n_near, minimum=1)
        self.weights = RewardWeights.of(weights)
        specs = list(paper_fleet(20) if specs is None else specs)
        self.uavs_per_area = areas.check_uavs_per_area(len(specs), uavs_per_area)
        self.team_reward = checks.in_range("team_reward", team_reward, 0.0, 1.0)
        if self.team_reward and self.uavs_per_area == 1:
            raise ValueError(f"team_reward {team_reward!r}: an area of one UAV has no team (give uavs_per_area > 1)")
        if cities is None:
            size = {} if area_size is None else {"size": checks.positive("area_size", area_size)}
            cities = random_cities(seed, len(specs) // self.uavs_per_area, **size)
        elif area_size is not None:
            raise ValueError("area_size sizes the drawn cities; give it or cities, not both")
        self.specs, self.backend = specs, backend
        self.sim = FleetSim(specs, list(cities), backend=backend, power_model=power_model, wind=wind,
                            uavs_per_area=self.uavs_per_area)
        #: One City per UAV (its area's) and one per area.
        self.cities, self.area_cities = self.sim.cities, self.sim.area_cities
        #: (U,) the area each UAV flies.
        self.area_of = areas.area_of(len(specs), self.uavs_per_area)
        self.wind = wind if wind is not None else WindConfig()
        self.mec = MecModel(specs, self.area_cities, n_ues=n_ues, horizon=horizon, dt=SLOT,
                            uavs_per_area=self.uavs_per_area)
        self.horizon = horizon
        if not isinstance(observe_wind, (bool, np.bool_)):
            raise ValueError(f"observe_wind must be True or False, got {observe_wind!r}")
        if teammates is None:
            teammates = self.uavs_per_area - 1
        teammates = checks.integer("teammates", teammates, minimum=0)
        self.layout = ObservationLayout(n_near=n_near, teammates=teammates, wind=bool(observe_wind))
        self.size = self.sim.size
        self.scale = ObservationScale(area_size=self.size, max_speed=self.sim.max_speed,
                                      observe_radius=self.sim.observe, n_ues=n_ues, horizon=horizon,
                                      backlog_cap=self.mec.backlog_cap, best_rate=float(uplink_rate(0.0)))
        self.blocks = BlockTracker(self.size, self.sim.params.coverage_radius)
        self.num_envs = len(specs)
        low, high = self.layout.bounds()
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Discrete(act.N_ACTIONS)
        self.observation_space = spaces.Box(np.tile(low, (self.num_envs, 1)), np.tile(high, (self.num_envs, 1)),
                                            dtype=np.float32)
        self.action_space = spaces.MultiDiscrete(np.full(self.num_envs, act.N_ACTIONS))
        self.action_table = act.ACTION_TABLE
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
        if self._needs_reset:  # Gymnasium's next-step autoreset
            obs, info = self.reset()
            zeros = np.zeros(self.num_envs)
            return obs, zeros, np.zeros(self.num_envs, bool), np.zeros(self.num_envs, bool), info
        state = self.sim.step(actions)  # validates the actions before any state changes
        mec = self.mec.step(state.position, state.energy)
        self._state = state
        processed_kb = mec["processed_bytes"] / KB
        self.blocks.update(state.position, processed_kb, SLOT)
        reward = eq20_reward(self.weights, coverage_ratio_change=mec["delta_observed_coverage"],
                             processed_kb=processed_kb, energy_j=state.energy,
                             waiting_added_s=mec["full_waiting"], violated=state.violated)
        truncated = np.full(self.num_envs, self.mec.t >= self.horizon)
        terminated = np.zeros(self.num_envs, bool)
        info = self._info(state, mec, processed_kb, reward)
        total = reward.total.astype(np.float64)
        if self.team_reward:  # the terms above stay each UAV's own; this one moves reward within the area
            shared = sum(reward.weighted[k] for k in TEAM_TERMS)
            info["reward_team"] = team_share(shared, self.uavs_per_area, self.team_reward)
            total = total + info["reward_team"]
        if truncated[0]:
            self._needs_reset = True
        return self._observe(), total, terminated, truncated, info

    # -------------------------------------------------------------- internals
    def _info(self, state, mec: dict, processed_kb: np.ndarray, reward) -> dict[str, Any]:
        m = self.mec
        # Before the slot's uploads: a covered UE uploads its whole backlog in its first slot
        # (about 1.5 MB/s against the 1 MB cap), so after them the covered backlog is almost always 0.
        uploaded = mec["ue_uploaded_bytes"]
        if self.uavs_per_area > 1:  # a UE of a shared area sent its bytes to one of the area's UAVs
            k = self.uavs_per_area
            uploaded = np.repeat(uploaded.reshape(-1, k, uploaded.shape[1]).sum(axis=1), k, axis=0)
        backlog = m.backlog_bytes + uploaded
        # Covered: the UEs the UAV serves (in a shared area, those of its disc it has the best link to).
        covered_backlog = (backlog * m.serving).sum(axis=1)
        observed_backlog = (backlog * m.observed).sum(axis=1)
        # The per-UAV metrics of MecModel.metrics(), from what the slot already computed.
        episode_kb = m.processed_bytes / KB
        episode_j = m.energy_j.copy()
        info: dict[str, Any] = {f"reward_{k}": reward.weighted[k] for k in REWARD_TERMS}
        info.update({f"raw_{k}": reward.raw[k] for k in REWARD_TERMS})
        info.update(
            slot_energy_j=state.energy.copy(),
            slot_processed_kb=processed_kb,
            slot_violated=state.violated.copy(),
            slot_violation=_violation_codes(state),
            slot_ues_covered=mec["n_in_coverage"],
            slot_ues_observed=mec["n_observed"],
            slot_covered_over_observed=mec["observed_coverage"],
            slot_backlog_covered_bytes=covered_backlog,
            slot_backlog_observed_bytes=observed_backlog,
            episode_slots=np.full(self.num_envs, m.t),
            episode_energy_j=episode_j,
            episode_processed_kb=episode_kb,
            episode_eta_kb_per_j=slot_efficiency(episode_kb, episode_j),
            episode_waiting_time_s=mec["waiting_time"],
            episode_coverage_fraction=m.covered_ever.sum(axis=1) / m.n_ues,
            episode_blocks_covered=self.blocks.covered.sum(axis=1).astype(np.int64),
            episode_block_dwell_s=self.blocks.dwell.copy(),
        )
        if state.wind is not None:  # in still air the info is as it was
            info["slot_wind"] = state.wind.copy()
        return info

    def _raw_parts(self) -> dict[str, np.ndarray]:
        """The observation's parts in SI units (see :meth:`ObservationLayout.normalise`)."""
        s, mec = self._state, self.mec
        ue, count = nearest_ues(mec.ue_xy, mec.backlog_bytes, mec.rate, mec.observed, s.position,
                                self.layout.n_near)
        raw = {"position": s.position, "velocity": s.velocity, "energy": mec.energy_j, "ue_info": ue,
               "ue_count": count, "obstacles": s.obstacle_ranges, "dwell": self.blocks.dwell,
               "covered": self.blocks.covered, "processed": self.blocks.processed_kb}
        if self.layout.teammates:
            raw["teammates"] = nearest_teammates(s.position, s.velocity, self.uavs_per_area, self.layout.teammates)
        if self.layout.wind:
            # A reset state has met no wind yet; still air leaves the slot's wind unset.
            wind = getattr(s, "wind", None)
            raw["wind"] = np.zeros((self.num_envs, 2)) if wind is None else wind
        return raw

    def _raw_observation(self) -> np.ndarray:
        """The normalised observation before clipping to the Box."""
        return self.layout.normalise(self._raw_parts(), self.scale)

    def _observe(self) -> np.ndarray:
        return self.layout.observe(self._raw_parts(), self.scale)

    def metrics(self) -> dict:
        """Eqs. (13)-(16) of the episode so far (see :meth:`MecModel.metrics`)."""
        return self.mec.metrics()

    @property
    def state(self):
        """The latest physics state (:class:`mjsim.sim.FleetState`)."""
        return self._state

    def airframe_features(self) -> np.ndarray:
        """(U, F) each UAV's airframe numbers, normalised (:func:`mjsim.fleet.airframe_features`):
        what a fleet-shared network reads beside the observation."""
        return airframe_features(self.specs)

    def least_energy_speed(self) -> np.ndarray:
        """(U,) each UAV's speed of least energy per metre by eq. (7) with its backend's constants (MuJoCo:
        the physical ones), P_c included, at most V_max (:func:`mjsim.power.least_energy_speed`), m/s."""
        return power.least_energy_speed(self.sim.power_params, self.sim.comm_power, self.sim.max_speed)

    def route_spec(self) -> dict[str, Any]:
        """What a hand-written route is built from, as plain data (``learning.baselines.ManualPolicy.from_env``
        reads it): the observation layout, the action table (A, 2) per unit alpha_c, the rangefinders'
        unit directions (K, 2), the area's side (m), and each UAV's V_max, alpha_c, R_j and speed of least
        energy per metre (:meth:`least_energy_speed`), each (U,); and what a route that weighs energy
        needs: each UAV's R*_j (m), its power hovering (W) and its energy per metre at that speed (J/m),
        both by eq. (7) with the backend's constants and P_c; how many UAVs fly each area. In wind, also
        the mean wind as a forecast gives it (``wind``, (U, 2) m/s), what it adds to a commanded velocity over
        the ground (``command_wind``: the wind on the kinematic backend, whose actions set the velocity through the
        air; zero on MuJoCo, whose controller holds the ground velocity) and the ground speed of least
        energy per metre for each of :data:`HEADINGS` track directions (``cruise_by_heading``, (U, H))."""
        speed = self.least_energy_speed()

        def power_at(v):
            return np.asarray(power.propulsion_power(v, params=self.sim.power_params) + self.sim.comm_power, float)

        return {"layout": dict(self.layout.slices), "action_table": np.array(self.action_table),
                "ray_directions": np.array(RAY_DIRECTIONS), "area_size": float(self.size),
                "max_speed": np.asarray(self.sim.max_speed, float),
                "max_accel": np.asarray(self.sim.max_accel, float),
                "observe_radius": np.asarray(self.sim.observe, float),
                "coverage_radius": np.asarray(self.sim.params.coverage_radius, float),
                "least_energy_speed": speed, "hover_power_w": power_at(np.zeros(self.num_envs)),
                "energy_per_metre": power_at(speed) / speed, "uavs_per_area": self.uavs_per_area,
                **self._wind_route_spec()}

    def _wind_route_spec(self) -> dict[str, Any]:
        if self.wind.still:
            return {}
        wind = np.tile(self.wind.speed * self.wind.towards, (self.num_envs, 1))
        heading = np.deg2rad(360.0 * np.arange(HEADINGS) / HEADINGS)
        track = np.stack([np.cos(heading), np.sin(heading)], axis=1)  # (H, 2)
        along = wind @ track.T
        across = wind[:, None, 0] * track[None, :, 1] - wind[:, None, 1] * track[None, :, 0]
        # V_max bounds what the actions command: the airspeed on the kinematic backend, the ground speed on MuJoCo.
        limit = "air" if self.backend == "kinematic" else "ground"
        cruise = power.least_energy_ground_speed(self.sim.power_params, along, across, comm_power=self.sim.comm_power,
                                                 max_speed=self.sim.max_speed, step=0.05, limit=limit)
        return {"wind": wind, "command_wind": wind.copy() if self.backend == "kinematic" else np.zeros_like(wind),
                "cruise_by_heading": cruise}

    def agent_spec(self) -> dict[str, Any]:
        """What a learner is built from, as plain data (``learning.registry.FleetSpec.from_env`` reads it):
        the sizes, the observation layout, the airframe numbers, the area each UAV flies (``area``, (U,)),
        what the skills' rewards need of the
        simulator (each UAV's energy of one slot of hovering, J; phi_4), each UAV's least-energy speed
        with the speed the observed velocity is divided by (both m/s), and what an action does to the
        velocity: the action table (A, 2) per unit alpha_c and each UAV's alpha_c x slot in units of that
        speed (eqs. (4)-(5))."""
        hover_w = power.propulsion_power(np.zeros(self.num_envs), params=self.sim.power_params) + self.sim.comm_power
        return {"n_agents": self.num_envs, "obs_dim": int(self.single_observation_space.shape[0]),
                "n_actions": int(self.single_action_space.n), "layout": dict(self.layout.slices),
                "airframes": self.airframe_features(), "hover_energy_j": np.asarray(hover_w, float) * SLOT,
                "penalty_weight": float(self.weights.penalty), "velocity_unit": np.array(self.scale.max_speed),
                "least_energy_speed": self.least_energy_speed(), "action_table": np.array(self.action_table),
                "velocity_step": np.asarray(self.sim.max_accel, float) * SLOT / np.asarray(self.scale.max_speed),
                "area": self.area_of.copy()}


class UavMecEnv(gym.Env):
    """One UAV of the fleet, alone in its own area (``skyfed/UavMec-v0``).

    Stepping after the episode ended (truncation at the horizon) raises
    ``gymnasium.error.ResetNeeded`` until :meth:`reset`; ``info`` holds the
    UAV's entry of every :data:`INFO_KEYS` key.
    """

    metadata = {"render_modes": []}

    def __init__(self, backend: str = "kinematic", uav_index: int = 0, fleet: Sequence[UavSpec] | None = None,
                 seed: int = 0, **kwargs):
        """
        Args:
            backend: "mujoco" or "kinematic".
            uav_index: which UAV of ``fleet`` (0-based).
            fleet: the fleet the UAV belongs to (default: the paper's 20 UAVs).
            seed: draws the area's city; the default seed of the first reset.
            kwargs: passed to :class:`FleetEnv` (weights, n_ues, horizon, ...).
        """
        fleet = list(paper_fleet(20) if fleet is None else fleet)
        if isinstance(uav_index, bool) or not isinstance(uav_index, (int, np.integer)) \
                or not 0 <= uav_index < len(fleet):
            raise ValueError(f"uav_index must be an integer in [0, {len(fleet)}), got {uav_index!r}")
        seed = checks.integer("seed", seed, minimum=0)
        self.uav_index = int(uav_index)
        # The same city UAV j flies in FleetEnv(fleet, seed=seed).
        city = random_cities(seed, len(fleet))[self.uav_index]
        self.fleet_env = FleetEnv([fleet[self.uav_index]], backend=backend, seed=seed, cities=[city], **kwargs)
        self.layout = self.fleet_env.layout
        self.observation_space = self.fleet_env.single_observation_space
        self.action_space = self.fleet_env.single_action_space
        self._ended: str | None = "reset() has not been called"

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, _ = self.fleet_env.reset(seed=seed)
        self._ended = None
        return obs[0], {}

    def step(self, action):
        if self._ended is not None:
            raise gym.error.ResetNeeded(f"step() called but {self._ended}; call reset() first")
        a = act.check_actions(np.reshape(action, (1,)), 1)
        obs, r, term, trunc, info = self.fleet_env.step(a)
        if term[0] or trunc[0]:
            self._ended = f"the episode ended ({'terminated' if term[0] else 'truncated'} after " \
                          f"{self.fleet_env.mec.t} slots)"
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), {k: v[0] for k, v in info.items()}
