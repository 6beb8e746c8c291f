"""The flight envelope of the MuJoCo backend and the violation codes.

A UAV outside its envelope at any physics step (too fast, tilted or
spinning beyond what the controller ever commands, or off the flight
altitude) has left controlled flight; like a collision it is a constraint
violation, rolled back to the slot's start. Every violated UAV carries one
cause, the first one met in the slot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from mjsim import checks

#: Violation causes, indexed by the codes in ``FleetState.violation``. "wind": the slot's mean wind was
#: beyond what the airframe can hold against at the controller's tilt limit (MuJoCo backend). "uav": two
#: UAVs of one area came closer than their hulls allow (both are rolled back; only with several UAVs per area).
VIOLATIONS = ("none", "area", "building", "envelope", "wind", "uav")
NONE, AREA, BUILDING, ENVELOPE, WIND, UAV = range(len(VIOLATIONS))


@dataclass(frozen=True)
class FlightEnvelope:
    """Limits checked at every physics step (MuJoCo backend)."""

    speed_tolerance: float = 1.0
    """m/s: horizontal speed above V_max that counts as a runaway (the
    controller stays within 0.5 m/s of V_max at the end of a slot)."""
    max_tilt_deg: float = 75.0
    """Tilt of the body z axis from vertical; the controller commands at most 60 degrees."""
    max_body_rate: float = 8.0
    """rad/s: norm of the body angular velocity; manoeuvres stay below about 4 rad/s."""
    altitude_band: float = 10.0
    """m: largest distance from the flight altitude H."""

    def __post_init__(self) -> None:
        checks.positive("speed_tolerance", self.speed_tolerance)
        checks.in_range("max_tilt_deg", self.max_tilt_deg, 0.0, 90.0, low_open=True)
        checks.positive("max_body_rate", self.max_body_rate)
        checks.positive("altitude_band", self.altitude_band)

    def as_array(self) -> np.ndarray:
        """(cos of the tilt limit, body-rate limit, altitude band) for :func:`check_envelope`."""
        return np.array([np.cos(np.deg2rad(self.max_tilt_deg)), self.max_body_rate, self.altitude_band])


@numba.njit(cache=True)
def check_envelope(qpos, qvel, qadr, dadr, speed_limit, limits, altitude, code):
    """Mark UAVs still without a violation that are outside the envelope
    (``code`` set to ENVELOPE); returns how many were newly marked.

    ``speed_limit`` (U,) is V_max + the tolerance; ``limits`` comes from
    :meth:`FlightEnvelope.as_array`.
    """
    cos_tilt, rate, band = limits[0], limits[1], limits[2]
    n = 0
    for j in range(qadr.shape[0]):
        if code[j] != NONE:
            continue
        q = qadr[j]
        d = dadr[j]
        x, y = qpos[q + 4], qpos[q + 5]
        # The body z axis' vertical component, from the quaternion.
        bz = 1.0 - 2.0 * (x * x + y * y)
        speed2 = qvel[d] ** 2 + qvel[d + 1] ** 2
        rate2 = qvel[d + 3] ** 2 + qvel[d + 4] ** 2 + qvel[d + 5] ** 2
        if (speed2 > speed_limit[j] ** 2 or bz < cos_tilt or rate2 > rate * rate
                or abs(qpos[q + 2] - altitude) > band):
            code[j] = ENVELOPE
            n += 1
    return n
