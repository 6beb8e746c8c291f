"""Render one UAV's rollout of a policy: an MP4, and optionally a rerun recording.

    python scripts/render_rollout.py --policy manual --uav 0 --backend mujoco --seed 0 \\
        --width 640 --height 480 --fps 10 --rerun --out out/render

The whole fleet flies the first episode ``evaluate.py`` runs with that seed,
driven by the same loop (``learning.loop.fly_episode``);
UAV ``--uav``'s area is drawn, one frame per 1 s slot, so ``--fps 10`` plays
ten times faster than real time. ``--rerun`` also writes ``rollout.rrd``:
buildings as 3-D boxes, the UAV's trajectory, UEs coloured by backlog, the
rangefinder rays and the metrics as time series (open it with ``rerun
out/render/rollout.rrd``).

Every argument and --out are checked before the rollout (exit status 2, one
line naming the flag): --width and --height must be even (the codec's 4:2:0
chroma; the video has exactly that size, as render.json says), --fps in
(0, 240], --still in [1, --slots]. The files appear, with manifest.json, when
the run finishes; an --out holding an earlier run needs --overwrite, which
also removes that run's rollout.rrd or still.png when this run writes none.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from learning.loop import fly_episode
from mjsim.checks import choice, in_range, integer
from mjsim.constants import RAY_DIRECTIONS
from mjsim.env import FleetEnv
from mjsim.fleet import ALTITUDE, UavSpec, paper_fleet
from mjsim.outputs import dumps_json, full_disk_error
from mjsim.render import CAMERAS, MAX_FPS, FleetRenderer, RenderFrame, backlog_rgba, check_video_side, render_video
from mjsim.sim import BACKENDS
from mjsim.wind import WindConfig
from skyfed import cli
from skyfed.wiring.policies import check_policy, make_policy, observation_options, read_policy_checkpoints

#: Slots per episode: the episode evaluate.py flies by default.
HORIZON = 150
#: Every file a run may write in --out (besides manifest.json).
OUTPUTS = ("rollout.mp4", "rollout.rrd", "still.png", "render.json")


@dataclass
class Args:
    policy: str = "manual"
    """Policy to fly: random, manual, greedy, skill:<name>, or a train.py checkpoint (a .pt file or a run folder)."""
    uav: int = 0
    """Index of the UAV whose area is drawn (0-based)."""
    backend: str = "mujoco"
    """Physics backend: mujoco or kinematic."""
    seed: int = 0
    """Seeds the cities, the UEs and the random policy (as in evaluate.py)."""
    width: int = 640
    """Video width in pixels (even, the codec's 4:2:0 chroma needs it)."""
    height: int = 480
    """Video height in pixels (even)."""
    fps: float = 10.0
    """Playback frame rate of the MP4 (one frame per slot), in (0, 240]."""
    camera: str = "chase"
    """Camera: chase or top."""
    slots: int = 150
    """Slots to fly (at most the episode length)."""
    rerun: bool = False
    """Also write a rerun recording (rollout.rrd)."""
    still: int | None = None
    """Also save the frame of this slot (1 .. --slots) as still.png."""
    out: Path = Path("out/render")
    """Output folder."""
    n_uavs: int = 20
    """UAVs j = 1..n of the paper fleet."""
    overwrite: bool = False
    """Replace the files of an earlier run in --out (refused otherwise)."""
    sample_actions: bool = False
    """Trained agents draw their actions from their policies (seeded), as evaluate.py --sample-actions."""
    wind: WindConfig = field(default_factory=WindConfig)
    """The wind over every area (train.py's --wind.*); default still air."""
    uavs_per_area: int = 1
    """UAVs flying each area, sharing its users (UAV j flies area j // K; 1: the paper's, one each)."""
    ues_per_area: int = 100
    """UEs in each area (the paper: 100)."""
    area_size: float = 500.0
    """Side of each area, m (the paper: 500)."""


def action_label(a: int) -> str:
    if a == 0:
        return "0 (hold)"
    k, level = (a - 1) % 8, "1/2" if a <= 8 else "full"
    return f"{a} ({level} a_c at {45 * k} deg)"


class RerunLog:
    """A rerun recording of one UAV's area (metres, area-local frame)."""

    def __init__(self, path: Path, env: FleetEnv, uav: int):
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream("skyfed_rollout")
        self.rec.save(str(path))
        self.j = uav
        self.cap = env.mec.backlog_cap
        city = env.cities[uav]
        centres = np.concatenate([city.boxes[:, :2], city.heights[:, None] / 2], axis=1)
        half = np.concatenate([city.boxes[:, 2:] / 2, city.heights[:, None] / 2], axis=1)
        self.rec.log("area/buildings", rr.Boxes3D(centers=centres, half_sizes=half,
                                                   colors=[158, 158, 168]), static=True)
        s = city.size
        edge = [[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0], [0, 0, 0]]
        self.rec.log("area/border", rr.LineStrips3D([edge], colors=[200, 200, 200]), static=True)
        self.track: list[list[float]] = []

    def log(self, t: int, env: FleetEnv, state, metrics: dict, reward: float) -> None:
        rr, rec, j = self.rr, self.rec, self.j
        rec.set_time("slot", sequence=t)
        p = [float(state.position[j, 0]), float(state.position[j, 1]), float(state.altitude[j])]
        self.track.append(p)
        rec.log("area/uav", rr.Points3D([p], radii=3.0, colors=[255, 115, 13]))
        rec.log("area/trajectory", rr.LineStrips3D([self.track], colors=[255, 115, 13]))
        ue = env.mec.ue_xy[j]
        colours = (backlog_rgba(env.mec.backlog_bytes[j], self.cap)[:, :3] * 255).astype(np.uint8)
        rec.log("area/ues", rr.Points3D(np.concatenate([ue, np.zeros((len(ue), 1))], axis=1),
                                        colors=colours, radii=2.0))
        rays = RAY_DIRECTIONS * state.obstacle_ranges[j][:, None]
        rec.log("area/rays", rr.Arrows3D(origins=np.tile(p, (len(rays), 1)),
                                         vectors=np.concatenate([rays, np.zeros((len(rays), 1))], axis=1)))
        per = metrics["per_uav"]
        for name in ("eta", "coverage", "waiting_time"):
            rec.log(f"metrics/{name}", rr.Scalars(float(per[name][j])))
        rec.log("metrics/energy_kj", rr.Scalars(float(per["energy_j"][j]) / 1e3))
        rec.log("metrics/reward", rr.Scalars(float(reward)))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()  # closes the file sink before the file is moved into --out
        del self.rec


def check_args(args: Args) -> tuple[list[UavSpec], dict]:
    """Every argument, before any work: a bad one exits 2 naming its flag.

    Returns the fleet and, when --policy is a checkpoint, {label: (state, meta)}: read once and
    checked against this fleet and layout (as evaluate.py checks its checkpoints).
    """
    with cli.arguments():
        check_policy(args.policy)
        choice("--backend", args.backend, BACKENDS)
        choice("--camera", args.camera, CAMERAS)
        integer("--seed", args.seed, minimum=0)
        n = integer("--n-uavs", args.n_uavs, minimum=1)
        integer("--uav", args.uav, minimum=0, maximum=n - 1)
        cli.check_areas(args, n)
        integer("--slots", args.slots, minimum=1, maximum=HORIZON)
        check_video_side("--width", args.width)
        check_video_side("--height", args.height)
        in_range("--fps", args.fps, 0.0, MAX_FPS, low_open=True)
        if args.still is not None:
            integer("--still", args.still, minimum=1, maximum=args.slots)
    fleet = cli.checked("--n-uavs", paper_fleet, args.n_uavs)
    with cli.arguments():
        cli.check_area_starts(fleet, args.uavs_per_area)
        loaded = read_policy_checkpoints([args.policy], len(fleet))
    return fleet, loaded


def main(args: Args) -> dict:
    fleet, loaded = check_args(args)
    run = cli.prepare_out(args, OUTPUTS, "render_rollout.py")
    options = observation_options(loaded[args.policy][1]) if args.policy in loaded else {}
    env = FleetEnv(fleet, backend=args.backend, seed=args.seed, horizon=HORIZON, wind=args.wind,
                   **cli.area_kwargs(args), **options)
    renderer = FleetRenderer(env.specs, env.cities, args.width, args.height, uavs_per_area=env.uavs_per_area)
    policy = make_policy(args.policy, env, args.seed, loaded, sample=args.sample_actions)
    log = RerunLog(run.path("rollout.rrd"), env, args.uav) if args.rerun else None
    frames = []
    j = args.uav
    energy = 0.0
    # evaluate.py's loop (reset with --seed, act, step, observe), shared rather than copied, so SHDRLN's
    # skills end here as they do there (docs/rendering.md).
    slots = fly_episode(policy, env, args.seed, args.slots)
    for t, s in enumerate(cli.progress(slots, total=args.slots, desc=f"render {args.policy}",
                                                   unit="slot"), start=1):
        actions, reward = s.action, s.reward
        state = env.state
        energy += float(state.energy[j])
        m = env.metrics()
        hud = {"slot": f"{t}/{env.horizon}", "policy": args.policy, "action": action_label(int(actions[j])),
               "eta": f"{m['per_uav']['eta'][j]:.2f} KB/J", "coverage": f"{m['per_uav']['coverage'][j]:.2f}",
               "energy": f"{energy / 1e3:.1f} kJ", "speed": f"{np.hypot(*state.velocity[j]):.1f} m/s"}
        quat = env.sim.uav_attitude() if args.backend == "mujoco" else None
        frame = RenderFrame.from_sim(state, env.mec, uav_quat=quat, hud=hud)
        img = renderer.render(j, frame, camera=args.camera)
        frames.append(img)
        if args.still == t:
            import cv2

            if not cv2.imwrite(str(run.path("still.png")), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise (full_disk_error(run.target("still.png"))
                       or RuntimeError(f"OpenCV could not write {run.path('still.png')}"))
        if log is not None:
            log.log(t, env, state, m, float(reward[j]))
    render_video(run.path("rollout.mp4"), frames, args.fps)  # decodes its first frame back: the real size
    if log is not None:
        log.close()
    renderer.close()
    m = env.metrics()["per_uav"]
    height, width = frames[0].shape[:2]
    summary = {"video": str(run.target("rollout.mp4")), "frames": len(frames), "width": width, "height": height,
               "fps": float(args.fps), "rerun": str(run.target("rollout.rrd")) if args.rerun else None,
               "still": str(run.target("still.png")) if args.still is not None else None, "uav": j,
               "altitude": ALTITUDE, "eta": float(m["eta"][j]), "coverage": float(m["coverage"][j])}
    run.write_json("render.json", summary)
    run.finish()
    print(dumps_json(summary))
    return summary

