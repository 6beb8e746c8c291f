"""Fleet physics for one time slot at a time, on two backends.

``backend="mujoco"`` flies rigid-body quadrotors in one MuJoCo model holding
all areas; energy is measured from the simulated rotor thrusts, inflow and
fluid drag. ``backend="kinematic"`` is the paper's point mass, exactly eqs.
(4)-(6), with energy from eq. (7). Both report the same state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from mjsim import actions as act
from mjsim import power
from mjsim.city import City, in_boxes, pad_boxes, ray_box_distances
from mjsim.constants import ACTUATIONS, GRAVITY, N_ROTORS, RAY_DIRECTIONS
from mjsim.control import ControlGains, FleetController, control_tick
from mjsim.energy import slot_power
from mjsim.fleet import ALTITUDE, UavSpec, check_fleet
from mjsim.model import HEAD_OFFSET, TIMESTEP, compile_fleet

BACKENDS = ("mujoco", "kinematic")
POWER_MODELS = ("paper", "physical")
SLOT = 1.0
"""Delta t, s."""
LOST_ALTITUDE = 10.0
"""m: a UAV this far off the flight altitude at a slot's end has lost control."""
POWER_TERMS = ("induced", "profile", "parasite", "inertial")
"""Measured flight power terms of the MuJoCo backend (see :mod:`mjsim.energy`)."""



@dataclass
class FleetState:
    """State of every UAV after a slot (area-local metres, SI units)."""

    position: np.ndarray  # (U, 2)
    velocity: np.ndarray  # (U, 2)
    energy: np.ndarray  # (U,) J spent during the slot (flight + P_c)
    obstacle_ranges: np.ndarray  # (U, 8) capped at each observe radius
    violated: np.ndarray  # (U,) bool: left the area, touched a building or lost control (MuJoCo)
    altitude: np.ndarray  # (U,)
    slot: int = 0
    power_terms: dict[str, np.ndarray] = field(default_factory=dict)
    """Mean power per term over the slot, W. MuJoCo: induced, profile, parasite,
    inertial, comm (measured); kinematic: flight (eq. 7), comm."""


class FleetSim:
    """U UAVs, each in its own area, stepped together one slot at a time."""

    def __init__(
        self,
        specs: Sequence[UavSpec],
        cities: Sequence[City],
        backend: str = "mujoco",
        power_model: str | None = None,
        control_decimation: int = 2,
        ramp_time: float = 0.6,
        reference_lag: float = 0.15,
        gains: ControlGains = ControlGains(),
        actuation: str = "wrench",
    ):
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
        if actuation not in ACTUATIONS:
            raise ValueError(f"unknown actuation {actuation!r}; valid: {', '.join(ACTUATIONS)}")
        if backend == "mujoco" and power_model not in (None, "physical"):
            raise ValueError("the MuJoCo backend measures its power from the simulated airframes "
                             f"(the 'physical' model); power_model={power_model!r} applies to the kinematic backend")
        power_model = power_model or ("physical" if backend == "mujoco" else "paper")
        if power_model not in POWER_MODELS:
            raise ValueError(f"unknown power_model {power_model!r}; valid: {', '.join(POWER_MODELS)}")
        specs, cities = check_fleet(specs, cities)
        if int(control_decimation) != control_decimation or control_decimation < 1:
            raise ValueError(f"control_decimation must be a positive integer, got {control_decimation!r}")
        steps = SLOT / TIMESTEP
        if steps % control_decimation:
            raise ValueError(f"control_decimation must divide the {int(steps)} physics steps of a slot")
        if not 0 < ramp_time <= SLOT:
            raise ValueError(f"ramp_time must lie in (0, {SLOT}], got {ramp_time!r}")
        self.specs, self.cities, self.backend = specs, cities, backend
        self.n = len(specs)
        self.size = cities[0].size
        self.power_model = power_model
        self.max_accel = np.array([s.max_accel for s in specs])
        self.max_speed = np.array([s.max_speed for s in specs])
        self.observe = np.array([s.observe_radius for s in specs])
        self.comm_power = np.array([s.comm_power for s in specs])
        self.disc_area = np.array([s.disc_area for s in specs])
        self.weight = np.array([s.weight for s in specs])
        self.start = np.array([c.start for c in cities])
        self.boxes, self.box_valid = pad_boxes(cities)
        if power_model == "paper":
            self.power_params = power.PowerParams.paper(self.disc_area)
        else:
            self.power_params = power.PowerParams.physical(self.disc_area, self.weight)
        self._slot = 0
        self._pos = self.start.copy()
        self._vel = np.zeros((self.n, 2))
        if backend == "mujoco":
            self._init_mujoco(control_decimation, ramp_time, gains, actuation)
            self.reference_lag = float(reference_lag)

    # ------------------------------------------------------------------ common
    def _blocked(self, xy: np.ndarray) -> np.ndarray:
        return in_boxes(xy, self.boxes, self.box_valid)

    def _outside(self, xy: np.ndarray) -> np.ndarray:
        return np.any((xy < 0) | (xy > self.size), axis=1)

    def analytic_ranges(self, xy: np.ndarray) -> np.ndarray:
        """Rangefinder readings computed geometrically (kinematic backend)."""
        d = ray_box_distances(xy, RAY_DIRECTIONS, self.boxes, self.box_valid)
        return np.minimum(d, self.observe[:, None])

    def reset(self, seed: int | None = None) -> FleetState:
        """Every UAV hovers at its area's start cell with zero velocity.

        The physics has no random element, so every reset replays exactly;
        ``seed`` is accepted for the usual reset signature.
        """
        self._slot = 0
        self._pos = self.start.copy()
        self._vel = np.zeros((self.n, 2))
        zeros = np.zeros(self.n)
        if self.backend == "mujoco":
            self._reset_mujoco()
            ranges = self._mujoco_ranges()
        else:
            ranges = self.analytic_ranges(self._pos)
        return FleetState(self._pos.copy(), self._vel.copy(), zeros.copy(), ranges,
                          np.zeros(self.n, bool), np.full(self.n, ALTITUDE), 0)

    def step(self, actions) -> FleetState:
        """Advance one slot with one atomic action per UAV (see :mod:`mjsim.actions`)."""
        a = act.check_actions(actions, self.n)
        accel = act.accelerations(a, self.max_accel)
        if self.backend == "kinematic":
            return self._step_kinematic(accel)
        target = act.clip_speed(self._vel + accel * SLOT, self.max_speed)
        return self._fly(target)

    def step_velocity(self, target) -> FleetState:
        """Advance one slot tracking a given horizontal velocity target (U, 2)."""
        v = np.asarray(target, float)
        if v.shape != (self.n, 2) or not np.all(np.isfinite(v)):
            raise ValueError(f"target must be a finite array of shape ({self.n}, 2), got {v.shape}")
        v = act.clip_speed(v, self.max_speed)
        if self.backend == "kinematic":
            # The kinematic model reaches any velocity in one slot.
            return self._step_kinematic((v - self._vel) / SLOT)
        return self._fly(v)

    # --------------------------------------------------------------- kinematic
    def _step_kinematic(self, accel: np.ndarray) -> FleetState:
        v_old = self._vel
        v_new = act.clip_speed(v_old + accel * SLOT, self.max_speed)  # eqs. (4)-(5)
        x_new = self._pos + v_old * SLOT  # eq. (6): moves with V(t)
        bad = self._outside(x_new) | self._blocked(x_new)
        x_new[bad] = self._pos[bad]
        v_new[bad] = 0.0
        speed = np.linalg.norm(v_old, axis=1)
        flight = power.propulsion_power(speed, params=self.power_params)
        self._pos, self._vel = x_new, v_new
        self._slot += 1
        energy = (flight + self.comm_power) * SLOT
        terms = {"flight": flight, "comm": self.comm_power.copy()}
        return FleetState(x_new.copy(), v_new.copy(), energy, self.analytic_ranges(x_new), bad,
                          np.full(self.n, ALTITUDE), self._slot, terms)

    # ------------------------------------------------------------------ mujoco
    def _init_mujoco(self, decimation: int, ramp_time: float, gains: ControlGains, actuation: str) -> None:
        model, layout, frames, root = compile_fleet(self.specs, self.cities, actuation)
        self.actuation = actuation
        self.model, self.layout, self.airframes, self.mjcf_root = model, layout, frames, root
        self.data = mujoco.MjData(model)
        self.decimation = int(decimation)
        self.n_ticks = int(round(SLOT / TIMESTEP)) // self.decimation
        self.dt_ctrl = TIMESTEP * self.decimation
        self.ramp_time = float(ramp_time)
        q = layout.qpos[:, None]
        self._ix_pos = q + np.arange(3)
        self._ix_quat = q + 3 + np.arange(4)
        dof = layout.dof[:, None]
        self._ix_lin = dof + np.arange(3)
        self._ix_dof = dof + np.arange(6)
        self._ix_act = layout.actuators
        self._ix_sens = layout.sensors
        root_body = model.body_rootid[layout.body]
        mass = model.body_subtreemass[root_body]
        inertia = np.stack([_body_frame_inertia_diag(model, b) for b in layout.body])
        self.controller = FleetController(
            mass=mass, inertia_diag=inertia,
            mixer=np.stack([f.mixer() for f in frames]),
            max_rotor_thrust=np.array([f.max_rotor_thrust for f in frames]),
            drag_area=self.power_params.drag_area,
            altitude=ALTITUDE, gains=gains)
        self.mass = mass
        # Rotor thrusts -> actuator controls: their resultant, or each rotor's own.
        self._ctrl_map = np.ascontiguousarray(
            self.controller.mix if actuation == "wrench" else np.tile(np.eye(N_ROTORS), (self.n, 1, 1)))
        # Rotor power constants of the simulated airframe (self.power_params is
        # "physical" on this backend).
        self._rotor_area = self.disc_area / N_ROTORS
        self._rotor_profile = np.asarray(self.power_params.profile_power) / N_ROTORS
        # Per-tick records, turned into energy once per slot in one batched pass.
        t, u = self.n_ticks, self.n
        self._rec_thrust = np.zeros((t, u, N_ROTORS))
        self._rec_vel = np.zeros((t, u, 3))
        self._rec_axis = np.zeros((t, u, 3))
        self._rec_drag = np.zeros((t, u))
        self._terms = np.zeros((len(POWER_TERMS), u))
        # Kernel scratch: pos, vel, rot, omega, v_ref, a_ff, rotor thrusts.
        self._scratch = (np.zeros((u, 3)), np.zeros((u, 3)), np.zeros((u, 9)), np.zeros((u, 3)),
                         np.zeros((u, 2)), np.zeros((u, 2)), np.zeros((u, N_ROTORS)))
        self._world_origin = np.concatenate([layout.origins, np.zeros((u, 1))], axis=1)
        self._sensor_flag = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        model.opt.disableflags |= self._sensor_flag

    def _reset_mujoco(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self._place(np.ones(self.n, bool), self.start)
        self.controller.reset()
        mujoco.mj_forward(self.model, self.data)

    def _place(self, mask: np.ndarray, xy: np.ndarray) -> None:
        """Put the masked UAVs level at ``xy`` (area-local), at rest, rotors idle."""
        d = self.data
        pos = self._world_origin[mask].copy()
        pos[:, :2] += xy[mask]
        pos[:, 2] = ALTITUDE
        d.qpos[self._ix_pos[mask]] = pos
        d.qpos[self._ix_quat[mask]] = (1.0, 0.0, 0.0, 0.0)
        d.qvel[self._ix_dof[mask]] = 0.0
        hover = np.repeat((self.mass[mask] * GRAVITY / N_ROTORS)[:, None], N_ROTORS, axis=1)
        d.ctrl[self._ix_act[mask]] = np.einsum("uik,uk->ui", self._ctrl_map[mask], hover)

    def _mujoco_ranges(self) -> np.ndarray:
        """Read the rangefinders once: level heads above each UAV, one kinematics pass."""
        m, d = self.model, self.data
        head = d.qpos[self._ix_pos].copy()
        head[:, 2] += HEAD_OFFSET
        d.mocap_pos[self.layout.mocap] = head
        m.opt.disableflags &= ~self._sensor_flag
        mujoco.mj_kinematics(m, d)
        mujoco.mj_sensorPos(m, d)
        m.opt.disableflags |= self._sensor_flag
        r = d.sensordata[self._ix_sens]
        cap = self.observe[:, None]
        return np.where((r < 0) | (r > cap), cap, r)

    def _fly(self, target: np.ndarray) -> FleetState:
        m, d = self.model, self.data
        c, lay = self.controller, self.layout
        v0 = d.qvel[self._ix_lin][:, :2].copy()
        start_xy = d.qpos[self._ix_pos][:, :2] - self._world_origin[:, :2]
        target = target.copy()
        ramp_accel = (target - v0) / self.ramp_time
        touched = np.zeros(self.n, bool)
        scratch = self._scratch
        bad_qacc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        for i in range(self.n_ticks):
            mujoco.mj_step1(m, d)  # fresh kinematics, contacts and fluid forces
            # A UAV that touched a building is restored at once (the slot's
            # outcome is the rollback anyway) and hovers out the slot there,
            # instead of tumbling through contact dynamics.
            if d.ncon and self._mark_contacts(touched, start_xy, v0, target, ramp_accel):
                mujoco.mj_step1(m, d)
            control_tick(d.qpos, d.qvel, d.xmat, d.qfrc_fluid, d.ctrl, lay.qpos, lay.dof, lay.body,
                         lay.actuators, self._ctrl_map, v0, ramp_accel, i * self.dt_ctrl, self.ramp_time,
                         self.reference_lag, self.dt_ctrl, ALTITUDE, c.mass, c.inertia, c.unmix, c.t_max, c.drag_k,
                         c._gains, c.integral, *scratch, self._rec_thrust, self._rec_vel, self._rec_axis,
                         self._rec_drag, i)
            mujoco.mj_step2(m, d)
            if self.decimation > 1:
                mujoco.mj_step(m, d, nstep=self.decimation - 1)
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number != bad_qacc:
            # MuJoCo resets the whole simulation when it diverges; carrying on
            # would silently teleport every UAV.
            raise RuntimeError(f"the MuJoCo simulation diverged during slot {self._slot + 1}; "
                               "the fleet state is lost (call reset())")
        self._slot += 1
        slot_power(self._rec_thrust, self._rec_vel, self._rec_axis, self._rec_drag, self._rotor_area,
                   self._rotor_profile, power.AIR_DENSITY, power.INDUCED_CORRECTION, power.TIP_SPEED,
                   self._terms)
        terms = {name: self._terms[k].copy() for k, name in enumerate(POWER_TERMS)}
        terms["comm"] = self.comm_power.copy()
        xyz = d.qpos[self._ix_pos]
        xy = xyz[:, :2] - self._world_origin[:, :2]
        # Far off the flight altitude means the UAV lost control (a knock it
        # could not ride out): treated like a crash.
        lost = np.abs(xyz[:, 2] - ALTITUDE) > LOST_ALTITUDE
        bad = touched | lost | self._outside(xy) | self._blocked(xy)
        if np.any(bad):
            self._place(bad, start_xy)
            c.reset(bad)
            mujoco.mj_forward(m, d)
            xy = d.qpos[self._ix_pos][:, :2] - self._world_origin[:, :2]
        ranges = self._mujoco_ranges()
        vel = d.qvel[self._ix_lin][:, :2].copy()
        self._pos, self._vel = xy.copy(), vel
        energy = sum(terms.values()) * SLOT
        return FleetState(xy.copy(), vel.copy(), energy, ranges, bad,
                          d.qpos[self._ix_pos][:, 2].copy(), self._slot, terms)

    def _mark_contacts(self, touched, start_xy, v0, target, ramp_accel) -> bool:
        """Restore UAVs newly in contact to their slot-start cell, at rest; True if any."""
        owner = self.layout.geom_uav[self.data.contact.geom]
        hit = np.zeros(self.n, bool)
        hit[owner.max(axis=1)[(owner >= 0).any(axis=1)]] = True
        hit &= ~touched
        if not hit.any():
            return False
        touched |= hit
        self._place(hit, start_xy)
        self.controller.reset(hit)
        v0[hit] = target[hit] = ramp_accel[hit] = 0.0
        return True

    # --------------------------------------------------------------- accessors
    def uav_position(self) -> np.ndarray:
        """(U, 3) world-frame position of every UAV (MuJoCo backend)."""
        return self.data.qpos[self._ix_pos].copy()

    def uav_attitude(self) -> np.ndarray:
        """(U, 4) attitude quaternions (w, x, y, z) (MuJoCo backend)."""
        return self.data.qpos[self._ix_quat].copy()

    def set_attitude(self, quat: np.ndarray) -> None:
        """Overwrite every UAV's attitude (for tests and what-if studies)."""
        q = np.asarray(quat, float).reshape(self.n, 4)
        self.data.qpos[self._ix_quat] = q / np.linalg.norm(q, axis=1, keepdims=True)
        mujoco.mj_forward(self.model, self.data)

    def read_ranges(self) -> np.ndarray:
        """Rangefinder readings at the current state (U, 8)."""
        if self.backend == "mujoco":
            return self._mujoco_ranges()
        return self.analytic_ranges(self._pos)


def _body_frame_inertia_diag(model: mujoco.MjModel, body: int) -> np.ndarray:
    """Diagonal of a body's inertia tensor expressed in the body frame."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[body])
    r = rot.reshape(3, 3)
    return np.diag(r @ np.diag(model.body_inertia[body]) @ r.T).copy()
