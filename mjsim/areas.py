"""Which area each UAV flies, and where the UAVs of one area start.

The paper gives every UAV an area of its own. With ``uavs_per_area`` = n > 1,
UAV j flies area j // n: the n consecutive UAVs of an area share its city and
its users (:class:`mjsim.mec.MecModel`), and on MuJoCo its tile (they can
collide). The area's start cell is kept free of buildings for
``mjsim.city.START_CLEARANCE`` around it; its n UAVs start evenly on a circle of radius
``START_SPREAD`` inside that square, UAV 0 of the area east of the centre and
the rest counter-clockwise, so every start is free and no two touch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mjsim import checks
from mjsim.city import City

START_SPREAD = 6.0
"""m: radius of the circle the UAVs of a shared area start on (inside the start's clearance)."""


def check_uavs_per_area(n_uavs: int, uavs_per_area: int) -> int:
    """``uavs_per_area`` if it is an integer >= 1 that divides the fleet; ValueError otherwise."""
    k = checks.integer("uavs_per_area", uavs_per_area, minimum=1)
    if n_uavs % k:
        raise ValueError(f"uavs_per_area={k} must divide the fleet's {n_uavs} UAVs (whole areas)")
    return k


def area_of(n_uavs: int, uavs_per_area: int = 1) -> np.ndarray:
    """(U,) the area each UAV flies: UAV j flies area j // uavs_per_area."""
    return np.arange(n_uavs) // check_uavs_per_area(n_uavs, uavs_per_area)


def uav_cities(cities: Sequence[City], uavs_per_area: int, n_uavs: int) -> list[City]:
    """One City per UAV from one per area (each area's repeated for its UAVs); ValueError unless there is one
    City per area of ``n_uavs`` UAVs."""
    k = int(uavs_per_area)
    if len(cities) * k != n_uavs:
        raise ValueError(f"{n_uavs} UAVs at uavs_per_area={k} need {n_uavs} / {k} cities (one per area, a whole "
                         f"number), got {len(cities)}")
    return [c for c in cities for _ in range(k)]


def check_start_spacing(specs: Sequence, uavs_per_area: int, name: str = "uavs_per_area") -> None:
    """ValueError (naming ``name``) when the UAVs of an area would start within two of the fleet's hulls."""
    k = int(uavs_per_area)
    widest = max(s.airframe_radius for s in specs)
    if k > 1 and start_spacing(k) <= 2 * widest:
        raise ValueError(f"{name} {k}: the UAVs of an area would start {start_spacing(k):.2f} m apart on their "
                         f"{START_SPREAD:g} m circle, within two {widest:.2f} m hulls")


def start_spacing(uavs_per_area: int) -> float:
    """m: the distance between neighbouring starts on an area's circle (inf for a lone UAV)."""
    k = int(uavs_per_area)
    return float("inf") if k == 1 else 2.0 * START_SPREAD * float(np.sin(np.pi / k))


def start_points(cities: Sequence[City], uavs_per_area: int = 1) -> np.ndarray:
    """(U, 2) area-local start of every UAV, from one City per area: the area's start cell itself for a lone
    UAV, else evenly on a circle of ``START_SPREAD`` around it."""
    centre = np.array([c.start for c in cities], dtype=float)
    k = int(uavs_per_area)
    if k == 1:
        return centre
    angle = 2.0 * np.pi * np.arange(k) / k
    ring = START_SPREAD * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return (centre[:, None, :] + ring[None]).reshape(-1, 2)
