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
from mjsim import checks, power
from mjsim.city import City, in_boxes, pad_boxes
from mjsim.constants import ACTUATIONS, GRAVITY, N_ROTORS, RAY_DIRECTIONS
from mjsim.control import ControlGains, FleetController, SlotProfile
from mjsim.energy import POWER_TERMS, accumulate_work, mechanical_energy, slot_power
from mjsim.envelope import AREA, BUILDING, ENVELOPE, NONE, VIOLATIONS, FlightEnvelope, check_envelope
from mjsim.fleet import ALTITUDE, UavSpec, check_fleet
from mjsim.model import HEAD_OFFSET, TIMESTEP, compile_fleet
from mjsim.physics_step import fleet_step
from mjsim.rays import cast_rays

__all__ = ["BACKENDS", "POWER_MODELS", "POWER_TERMS", "SLOT", "VIOLATIONS", "FleetSim", "FleetState"]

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


class FleetSim:
    """U UAVs, each in its own area, stepped together one slot at a time."""

    def __init__(
        self,
        specs: Sequence[UavSpec],
        cities: Sequence[City],
        backend: str = "mujoco",
        power_model: str | None = None,
        control_decimation: int = 2,
        profile: SlotProfile = SlotProfile(),
        gains: ControlGains = ControlGains(),
        actuation: str = "wrench",
        envelope: FlightEnvelope = FlightEnvelope(),
    ):
        """
        Args:
            specs, cities: one UavSpec and one City per UAV.
            backend: "mujoco" (rigid-body quadrotors) or "kinematic" (eqs. 4-6).
            power_model: the kinematic backend's eq. (7) constants, "paper" (default) or
                "physical"; the MuJoCo backend measures its power ("physical" airframes).
            control_decimation: physics steps per control tick (MuJoCo).
            profile: how a slot's velocity change is flown (MuJoCo).
            gains: the cascade controller's gains (MuJoCo).
            actuation: "wrench" (the rotors' exact resultant) or "rotors" (MuJoCo).
            envelope: limits checked at every physics step (MuJoCo).
        """
        checks.choice("backend", backend, BACKENDS)
        checks.choice("actuation", actuation, ACTUATIONS)
        if backend == "mujoco" and power_model not in (None, "physical"):
            raise ValueError("the MuJoCo backend measures its power from the simulated airframes "
                             f"(the 'physical' model); power_model={power_model!r} applies to the kinematic backend")
        power_model = power_model or ("physical" if backend == "mujoco" else "paper")
        checks.choice("power_model", power_model, POWER_MODELS)
        specs, cities = check_fleet(specs, cities)
        steps = int(round(SLOT / TIMESTEP))
        control_decimation = checks.integer("control_decimation", control_decimation, 1, steps)
        if steps % control_decimation:
            raise ValueError(f"control_decimation must divide the {steps} physics steps of a slot")
        for name, value, kind in (("profile", profile, SlotProfile), ("gains", gains, ControlGains),
                                  ("envelope", envelope, FlightEnvelope)):
            if not isinstance(value, kind):
                raise ValueError(f"{name} must be a {kind.__name__}, got {type(value).__name__}")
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
            self._init_mujoco(control_decimation, profile, gains, actuation, envelope)

    # ------------------------------------------------------------------ common
    def _blocked(self, xy: np.ndarray) -> np.ndarray:
        return in_boxes(xy, self.boxes, self.box_valid)

    def _outside(self, xy: np.ndarray) -> np.ndarray:
        return np.any((xy < 0) | (xy > self.size), axis=1)

    def analytic_ranges(self, xy: np.ndarray) -> np.ndarray:
        """Rangefinder readings at area-local ``xy`` (U, 2): the 8 level rays cast
        against the area's own boxes, capped at each observe radius."""
        out = np.empty((self.n, len(RAY_DIRECTIONS)))
        cast_rays(np.ascontiguousarray(xy, dtype=float), RAY_DIRECTIONS, self.boxes, self.box_valid, self.observe,
                  out)
        return out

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
        ranges = self.analytic_ranges(self._pos)
        return FleetState(self._pos.copy(), self._vel.copy(), zeros.copy(), ranges,
                          np.zeros(self.n, bool), np.full(self.n, ALTITUDE), 0,
                          violation=np.zeros(self.n, np.int8), mean_velocity=np.zeros((self.n, 2)))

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
        code = np.where(self._outside(x_new), AREA, np.where(self._blocked(x_new), BUILDING, NONE)).astype(np.int8)
        bad = code != NONE
        x_new[bad] = self._pos[bad]
        v_new[bad] = 0.0
        speed = np.linalg.norm(v_old, axis=1)
        flight = power.propulsion_power(speed, params=self.power_params)
        self._pos, self._vel = x_new, v_new
        self._slot += 1
        energy = (flight + self.comm_power) * SLOT
        terms = {"flight": flight, "comm": self.comm_power.copy()}
        return FleetState(x_new.copy(), v_new.copy(), energy, self.analytic_ranges(x_new), bad,
                          np.full(self.n, ALTITUDE), self._slot, terms, code, np.where(bad[:, None], 0.0, v_old))

    # ------------------------------------------------------------------ mujoco
    def _init_mujoco(self, decimation: int, profile: SlotProfile, gains: ControlGains, actuation: str,
                     envelope: FlightEnvelope) -> None:
        model, layout, frames, root = compile_fleet(self.specs, self.cities, actuation)
        self.actuation, self.profile, self.envelope = actuation, profile, envelope
        self.model, self.layout, self.airframes, self.mjcf_root = model, layout, frames, root
        self.data = d = mujoco.MjData(model)
        self.decimation = int(decimation)
        self.n_steps = int(round(SLOT / TIMESTEP))
        self.n_ticks = self.n_steps // self.decimation
        self.dt_ctrl = TIMESTEP * self.decimation
        q = layout.qpos[:, None]
        self._ix_pos = q + np.arange(3)
        self._ix_quat = q + 3 + np.arange(4)
        dof = layout.dof[:, None]
        self._ix_lin = dof + np.arange(3)
        self._ix_dof = dof + np.arange(6)
        self._ix_act = layout.actuators
        self._ix_sens = layout.sensors
        self.mass, com, inertia = _rigid_body(model, layout)
        self.controller = FleetController(
            mass=self.mass, inertia_diag=np.ascontiguousarray(np.diagonal(inertia, axis1=1, axis2=2)),
            mixer=np.stack([f.mixer() for f in frames]),
            max_rotor_thrust=np.array([f.max_rotor_thrust for f in frames]),
            drag_area=self.power_params.drag_area,
            altitude=ALTITUDE, gains=gains, accel_limit=self.max_accel * profile.accel_cap)
        c = self.controller
        # Rotor thrusts -> actuator controls: their resultant, or each rotor's own.
        self._ctrl_map = np.ascontiguousarray(
            c.mix if actuation == "wrench" else np.tile(np.eye(N_ROTORS), (self.n, 1, 1)))
        # Rotor power constants of the simulated airframe (self.power_params is
        # "physical" on this backend).
        self._rotor_area = self.disc_area / N_ROTORS
        self._rotor_profile = np.asarray(self.power_params.profile_power) / N_ROTORS
        self._com, self._inertia = com, inertia
        u = self.n
        self._lay = np.ascontiguousarray(np.stack([layout.qpos, layout.dof, layout.body], axis=1))
        # The arrays the compiled step reads and writes, gathered once (views of MjData).
        self._mj = (d.qpos, d.qvel, d.xmat, d.qfrc_fluid, d.qfrc_actuator, d.ctrl)
        self._ctl = (c.mass, c.inertia, c.unmix, c.t_max, c.drag_k, c.accel_limit,
                     self.max_speed + envelope.speed_tolerance)
        self._limits = envelope.as_array()
        self._profile = profile.as_array()
        # Slot state: violation code, start velocity, feed-forward peak, velocity
        # integrator, last step's velocity and fluid force, thrust and drag work,
        # peak horizontal acceleration.
        self._slot_state = (np.zeros(u, np.int8), np.zeros((u, 2)), np.zeros((u, 2)), c.integral,
                            np.zeros((u, 12)), np.zeros((u, 2)), np.zeros(u))
        self._scratch = (np.zeros((u, 3)), np.zeros((u, 3)), np.zeros((u, 9)), np.zeros((u, 3)),
                         np.zeros((u, 2)), np.zeros((u, 2)), np.zeros((u, N_ROTORS)))
        # Per control tick, for the rotor-loss model.
        self._rec = (np.zeros((self.n_ticks, u, N_ROTORS)), np.zeros((self.n_ticks, u, 3)),
                     np.zeros((self.n_ticks, u, 3)))
        self._terms = np.zeros((len(POWER_TERMS), u))
        self._vortex_ring = np.zeros(u)
        self._energy_now = np.zeros(u)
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

    def _restore(self, mask: np.ndarray, start_xy: np.ndarray) -> None:
        """Roll the masked UAVs back to the slot's start, at rest, hovering out the slot there
        (instead of tumbling through contact dynamics or a lost attitude)."""
        self._place(mask, start_xy)
        self.controller.reset(mask)
        _, v_start, peak = self._slot_state[:3]
        v_start[mask] = peak[mask] = 0.0

    def sensor_ranges(self) -> np.ndarray:
        """(U, 8) the model's MuJoCo rangefinder sensors at the current state (MuJoCo backend).

        The level heads are moved above each UAV and the sensors evaluated in
        one kinematics pass. They read what :meth:`analytic_ranges` computes
        (a test checks it); the slot loop uses the latter, because every
        sensor ray is tested against every geom of every area, a cost that
        grows as the square of the fleet size."""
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

    def _mechanical_energy(self) -> np.ndarray:
        d = self.data
        mechanical_energy(d.qpos, d.qvel, self.layout.qpos, self.layout.dof, self.mass, self._com,
                          self._inertia, GRAVITY, self._energy_now)
        return self._energy_now.copy()

    def _fly(self, target: np.ndarray) -> FleetState:
        m, d = self.model, self.data
        v0 = d.qvel[self._ix_lin][:, :2].copy()
        start_xy = d.qpos[self._ix_pos][:, :2] - self._world_origin[:, :2]
        code, v_start, peak, _, prev, work, peak_accel = slot = self._slot_state
        code[:] = NONE
        v_start[:] = v0
        peak[:] = (target - v0) * self.profile.peak_ratio
        work[:] = 0.0
        peak_accel[:] = 0.0
        e_start = self._mechanical_energy()
        bad_qacc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        mj, lay, act, cmap, ctl = self._mj, self._lay, self._ix_act, self._ctrl_map, self._ctl
        gains, prof, lim, scratch, rec = self.controller._gains, self._profile, self._limits, self._scratch, self._rec
        dec, dt, dt_ctrl = self.decimation, TIMESTEP, self.dt_ctrl
        for k in range(self.n_steps):
            step1(m, d)  # kinematics, contacts and fluid forces of the new state
            if d.ncon and self._mark_contacts(start_xy):
                step1(m, d)
            tick = k // dec if k % dec == 0 else -1
            if fleet_step(mj, lay, act, cmap, ctl, gains, prof, lim, ALTITUDE, k * dt, dt, dt_ctrl, tick, k == 0,
                          slot, scratch, rec):
                self._restore(code == ENVELOPE, start_xy)
                step1(m, d)
            step2(m, d)
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number != bad_qacc:
            # MuJoCo resets the whole simulation when it diverges; carrying on
            # would silently teleport every UAV.
            raise RuntimeError(f"the MuJoCo simulation diverged during slot {self._slot + 1}; "
                               "the fleet state is lost (call reset())")
        self._slot += 1
        # The last step's work, and the checks of the state the slot ends in.
        accumulate_work(d.qvel, d.qfrc_actuator, d.qfrc_fluid, self.layout.dof, code == NONE, False, dt, prev,
                        work, peak_accel)
        check_envelope(d.qpos, d.qvel, self.layout.qpos, self.layout.dof, ctl[6], lim, ALTITUDE, code)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon:
            self._mark_contacts(start_xy, restore=False)
        xy = d.qpos[self._ix_pos][:, :2] - self._world_origin[:, :2]
        code[(code == NONE) & self._outside(xy)] = AREA
        code[(code == NONE) & self._blocked(xy)] = BUILDING
        e_end = self._mechanical_energy()
        terms = self._slot_terms(e_start, e_end)
        bad = code != NONE
        account = {"thrust_work": work[:, 0].copy(), "drag_work": work[:, 1].copy(),
                   "mechanical_change": np.where(bad, np.nan, e_end - e_start)}
        if np.any(bad):
            self._restore(bad, start_xy)
        xy = d.qpos[self._ix_pos][:, :2] - self._world_origin[:, :2]
        ranges = self.analytic_ranges(xy)
        vel = d.qvel[self._ix_lin][:, :2].copy()
        mean_vel = (xy - start_xy) / SLOT
        self._pos, self._vel = xy.copy(), vel
        energy = sum(terms.values()) * SLOT
        return FleetState(xy.copy(), vel.copy(), energy, ranges, bad, d.qpos[self._ix_pos][:, 2].copy(),
                          self._slot, terms, code.copy(), mean_vel, account, peak_accel.copy(),
                          self._vortex_ring.copy())

    def _slot_terms(self, e_start: np.ndarray, e_end: np.ndarray) -> dict[str, np.ndarray]:
        """The slot's mean power terms (see :mod:`mjsim.energy`)."""
        code, work = self._slot_state[0], self._slot_state[5]
        t = self._terms
        slot_power(*self._rec, self.n_ticks, self._rotor_area, self._rotor_profile, power.AIR_DENSITY,
                   power.INDUCED_CORRECTION, power.TIP_SPEED, t, self._vortex_ring)
        t[2] = -work[:, 1] / SLOT
        # A UAV rolled back has no slot-end state to measure: its mechanical
        # term is the work its thrust did against inertia before the rollback.
        t[3] = np.where(code == NONE, e_end - e_start, work[:, 0] + work[:, 1]) / SLOT
        terms = {name: t[k].copy() for k, name in enumerate(POWER_TERMS)}
        terms["comm"] = self.comm_power.copy()
        return terms

    def _mark_contacts(self, start_xy, restore: bool = True) -> bool:
        """Mark UAVs newly in contact with a building (and restore them); True if any."""
        owner = self.layout.geom_uav[self.data.contact.geom]
        hit = np.zeros(self.n, bool)
        hit[owner.max(axis=1)[(owner >= 0).any(axis=1)]] = True
        code = self._slot_state[0]
        hit &= code == NONE
        if not hit.any():
            return False
        code[hit] = BUILDING
        if restore:
            self._restore(hit, start_xy)
        return True

    # --------------------------------------------------------------- accessors
    @property
    def control_map(self) -> np.ndarray:
        """(U, 4, 4) rotor thrusts -> actuator controls (the mixer for "wrench", the identity for "rotors")."""
        return self._ctrl_map

    def tick_velocity(self) -> np.ndarray:
        """(ticks, U, 3) world velocity of every UAV at each control tick of the last slot (MuJoCo)."""
        return self._rec[1].copy()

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
            xy = self.data.qpos[self._ix_pos][:, :2] - self._world_origin[:, :2]
            return self.analytic_ranges(xy)
        return self.analytic_ranges(self._pos)


def _rigid_body(model: mujoco.MjModel, layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass (U,), centre of mass (U, 3) and inertia about it (U, 3, 3) of every
    UAV, in its free joint's frame (the body carrying the joint is massless;
    the core body holds every massive part)."""
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    root = model.body_rootid[layout.body]
    mass = model.body_subtreemass[root].copy()
    if not np.allclose(model.body_mass[layout.body], mass):
        raise ValueError("the quadrotor's mass must sit in its core body")
    com, inertia = np.zeros((len(root), 3)), np.zeros((len(root), 3, 3))
    for j, (r, b) in enumerate(zip(root, layout.body)):
        frame = d.xmat[r].reshape(3, 3)
        principal = d.ximat[b].reshape(3, 3)
        com[j] = frame.T @ (d.xipos[b] - d.xpos[r])
        axes = frame.T @ principal
        inertia[j] = axes @ np.diag(model.body_inertia[b]) @ axes.T
    return mass, com, inertia
