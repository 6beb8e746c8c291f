"""Render one UAV's rollout of a policy: an MP4, and optionally a rerun recording.

    python scripts/render_rollout.py --policy manual --uav 0 --backend mujoco --seed 0 \\
        --width 640 --height 480 --fps 10 --rerun --out out/render

The whole fleet flies (the same episode ``evaluate.py`` runs with that seed);
UAV ``--uav``'s area is drawn, one frame per 1 s slot, so ``--fps 10`` plays
ten times faster than real time. ``--rerun`` also writes ``rollout.rrd``:
buildings as 3-D boxes, the UAV's trajectory, UEs coloured by backlog, the
rangefinder rays and the metrics as time series (open it with ``rerun
out/render/rollout.rrd``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro
from tqdm import tqdm

from mjsim.constants import RAY_DIRECTIONS
from mjsim.env import FleetEnv
from mjsim.fleet import ALTITUDE, paper_fleet
from mjsim.render import CAMERAS, FleetRenderer, RenderFrame, backlog_rgba, render_video
from policies import check_policy, make_policy


@dataclass
class Args:
    policy: str = "manual"
    """Policy to fly (see scripts/policies.py: random, manual)."""
    uav: int = 0
    """Index of the UAV whose area is drawn (0-based)."""
    backend: str = "mujoco"
    """Physics backend: mujoco or kinematic."""
    seed: int = 0
    """Seeds the cities, the UEs and the random policy (as in evaluate.py)."""
    width: int = 640
    height: int = 480
    fps: float = 10.0
    """Playback frame rate of the MP4 (one frame per slot)."""
    camera: str = "chase"
    """Camera: chase or top."""
    slots: int = 150
    """Slots to fly (at most the episode length)."""
    rerun: bool = False
    """Also write a rerun recording (rollout.rrd)."""
    still: int | None = None
    """Also save the frame of this slot as still.png."""
    out: Path = Path("out/render")
    n_uavs: int = 20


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
        del self.rec


def main(args: Args) -> dict:
    check_policy(args.policy)
    if args.camera not in CAMERAS:
        raise SystemExit(f"unknown camera {args.camera!r}; valid: {', '.join(CAMERAS)}")
    if not 0 <= args.uav < args.n_uavs:
        raise SystemExit(f"--uav must lie in [0, {args.n_uavs}), got {args.uav}")
    if args.fps <= 0:
        raise SystemExit(f"--fps must be positive, got {args.fps}")
    env = FleetEnv(paper_fleet(args.n_uavs), backend=args.backend, seed=args.seed)
    if not 1 <= args.slots <= env.horizon:
        raise SystemExit(f"--slots must lie in [1, {env.horizon}], got {args.slots}")
    renderer = FleetRenderer(env.specs, env.cities, args.width, args.height)  # validates the size
    args.out.mkdir(parents=True, exist_ok=True)
    policy = make_policy(args.policy, env, args.seed)
    obs, _ = env.reset(seed=args.seed)
    policy.reset()
    log = RerunLog(args.out / "rollout.rrd", env, args.uav) if args.rerun else None
    frames = []
    j = args.uav
    energy = 0.0
    for t in tqdm(range(1, args.slots + 1), desc=f"render {args.policy}", unit="slot"):
        actions = policy.act(obs)
        obs, reward, _, _, info = env.step(actions)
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

            cv2.imwrite(str(args.out / "still.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if log is not None:
            log.log(t, env, state, m, float(reward[j]))
    video = render_video(args.out / "rollout.mp4", frames, args.fps)
    if log is not None:
        log.close()
    renderer.close()
    m = env.metrics()["per_uav"]
    summary = {"video": str(video), "frames": len(frames), "width": args.width, "height": args.height,
               "rerun": str(args.out / "rollout.rrd") if args.rerun else None, "uav": j,
               "altitude": ALTITUDE, "eta": float(m["eta"][j]), "coverage": float(m["coverage"][j])}
    (args.out / "render.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
