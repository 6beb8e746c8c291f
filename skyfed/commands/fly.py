"""Fly the 20-UAV paper fleet for one episode on both backends and summarise.

Random atomic actions (seeded) over random paper cities, 150 slots of 1 s.

    python scripts/fly.py --out out/fly

Arguments and --out are checked before any flight (exit status 2, one line
naming the flag); summary.json is strict JSON, written with manifest.json when
the run finishes. An --out holding an earlier run needs --overwrite.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mjsim.actions import N_ACTIONS
from mjsim.checks import integer
from mjsim.city import City
from mjsim.fleet import UavSpec
from mjsim.sim import BACKENDS, FleetSim
from mjsim.wind import WindConfig
from skyfed import cli

#: Every file a run writes in --out (besides manifest.json).
OUTPUTS = ("summary.json",)


@dataclass
class Args(cli.FleetFlags):
    out: Path = Path("out/fly")
    """Folder for summary.json."""
    slots: int = 150
    """Slots of 1 s to fly (>= 1)."""
    wind: WindConfig = field(default_factory=WindConfig)
    """The wind over every area on both backends (train.py's --wind.*); default still air."""
    uavs_per_area: int = 1
    """UAVs flying each area (UAV j flies area j // K; 1: the paper's, one each); on MuJoCo they can collide."""
    area_size: float = 500.0
    """Side of each area, m (the paper: 500)."""


def check_args(args: Args) -> list[UavSpec]:
    """Every argument, before any work: a bad one exits 2 naming its flag. Returns the fleet."""
    specs = args.checked_fleet()
    with cli.arguments():
        integer("--slots", args.slots, minimum=1)
        k = cli.check_uavs_per_area(args.uavs_per_area, len(specs))
        cli.check_area_size(args.area_size)
        cli.check_area_starts(specs, k)
    return specs


def fly(backend: str, args: Args, specs: list[UavSpec]) -> dict:
    rng = np.random.default_rng(args.seed)
    cities = [City.random(rng, size=args.area_size) for _ in range(len(specs) // args.uavs_per_area)]
    sim = FleetSim(specs, cities, backend=backend, wind=args.wind, uavs_per_area=args.uavs_per_area)
    state = sim.reset(args.seed)
    actions = rng.integers(0, N_ACTIONS, size=(args.slots, sim.n))
    energy = np.zeros(sim.n)
    distance = np.zeros(sim.n)
    violations = np.zeros(sim.n, int)
    speed = []
    prev = state.position.copy()
    t0 = time.perf_counter()
    for a in cli.progress(actions, desc=f"{backend:>9}", unit="slot"):
        state = sim.step(a)
        energy += state.energy
        distance += np.linalg.norm(state.position - prev, axis=1)
        violations += state.violated
        speed.append(np.linalg.norm(state.velocity, axis=1))
        prev = state.position.copy()
    wall = time.perf_counter() - t0
    return {
        "backend": backend,
        "slots": args.slots,
        "wall_s": wall,
        "uav_slots_per_s": sim.n * args.slots / wall,
        "energy_kj_mean": float(energy.mean() / 1e3),
        "mean_power_w": float(energy.mean() / args.slots),
        "distance_m_mean": float(distance.mean()),
        "mean_speed_mps": float(np.mean(speed)),
        "violations_total": int(violations.sum()),
        "per_uav_energy_kj": (energy / 1e3).round(3).tolist(),
    }


def main(args: Args) -> dict:
    specs = check_args(args)
    run = cli.prepare_out(args, OUTPUTS, "fly.py")
    summary = {b: fly(b, args, specs) for b in BACKENDS}
    run.write_json("summary.json", summary)
    run.finish()
    keys = ["wall_s", "uav_slots_per_s", "energy_kj_mean", "mean_power_w", "distance_m_mean",
            "mean_speed_mps", "violations_total"]
    print(f"{'':>18}" + "".join(f"{b:>12}" for b in BACKENDS))
    for k in keys:
        print(f"{k:>18}" + "".join(f"{summary[b][k]:>12.4g}" for b in BACKENDS))
    print(f"written: {args.out / 'summary.json'}")
    return summary
