"""Speed benchmarks. Each reports ratios against a baseline measured in the
same run, since the machine is shared and noisy.

    python scripts/bench.py {physics,env,render,scaling,learn,federate,train,flower} [--quick] [--json]

Method: after a warm-up (numba kernels compiled, caches and GL context warm),
candidate and baseline alternate slot by slot (frame by frame) over the same
slots, the candidate first for even slots, so that both see the same content
and the same machine load; the pairs are summed into short rounds of
consecutive slots. Each ratio is the median of the per-round ratios, with its
spread (``<key>_iqr``, ``<key>_min``, ``<key>_max``); each rate is the median
of the per-round rates. Times are this process's CPU time unless ``--clock
wall``.
"""

from __future__ import annotations

import os

# One core: the targets are per core, and small arrays gain nothing from threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
# mujoco is imported below before mjsim, and picks its GL backend at import.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

import gc  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Annotated  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

import cli  # noqa: E402
from mjsim import checks  # noqa: E402
from mjsim.actions import N_ACTIONS  # noqa: E402
from mjsim.city import random_cities  # noqa: E402
from mjsim.fleet import paper_spec  # noqa: E402
from mjsim.sim import BACKENDS, FleetSim  # noqa: E402

ROUNDS, QUICK_ROUNDS = 9, 7
"""Default number of rounds: enough for a median that one disturbed round cannot move far."""
WARMUP_SLOTS = 3
"""Slots (or frames) run before the timed rounds: kernels compiled, caches warm."""
KINEMATIC_SLOT_FACTOR = 20
"""The kinematic backend is about 15x faster: its rounds run this many times more slots."""
JsonFlag = Annotated[bool, tyro.conf.arg(name="json")]
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
"""``cpu``: this process's CPU time, all its threads (immune to time lost to
other processes on a shared machine); ``wall``: elapsed time."""


# ------------------------------------------------------------------ statistics
def median_spread(values) -> dict[str, float]:
    """Median, quartiles (numpy's linear interpolation), IQR, min and max of per-round values."""
    v = np.asarray(values, float)
    if v.ndim != 1 or v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"values must be a non-empty 1-D array of finite numbers, got {values!r}")
    q25, med, q75 = np.percentile(v, [25.0, 50.0, 75.0])
    return {"median": float(med), "q25": float(q25), "q75": float(q75), "iqr": float(q75 - q25),
            "min": float(v.min()), "max": float(v.max())}


def _put_ratio(result: dict, key: str, per_round) -> None:
    """``result[key]`` = the median of the per-round ratios; its spread beside it."""
    s = median_spread(per_round)
    result[key] = s["median"]
    for k in ("iqr", "min", "max"):
        result[f"{key}_{k}"] = s[k]


def _median(values) -> float:
    return median_spread(values)["median"]


def interleave(n_items: int, candidate: Callable[[int], float], baseline: Callable[[int], float]):
    """Seconds of ``candidate(i)`` and ``baseline(i)`` for items (slots or frames)
    i = 0..n_items-1, run alternately, the candidate first for even i: a pair
    spans a few milliseconds, so a change in machine load hits both alike."""
    gc.collect()
    cand, base = np.zeros(n_items), np.zeros(n_items)
    for i in range(n_items):
        if i % 2:
            base[i] = baseline(i)
            cand[i] = candidate(i)
        else:
            cand[i] = candidate(i)
            base[i] = baseline(i)
    return cand, base


def round_sums(item_seconds: np.ndarray, rounds: int) -> np.ndarray:
    """Seconds per round: consecutive items summed in ``rounds`` equal groups."""
    t = np.asarray(item_seconds, float)
    if rounds < 1 or t.size % rounds:
        raise ValueError(f"{t.size} items do not split into {rounds} equal rounds")
    return t.reshape(rounds, -1).sum(axis=1)


# --------------------------------------------------------------------- helpers
def repeated_paper_fleet(n: int) -> list:
    """``n`` UAVs: Table II's fleet of 20, repeated beyond 20 (UAV i has spec
    j = i mod 20 + 1). The same as ``paper_fleet(n)`` up to 20 UAVs; larger
    fleets stay flyable (paper specs beyond j = 20 do not fit the airframe
    template) and their per-UAV costs compare with the 20-UAV figure."""
    return [paper_spec(i % 20 + 1) for i in range(n)]


def _paper_world(n: int, seed: int):
    return repeated_paper_fleet(n), random_cities(seed, n)


def _chunk(r: int, per_round: int, offset: int = 0) -> slice:
    return slice(offset + r * per_round, offset + (r + 1) * per_round)


def _time_slots(sim: FleetSim, actions: np.ndarray, clock: Callable[[], float]) -> float:
    t0 = clock()
    for a in actions:
        sim.step(a)
    return clock() - t0


def _record_states(sim: FleetSim, actions: np.ndarray, seed: int) -> list:
    """Slot-start states of a run (qpos, qvel, ctrl), for the bare-step replay."""
    sim.reset(seed)
    states = []
    for a in actions:
        d = sim.data
        states.append((d.qpos.copy(), d.qvel.copy(), d.ctrl.copy()))
        sim.step(a)
    return states


def _time_bare(model, data, states: list, steps_per_slot: int, clock: Callable[[], float]) -> float:
    """A bare mj_step loop over the same physics steps: every slot starts from
    the state the full run had there, with its rotor commands held, so both
    pay the same contact and collision cost (three array copies per slot)."""
    step = mujoco.mj_step
    t0 = clock()
    for q, v, c in states:
        data.qpos[:] = q
        data.qvel[:] = v
        data.ctrl[:] = c
        for _ in range(steps_per_slot):
            step(model, data)
    return clock() - t0


def _mujoco_rounds(specs, cities, actions, seed: int, rounds: int, actuation: str, clock: Callable[[], float]):
    """Per-round seconds of the full slot loop and of its bare mj_step replay, and steps per slot.

    One run through ``actions``; every slot is followed (or, every other slot,
    preceded) by the bare replay of that same slot; the rounds split the
    slots into equal consecutive groups.
    """
    sim = FleetSim(specs, cities, backend="mujoco", actuation=actuation)
    steps_per_slot = sim.n_ticks * sim.decimation
    # The recording pass is also the warm-up: kernels compiled, caches warm.
    states = _record_states(sim, actions, seed)
    bare_data = mujoco.MjData(sim.model)
    _time_bare(sim.model, bare_data, states[:WARMUP_SLOTS], steps_per_slot, clock)
    sim.reset(seed)
    full, bare = interleave(
        len(actions),
        lambda i: _time_slots(sim, actions[i:i + 1], clock),
        lambda i: _time_bare(sim.model, bare_data, states[i:i + 1], steps_per_slot, clock))
    return round_sums(full, rounds), round_sums(bare, rounds), steps_per_slot


def _plan(quick: bool, rounds: int | None, per_round: int | None, default: int, quick_default: int):
    """Rounds and items per round: as given, else the benchmark's defaults (fewer with --quick)."""
    return rounds or (QUICK_ROUNDS if quick else ROUNDS), per_round or (quick_default if quick else default)


def _check_common(n_uavs: int | None, seed: int, rounds: int | None, per_round: int | None, per_name: str,
                  clock: str) -> None:
    checks.integer("--seed", seed, 0)
    checks.choice("--clock", clock, CLOCKS)
    if rounds is not None:
        checks.integer("--rounds", rounds, 1)
    if per_round is not None:
        checks.integer(per_name, per_round, 1)
    if n_uavs is not None:
        checks.integer("--n-uavs", n_uavs, 1)


# ------------------------------------------------------------------ benchmarks
@dataclass(frozen=True)
class _Options:
    """Options every benchmark takes."""

    quick: bool = False
    """Fewer, shorter rounds (a smoke run)."""
    json_out: JsonFlag = False
    """Print only the JSON result."""
    clock: str = "cpu"
    """cpu (this process's CPU time: robust to other load) or wall (elapsed time)."""
    seed: int = 0
    """Seed of the cities, the UEs and the random actions (>= 0)."""
    rounds: int | None = None
    """Rounds the paired slots (frames) are summed into (default 9, 7 with --quick)."""


@dataclass(frozen=True)
class Physics(_Options):
    """Fleet physics: MuJoCo backend slot cost vs a bare mj_step replay of the
    same slots, and the kinematic backend.

    The headline keys use the default wrench actuation; ``rotors_*`` keys time
    the same slots with one site actuator per rotor.
    """

    n_uavs: int = 20
    """Fleet size (the paper fleet, repeated beyond 20 UAVs; random paper cities)."""
    slots: int | None = None
    """Slots per round (default 16, 4 with --quick)."""

    def check(self) -> None:
        _check_common(self.n_uavs, self.seed, self.rounds, self.slots, "--slots", self.clock)


def physics(args: Physics) -> dict:
    """Run the physics benchmark; returns (and prints) its result."""
    args.check()
    clock = CLOCKS[args.clock]
    rounds, m = _plan(args.quick, args.rounds, args.slots, 16, 4)
    n = args.n_uavs
    specs, cities = _paper_world(n, args.seed)
    rng = np.random.default_rng(args.seed)
    actions = rng.integers(0, N_ACTIONS, size=(rounds * m, n))
    full, bare, steps_per_slot = _mujoco_rounds(specs, cities, actions, args.seed, rounds, "wrench", clock)
    r_full, r_bare, _ = _mujoco_rounds(specs, cities, actions, args.seed, rounds, "rotors", clock)
    kin = FleetSim(specs, cities, backend="kinematic")
    km = m * KINEMATIC_SLOT_FACTOR
    kin_actions = rng.integers(0, N_ACTIONS, size=(WARMUP_SLOTS + rounds * km, n))
    kin.reset(args.seed)
    _time_slots(kin, kin_actions[:WARMUP_SLOTS], clock)
    t_kin = np.array([_time_slots(kin, kin_actions[_chunk(r, km, WARMUP_SLOTS)], clock) for r in range(rounds)])
    uav_slots = n * m  # per round
    result = {
        "benchmark": "physics",
        "clock": args.clock,
        "n_uavs": n,
        "slots": rounds * m,
        "rounds": rounds,
        "slots_per_round": m,
        "physics_steps_per_slot": steps_per_slot,
        "uav_slots_per_s": _median(uav_slots / full),
        "bare_mj_step_uav_slots_per_s": _median(uav_slots / bare),
    }
    _put_ratio(result, "overhead_ratio", full / bare)
    result.update({
        "kinematic_uav_slots_per_s": _median(n * km / t_kin),
        "mj_step_us": _median(1e6 * bare / (m * steps_per_slot)),
        "rotors_uav_slots_per_s": _median(uav_slots / r_full),
    })
    _put_ratio(result, "rotors_overhead_ratio", r_full / r_bare)
    result["rotors_mj_step_us"] = _median(1e6 * r_bare / (m * steps_per_slot))
    _report(result, args.json_out)
    return result


@dataclass(frozen=True)
class Env(_Options):
    """Full FleetEnv step (physics + MEC + observation) vs the physics alone,
    in alternating rounds over the same slots of one episode."""

    n_uavs: int = 20
    """Fleet size (the paper fleet, repeated beyond 20 UAVs; random paper cities)."""
    slots: int | None = None
    """Slots per round (default 16, 4 with --quick)."""

    def check(self) -> None:
        _check_common(self.n_uavs, self.seed, self.rounds, self.slots, "--slots", self.clock)


def _time_ue_walk(fleet_env, clock: Callable[[], float]) -> float:
    """Seconds of one slot's UE walk (MecModel's eq. 9 step) of ``fleet_env``, UAVs where they are."""
    mec, xy = fleet_env.mec, fleet_env.state.position
    t0 = clock()
    mec._move_ues(xy)  # a probe: only the env's own steps are timed after it
    return clock() - t0


def _time_mec_step(mec, xy: np.ndarray, energy: np.ndarray, clock: Callable[[], float]) -> float:
    """Seconds of one ``MecModel.step`` (UE walk, uploads, compute schedule, metrics)."""
    t0 = clock()
    mec.step(xy, energy)
    return clock() - t0


def env(args: Env) -> dict:
    """Run the environment benchmark; returns (and prints) its result."""
    from mjsim.env import FleetEnv

    args.check()
    clock = CLOCKS[args.clock]
    rounds, m = _plan(args.quick, args.rounds, args.slots, 16, 4)
    n, seed = args.n_uavs, args.seed
    total = WARMUP_SLOTS + rounds * m
    result = {"benchmark": "env", "clock": args.clock, "n_uavs": n, "slots": rounds * m, "rounds": rounds,
              "slots_per_round": m}
    for backend in BACKENDS:
        specs, cities = _paper_world(n, seed)
        fleet_env = FleetEnv(specs, backend=backend, seed=seed, cities=cities, horizon=total)
        physics_only = FleetSim(specs, cities, backend=backend)
        actions = np.random.default_rng(seed).integers(0, N_ACTIONS, size=(total, n))
        fleet_env.reset(seed=seed)
        physics_only.reset(seed)

        def run_env(i, actions=actions, fleet_env=fleet_env):
            t0 = clock()
            fleet_env.step(actions[WARMUP_SLOTS + i])
            return clock() - t0

        def run_physics(i, sim=physics_only, a=actions):
            return _time_slots(sim, a[WARMUP_SLOTS + i:WARMUP_SLOTS + i + 1], clock)

        # Warm-up on the episode's first slots; both then go on with the same slots.
        for i in range(-WARMUP_SLOTS, 0):
            run_env(i)
        _time_slots(physics_only, actions[:WARMUP_SLOTS], clock)
        t_env, t_phys = interleave(rounds * m, run_env, run_physics)
        t_env, t_phys = round_sums(t_env, rounds), round_sums(t_phys, rounds)
        key = "" if backend == "mujoco" else "kinematic_"
        result[f"{key}uav_slots_per_s"] = _median(n * m / t_env)
        _put_ratio(result, f"{key}mec_overhead", (t_env - t_phys) / t_phys)
        result[f"{key}mec_ms_per_slot"] = _median(1e3 * (t_env - t_phys) / m)
        if backend == "kinematic":
            from mjsim.mec import MecModel

            # The floors under kinematic_mec_overhead, each in rounds against
            # the same physics slots: eq. (9)'s walk of the U K UEs alone
            # (random directions, building test, links), then the whole MEC
            # model of eqs. (9)-(16) on its own, UAVs held where the env's
            # episode left them.
            mec = MecModel(specs, cities, horizon=rounds * m + 1)
            xy, energy = fleet_env.state.position.copy(), fleet_env.state.energy.copy()
            mec.reset(np.random.default_rng(seed), xy)
            floors = {"kinematic_ue_walk_floor": lambda i, e=fleet_env: _time_ue_walk(e, clock),
                      "kinematic_mec_step_floor": lambda i, mec=mec, xy=xy, e=energy: _time_mec_step(mec, xy, e,
                                                                                                     clock)}
            for name, probe in floors.items():
                t_probe, t_phys = interleave(rounds * m, probe, run_physics)
                _put_ratio(result, name, round_sums(t_probe, rounds) / round_sums(t_phys, rounds))
    _report(result, args.json_out)
    return result


@dataclass(frozen=True)
class Render(_Options):
    """Off-screen frames of one area at 640 x 480 (chase camera, 100 UEs, rays,
    circles, HUD) vs the same camera and poses with nothing drawn on top."""

    frames: int | None = None
    """Frames per round (default 8, 2 with --quick)."""

    def check(self) -> None:
        _check_common(None, self.seed, self.rounds, self.frames, "--frames", self.clock)


def render(args: Render) -> dict:
    """Run the render benchmark; returns (and prints) its result."""
    from mjsim.env import FleetEnv
    from mjsim.render import FleetRenderer, RenderFrame

    args.check()
    clock = CLOCKS[args.clock]
    rounds, m = _plan(args.quick, args.rounds, args.frames, 8, 2)
    specs, cities = _paper_world(1, args.seed)
    fleet_env = FleetEnv(specs, backend="kinematic", seed=args.seed, cities=cities,
                         horizon=max(150, WARMUP_SLOTS + rounds * m))
    fleet_env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    states = []
    for _ in range(WARMUP_SLOTS + rounds * m):
        fleet_env.step(rng.integers(0, N_ACTIONS, size=1))
        states.append(RenderFrame.from_sim(fleet_env.state, fleet_env.mec, hud={"slot": len(states), "eta": 1.0}))
    # Baseline: the same camera and poses, nothing drawn on top.
    bare = [RenderFrame(uav_xy=f.uav_xy, altitude=f.altitude, uav_vel=f.uav_vel) for f in states]
    renderer = FleetRenderer(specs, cities, 640, 480)

    def draw(frames):
        t0 = clock()
        for f in frames:
            renderer.render(0, f)
        return clock() - t0

    try:
        draw(states[:WARMUP_SLOTS])  # context, shaders
        draw(bare[:WARMUP_SLOTS])
        full, base = interleave(rounds * m, lambda i: draw(states[WARMUP_SLOTS + i:WARMUP_SLOTS + i + 1]),
                                lambda i: draw(bare[WARMUP_SLOTS + i:WARMUP_SLOTS + i + 1]))
        full, base = round_sums(full, rounds), round_sums(base, rounds)
    finally:
        renderer.close()
    result = {"benchmark": "render", "clock": args.clock, "width": 640, "height": 480, "frames": rounds * m,
              "rounds": rounds, "frames_per_round": m, "frames_per_s": _median(m / full),
              "ms_per_frame": _median(1e3 * full / m), "bare_frames_per_s": _median(m / base)}
    _put_ratio(result, "decoration_cost_ratio", full / base)
    result["mujoco_gl"] = os.environ.get("MUJOCO_GL", "")
    _report(result, args.json_out)
    return result


@dataclass(frozen=True)
class Scaling(_Options):
    """Cost per UAV-slot against the fleet size: a fleet of each size (the
    paper fleet of 20 repeated, random paper cities) flies the same slots per
    round, in rotating order; each ratio is a size's per-UAV-slot rate over
    the first size's, per round."""

    sizes: tuple[int, ...] = (20, 40, 80)
    """Fleet sizes; the first is the reference."""
    backend: str = "mujoco"
    """Physics backend: mujoco or kinematic."""
    slots: int | None = None
    """Slots per round and fleet (default 6, 2 with --quick; x20 on the kinematic backend)."""

    def check(self) -> None:
        _check_common(None, self.seed, self.rounds, self.slots, "--slots", self.clock)
        checks.choice("--backend", self.backend, BACKENDS)
        if not self.sizes:
            raise ValueError("--sizes must name at least one fleet size")
        if len(set(self.sizes)) != len(self.sizes):
            raise ValueError(f"--sizes must not repeat a size, got {' '.join(map(str, self.sizes))}")
        for s in self.sizes:
            checks.integer("--sizes", s, 1)


def scaling(args: Scaling) -> dict:
    """Run the fleet-size scaling benchmark; returns (and prints) its result."""
    args.check()
    clock = CLOCKS[args.clock]
    rounds, m = _plan(args.quick, args.rounds, args.slots, 6, 2)
    m *= KINEMATIC_SLOT_FACTOR if args.backend == "kinematic" else 1
    sims, actions = [], []
    for n in args.sizes:
        sim = FleetSim(*_paper_world(n, args.seed), backend=args.backend)
        a = np.random.default_rng(args.seed).integers(0, N_ACTIONS, size=(WARMUP_SLOTS + rounds * m, n))
        sim.reset(args.seed)
        _time_slots(sim, a[:WARMUP_SLOTS], clock)
        sims.append(sim)
        actions.append(a)
    k = len(sims)
    seconds = np.zeros((k, rounds * m))
    gc.collect()
    for i in range(rounds * m):
        for j in np.roll(np.arange(k), -i):  # rotate which size goes first
            seconds[j, i] = _time_slots(sims[j], actions[j][WARMUP_SLOTS + i:WARMUP_SLOTS + i + 1], clock)
    rates = np.stack([args.sizes[j] * m / round_sums(seconds[j], rounds) for j in range(k)])
    result = {"benchmark": "scaling", "clock": args.clock, "backend": args.backend, "sizes": list(args.sizes),
              "rounds": rounds, "slots_per_round": m}
    for j, n in enumerate(args.sizes):
        result[f"uav_slots_per_s_{n}"] = _median(rates[j])
    for j, n in enumerate(args.sizes[1:], start=1):
        _put_ratio(result, f"per_uav_slot_ratio_{n}", rates[j] / rates[0])
    _report(result, args.json_out)
    return result


@dataclass(frozen=True)
class Learn:
    """One discrete-SAC update of the fleet (20 agents at paper sizes: batch 128,
    3 x 256, 129 inputs, 17 actions), float32 and bf16 autocast, against the
    same math for 20 separate agents, interleaved rounds (scripts/bench_learn.py)."""

    quick: bool = False
    """Fewer, shorter rounds."""
    json_out: JsonFlag = False
    """Print only the JSON result."""
    n_agents: int = 20
    """Fleet size U."""
    threads: int = 1
    """torch threads (one: CPU-time clock; more: wall clock)."""

    def check(self) -> None:
        checks.integer("--n-agents", self.n_agents, 1)
        checks.integer("--threads", self.threads, 1)


def learn(args: Learn) -> dict:
    """Run the learning-update benchmark."""
    from bench_learn import learn as run

    return run(args.quick, args.json_out, args.n_agents, args.threads)


@dataclass(frozen=True)
class Federate:
    """One DFRL round of 20 UAVs at paper settings, its parts and a FedAvg round,
    and the overhead against one SHDRLN training episode (scripts/bench_federate.py)."""

    quick: bool = False
    """Fewer, shorter rounds."""
    json_out: JsonFlag = False
    """Print only the JSON result."""
    n_agents: int = 20
    """Fleet size U."""
    threads: int = 1
    """torch threads."""
    episode_seconds: float | None = None
    """A measured SHDRLN episode time to divide by (default: 150 SPN updates as a proxy)."""

    def check(self) -> None:
        checks.integer("--n-agents", self.n_agents, 1)
        checks.integer("--threads", self.threads, 1)
        if self.episode_seconds is not None:
            checks.positive("--episode-seconds", self.episode_seconds)


def federate(args: Federate) -> dict:
    """Run the federation benchmark."""
    from bench_federate import federate as run

    return run(args.quick, args.json_out, args.n_agents, args.threads, args.episode_seconds)


@dataclass(frozen=True)
class Train:
    """Seconds per SHDRLN training episode of the fleet, one SPN update per slot,
    on the MuJoCo and the kinematic backend (wall clock; scripts/bench_train.py)."""

    episodes: int = 2
    """Timed episodes per backend, after one warm-up episode."""
    json_out: JsonFlag = False
    """Print only the JSON result."""
    n_uavs: int = 20
    """Fleet size (the paper fleet)."""
    threads: int = 1
    """torch threads."""
    bf16: bool = False
    """bf16 autocast in the SPN update."""

    def check(self) -> None:
        checks.integer("--episodes", self.episodes, 1)
        checks.integer("--n-uavs", self.n_uavs, 1)
        checks.integer("--threads", self.threads, 1)


def train(args: Train) -> dict:
    """Run the training-speed benchmark."""
    from bench_train import train as run

    result = run(args.episodes, args.n_uavs, threads=args.threads, bf16=args.bf16)
    _report(result, args.json_out)
    return result


@dataclass(frozen=True)
class Flower:
    """Seconds per DFRL round of one-UAV nodes: a loopback deployment of the checked-in Flower
    app (SuperLink, SuperNodes, flwr run; scripts/flower_demo.py), against the in-process runtime
    on the same rounds in the same run, or Flower's simulation engine (scripts/bench_flower.py)."""

    nodes: int = 3
    """Nodes, one UAV each."""
    rounds: int = 3
    """Federation rounds."""
    engine: str = "deployment"
    """deployment (processes on loopback) or simulation (Flower's engine in this process)."""
    baseline: str = "none"
    """none, or subprocess: the deployment again with Flower's own isolation, for speedup_vs_subprocess."""
    json_out: JsonFlag = False
    """Print only the JSON result."""

    def check(self) -> None:
        from bench_flower import BASELINES, ENGINES

        checks.integer("--nodes", self.nodes, 2)
        checks.integer("--rounds", self.rounds, 1)
        checks.choice("--engine", self.engine, ENGINES)
        checks.choice("--baseline", self.baseline, BASELINES)


def flower(args: Flower) -> dict:
    """Run the Flower benchmark."""
    from bench_flower import flower as run

    result = run(nodes=args.nodes, rounds=args.rounds, engine=args.engine, baseline=args.baseline)
    _report(result, args.json_out)
    return result


def _report(result: dict, json_out: bool) -> None:
    if json_out:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>32}: {v:.4g}" if isinstance(v, float) else f"{k:>32}: {v}")


BENCHMARKS = {"physics": (Physics, physics), "env": (Env, env), "render": (Render, render),
              "scaling": (Scaling, scaling), "learn": (Learn, learn), "federate": (Federate, federate),
              "train": (Train, train), "flower": (Flower, flower)}


def main(argv: Sequence[str] | None = None) -> dict:
    """Parse the command line, check every argument before any work, run the benchmark."""
    args = tyro.extras.subcommand_cli_from_dict(
        {name: cls for name, (cls, _) in BENCHMARKS.items()}, prog="bench.py",
        description="Speed benchmarks against a baseline measured in the same run.",
        args=None if argv is None else list(argv))
    name = next(k for k, (cls, _) in BENCHMARKS.items() if isinstance(args, cls))
    with cli.arguments():  # one line naming the flag, exit status 2
        args.check()
    return BENCHMARKS[name][1](args)


if __name__ == "__main__":
    main()
