"""Cascaded velocity -> attitude -> rotor-thrust controller, batched over UAVs.

The outer loop turns a horizontal velocity reference (plus its feed-forward
acceleration and a drag feed-forward) and the altitude hold into a desired
thrust vector; the attitude loop is a geometric controller on SO(3) (tilt to
the thrust vector, yaw held at zero); a per-UAV mixer maps collective thrust
and body torques to the four rotor thrusts, clipped to the actuators' range.

The controller runs many times per slot for every UAV, so its arithmetic is
one compiled kernel (numba) over all UAVs, reading MuJoCo's state arrays in
place: a numpy version of the same cascade cost about three mj_steps per call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from mjsim import power
from mjsim.constants import GRAVITY


@dataclass(frozen=True)
class ControlGains:
    """Gains of the cascade (continuous-time, SI units)."""

    velocity_p: float = 4.0
    """1/s: horizontal velocity error -> acceleration."""
    velocity_i: float = 1.0
    """1/s^2: integral of the velocity error (absorbs unmodelled drag)."""
    altitude_p: float = 4.0
    """1/s^2: altitude error -> vertical acceleration."""
    altitude_d: float = 4.0
    """1/s: vertical speed -> vertical acceleration."""
    attitude_p: float = 140.0
    """1/s^2: roll/pitch attitude error -> angular acceleration."""
    attitude_d: float = 20.0
    """1/s: roll/pitch rate -> angular acceleration."""
    yaw_p: float = 16.0
    """1/s^2: yaw error -> angular acceleration."""
    yaw_d: float = 8.0
    """1/s: yaw rate -> angular acceleration."""
    max_tilt_deg: float = 60.0
    """Largest tilt the outer loop may ask for."""
    integral_limit: float = 2.0
    """m/s^2: bound on the integral term."""

    def as_array(self) -> np.ndarray:
        return np.array([
            self.velocity_p, self.velocity_i, self.altitude_p, self.altitude_d,
            self.attitude_p, self.attitude_d, self.yaw_p, self.yaw_d,
            np.tan(np.deg2rad(self.max_tilt_deg)), self.integral_limit,
        ])


class FleetController:
    """One controller for U quadrotors; parameters carry a leading UAV axis."""

    def __init__(self, mass, inertia_diag, mixer, max_rotor_thrust, drag_area, altitude: float,
                 gains: ControlGains = ControlGains()):
        """``mixer`` (U, 4, 4) maps rotor thrusts to [collective, tau_x, tau_y, tau_z]."""
        u = len(mass)
        self.gains = gains
        self._gains = gains.as_array()
        self.mass = np.ascontiguousarray(mass, dtype=float)
        self.inertia = np.ascontiguousarray(inertia_diag, dtype=float)  # (U, 3)
        self.altitude = float(altitude)
        self.t_max = np.ascontiguousarray(max_rotor_thrust, dtype=float)
        # Drag feed-forward: the airframe's own 0.5 rho (d s A) coefficient.
        self.drag_k = 0.5 * power.AIR_DENSITY * np.asarray(drag_area, float)
        self.mix = np.ascontiguousarray(mixer, dtype=float)  # (U, 4, 4)
        self.unmix = np.ascontiguousarray(np.linalg.inv(self.mix))
        self.integral = np.zeros((u, 2))

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Clear the velocity integrators (all UAVs, or the masked ones)."""
        if mask is None:
            self.integral[:] = 0.0
        else:
            self.integral[mask] = 0.0

    def __call__(self, pos, vel, rot, omega, v_ref, a_ff, dt) -> np.ndarray:
        """Rotor thrusts (U, 4) for world ``pos``/``vel`` (U, 3), body rotation
        matrices ``rot`` (U, 3, 3) and body-frame ``omega`` (U, 3)."""
        out = np.zeros((len(self.mass), 4))
        _cascade(np.ascontiguousarray(pos, dtype=float), np.ascontiguousarray(vel, dtype=float),
                 np.ascontiguousarray(np.asarray(rot, float).reshape(-1, 9)),
                 np.ascontiguousarray(omega, dtype=float),
                 np.ascontiguousarray(np.broadcast_to(v_ref, (len(self.mass), 2)), dtype=float),
                 np.ascontiguousarray(np.broadcast_to(a_ff, (len(self.mass), 2)), dtype=float),
                 float(dt), True, self.altitude, self.mass, self.inertia, self.unmix, self.t_max, self.drag_k,
                 self._gains, self.integral, out)
        return out


@numba.njit(cache=True)
def _cascade(pos, vel, rot, omega, v_ref, a_ff, dt, integrate, altitude, mass, inertia, unmix, t_max,
             drag_k, gains, integral, out):
    """The whole cascade for every UAV; writes rotor thrusts into ``out`` (U, 4).

    The velocity integrator only runs while ``integrate`` is set (holding a
    velocity), so the lag behind a ramp does not wind it up.
    """
    kv, ki, kpz, kdz, kr, kw, kry, kwy, tan_tilt, ilim = gains
    if not integrate:
        ki = 0.0
    for j in range(mass.shape[0]):
        m = mass[j]
        ex = v_ref[j, 0] - vel[j, 0]
        ey = v_ref[j, 1] - vel[j, 1]
        ix = min(max(integral[j, 0] + ki * ex * dt, -ilim), ilim)
        iy = min(max(integral[j, 1] + ki * ey * dt, -ilim), ilim)
        integral[j, 0] = ix
        integral[j, 1] = iy
        speed = np.sqrt(vel[j, 0] ** 2 + vel[j, 1] ** 2)
        fx = m * (a_ff[j, 0] + kv * ex + ix) + drag_k[j] * speed * vel[j, 0]
        fy = m * (a_ff[j, 1] + kv * ey + iy) + drag_k[j] * speed * vel[j, 1]
        fz = m * (GRAVITY + kpz * (altitude - pos[j, 2]) - kdz * vel[j, 2])
        fz = max(fz, 0.2 * m * GRAVITY)
        # Bound the tilt, and keep 15 % of the rotors' thrust for attitude
        # control, by shrinking the horizontal part of the thrust vector.
        h = np.sqrt(fx * fx + fy * fy)
        fmax = 0.85 * 4.0 * t_max[j]
        fz = min(fz, 0.95 * fmax)
        cap = min(tan_tilt * fz, np.sqrt(fmax * fmax - fz * fz))
        if h > cap:
            fx *= cap / h
            fy *= cap / h
        n = np.sqrt(fx * fx + fy * fy + fz * fz)
        b3x, b3y, b3z = fx / n, fy / n, fz / n
        # Desired frame with zero yaw: b2 = b3 x e1 / |.|, b1 = b2 x b3.
        nb = np.sqrt(b3z * b3z + b3y * b3y)
        b2x, b2y, b2z = 0.0, b3z / nb, -b3y / nb
        b1x = b2y * b3z - b2z * b3y
        b1y = b2z * b3x - b2x * b3z
        b1z = b2x * b3y - b2y * b3x
        # E = Rd^T R; the attitude error is vee(E - E^T) / 2.
        r = rot[j]
        e = np.empty((3, 3))
        for c in range(3):
            e[0, c] = b1x * r[c] + b1y * r[3 + c] + b1z * r[6 + c]
            e[1, c] = b2x * r[c] + b2y * r[3 + c] + b2z * r[6 + c]
            e[2, c] = b3x * r[c] + b3y * r[3 + c] + b3z * r[6 + c]
        erx = 0.5 * (e[2, 1] - e[1, 2])
        ery = 0.5 * (e[0, 2] - e[2, 0])
        erz = 0.5 * (e[1, 0] - e[0, 1])
        # Collective thrust: the projection on the body axis, but never less
        # than what holds altitude at the current tilt, so a large attitude
        # change does not cost height.
        thrust = fx * r[2] + fy * r[5] + fz * r[8]
        thrust = max(thrust, min(fz / max(r[8], 0.3), fmax))
        w0 = thrust
        w1 = inertia[j, 0] * (-kr * erx - kw * omega[j, 0])
        w2 = inertia[j, 1] * (-kr * ery - kw * omega[j, 1])
        w3 = inertia[j, 2] * (-kry * erz - kwy * omega[j, 2])
        # Saturation: keep the collective, scale the roll/pitch torque as a
        # whole (its direction is what keeps the UAV upright), and give yaw,
        # which has little authority, only the headroom left over.
        tm = t_max[j]
        w0 = min(max(w0, 0.0), 4.0 * tm)
        scale = 1.0
        for k in range(4):
            col = unmix[j, k, 0] * w0
            tor = unmix[j, k, 1] * w1 + unmix[j, k, 2] * w2
            if col + tor > tm and tor > 0.0:
                scale = min(scale, (tm - col) / tor)
            elif col + tor < 0.0 and tor < 0.0:
                scale = min(scale, -col / tor)
        scale = max(scale, 0.0)
        lo, hi = -1e30, 1e30
        for k in range(4):
            base = unmix[j, k, 0] * w0 + scale * (unmix[j, k, 1] * w1 + unmix[j, k, 2] * w2)
            out[j, k] = base
            c = unmix[j, k, 3]
            if c > 0.0:
                lo = max(lo, -base / c)
                hi = min(hi, (tm - base) / c)
            elif c < 0.0:
                lo = max(lo, (tm - base) / c)
                hi = min(hi, -base / c)
        w3 = min(max(w3, lo), hi) if lo <= hi else 0.0
        for k in range(4):
            out[j, k] = min(max(out[j, k] + unmix[j, k, 3] * w3, 0.0), t_max[j])


@numba.njit(cache=True)
def control_tick(qpos, qvel, xmat, qfrc_fluid, ctrl, qadr, dadr, body, act, ctrl_map, v_start, ramp_accel, t,
                 ramp_time, lag, dt, altitude, mass, inertia, unmix, t_max, drag_k, gains, integral,
                 pos, vel, rot, omega, v_ref, a_ff, thrust, rec_thrust, rec_vel, rec_axis, rec_drag, tick):
    """One control tick at slot time ``t`` for the whole fleet.

    The slot's reference: the feed-forward acceleration ``ramp_accel`` acts
    over ``ramp_time``; the velocity reference follows the same ramp from
    ``v_start`` delayed by ``lag``, the attitude loop's lag, so that the
    feedback does not fight a tilt-up delay it cannot remove. Gathers the
    state from MuJoCo's arrays, runs the cascade, writes ``ctrl_map @ f`` of
    the rotor thrusts f to actuators ``act`` (U, 4) (the mixer for wrench
    actuators, the identity for rotor actuators) and records what the energy
    model needs.
    """
    tau = min(max(t + dt - lag, 0.0), ramp_time)
    ff = 1.0 if t < ramp_time else 0.0
    for j in range(mass.shape[0]):
        for i in range(2):
            a_ff[j, i] = ff * ramp_accel[j, i]
            v_ref[j, i] = v_start[j, i] + ramp_accel[j, i] * tau
    for j in range(mass.shape[0]):
        q = qadr[j]
        dv = dadr[j]
        b = body[j]
        drag = 0.0
        for i in range(3):
            pos[j, i] = qpos[q + i]
            vel[j, i] = qvel[dv + i]
            omega[j, i] = qvel[dv + 3 + i]
        for i in range(6):
            drag -= qfrc_fluid[dv + i] * qvel[dv + i]
        for i in range(9):
            rot[j, i] = xmat[b, i]
        rec_drag[tick, j] = drag
    # The velocity integrator rests while the reference moves (see _cascade).
    integrate = t >= ramp_time + lag
    _cascade(pos, vel, rot, omega, v_ref, a_ff, dt, integrate, altitude, mass, inertia, unmix, t_max, drag_k,
             gains, integral, thrust)
    for j in range(mass.shape[0]):
        for i in range(4):
            w = 0.0
            for k in range(4):
                w += ctrl_map[j, i, k] * thrust[j, k]
            ctrl[act[j, i]] = w
        for k in range(4):
            rec_thrust[tick, j, k] = thrust[j, k]
        for i in range(3):
            rec_vel[tick, j, i] = vel[j, i]
            rec_axis[tick, j, i] = rot[j, 3 * i + 2]
