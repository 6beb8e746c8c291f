"""Compose one MuJoCo model holding every task area, its city and its UAV.

The fleet is built with dm_control's PyMJCF: the quadrotor template in
``assets/quadrotor.xml`` is parsed once per UAV, resized to that UAV's rotor
disc area, and attached to the world at its area's tile. Areas are tiled on
a grid with gaps wider than every observe radius, so a rangefinder ray can
never report a building of a neighbouring area inside its cap.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control import mjcf

from mjsim import areas, power
from mjsim import constants as C
from mjsim.city import City
from mjsim.fleet import ALTITUDE, DEFAULT_MASS, FleetParams, UavSpec, check_fleet

#: The contact bit the hulls of a shared area add, so that they collide with each other.
UAV_CONTACT_BIT = 2
#: Physics time step, s (100 Hz).
TIMESTEP = 0.01
HEAD_OFFSET, ARM_RATIO = C.HEAD_OFFSET, C.ARM_RATIO


@dataclass(frozen=True)
class Airframe:
    """Geometry and actuator constants derived for one UAV."""

    rotor_radius: float
    arm: float
    rotor_xy: np.ndarray  # (4, 2) body-frame rotor positions
    spin: np.ndarray  # (4,) +1 / -1 direction of the reaction torque
    torque_per_thrust: float
    drag_radius: float
    max_rotor_thrust: float

    def mixer(self) -> np.ndarray:
        """(4, 4) map from rotor thrusts to [collective, tau_x, tau_y, tau_z] (body frame)."""
        x, y = self.rotor_xy[:, 0], self.rotor_xy[:, 1]
        return np.stack([np.ones(C.N_ROTORS), y, -x, self.spin * self.torque_per_thrust])

    def max_torques(self) -> np.ndarray:
        """Largest |tau_x|, |tau_y|, |tau_z| the rotors can produce."""
        return np.abs(self.mixer()[1:]).sum(axis=1) * self.max_rotor_thrust

    @classmethod
    def for_spec(cls, spec: UavSpec) -> Airframe:
        r = math.sqrt(spec.disc_area / (C.N_ROTORS * math.pi))
        arm = ARM_RATIO * r
        ang = np.deg2rad(45.0 + 90.0 * np.arange(C.N_ROTORS))
        xy = arm * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        # Reaction torque Q = P / Omega with the hover power of the same rotor.
        p = power.PowerParams.physical(spec.disc_area, spec.weight)
        hover_power = float(p.induced_power + p.profile_power)
        omega = power.TIP_SPEED / r
        q_per_t = hover_power / spec.weight / omega
        drag_r = math.sqrt(float(p.drag_area) / math.pi)
        t_max = spec.max_thrust_to_weight * spec.weight / C.N_ROTORS
        return cls(r, arm, xy, np.array([1.0, -1.0, 1.0, -1.0]), q_per_t, drag_r, t_max)


def tile_layout(specs: Sequence[UavSpec], size: float, n_areas: int | None = None) -> np.ndarray:
    """World-frame origin (corner) of every area, ``(A, 2)`` (``A = U`` by default: one area per UAV)."""
    u = len(specs) if n_areas is None else int(n_areas)
    gap = 10.0 * math.ceil((FleetParams.from_specs(specs).observe_radius.max() + 10.0) / 10.0)
    pitch = size + gap
    cols = math.ceil(math.sqrt(u))
    j = np.arange(u)
    return np.stack([(j % cols) * pitch, (j // cols) * pitch], axis=1).astype(float)


def _quadrotor(spec: UavSpec, name: str, actuation: str) -> tuple[mjcf.RootElement, Airframe]:
    frame = Airframe.for_spec(spec)
    quad = mjcf.from_path(str(C.QUADROTOR_XML))
    quad.model = name
    for k in range(C.N_ROTORS):
        x, y = frame.rotor_xy[k]
        quad.find("geom", C.ROTOR_GEOM.format(k=k)).size = [frame.rotor_radius, 0.008]
        quad.find("geom", C.ROTOR_GEOM.format(k=k)).pos = [x, y, 0.03]
        quad.find("site", C.ROTOR_SITE.format(k=k)).pos = [x, y, 0.03]
    for k in range(2):  # arm k joins rotor k to rotor k + 2
        (x0, y0), (x1, y1) = frame.rotor_xy[k], frame.rotor_xy[k + 2]
        quad.find("geom", C.ARM_GEOM.format(k=k)).fromto = [x0, y0, 0, x1, y1, 0]
    quad.find("geom", C.DRAG_GEOM).size = [frame.drag_radius]
    # The template's parts are sized for DEFAULT_MASS; scale each to the spec's mass.
    for geom in quad.find_all("geom"):
        if geom.mass is not None and geom.mass > 0:
            geom.mass = geom.mass * spec.mass / DEFAULT_MASS
    quad.find("geom", C.HULL_GEOM).size = [spec.airframe_radius]
    for k in range(C.N_ROTORS):
        act = quad.find("actuator", C.ROTOR_ACTUATOR.format(k=k))
        if actuation == "rotors":
            act.gear = [0, 0, 1, 0, 0, frame.spin[k] * frame.torque_per_thrust]
            act.ctrlrange = [0.0, frame.max_rotor_thrust]
        else:
            act.remove()  # replaced by the wrench actuators (build_fleet_mjcf)
    return quad, frame


def build_fleet_mjcf(
    specs: Sequence[UavSpec], cities: Sequence[City], actuation: str = "wrench", uavs_per_area: int = 1
) -> tuple[mjcf.RootElement, list[Airframe], np.ndarray]:
    """The fleet's MJCF: areas, buildings, UAVs with free joints, sensor heads.

    ``actuation="rotors"`` keeps the template's four rotor actuators per UAV;
    ``"wrench"`` (default) applies the same forces as their resultant: a
    collective thrust along body z and body-frame roll, pitch, yaw torques
    (four site transmissions per UAV make each ``mj_step`` dearer; docs/physics.md).
    """
    if actuation not in C.ACTUATIONS:
        raise ValueError(f"unknown actuation {actuation!r}; valid: {', '.join(C.ACTUATIONS)}")
    specs, cities = check_fleet(specs, cities)
    size = cities[0].size
    per_area = areas.check_uavs_per_area(len(specs), uavs_per_area)
    area_cities = cities[::per_area]
    tiles = tile_layout(specs, size, len(area_cities))
    origins = tiles[areas.area_of(len(specs), per_area)]  # each UAV's area's corner
    starts = areas.start_points(area_cities, per_area)

    root = mjcf.RootElement(model="skyfed_fleet")
    root.option.timestep = TIMESTEP
    # Fluid drag here is weak (rate ~0.2/s), so explicit Euler is stable and cheapest.
    root.option.integrator = "Euler"
    root.option.density = power.AIR_DENSITY
    root.option.viscosity = 0.0
    root.visual.map.znear = 0.01
    root.visual.map.zfar = 3000
    root.statistic.extent = size
    root.asset.add("texture", name="grid", type="2d", builtin="checker", rgb1=[0.32, 0.36, 0.3],
                   rgb2=[0.28, 0.32, 0.27], width=512, height=512)
    root.asset.add("material", name="ground", texture="grid", texrepeat=[40, 40], reflectance=0.0)
    root.asset.add("material", name="building", rgba=[0.62, 0.62, 0.66, 1.0])
    extent = origins.max(axis=0) + size
    root.worldbody.add("geom", name="ground", type="plane", material="ground",
                       size=[extent[0], extent[1], 1.0], pos=[extent[0] / 2 - 0.0, extent[1] / 2, 0],
                       contype=0, conaffinity=0)
    root.worldbody.add("light", name="sun", directional=True, pos=[0, 0, 500], dir=[0.3, 0.2, -1])
    frames = []
    for j, (spec, city) in enumerate(zip(specs, cities)):
        ox, oy = origins[j]
        if j % per_area == 0:  # the area's first UAV brings its buildings
            a = j // per_area
            too_low = city.heights <= ALTITUDE + HEAD_OFFSET + 1.0
            if np.any(too_low):
                raise ValueError(
                    f"area {a}: buildings must be taller than the flight altitude "
                    f"({ALTITUDE} m); heights {city.heights[too_low].tolist()} are not"
                )
            # Each area's buildings in a static body of their own: its bounding box
            # stays in its tile, so the broadphase pairs a UAV with its area only
            # (in the world body, every UAV would meet every area's buildings).
            area = root.worldbody.add("body", name=C.area_name(a), pos=[ox, oy, 0.0])
            for b, ((cx, cy, w, h), z) in enumerate(zip(city.boxes, city.heights)):
                area.add("geom", name=C.building_name(a, b), type="box", material="building",
                         pos=[cx, cy, z / 2], size=[w / 2, h / 2, z / 2], contype=0, conaffinity=1)
        quad, frame = _quadrotor(spec, C.uav_name(j), actuation)
        if per_area > 1:
            # Hulls of one tile meet each other too; tiles lie apart, so UAVs of two areas never do.
            hull = quad.find("geom", C.HULL_GEOM)
            hull.contype, hull.conaffinity = 1 | UAV_CONTACT_BIT, UAV_CONTACT_BIT
        frames.append(frame)
        sx, sy = starts[j]
        att = root.worldbody.attach(quad)
        att.pos = [ox + sx, oy + sy, ALTITUDE]
        free = att.add("freejoint")
        if actuation == "wrench":
            thrust, roll, pitch, yaw = C.WRENCH_ACTUATORS
            root.actuator.add("general", name=C.wrench_actuator_name(j, thrust), site=quad.find("site", C.THRUST_SITE),
                              gear=[0, 0, 1, 0, 0, 0], ctrlrange=[0.0, C.N_ROTORS * frame.max_rotor_thrust])
            # Body-frame torques: gear on the free joint's rotational dofs.
            for axis, (name, lim) in enumerate(zip((roll, pitch, yaw), frame.max_torques())):
                gear = [0.0] * 6
                gear[3 + axis] = 1.0
                root.actuator.add("general", name=C.wrench_actuator_name(j, name), joint=free, gear=gear,
                                  ctrlrange=[-lim, lim])
        head = root.worldbody.add("body", name=C.head_name(j), mocap=True,
                                  pos=[ox + sx, oy + sy, ALTITUDE + HEAD_OFFSET])
        for k in range(C.N_RANGEFINDERS):
            dx, dy = C.RAY_DIRECTIONS[k]
            site = head.add("site", name=C.ray_name(j, k), zaxis=[dx, dy, 0], group=5)
            root.sensor.add("rangefinder", name=C.ray_name(j, k), site=site)
    return root, frames, origins


@dataclass(frozen=True)
class FleetLayout:
    """Index maps into the compiled model, so callers never use raw indices."""

    origins: np.ndarray  # (U, 2) world xy of each area's corner
    body: np.ndarray  # (U,) UAV core body ids
    qpos: np.ndarray  # (U,) qpos address of each free joint
    dof: np.ndarray  # (U,) dof address of each free joint
    actuators: np.ndarray  # (U, 4) ids: thrust, roll, pitch, yaw ("wrench") or rotors 0-3 ("rotors")
    mocap: np.ndarray  # (U,) mocap index of each sensor head
    sensors: np.ndarray  # (U, 8) sensordata addresses of the rangefinders
    geom_uav: np.ndarray  # (ngeom,) UAV index owning each geom, -1 for the world

    @classmethod
    def from_model(cls, model: mujoco.MjModel, origins: np.ndarray, actuation: str = "wrench") -> FleetLayout:
        u = len(origins)
        body = np.array([model.body(f"{C.uav_name(j)}/{C.CORE_BODY}").id for j in range(u)])
        # The free joint sits on the attachment frame, the core body's root.
        jnt = model.body_jntadr[model.body_rootid[body]]
        if actuation == "wrench":
            names = [[C.wrench_actuator_name(j, a) for a in C.WRENCH_ACTUATORS] for j in range(u)]
        else:
            names = [[f"{C.uav_name(j)}/{C.ROTOR_ACTUATOR.format(k=k)}" for k in range(C.N_ROTORS)]
                     for j in range(u)]
        acts = np.array([[model.actuator(n).id for n in row] for row in names])
        mocap = np.array([model.body_mocapid[model.body(C.head_name(j)).id] for j in range(u)])
        sens = np.array([[model.sensor_adr[model.sensor(C.ray_name(j, k)).id]
                          for k in range(C.N_RANGEFINDERS)] for j in range(u)])
        geom_uav = np.full(model.ngeom, -1)
        for j, b in enumerate(body):
            geom_uav[model.geom_bodyid == b] = j
        return cls(origins, body, model.jnt_qposadr[jnt], model.jnt_dofadr[jnt], acts, mocap, sens, geom_uav)


def compile_fleet(specs: Sequence[UavSpec], cities: Sequence[City], actuation: str = "wrench",
                  uavs_per_area: int = 1):
    """Build and compile the fleet (one City per UAV): returns ``(model, layout, airframes, mjcf_root)``."""
    root, frames, origins = build_fleet_mjcf(specs, cities, actuation, uavs_per_area)
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    return model, FleetLayout.from_model(model, origins, actuation), frames, root
