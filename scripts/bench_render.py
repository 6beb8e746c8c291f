"""Rendering speed (``bench.py render``): off-screen 640 x 480 frames of one area (chase camera,
100 UEs, rays, circles, HUD) against the same camera and poses with nothing drawn on top."""

from __future__ import annotations

import os

import numpy as np
from bench_common import (
    CLOCKS,
    WARMUP_SLOTS,
    check_common,
    interleave,
    median,
    paper_world,
    plan,
    put_ratio,
    round_sums,
)

from mjsim.actions import N_ACTIONS


def render(*, quick: bool = False, clock: str = "cpu", seed: int = 0, rounds: int | None = None,
           frames: int | None = None) -> dict:
    """Run the render benchmark (the options of ``bench.py render``); returns its result."""
    from mjsim.env import FleetEnv
    from mjsim.render import FleetRenderer, RenderFrame

    check_common(None, seed, rounds, frames, "--frames", clock)
    timer = CLOCKS[clock]
    rounds, m = plan(quick, rounds, frames, 8, 2)
    specs, cities = paper_world(1, seed)
    fleet_env = FleetEnv(specs, backend="kinematic", seed=seed, cities=cities,
                         horizon=max(150, WARMUP_SLOTS + rounds * m))
    fleet_env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(WARMUP_SLOTS + rounds * m):
        fleet_env.step(rng.integers(0, N_ACTIONS, size=1))
        states.append(RenderFrame.from_sim(fleet_env.state, fleet_env.mec, hud={"slot": len(states), "eta": 1.0}))
    # Baseline: the same camera and poses, nothing drawn on top.
    bare = [RenderFrame(uav_xy=f.uav_xy, altitude=f.altitude, uav_vel=f.uav_vel) for f in states]
    renderer = FleetRenderer(specs, cities, 640, 480)

    def draw(batch):
        t0 = timer()
        for f in batch:
            renderer.render(0, f)
        return timer() - t0

    try:
        draw(states[:WARMUP_SLOTS])  # context, shaders
        draw(bare[:WARMUP_SLOTS])
        full, base = interleave(rounds * m, lambda i: draw(states[WARMUP_SLOTS + i:WARMUP_SLOTS + i + 1]),
                                lambda i: draw(bare[WARMUP_SLOTS + i:WARMUP_SLOTS + i + 1]))
        full, base = round_sums(full, rounds), round_sums(base, rounds)
    finally:
        renderer.close()
    result = {"benchmark": "render", "clock": clock, "width": 640, "height": 480, "frames": rounds * m,
              "rounds": rounds, "frames_per_round": m, "frames_per_s": median(m / full),
              "ms_per_frame": median(1e3 * full / m), "bare_frames_per_s": median(m / base)}
    put_ratio(result, "decoration_cost_ratio", full / base)
    result["mujoco_gl"] = os.environ.get("MUJOCO_GL", "")
    return result
