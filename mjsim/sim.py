"""Fleet physics for one time slot at a time, on two backends.

``FleetSim(specs, cities, backend=...)`` builds one of two classes behind
the same small interface (:class:`PhysicsBackend`): ``"mujoco"``
(:class:`mjsim.mujoco_backend.MujocoSim`) flies rigid-body quadrotors in one
MuJoCo model holding all areas, with energy measured from the simulated rotor
thrusts, inflow and fluid drag; ``"kinematic"``
(:class:`mjsim.kinematic.KinematicSim`) is the paper's point mass, exactly
eqs. (4)-(6), with energy from eq. (7). Both report the same
:class:`FleetState`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from mjsim import actions as act
from mjsim import areas, checks, power
from mjsim.city import City, in_boxes, outside_area, pad_boxes
from mjsim.constants import RAY_DIRECTIONS
from mjsim.energy import POWER_TERMS
from mjsim.envelope import VIOLATIONS
from mjsim.fleet import ALTITUDE, FleetParams, UavSpec, check_fleet
from mjsim.rays import cast_rays
from mjsim.wind import Wind, WindConfig

__all__ = ["BACKENDS", "POWER_MODELS", "POWER_TERMS", "SLOT", "VIOLATIONS", "FleetSim", "FleetState",
           "PhysicsBackend"]

BACKENDS = ("mujoco", "kinematic")
POWER_MODELS = ("paper", "physical")
SLOT = 1.0
"""Delta t, s."""


@dataclass
class FleetState:
    """State of every UAV after a slot (area-local metres, SI units)."""

    position: np.ndarray  # (U, 2)
    velocity: np.ndarray  # (U, 2)
    energy: np.ndarray  # (U,) J spent during the slot (flight + P_c)
    obstacle_ranges: np.ndarray  # (U, 8) capped at each observe radius
    violated: np.ndarray  # (U,) bool: any violation this slot (rolled back)
    altitude: np.ndarray  # (U,)
    slot: int = 0
    power_terms: dict[str, np.ndarray] = field(default_factory=dict)
    """Mean power per term over the slot, W; they sum to ``energy`` / 1 s. MuJoCo:
    induced, profile, parasite, mechanical, unrecovered (see :mod:`mjsim.energy`),
    comm; kinematic: flight (eq. 7), comm."""
    violation: np.ndarray | None = None
    """(U,) int8 cause of the violation, an index into :data:`VIOLATIONS` (0 = none)."""
    mean_velocity: np.ndarray | None = None
    """(U, 2) the slot's displacement over Delta t (zero for a UAV rolled back)."""
    energy_account: dict[str, np.ndarray] = field(default_factory=dict)
    """MuJoCo, J per UAV over the slot: ``thrust_work`` (rotor forces and torques),
    ``drag_work`` (fluid force, <= 0), ``mechanical_change`` (kinetic + potential
    energy from the states, NaN for a UAV rolled back)."""
    peak_accel: np.ndarray | None = None
    """(U,) MuJoCo: largest horizontal acceleration in the slot, m/s^2 (up to a rollback)."""
    vortex_ring: np.ndarray | None = None
    """(U,) MuJoCo: share of rotor-ticks in the vortex-ring band (see :mod:`mjsim.energy`)."""
    wind: np.ndarray | None = None
    """(U, 2) the horizontal wind each UAV met in the slot, m/s (None in still air)."""


class PhysicsBackend(Protocol):
    """What the environment and the scripts need of a fleet's physics."""

    backend: str
    n: int
    size: float

    def reset(self, seed: int | None = None) -> FleetState: ...

    def step(self, actions) -> FleetState: ...

    def step_velocity(self, target) -> FleetState: ...

    def read_ranges(self) -> np.ndarray: ...


class FleetSim:
    """U UAVs, each in its own area or several in one (``uavs_per_area``), stepped together one slot at a time.

    ``FleetSim(specs, cities, backend="mujoco" | "kinematic", ...)`` returns
    the backend's class (a subclass); the parameters are documented there.
    This base holds what both share: the fleet's parameters, the geometry of
    the areas, the rangefinder rays and the action -> velocity-target rule.
    """

    backend: str = ""

    def __new__(cls, specs=None, cities=None, backend: str = "mujoco", *args, **kwargs):
        if cls is FleetSim:
            checks.choice("backend", backend, BACKENDS)
            from mjsim.kinematic import KinematicSim
            from mjsim.mujoco_backend import MujocoSim

            cls = {"kinematic": KinematicSim, "mujoco": MujocoSim}[backend]
        return super().__new__(cls)

    def _init_common(self, specs: Sequence[UavSpec], cities: Sequence[City], power_model: str,
                     wind: WindConfig | None = None, uavs_per_area: int = 1) -> None:
        checks.choice("power_model", power_model, POWER_MODELS)
        if wind is not None and not isinstance(wind, WindConfig):
            raise ValueError(f"wind must be a mjsim.wind.WindConfig, got {type(wind).__name__}")
        specs, area_cities = list(specs), list(cities)
        self.uavs_per_area = k = areas.check_uavs_per_area(len(specs), uavs_per_area)
        if k > 1:
            cities = areas.uav_cities(area_cities, k, len(specs))
        specs, cities = check_fleet(specs, cities)
        self.specs, self.cities = specs, cities
        #: One City per area (``cities`` holds one per UAV).
        self.area_cities = area_cities if k > 1 else cities
        self.params = p = FleetParams.from_specs(specs)
        self.n = p.n
        self.size = cities[0].size
        self.power_model = power_model
        self.max_accel, self.max_speed, self.observe = p.max_accel, p.max_speed, p.observe_radius
        self.comm_power, self.disc_area, self.weight = p.comm_power, p.disc_area, p.weight
        self.start = areas.start_points(self.area_cities, k)
        #: (U,) m: each UAV's hull sphere, what two UAVs of one area keep apart (:mod:`mjsim.separation`).
        self.hull_radius = np.array([s.airframe_radius for s in specs])
        areas.check_start_spacing(specs, k)
        self.boxes, self.box_valid = pad_boxes(cities)
        if power_model == "paper":
            self.power_params = power.PowerParams.paper(self.disc_area)
        else:
            self.power_params = power.PowerParams.physical(self.disc_area, self.weight)
        self._slot = 0
        self._pos = self.start.copy()
        self._vel = np.zeros((self.n, 2))
        # Still air builds no wind at all, so that a run without wind draws and computes what it did before.
        self.wind = None if wind is None or wind.still else Wind(wind, self.n, altitude=ALTITUDE)

    # ------------------------------------------------------------- geometry
    def _blocked(self, xy: np.ndarray) -> np.ndarray:
        return in_boxes(xy, self.boxes, self.box_valid)

    def _outside(self, xy: np.ndarray) -> np.ndarray:
        return outside_area(xy, self.size)

    def analytic_ranges(self, xy: np.ndarray) -> np.ndarray:
        """Rangefinder readings at area-local ``xy`` (U, 2): the 8 level rays cast
        against the area's own boxes, capped at each observe radius."""
        out = np.empty((self.n, len(RAY_DIRECTIONS)))
        cast_rays(np.ascontiguousarray(xy, dtype=float), RAY_DIRECTIONS, self.boxes, self.box_valid, self.observe,
                  out)
        return out

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None) -> FleetState:
        """Every UAV hovers at its area's start cell with zero velocity.

        In still air the physics has no random element, so every reset replays exactly; in wind
        ``seed`` (default 0) starts the turbulence streams.
        """
        if self.wind is not None:
            self.wind.reset(0 if seed is None else int(seed))
        self._slot = 0
        self._pos = self.start.copy()
        self._vel = np.zeros((self.n, 2))
        self._reset_backend()
        zeros = np.zeros(self.n)
        return FleetState(self._pos.copy(), self._vel.copy(), zeros.copy(), self.analytic_ranges(self._pos),
                          np.zeros(self.n, bool), np.full(self.n, ALTITUDE), 0,
                          violation=np.zeros(self.n, np.int8), mean_velocity=np.zeros((self.n, 2)))

    def step(self, actions) -> FleetState:
        """Advance one slot with one atomic action per UAV (see :mod:`mjsim.actions`)."""
        a = act.check_actions(actions, self.n)
        accel = act.accelerations(a, self.max_accel)
        return self._advance(act.clip_speed(self._vel + accel * SLOT, self.max_speed))  # eqs. (4)-(5)

    def step_velocity(self, target) -> FleetState:
        """Advance one slot tracking a given horizontal velocity target (U, 2)."""
        v = np.asarray(target, float)
        if v.shape != (self.n, 2) or not np.all(np.isfinite(v)):
            raise ValueError(f"target must be a finite array of shape ({self.n}, 2), got {v.shape}")
        return self._advance(act.clip_speed(v, self.max_speed))

    def read_ranges(self) -> np.ndarray:
        """Rangefinder readings at the current state (U, 8)."""
        return self.analytic_ranges(self._pos)

    # ------------------------------------------------------- backend hooks
    def _reset_backend(self) -> None:
        """Put the backend's own state at the start cells (after the common reset)."""

    def _advance(self, target: np.ndarray) -> FleetState:
        """Fly one slot towards the velocity target ``target`` (U, 2), already clipped at V_max."""
        raise NotImplementedError
