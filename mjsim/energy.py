"""Rotor power measured from simulated thrust and inflow (MuJoCo backend).

Per rotor, momentum theory in forward flight gives the induced velocity v_i
from the rotor's thrust T and the air's velocity relative to the disc,
split into an edgewise part u_e and an axial part u_a (down through the disc
positive):

    v_i * sqrt(u_e^2 + (u_a + v_i)^2) = T / (2 rho A_r)

Induced power is (1 + k) T v_i, profile power P_b/4 (1 + 3 u_e^2 / U_tip^2).
Fuselage drag power comes from MuJoCo's fluid force. The thrust power not
spent against drag, T u_a - P_drag, is the rate of change of kinetic plus
potential energy ("inertial"): zero in steady level flight, which is where
the sum reduces to eq. (7) with the "physical" constants.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def induced_velocity(c: float, edge2: float, axial: float) -> float:
    """Solve v sqrt(edge2 + (axial + v)^2) = c for v >= 0 (Newton, from hover)."""
    if c <= 0.0:
        return 0.0
    # Start above the root (f is increasing there, so Newton descends
    # monotonically): the smaller of the hover and the fast-flight solutions,
    # each an upper bound when the inflow terms are non-negative.
    v = min(np.sqrt(c), c / max(np.sqrt(edge2 + max(axial, 0.0) ** 2), 1e-12)) if axial >= 0.0 else np.sqrt(c)
    for _ in range(30):
        s = np.sqrt(edge2 + (axial + v) ** 2)
        f = v * s - c
        df = s + v * (axial + v) / max(s, 1e-12)
        step = f / max(df, 1e-12)
        v = max(v - step, 0.5 * v)
        if abs(step) < 1e-10 * (1.0 + v):
            break
    return v


@numba.njit(cache=True)
def slot_power(rec_thrust, rec_vel, rec_axis, rec_drag, rotor_area, rotor_profile,
               air_density, induced_correction, tip_speed, out):
    """Mean power terms over the recorded ticks, written to ``out`` (4, U):
    induced, profile, parasite, inertial (W)."""
    n_ticks, n_uav, n_rot = rec_thrust.shape
    out[:] = 0.0
    for t in range(n_ticks):
        for j in range(n_uav):
            vx, vy, vz = rec_vel[t, j, 0], rec_vel[t, j, 1], rec_vel[t, j, 2]
            axial = vx * rec_axis[t, j, 0] + vy * rec_axis[t, j, 1] + vz * rec_axis[t, j, 2]
            edge2 = max(vx * vx + vy * vy + vz * vz - axial * axial, 0.0)
            total = 0.0
            induced = 0.0
            for k in range(n_rot):
                f = rec_thrust[t, j, k]
                total += f
                vi = induced_velocity(f / (2.0 * air_density * rotor_area[j]), edge2, axial)
                induced += f * vi
            out[0, j] += (1.0 + induced_correction) * induced
            out[1, j] += n_rot * rotor_profile[j] * (1.0 + 3.0 * edge2 / tip_speed**2)
            out[2, j] += rec_drag[t, j]
            # Rotors do not regenerate: thrust power is floored at zero.
            out[3, j] += max(total * axial, 0.0) - rec_drag[t, j]
    out /= n_ticks
