"""Heterogeneous UAV parameters (the paper's Table II)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

import numpy as np

from mjsim.city import START_CLEARANCE, City
from mjsim.constants import ARM_RATIO, GRAVITY, HEAD_OFFSET, N_ROTORS
from mjsim.control import ATTITUDE_RESERVE, ControlGains, SlotProfile
from mjsim.power import PowerParams

#: Flight altitude H of every UAV, metres.
ALTITUDE = 75.0
#: Airframe mass, kg: a 20 N rotorcraft, the weight the paper's power constants imply.
DEFAULT_MASS = 2.04
#: N/m^2: disc loadings W / A a rotorcraft can have (the paper's: 40).
DISC_LOADING_RANGE = (5.0, 500.0)


@dataclass(frozen=True)
class UavSpec:
    """One UAV's performance parameters."""

    coverage_radius: float
    """R*_j, m: UEs closer than this (2-D distance) can offload."""
    observe_radius: float
    """R_j, m: UEs and obstacles closer than this are observed; rangefinder cap."""
    max_accel: float
    """alpha_c, m/s^2: magnitude of a full-strength atomic action."""
    max_speed: float = 20.0
    """V_max, m/s: the horizontal speed limit of eq. (5)."""
    disc_area: float = 0.53
    """A_j, m^2: total rotor disc area of the four rotors."""
    cpu_hz: float = 5e9
    """f_max, cycles/s: the UAV's computing capacity shared by running tasks."""
    parallel_tasks: int = 10
    """W_j: tasks computed in parallel; the rest wait FIFO."""
    mass: float = DEFAULT_MASS
    """Airframe mass, kg (about 20 N weight)."""
    comm_power: float = 3.0
    """P_c, W: constant communication power."""
    max_thrust_to_weight: float = 2.5
    """Maximum total rotor thrust over weight (enough for max_accel: see manoeuvre_demand)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ValueError(f"{f.name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{f.name} must be positive and finite, got {value!r}")
        if int(self.parallel_tasks) != self.parallel_tasks:
            raise ValueError(f"parallel_tasks must be an integer, got {self.parallel_tasks!r}")
        if self.coverage_radius > self.observe_radius:
            raise ValueError(
                f"coverage_radius ({self.coverage_radius}) must not exceed "
                f"observe_radius ({self.observe_radius})"
            )
        loading = self.weight / self.disc_area
        lo, hi = DISC_LOADING_RANGE
        if not lo <= loading <= hi:
            raise ValueError(f"mass {self.mass} kg on disc_area {self.disc_area} m^2 is a disc loading of "
                             f"{loading:.3g} N/m^2; a rotorcraft has {lo:g}-{hi:g}")
        if self.airframe_radius >= min(HEAD_OFFSET, START_CLEARANCE):
            raise ValueError(f"disc_area {self.disc_area} m^2 gives a {self.airframe_radius:.2f} m airframe radius; "
                             f"the rangefinder head {HEAD_OFFSET} m above it would sit inside it")
        tilt, need = self.manoeuvre_demand()
        max_tilt = ControlGains().max_tilt_deg
        if tilt > max_tilt:
            raise ValueError(f"max_accel {self.max_accel} m/s^2 needs a {tilt:.1f} degree tilt at V_max "
                             f"(the controller tilts at most {max_tilt:g})")
        usable = (1.0 - ATTITUDE_RESERVE) * self.max_thrust_to_weight
        if need > usable:
            raise ValueError(f"max_thrust_to_weight {self.max_thrust_to_weight} cannot give max_accel "
                             f"{self.max_accel} m/s^2: turning at V_max takes {need:.2f} weights of the "
                             f"{usable:.2f} left after the attitude reserve")

    @property
    def airframe_radius(self) -> float:
        """m: the hull sphere enclosing four rotors whose discs total ``disc_area``."""
        rotor = math.sqrt(self.disc_area / (N_ROTORS * math.pi))
        return (ARM_RATIO + 1.0) * rotor

    def manoeuvre_demand(self) -> tuple[float, float]:
        """(tilt in degrees, thrust in weights) of the hardest manoeuvre the
        controller flies: the acceleration cap (``SlotProfile.accel_cap`` x
        max_accel) across the drag of flight at V_max."""
        p = PowerParams.physical(self.disc_area, self.weight)
        drag = 0.5 * p.air_density * float(p.drag_area) * self.max_speed**2
        horizontal = math.hypot(self.mass * SlotProfile().accel_cap * self.max_accel, drag) / self.weight
        return math.degrees(math.atan(horizontal)), math.hypot(1.0, horizontal)

    @property
    def weight(self) -> float:
        """Weight in newtons."""
        return self.mass * GRAVITY


@dataclass(frozen=True)
class FleetParams:
    """Every UavSpec field as a read-only (U,) array, built once per fleet."""

    coverage_radius: np.ndarray
    observe_radius: np.ndarray
    max_accel: np.ndarray
    max_speed: np.ndarray
    disc_area: np.ndarray
    cpu_hz: np.ndarray
    parallel_tasks: np.ndarray
    mass: np.ndarray
    comm_power: np.ndarray
    max_thrust_to_weight: np.ndarray

    @classmethod
    def from_specs(cls, specs) -> FleetParams:
        specs = list(specs)
        arrays = {}
        for f in fields(cls):
            a = np.array([getattr(s, f.name) for s in specs], dtype=np.int64 if f.name == "parallel_tasks" else float)
            a.setflags(write=False)
            arrays[f.name] = a
        return cls(**arrays)

    @property
    def n(self) -> int:
        return len(self.max_speed)

    @property
    def weight(self) -> np.ndarray:
        """(U,) weights, N."""
        return self.mass * GRAVITY


def check_fleet(specs, cities, same_size: bool = True) -> tuple[list[UavSpec], list[City]]:
    """Validate a fleet: at least one UavSpec, one City per UAV, and (by
    default) areas of one size. Returns both as lists."""
    specs, cities = list(specs), list(cities)
    if not specs:
        raise ValueError("the fleet needs at least one UavSpec")
    if len(specs) != len(cities):
        raise ValueError(f"got {len(specs)} UAV specs but {len(cities)} cities; need one city per UAV")
    for s in specs:
        if not isinstance(s, UavSpec):
            raise ValueError(f"specs must be UavSpec instances, got {type(s).__name__}")
    for c in cities:
        if not isinstance(c, City):
            raise ValueError(f"cities must be City instances, got {type(c).__name__}")
    sizes = sorted({c.size for c in cities})
    if same_size and len(sizes) != 1:
        raise ValueError(f"all areas must have the same size, got {sizes}")
    for j, (s, c) in enumerate(zip(specs, cities)):
        if s.observe_radius > c.size:
            raise ValueError(f"UAV {j}: observe_radius {s.observe_radius} m is larger than its "
                             f"{c.size:g} m area")
    return specs, cities


def paper_spec(j: int) -> UavSpec:
    """Table II's parameters of UAV ``j`` (1-based)."""
    if int(j) != j or j < 1:
        raise ValueError(f"UAV index j must be an integer >= 1, got {j!r}")
    return table2_spec(j)


def table2_spec(j: float) -> UavSpec:
    """Table II's formulas at any real index ``j`` >= 1: the airframe between UAVs floor(j) and
    ceil(j), every number affine in j (``paper_spec`` at an integer)."""
    if isinstance(j, bool) or not isinstance(j, numbers.Real) or not math.isfinite(j) or j < 1:
        raise ValueError(f"Table II index j must be a finite number >= 1, got {j!r}")
    return UavSpec(
        coverage_radius=50.0 + 0.5 * j,
        observe_radius=75.0 + 0.75 * j,
        max_accel=5.0 + 0.25 * j,
        max_speed=20.0,
        disc_area=0.5 + 0.03 * j,
        cpu_hz=5e9,
        parallel_tasks=10,
    )


#: Table II's UAV indices: j = 1..31.
TABLE2_UAVS = 31
#: The airframe numbers that differ between Table II's UAVs, as a fleet-shared network reads them.
AIRFRAME_FEATURES = ("observe_radius", "coverage_radius", "max_accel", "disc_area", "max_speed")


def airframe_features(specs) -> np.ndarray:
    """(U, F) each UAV's :data:`AIRFRAME_FEATURES`, each divided by its largest value in Table II's
    j = 1..31, so that every UAV of the paper's table reads in (0, 1] and others on the same scale."""
    table = [paper_spec(j) for j in range(1, TABLE2_UAVS + 1)]
    scale = np.array([max(getattr(s, f) for s in table) for f in AIRFRAME_FEATURES])
    values = np.array([[getattr(s, f) for f in AIRFRAME_FEATURES] for s in specs], float)
    return (values / scale).astype(np.float32)


def random_table2_fleet(n: int, low: float, high: float, seed) -> list[UavSpec]:
    """``n`` airframes of Table II's formulas at indices drawn uniformly from [low, high], each UAV its own
    draw; ``seed`` (an int or a numpy SeedSequence) fixes them. Training on such fleets shows a shared network
    the whole range of airframes between Table II's rather than the same ``n`` points every episode."""
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not 1 <= low <= high or not math.isfinite(high):
        raise ValueError(f"need 1 <= low <= high (finite), got low {low!r}, high {high!r}")
    j = np.random.default_rng(seed).uniform(float(low), float(high), int(n))
    return [table2_spec(float(x)) for x in j]


def largest_paper_uav(limit: int = 1000) -> int:
    """The largest j whose Table II airframe flies (alpha_c = 5 + 0.25 j grows until the tilt it needs
    at V_max passes the controller's limit: j = 31, Table II's last, here)."""
    j = 0
    while j < limit:
        try:
            paper_spec(j + 1)
        except ValueError:
            break
        j += 1
    return j


def paper_fleet(n: int = 20, first: int = 1) -> list[UavSpec]:
    """The paper's heterogeneous fleet, UAVs j = first..first + n - 1 (Table II's formulas, which
    extend past j = 31)."""
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    return [paper_spec(j) for j in range(int(first), int(first) + int(n))]
