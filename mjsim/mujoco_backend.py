"""The MuJoCo backend: rigid-body quadrotors in one MuJoCo model holding all areas.

Each slot, 100 physics steps at 100 Hz; between MuJoCo's two step stages one
compiled call (:mod:`mjsim.physics_step`) accounts the energy, checks the
flight envelope and, every second step, runs the cascade controller
(:mod:`mjsim.control`). Contacts are read after every step; a violation rolls
the UAV back to its slot-start position at that moment.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from mjsim import checks, power
from mjsim.city import City
from mjsim.constants import ACTUATIONS, GRAVITY, HEAD_OFFSET, N_ROTORS
from mjsim.control import ControlGains, FleetController, SlotProfile
from mjsim.energy import POWER_TERMS, accumulate_work, mechanical_energy, slot_power
from mjsim.envelope import AREA, BUILDING, ENVELOPE, NONE, UAV, WIND, FlightEnvelope, check_envelope
from mjsim.fleet import ALTITUDE, UavSpec
from mjsim.model import TIMESTEP, compile_fleet
from mjsim.physics_step import air_drag, fleet_step
from mjsim.sim import SLOT, FleetSim, FleetState
from mjsim.wind import WindConfig


class MujocoSim(FleetSim):
    """The fleet as rigid-body quadrotors (``FleetSim(..., backend="mujoco")``)."""

    backend = "mujoco"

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
        wind: WindConfig | None = None,
        uavs_per_area: int = 1,
    ):
        """
        Args:
            specs, cities: one UavSpec per UAV and one City per area (per UAV with one UAV per area).
            backend: "mujoco" (for the ``FleetSim`` factory).
            power_model: None or "physical": this backend measures its power from the
                simulated airframes ("paper" constants apply to the kinematic backend).
            control_decimation: physics steps per control tick.
            profile: how a slot's velocity change is flown.
            gains: the cascade controller's gains.
            actuation: "wrench" (the rotors' exact resultant) or "rotors".
            envelope: limits checked at every physics step.
            wind: the wind over every area (default: still air), sampled every physics step; each
                airframe then feels the drag of its drag sphere at its velocity through the air,
                applied by this backend in place of MuJoCo's fluid model (docs/physics.md#wind).
            uavs_per_area: UAVs flying each area (:mod:`mjsim.areas`), in one tile of the world, where
                they collide with each other.
        """
        if backend != "mujoco":
            raise ValueError(f"MujocoSim is the MuJoCo backend, got backend={backend!r}")
        checks.choice("actuation", actuation, ACTUATIONS)
        if power_model not in (None, "physical"):
            raise ValueError("the MuJoCo backend measures its power from the simulated airframes "
                             f"(the 'physical' model); power_model={power_model!r} applies to the kinematic backend")
        steps = int(round(SLOT / TIMESTEP))
        decimation = checks.integer("control_decimation", control_decimation, 1, steps)
        if steps % decimation:
            raise ValueError(f"control_decimation must divide the {steps} physics steps of a slot")
        for name, value, kind in (("profile", profile, SlotProfile), ("gains", gains, ControlGains),
                                  ("envelope", envelope, FlightEnvelope)):
            if not isinstance(value, kind):
                raise ValueError(f"{name} must be a {kind.__name__}, got {type(value).__name__}")
        self._init_common(specs, cities, "physical", wind, uavs_per_area)
        model, layout, frames, root = compile_fleet(self.specs, self.cities, actuation, self.uavs_per_area)
        if self.wind is not None:
            # MuJoCo's fluid model has one wind for the whole model; each UAV meets its own gusts, so the
            # backend applies the same blunt drag itself, at each UAV's velocity through the air.
            model.opt.density = 0.0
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
        self._mj = (d.qpos, d.qvel, d.xmat, d.qfrc_fluid if self.wind is None else d.qfrc_applied,
                    d.qfrc_actuator, d.ctrl)
        self._wind_now = np.zeros((u, 3))  # the air's velocity at each UAV this physics step
        self._wind_sum = np.zeros((u, 3))
        self._tick_wind = np.zeros((self.n_ticks, u, 3))  # stays zero in still air
        self.hold_airspeed = c.hold_airspeed()
        self._ctl = (c.mass, c.inertia, c.unmix, c.t_max, c.drag_k, c.accel_limit,
                     self.max_speed + envelope.speed_tolerance)
        self._limits = envelope.as_array()
        self._profile = profile.as_array()
        # Slot state: violation code, start velocity, feed-forward peak, velocity
        # integrator, last step's velocity, drag force and wind, thrust and drag work
        # (and theirs against the wind), peak horizontal acceleration.
        self._slot_state = (np.zeros(u, np.int8), np.zeros((u, 2)), np.zeros((u, 2)), c.integral,
                            np.zeros((u, 15)), np.zeros((u, 4)), np.zeros(u))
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

    def _reset_backend(self) -> None:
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

    def _advance(self, target: np.ndarray) -> FleetState:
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
        wind, windy, wind_sum = self._wind_now, self.wind is not None, self._wind_sum
        wind_sum[:] = 0.0
        for k in range(self.n_steps):
            step1(m, d)  # kinematics, contacts and fluid forces of the new state
            if d.ncon and self._mark_contacts(start_xy):
                step1(m, d)
            if windy:
                self.wind.sample(dt, d.qvel[self._ix_lin], out=wind, altitude=d.qpos[self._ix_pos[:, 2]])
                self._apply_drag()
                wind_sum += wind
            tick = k // dec if k % dec == 0 else -1
            if windy and tick >= 0:
                self._tick_wind[tick] = wind
            if fleet_step(mj, lay, act, cmap, ctl, gains, prof, lim, ALTITUDE, k * dt, dt, dt_ctrl, tick, k == 0,
                          slot, scratch, rec, wind):
                self._restore(code == ENVELOPE, start_xy)
                step1(m, d)
                if windy:
                    self._apply_drag()
            step2(m, d)
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number != bad_qacc:
            # MuJoCo resets the whole simulation when it diverges; carrying on
            # would silently teleport every UAV.
            raise RuntimeError(f"the MuJoCo simulation diverged during slot {self._slot + 1}; "
                               "the fleet state is lost (call reset())")
        self._slot += 1
        # The last step's work, and the checks of the state the slot ends in.
        accumulate_work(d.qvel, d.qfrc_actuator, mj[3], self.layout.dof, code == NONE, False, dt, prev,
                        work, peak_accel, wind)
        check_envelope(d.qpos, d.qvel, self.layout.qpos, self.layout.dof, ctl[6], lim, ALTITUDE, code)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon:
            self._mark_contacts(start_xy, restore=False)
        mean_wind = wind_sum[:, :2] / self.n_steps if windy else None
        if windy:  # blown off: the wind, not the envelope it pushed the UAV out of, is the cause
            beyond = np.linalg.norm(mean_wind, axis=1) > self.hold_airspeed
            code[((code == NONE) | (code == ENVELOPE)) & beyond] = WIND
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
                          self._vortex_ring.copy(), mean_wind)

    def _apply_drag(self) -> None:
        """The drag sphere's blunt drag at each UAV's velocity through the air now, -k |v - w| (v - w) with
        k = 0.5 rho (d s A) (what MuJoCo's fluid model gives the sphere in still air), as the force on
        its free joint (the sphere sits at the body's origin: no moment; :func:`air_drag`)."""
        air_drag(self.data.qvel, self._lay[:, 1], self._wind_now, self.controller.drag_k, self.data.qfrc_applied)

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
        if self.wind is not None:
            # In the air's frame, where the rotors work: the drag dissipates -F . (v - w), and the
            # thrust's work T . (v - w) is that plus the mechanical term (T + F) . v - (T + F) . w.
            t[2] += work[:, 3] / SLOT
            t[3] -= (work[:, 2] + work[:, 3]) / SLOT
        terms = {name: t[k].copy() for k, name in enumerate(POWER_TERMS)}
        terms["comm"] = self.comm_power.copy()
        return terms

    def _mark_contacts(self, start_xy, restore: bool = True) -> bool:
        """Mark UAVs newly in contact with a building or, in a shared area, with each other (and restore
        them); True if any."""
        owner = self.layout.geom_uav[self.data.contact.geom]
        mates = (owner >= 0).all(axis=1)  # two hulls of one tile (only with several UAVs per area)
        hit = np.zeros(self.n, bool)
        hit[owner.max(axis=1)[(owner >= 0).any(axis=1) & ~mates]] = True
        met = np.zeros(self.n, bool)
        met[owner[mates].ravel()] = True
        code = self._slot_state[0]
        free = code == NONE
        hit &= free
        met &= free & ~hit
        if not (hit.any() or met.any()):
            return False
        code[hit] = BUILDING
        code[met] = UAV
        hit |= met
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
        return self._rec[1].copy() if self.wind is None else self._rec[1] + self._tick_wind

    def tick_air_velocity(self) -> np.ndarray:
        """(ticks, U, 3) every UAV's velocity through the air at each control tick of the last slot (MuJoCo;
        the world velocity in still air): what its rotors' inflow and eq. (7) are functions of."""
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
        xy = self.data.qpos[self._ix_pos][:, :2] - self._world_origin[:, :2]
        return self.analytic_ranges(xy)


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
