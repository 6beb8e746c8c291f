"""The kinematic backend: the paper's point mass, exactly eqs. (4)-(6).

V(t+1) = clip(V(t) + a dt), X(t+1) = X(t) + V(t) dt, rolled back to X(t) with
zero velocity on a violation; energy (P(|V(t)|) + P_c) dt from eq. (7).

In wind (``wind=WindConfig(...)``) V is the velocity through the air, the one the
actions change and eq. (7) is a function of; the UAV moves over the ground at V(t)
plus the slot's horizontal wind w(t): X(t+1) = X(t) + (V(t) + w(t)) dt. A UAV rolled
back holds X(t): its air velocity becomes the one that cancels w(t), as far as
V_max allows (in still air that is the paper's zero).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mjsim import power
from mjsim.actions import clip_speed
from mjsim.city import City
from mjsim.envelope import AREA, BUILDING, NONE, UAV
from mjsim.fleet import ALTITUDE, UavSpec
from mjsim.separation import separation_violations
from mjsim.sim import SLOT, FleetSim, FleetState
from mjsim.wind import WindConfig


class KinematicSim(FleetSim):
    """The fleet as point masses (``FleetSim(..., backend="kinematic")``)."""

    backend = "kinematic"

    def __init__(self, specs: Sequence[UavSpec], cities: Sequence[City], backend: str = "kinematic",
                 power_model: str | None = None, wind: WindConfig | None = None, uavs_per_area: int = 1):
        """
        Args:
            specs, cities: one UavSpec per UAV and one City per area (per UAV with one UAV per area).
            backend: "kinematic" (for the ``FleetSim`` factory).
            power_model: eq. (7)'s constants, "paper" (Table II, default) or "physical"
                (derived from each airframe, as the MuJoCo backend measures).
            wind: the wind over every area (default: still air), sampled once a slot.
            uavs_per_area: UAVs flying each area (:mod:`mjsim.areas`).
        """
        if backend != "kinematic":
            raise ValueError(f"KinematicSim is the kinematic backend, got backend={backend!r}")
        self._init_common(specs, cities, power_model or "paper", wind, uavs_per_area)

    def _advance(self, target: np.ndarray) -> FleetState:
        # The point mass reaches any velocity in one slot; the slot's move uses V(t).
        v_old = self._vel
        v_new = target
        if self.wind is None:
            ground, wind = v_old, None
        else:  # the turbulence advances at the UAV's motion through the air mass
            wind = self.wind.sample(SLOT, np.column_stack([v_old, np.zeros(self.n)]) + self.wind.mean())[:, :2]
            ground = v_old + wind
        x_new = self._pos + ground * SLOT  # eq. (6): moves with V(t) (plus the wind)
        code = np.where(self._outside(x_new), AREA, np.where(self._blocked(x_new), BUILDING, NONE)).astype(np.int8)
        bad = code != NONE
        x_new[bad] = self._pos[bad]
        if self.uavs_per_area > 1:
            # A UAV rolled back holds its place, which a teammate may now fly into: until no pair is too close.
            # The slot-start positions are apart, so this ends with every UAV held at worst.
            for _ in range(self.n):
                near = separation_violations(self._pos, x_new - self._pos, self.hull_radius, self.uavs_per_area)
                near &= ~bad
                if not near.any():
                    break
                code[near], bad = UAV, bad | near
                x_new[near] = self._pos[near]
        v_new[bad] = 0.0 if wind is None else clip_speed(-wind[bad], self.max_speed[bad])
        speed = np.linalg.norm(v_old, axis=1)
        flight = power.propulsion_power(speed, params=self.power_params)
        self._pos, self._vel = x_new, v_new
        self._slot += 1
        energy = (flight + self.comm_power) * SLOT
        terms = {"flight": flight, "comm": self.comm_power.copy()}
        return FleetState(x_new.copy(), v_new.copy(), energy, self.analytic_ranges(x_new), bad,
                          np.full(self.n, ALTITUDE), self._slot, terms, code, np.where(bad[:, None], 0.0, ground),
                          wind=None if wind is None else wind.copy())
