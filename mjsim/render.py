"""Off-screen rendering of fleet rollouts: camera frames, scene decorations, HUD, MP4.

:class:`FleetRenderer` compiles its own copy of the fleet model, so it can draw
a rollout of either :class:`~mjsim.sim.FleetSim` backend (the kinematic one has
no MuJoCo model): each frame poses the UAVs from a :class:`RenderFrame`, adds
UEs, coverage / observe circles and rangefinder rays as scene-only geoms (never
model bodies), renders through ``mujoco.Renderer`` (EGL off-screen when there
is no display, see :mod:`mjsim`) and stamps an OpenCV HUD.
:func:`render_video` writes the frames as an MP4.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import mujoco
import numpy as np

from mjsim.city import City
from mjsim.constants import N_RANGEFINDERS, RAY_DIRECTIONS
from mjsim.fleet import ALTITUDE, FleetParams, UavSpec
from mjsim.mec import BACKLOG_CAP  # UE colours saturate to red at the cap
from mjsim.model import HEAD_OFFSET, compile_fleet
from mjsim.outputs import atomic_path, full_disk_error

#: Largest image side accepted; the off-screen buffer is raised up to this.
MAX_SIDE = 4096
#: Highest video frame rate accepted (frames per second of playback).
MAX_FPS = 240.0
#: Scene-geom budget per frame: model geoms plus 100 UEs, two circles and rays, with room to spare.
MAX_GEOM = 2000
#: Line segments per drawn circle.
CIRCLE_SEGMENTS = 64

_CIRCLE = np.stack([np.cos(np.linspace(0, 2 * np.pi, CIRCLE_SEGMENTS + 1)),
                    np.sin(np.linspace(0, 2 * np.pi, CIRCLE_SEGMENTS + 1))], axis=1)
_EYE = np.eye(3).ravel()

_RGBA_COVERAGE = np.array([0.1, 0.9, 1.0, 1.0], np.float32)
_RGBA_OBSERVE = np.array([1.0, 1.0, 1.0, 1.0], np.float32)
_RGBA_RAY_HIT = np.array([1.0, 0.85, 0.1, 1.0], np.float32)
_RGBA_RAY_FREE = np.array([0.55, 0.55, 0.6, 1.0], np.float32)
_RGBA_UAV = np.array([1.0, 0.45, 0.05, 1.0], np.float32)


@dataclass
class RenderFrame:
    """What to draw for one slot; positions are area-local metres, shapes per UAV ``U``.

    ``uav_quat`` is (w, x, y, z), level when absent; ``altitude`` defaults to
    the flight altitude. ``uav_vel`` (optional) points the chase camera along
    the direction of flight. ``ranges`` are the 8 rangefinder readings, ray k
    along k * 45 degrees counter-clockwise from +x. ``ue_backlog`` is in bytes;
    ``ue_covered`` marks UEs drawn full size and bright (the others smaller
    and dimmed). ``hud`` lines are drawn top-left in insertion order.
    """

    uav_xy: np.ndarray
    uav_quat: np.ndarray | None = None
    altitude: np.ndarray | None = None
    uav_vel: np.ndarray | None = None
    ranges: np.ndarray | None = None
    ue_xy: np.ndarray | None = None
    ue_backlog: np.ndarray | None = None
    ue_covered: np.ndarray | None = None
    hud: dict[str, str | float] = field(default_factory=dict)

    @classmethod
    def from_sim(cls, state, mec=None, uav_quat=None, hud: Mapping[str, str | float] | None = None) -> RenderFrame:
        """Frame from a :class:`~mjsim.sim.FleetState` and optionally a :class:`~mjsim.mec.MecModel`."""
        kw = {}
        if mec is not None:
            kw = dict(ue_xy=np.array(mec.ue_xy), ue_backlog=np.array(mec.backlog_bytes),
                      ue_covered=np.array(mec.in_coverage))
        return cls(uav_xy=np.array(state.position), uav_quat=uav_quat, altitude=np.array(state.altitude),
                   uav_vel=np.array(state.velocity), ranges=np.array(state.obstacle_ranges),
                   hud=dict(hud or {}), **kw)


@dataclass(frozen=True)
class CameraSpec:
    """How one named camera is placed, and the size of decorations seen through it."""

    place: Callable[[mujoco.MjvCamera, np.ndarray, float, np.ndarray, float, float], None]
    """(camera, UAV world position, heading rad, area world centre xy, area size, fovy deg) -> sets it."""
    ue_radius: float
    """m: UE sphere radius, so UEs stay a few pixels wide at this camera's range."""
    line_px: float
    """Width of circle and ray lines, pixels at 480 rows."""
    uav_marker: float
    """m: radius of a marker sphere at the UAV (0: none; the airframe alone is too small to see)."""


#: Chase camera: this far from the UAV, looking down at it from behind.
CHASE_DISTANCE = 75.0
CHASE_ELEVATION = -32.0  # degrees: ~64 m back and ~40 m up
#: Top camera: the area plus this margin fits the image height (the narrower side at 4:3).
TOP_MARGIN = 1.08


def _place_chase(cam, uav_pos, heading, centre, size, fovy) -> None:
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = uav_pos
    cam.distance = CHASE_DISTANCE
    cam.elevation = CHASE_ELEVATION
    # A free camera looks along its azimuth, so it sits behind the UAV along the heading.
    cam.azimuth = math.degrees(heading)


def _place_top(cam, uav_pos, heading, centre, size, fovy) -> None:
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (centre[0], centre[1], 0.0)
    cam.distance = 0.5 * size * TOP_MARGIN / math.tan(math.radians(fovy) / 2)
    cam.elevation = -90.0
    cam.azimuth = 90.0  # image up = +y, image right = +x: the map's own orientation


#: Named cameras: ``FleetRenderer.render(..., camera=NAME)``.
CAMERAS: dict[str, CameraSpec] = {
    "chase": CameraSpec(_place_chase, ue_radius=1.5, line_px=2.0, uav_marker=0.8),
    "top": CameraSpec(_place_top, ue_radius=3.0, line_px=2.0, uav_marker=4.0),
}


def camera_spec(name: str) -> CameraSpec:
    """The registered camera ``name``; ValueError listing the valid names otherwise."""
    try:
        return CAMERAS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown camera {name!r}; valid: {', '.join(CAMERAS)}") from None


def _check_side(name: str, v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= MAX_SIDE:
        raise ValueError(f"{name} must be an integer number of pixels in [1, {MAX_SIDE}], got {v!r}")
    return int(v)


def backlog_rgba(backlog: np.ndarray, cap: float = BACKLOG_CAP) -> np.ndarray:
    """(..., 4) float32 colours: green when empty, yellow half-full, red at ``cap``."""
    t = np.clip(np.asarray(backlog, float) / cap, 0.0, 1.0)
    rgba = np.ones(t.shape + (4,), np.float32)
    rgba[..., 0] = np.minimum(1.0, 2.0 * t)
    rgba[..., 1] = np.minimum(1.0, 2.0 * (1.0 - t))
    rgba[..., 2] = 0.1
    return rgba


class FleetRenderer:
    """Off-screen renderer for one fleet (its own compiled model and data)."""

    def __init__(
        self,
        specs: Sequence[UavSpec],
        cities: Sequence[City],
        width: int = 640,
        height: int = 480,
        *,
        shadows: bool = False,
        msaa: int = 0,
        backlog_cap: float = BACKLOG_CAP,
        uavs_per_area: int = 1,
    ):
        """``shadows`` and ``msaa`` (samples) default off: on llvmpipe they make a
        frame several times dearer (docs/rendering.md). ``cities`` has one City per UAV; with
        ``uavs_per_area`` > 1 the UAVs of an area share its tile, as in the MuJoCo backend."""
        self.width, self.height = _check_side("width", width), _check_side("height", height)
        if isinstance(msaa, bool) or not isinstance(msaa, (int, np.integer)) or msaa < 0:
            raise ValueError(f"msaa must be a non-negative integer, got {msaa!r}")
        if not backlog_cap > 0:
            raise ValueError(f"backlog_cap must be positive, got {backlog_cap!r}")
        self.specs, self.cities = list(specs), list(cities)
        self.model, self.layout, _, _ = compile_fleet(self.specs, self.cities, uavs_per_area=uavs_per_area)
        self.data = mujoco.MjData(self.model)
        self.n = len(self.specs)
        self.size = self.cities[0].size
        self.backlog_cap = float(backlog_cap)
        params = FleetParams.from_specs(self.specs)
        self.coverage, self.observe = params.coverage_radius, params.observe_radius
        vis = self.model.vis
        vis.global_.offwidth = max(vis.global_.offwidth, self.width)
        vis.global_.offheight = max(vis.global_.offheight, self.height)
        vis.quality.offsamples = int(msaa)
        # UE spheres are a few pixels wide: coarse tessellation looks the same and
        # renders faster on llvmpipe (docs/performance.md).
        vis.quality.numslices = min(vis.quality.numslices, 12)
        vis.quality.numstacks = min(vis.quality.numstacks, 6)
        self._fovy = float(vis.global_.fovy)
        try:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width, max_geom=MAX_GEOM)
        except mujoco.FatalError as err:
            gl = os.environ.get("MUJOCO_GL", "")
            raise RuntimeError(
                f"could not create an OpenGL context (MUJOCO_GL={gl!r}): {err}. Without a display set "
                "MUJOCO_GL=egl (or osmesa) before mujoco is first imported; importing mjsim first does that"
            ) from err
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        # Nothing in the fleet reflects and it has no skybox texture: skip both passes.
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self._cam = mujoco.MjvCamera()
        self._last: dict[int, tuple] = {}  # uav -> GL camera of its last render, for project()
        q = self.layout.qpos[:, None]
        self._ix_pos, self._ix_quat = q + np.arange(3), q + 3 + np.arange(4)
        self._head = self.layout.mocap
        self._line_scale = self.height / 480.0

    # ----------------------------------------------------------------- checks
    def _check_uav(self, uav) -> int:
        if isinstance(uav, bool) or not isinstance(uav, (int, np.integer)) or not 0 <= uav < self.n:
            raise ValueError(f"UAV index must be an integer in [0, {self.n - 1}], got {uav!r}")
        return int(uav)

    def _field(self, frame: RenderFrame, name: str, tail: tuple[int, ...], default=None, finite=True):
        v = getattr(frame, name)
        if v is None:
            return default
        a = np.asarray(v)
        shape = (self.n,) + tail
        if a.shape != shape:
            raise ValueError(f"RenderFrame.{name} must have shape {shape}, got {a.shape}")
        if finite and a.dtype != bool and not np.all(np.isfinite(a)):
            raise ValueError(f"RenderFrame.{name} must be finite")
        return a

    # ----------------------------------------------------------------- render
    @property
    def origins(self) -> np.ndarray:
        """(U, 2) world xy of each area's corner: world = origin + area-local."""
        return self.layout.origins

    def render(self, uav: int, frame: RenderFrame, camera: str = "chase") -> np.ndarray:
        """(H, W, 3) uint8 RGB image of UAV ``uav``'s area through camera ``camera``."""
        if self._renderer is None:
            raise RuntimeError("this FleetRenderer is closed")
        j = self._check_uav(uav)
        spec = camera_spec(camera)
        xy = self._field(frame, "uav_xy", (2,))
        if xy is None:
            raise ValueError("RenderFrame.uav_xy is required")
        quat = self._field(frame, "uav_quat", (4,))
        alt = self._field(frame, "altitude", (), np.full(self.n, ALTITUDE))
        vel = self._field(frame, "uav_vel", (2,))
        ranges = self._field(frame, "ranges", (N_RANGEFINDERS,), finite=False)
        if ranges is not None:
            # Raw readings may say "no hit" as -1 (MuJoCo) or inf (analytic rays): draw those at the cap.
            cap = self.observe[:, None]
            ranges = np.where(np.isfinite(ranges) & (ranges >= 0) & (ranges <= cap), ranges, cap)
        m, d = self.model, self.data
        pos = np.concatenate([self.layout.origins + xy, alt[:, None]], axis=1)
        d.qpos[self._ix_pos] = pos
        if quat is None:
            d.qpos[self._ix_quat] = (1.0, 0.0, 0.0, 0.0)
        else:
            norm = np.linalg.norm(quat, axis=1, keepdims=True)
            if np.any(norm == 0):
                raise ValueError("RenderFrame.uav_quat must be non-zero quaternions")
            d.qpos[self._ix_quat] = quat / norm
        d.mocap_pos[self._head] = pos + (0.0, 0.0, HEAD_OFFSET)
        # Kinematics places the bodies and geoms; camlight the sun; nothing else is drawn.
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

        heading = self._heading(j, vel, quat)
        centre = self.layout.origins[j] + self.size / 2
        spec.place(self._cam, pos[j], heading, centre, self.size, self._fovy)
        r = self._renderer
        r.update_scene(d, self._cam)
        self._decorate(j, frame, spec, pos[j], ranges)
        cams = r.scene.camera
        self._last[j] = tuple(
            np.array([(getattr(cams[0], k) + getattr(cams[1], k)) / 2 for k in ("pos", "forward", "up")])
        ) + (float(cams[0].frustum_center), float(cams[0].frustum_bottom), float(cams[0].frustum_top),
             float(cams[0].frustum_near), bool(cams[0].orthographic))
        img = r.render()
        if frame.hud:
            draw_hud(img, frame.hud)
        return img

    def _heading(self, j: int, vel, quat) -> float:
        if vel is not None and np.hypot(*vel[j]) >= 1.0:
            return float(math.atan2(vel[j, 1], vel[j, 0]))
        if quat is not None:
            w, x, y, z = quat[j]
            return float(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        return 0.0

    # ------------------------------------------------------------ decorations
    def _decorate(self, j: int, frame: RenderFrame, spec: CameraSpec, uav_pos: np.ndarray, ranges) -> None:
        scn = self._renderer.scene
        ue_xy = None if frame.ue_xy is None else np.asarray(frame.ue_xy, float)
        n_ue = 0
        if ue_xy is not None:
            if ue_xy.ndim != 3 or ue_xy.shape[0] != self.n or ue_xy.shape[2] != 2:
                raise ValueError(f"RenderFrame.ue_xy must have shape ({self.n}, K, 2), got {ue_xy.shape}")
            n_ue = ue_xy.shape[1]
        backlog = self._field(frame, "ue_backlog", (n_ue,)) if frame.ue_backlog is not None else None
        covered = self._field(frame, "ue_covered", (n_ue,)) if frame.ue_covered is not None else None
        if ue_xy is None and (backlog is not None or covered is not None):
            raise ValueError("RenderFrame.ue_backlog / ue_covered need ue_xy")
        need = n_ue + 2 * CIRCLE_SEGMENTS + N_RANGEFINDERS + 1
        if scn.ngeom + need > scn.maxgeom:
            raise ValueError(f"the frame needs {scn.ngeom + need} scene geoms, more than the "
                             f"renderer's max_geom {scn.maxgeom}")
        width = max(1.0, spec.line_px * self._line_scale)
        if ue_xy is not None:
            world = ue_xy[j] + self.layout.origins[j]
            rgba = (backlog_rgba(backlog[j], self.backlog_cap) if backlog is not None
                    else np.tile(np.array([0.2, 0.5, 1.0, 1.0], np.float32), (n_ue, 1)))
            radius = np.full(n_ue, spec.ue_radius)
            if covered is not None:
                off = ~covered[j].astype(bool)
                radius[off] *= 0.6
                rgba[off, :3] *= 0.55
            for k in range(n_ue):
                self._add(mujoco.mjtGeom.mjGEOM_SPHERE, [radius[k], 0, 0],
                          [world[k, 0], world[k, 1], radius[k]], rgba[k])
        z = uav_pos[2]
        for rad, rgba in ((self.coverage[j], _RGBA_COVERAGE), (self.observe[j], _RGBA_OBSERVE)):
            pts = uav_pos[:2] + rad * _CIRCLE
            for a, b in zip(pts[:-1], pts[1:]):
                self._line(np.array([a[0], a[1], z]), np.array([b[0], b[1], z]), width, rgba)
        if ranges is not None:
            for k in range(N_RANGEFINDERS):
                end = uav_pos[:2] + ranges[j, k] * RAY_DIRECTIONS[k]
                hit = ranges[j, k] < self.observe[j] - 1e-6
                self._line(uav_pos, np.array([end[0], end[1], z]), width, _RGBA_RAY_HIT if hit else _RGBA_RAY_FREE)
        if spec.uav_marker > 0:
            self._add(mujoco.mjtGeom.mjGEOM_SPHERE, [spec.uav_marker, 0, 0], uav_pos, _RGBA_UAV)

    def _add(self, gtype, size, pos, rgba) -> mujoco.MjvGeom:
        scn = self._renderer.scene
        g = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(g, int(gtype), np.asarray(size, float), np.asarray(pos, float), _EYE,
                            np.asarray(rgba, np.float32))
        # Decorations are annotations, not scene objects: no segmentation id, no picking.
        g.category = int(mujoco.mjtCatBit.mjCAT_DECOR)
        scn.ngeom += 1
        return g

    def _line(self, a: np.ndarray, b: np.ndarray, width: float, rgba) -> None:
        g = self._add(mujoco.mjtGeom.mjGEOM_LINE, [0, 0, 0], a, rgba)
        mujoco.mjv_connector(g, int(mujoco.mjtGeom.mjGEOM_LINE), width, a, b)

    # ------------------------------------------------------------- projection
    def project(self, uav: int, world_point) -> tuple:
        """Pixel coordinates (px right, py down; top-left corner is (0, 0)) of world point(s)
        ``(3,)`` or ``(N, 3)`` seen through the camera of UAV ``uav``'s last render.

        Points behind the camera give NaN.
        """
        j = self._check_uav(uav)
        if j not in self._last:
            raise ValueError(f"UAV {j} has not been rendered yet; call render({j}, frame) first")
        pos, fwd, up, centre, bottom, top, near, ortho = self._last[j]
        p = np.asarray(world_point, float)
        if p.shape[-1] != 3:
            raise ValueError(f"world_point must have a last axis of 3, got shape {p.shape}")
        rel = p - pos
        right = np.cross(fwd, up)
        x, y, zc = rel @ right, rel @ up, rel @ fwd
        if not ortho:
            with np.errstate(divide="ignore", invalid="ignore"):
                x, y = np.where(zc > 0, x * near / zc, np.nan), np.where(zc > 0, y * near / zc, np.nan)
        # mjr_render widens the frustum to the viewport's aspect ratio around frustum_center.
        half_h = (top - bottom) / 2
        half_w = half_h * self.width / self.height
        ndc_x = (x - centre) / half_w
        ndc_y = (y - (top + bottom) / 2) / half_h
        px = (ndc_x + 1) / 2 * self.width
        py = (1 - ndc_y) / 2 * self.height
        if p.ndim == 1:
            return float(px), float(py)
        return px, py

    # -------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Free the GL context; the renderer is unusable afterwards."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> FleetRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def draw_hud(img: np.ndarray, hud: Mapping[str, str | float], origin: tuple[int, int] | None = None) -> np.ndarray:
    """Write ``key: value`` lines top-left on ``img`` in place (white on a dark shadow)."""
    h = img.shape[0]
    scale = max(0.3, 0.6 * h / 480)
    thick = max(1, round(1.5 * h / 480))
    step = int(round(24 * h / 480)) + 2
    x, y = origin or (int(round(8 * h / 480)) + 2, step)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for key, value in hud.items():
        if isinstance(value, (float, np.floating)):
            value = f"{float(value):.4g}"
        text = f"{key}: {value}"
        cv2.putText(img, text, (x + 1, y + 1), font, scale, (0, 0, 0), thick + 1, cv2.LINE_AA)
        cv2.putText(img, text, (x, y), font, scale, (255, 255, 255), thick, cv2.LINE_AA)
        y += step
    return img


def check_video_side(name: str, v) -> int:
    """An image side the MP4 codec encodes exactly: an even integer in [2, MAX_SIDE].

    ``mp4v`` stores 4:2:0 chroma (one sample per 2 x 2 pixels), so OpenCV
    silently crops an odd side by one pixel; such sizes are refused instead.
    """
    side = _check_side(name, v)
    if side % 2:
        raise ValueError(f"{name} must be an even number of pixels in [2, {MAX_SIDE}] for the mp4v codec "
                         f"(4:2:0 chroma), got {v!r}")
    return side


def render_video(path: str | os.PathLike, frames: Sequence[np.ndarray], fps: float) -> str:
    """Write RGB ``frames`` (all the same (H, W, 3) uint8 shape) as an MP4 (``mp4v``); returns ``path``.

    H and W must be even (:func:`check_video_side`); ``fps`` in (0, MAX_FPS].
    The file is written atomically (:func:`mjsim.outputs.atomic_path`) and its
    first frame decoded back, so a video of another size than asked is an error.
    """
    fps = float(fps)
    if not math.isfinite(fps) or not 0 < fps <= MAX_FPS:
        raise ValueError(f"fps must be a positive number <= {MAX_FPS:g}, got {fps!r}")
    if len(frames) == 0:
        raise ValueError("frames must hold at least one image")
    shape = np.asarray(frames[0]).shape
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"frames must be (H, W, 3) RGB images, got shape {shape}")
    h, w = shape[:2]
    check_video_side("frame width", w)
    check_video_side("frame height", h)
    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    with atomic_path(path) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise full_disk_error(path) or RuntimeError(f"OpenCV could not open {path!r} for writing an mp4v video")
        try:
            for i, f in enumerate(frames):
                f = np.asarray(f)
                if f.shape != shape:
                    raise ValueError(f"frame {i} has shape {f.shape}, frame 0 has {shape}")
                writer.write(cv2.cvtColor(f.astype(np.uint8, copy=False), cv2.COLOR_RGB2BGR))
        finally:
            writer.release()
        cap = cv2.VideoCapture(str(tmp))
        ok, first = cap.read()
        cap.release()
        if not ok or first.shape != shape:
            # OpenCV writes nothing, silently, on a full disk: say so rather than blame the codec.
            got = "nothing" if not ok else f"{first.shape[1]} x {first.shape[0]}"
            raise full_disk_error(path) or RuntimeError(f"{path!r}: asked for {w} x {h} frames, the video "
                                                        f"decodes to {got}")
    return path
