"""Speed benchmarks. Each reports ratios against a baseline measured in the
same run, since the machine is shared and noisy.

    python scripts/bench.py physics [--quick] --json
"""

from __future__ import annotations

import os

# One core: the targets are per core, and small arrays gain nothing from threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
# mujoco is imported below before mjsim, and picks its GL backend at import.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

from mjsim.city import random_cities  # noqa: E402
from mjsim.fleet import paper_fleet  # noqa: E402
from mjsim.sim import FleetSim  # noqa: E402


def _paper_world(n: int, seed: int):
    return paper_fleet(n), random_cities(seed, n)


def _time_slots(sim: FleetSim, actions: np.ndarray) -> float:
    t0 = time.perf_counter()
    for a in actions:
        sim.step(a)
    return time.perf_counter() - t0


def _record_states(sim: FleetSim, actions: np.ndarray, seed: int) -> list:
    """Slot-start states of a run (qpos, qvel, ctrl), for the bare-step replay."""
    sim.reset(seed)
    states = []
    for a in actions:
        d = sim.data
        states.append((d.qpos.copy(), d.qvel.copy(), d.ctrl.copy()))
        sim.step(a)
    return states


def _time_bare(model, data, states: list, steps_per_slot: int) -> float:
    """A bare mj_step loop over the same physics steps: every slot starts from
    the state the full run had there, with its rotor commands held, so both
    pay the same contact and collision cost (three array copies per slot)."""
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for q, v, c in states:
        data.qpos[:] = q
        data.qvel[:] = v
        data.ctrl[:] = c
        for _ in range(steps_per_slot):
            step(model, data)
    return time.perf_counter() - t0


def _mujoco_timing(specs, cities, actions, seed: int, repeats: int, actuation: str) -> tuple[float, float, int]:
    """Best (full slot loop, bare mj_step replay) times of one actuation, and steps per slot."""
    sim = FleetSim(specs, cities, backend="mujoco", actuation=actuation)
    sim.reset(seed)
    _time_slots(sim, actions[:3])  # compile kernels, warm caches
    steps_per_slot = sim.n_ticks * sim.decimation
    states = _record_states(sim, actions, seed)
    bare_data = mujoco.MjData(sim.model)
    full, bare = [], []
    for _ in range(repeats):  # interleave so that both see the same machine load
        sim.reset(seed)
        full.append(_time_slots(sim, actions))
        bare.append(_time_bare(sim.model, bare_data, states, steps_per_slot))
    return min(full), min(bare), steps_per_slot


def physics(quick: bool = False, json_out: bool = False, n_uavs: int = 20, seed: int = 0) -> dict:
    """Fleet physics: MuJoCo backend slot cost vs a bare mj_step loop, and the kinematic backend.

    The headline keys use the default wrench actuation; ``rotors_*`` keys time
    the same slots with one site actuator per rotor.

    Args:
        quick: fewer slots (a smoke run).
        json_out: print only the JSON result.
        n_uavs: fleet size (paper fleet, random paper cities).
        seed: seed of the cities and the random actions.
    """
    slots = 30 if quick else 150
    repeats = 2 if quick else 3
    specs, cities = _paper_world(n_uavs, seed)
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 17, size=(slots, n_uavs))
    t_full, t_bare, steps_per_slot = _mujoco_timing(specs, cities, actions, seed, repeats, "wrench")
    r_full, r_bare, _ = _mujoco_timing(specs, cities, actions, seed, repeats, "rotors")
    kin = FleetSim(specs, cities, backend="kinematic")
    kin_slots = slots * 20
    kin_actions = rng.integers(0, 17, size=(kin_slots, n_uavs))
    kin.reset(seed)
    t_kin = min(_time_slots(kin, kin_actions) for _ in range(repeats))
    per_s = n_uavs * slots
    result = {
        "benchmark": "physics",
        "n_uavs": n_uavs,
        "slots": slots,
        "physics_steps_per_slot": steps_per_slot,
        "uav_slots_per_s": per_s / t_full,
        "bare_mj_step_uav_slots_per_s": per_s / t_bare,
        "overhead_ratio": t_full / t_bare,
        "kinematic_uav_slots_per_s": n_uavs * kin_slots / t_kin,
        "mj_step_us": 1e6 * t_bare / (slots * steps_per_slot),
        "rotors_uav_slots_per_s": per_s / r_full,
        "rotors_overhead_ratio": r_full / r_bare,
        "rotors_mj_step_us": 1e6 * r_bare / (slots * steps_per_slot),
    }
    _report(result, json_out)
    return result


def env(quick: bool = False, json_out: bool = False, n_uavs: int = 20, seed: int = 0) -> dict:
    """Full FleetEnv step (physics + MEC + observation) vs the physics alone.

    Args:
        quick: fewer slots (a smoke run).
        json_out: print only the JSON result.
        n_uavs: fleet size (paper fleet, random paper cities).
        seed: seed of the cities, the UEs and the random actions.
    """
    from mjsim.env import FleetEnv

    slots = 30 if quick else 150
    repeats = 2 if quick else 3
    result = {"benchmark": "env", "n_uavs": n_uavs, "slots": slots}
    for backend in ("mujoco", "kinematic"):
        specs, cities = _paper_world(n_uavs, seed)
        fleet_env = FleetEnv(specs, backend=backend, seed=seed, cities=cities, horizon=slots)
        physics_only = FleetSim(specs, cities, backend=backend)
        actions = np.random.default_rng(seed).integers(0, 17, size=(slots, n_uavs))
        t_env, t_phys = [], []
        for r in range(repeats + 1):  # the first round warms up
            fleet_env.reset(seed=seed)
            t0 = time.perf_counter()
            for a in actions:
                fleet_env.step(a)
            te = time.perf_counter() - t0
            physics_only.reset(seed)
            tp = _time_slots(physics_only, actions)
            if r:
                t_env.append(te)
                t_phys.append(tp)
        te, tp = min(t_env), min(t_phys)
        key = "" if backend == "mujoco" else "kinematic_"
        result[f"{key}uav_slots_per_s"] = n_uavs * slots / te
        result[f"{key}mec_overhead"] = (te - tp) / tp
        result[f"{key}mec_ms_per_slot"] = 1e3 * (te - tp) / slots
    _report(result, json_out)
    return result


def render(quick: bool = False, json_out: bool = False, seed: int = 0) -> dict:
    """Off-screen frames of one area at 640 x 480: chase camera, 100 UEs, rays, circles, HUD.

    Args:
        quick: fewer frames (a smoke run).
        json_out: print only the JSON result.
        seed: seed of the city and the UEs.
    """
    from mjsim.env import FleetEnv
    from mjsim.render import FleetRenderer, RenderFrame

    frames = 15 if quick else 60
    specs, cities = _paper_world(1, seed)
    env = FleetEnv(specs, backend="kinematic", seed=seed, cities=cities)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    states = []
    for _ in range(frames):
        env.step(rng.integers(0, 17, size=1))
        states.append(RenderFrame.from_sim(env.state, env.mec, hud={"slot": len(states), "eta": 1.0}))
    renderer = FleetRenderer(specs, cities, 640, 480)
    for f in states[:3]:
        renderer.render(0, f)  # warm-up: context, shaders
    # Baseline in the same run: the same camera and poses, nothing drawn on top.
    bare = [RenderFrame(uav_xy=f.uav_xy, altitude=f.altitude, uav_vel=f.uav_vel) for f in states]
    best, best_bare = np.inf, np.inf
    for _ in range(2 if quick else 3):
        for batch, store in ((states, "full"), (bare, "bare")):
            t0 = time.perf_counter()
            for f in batch:
                renderer.render(0, f)
            dt = time.perf_counter() - t0
            if store == "full":
                best = min(best, dt)
            else:
                best_bare = min(best_bare, dt)
    renderer.close()
    result = {"benchmark": "render", "width": 640, "height": 480, "frames": frames,
              "frames_per_s": frames / best, "ms_per_frame": 1e3 * best / frames,
              "bare_frames_per_s": frames / best_bare, "decoration_cost_ratio": best / best_bare,
              "mujoco_gl": os.environ.get("MUJOCO_GL", "")}
    _report(result, json_out)
    return result


def _report(result: dict, json_out: bool) -> None:
    if json_out:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>32}: {v:.4g}" if isinstance(v, float) else f"{k:>32}: {v}")


BENCHMARKS = {"physics": physics, "env": env, "render": render}


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    # Accept the documented spelling "--json" for the json_out flag.
    argv = ["--json-out" if a == "--json" else a for a in argv]
    if not argv or argv[0] not in BENCHMARKS:
        valid = ", ".join(BENCHMARKS)
        raise SystemExit(f"usage: bench.py {{{valid}}} [--quick] [--json]; got {argv[:1] or 'nothing'}")
    tyro.cli(BENCHMARKS[argv[0]], args=argv[1:])


if __name__ == "__main__":
    main()
