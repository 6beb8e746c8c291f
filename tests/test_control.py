"""The cascade on its own, through FleetController's Python entry point."""

import numpy as np
import pytest

from mjsim.control import GRAVITY, FleetController
from mjsim.fleet import paper_fleet
from mjsim.model import Airframe


def make(n=2):
    specs = paper_fleet(20)[:n]
    frames = [Airframe.for_spec(s) for s in specs]
    ctrl = FleetController(
        mass=np.array([s.mass for s in specs]), inertia_diag=np.full((n, 3), 0.06),
        mixer=np.stack([f.mixer() for f in frames]), max_rotor_thrust=np.array([f.max_rotor_thrust for f in frames]),
        drag_area=np.array([0.6 * 0.05 * s.disc_area for s in specs]), altitude=75.0)
    return ctrl, specs, frames


def level_state(n, z=75.0, v=(0.0, 0.0, 0.0)):
    pos = np.tile([250.0, 250.0, z], (n, 1))
    vel = np.tile(v, (n, 1)).astype(float)
    rot = np.tile(np.eye(3), (n, 1, 1))
    return pos, vel, rot, np.zeros((n, 3))


def test_hover_splits_the_weight_evenly():
    ctrl, specs, _ = make()
    f = ctrl(*level_state(2), v_ref=np.zeros((2, 2)), a_ff=np.zeros((2, 2)), dt=0.02)
    np.testing.assert_allclose(f, np.repeat([[s.mass * GRAVITY / 4] for s in specs], 4, axis=1), rtol=1e-12)


def test_acceleration_command_tilts_towards_it():
    ctrl, _, frames = make(1)
    # Level, asked for +x acceleration: the rotors behind (negative x) push harder
    # to pitch the nose down (positive torque about +y tilts thrust to +x).
    f = ctrl(*level_state(1), v_ref=np.zeros((1, 2)), a_ff=np.array([[5.0, 0.0]]), dt=0.02)
    wrench = frames[0].mixer() @ f[0]
    assert wrench[2] > 0 and abs(wrench[1]) < 1e-9
    x = frames[0].rotor_xy[:, 0]
    assert f[0][x < 0].sum() > f[0][x > 0].sum()


def test_saturation_keeps_thrust_within_limits_and_torque_direction():
    ctrl, specs, frames = make(1)
    pos, vel, rot, omega = level_state(1)
    omega[:] = [40.0, -25.0, 30.0]  # violent rates: torque demands far beyond the rotors
    f = ctrl(pos, vel, rot, omega, v_ref=np.zeros((1, 2)), a_ff=np.zeros((1, 2)), dt=0.02)
    assert np.all(f >= 0) and np.all(f <= frames[0].max_rotor_thrust + 1e-12)
    wrench = frames[0].mixer() @ f[0]
    # The collective still carries the weight; roll and pitch oppose the rates.
    assert wrench[0] == pytest.approx(specs[0].mass * GRAVITY, rel=1e-9)
    assert wrench[1] < 0 and wrench[2] > 0
    # Roll and pitch keep the ratio of the unsaturated demand (scaled as a whole).
    assert wrench[1] / wrench[2] == pytest.approx(-40.0 / 25.0, rel=1e-6)


def test_drag_feed_forward_and_altitude_hold():
    ctrl, specs, frames = make(1)
    # Cruising at the reference (20 m/s along x), level: the only horizontal
    # demand is the drag feed-forward 0.5 rho (d s A) V^2, which asks to pitch forward.
    f = ctrl(*level_state(1, v=(20.0, 0.0, 0.0)), v_ref=np.array([[20.0, 0.0]]), a_ff=np.zeros((1, 2)), dt=0.02)
    assert (frames[0].mixer() @ f[0])[2] > 0
    # Below the altitude, the collective exceeds the weight.
    f_low = ctrl(*level_state(1, z=74.0), v_ref=np.zeros((1, 2)), a_ff=np.zeros((1, 2)), dt=0.02)
    assert f_low.sum() > specs[0].mass * GRAVITY
