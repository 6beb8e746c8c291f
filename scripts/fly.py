"""Fly the 20-UAV paper fleet for one episode on both backends and summarise.

Random atomic actions (seeded) over random paper cities, 150 slots of 1 s.

    python scripts/fly.py --out out/fly
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro
from tqdm import tqdm

from mjsim.city import City
from mjsim.fleet import paper_fleet
from mjsim.sim import BACKENDS, FleetSim


@dataclass
class Args:
    out: Path = Path("out/fly")
    """Folder for summary.json."""
    n_uavs: int = 20
    slots: int = 150
    seed: int = 0


def fly(backend: str, args: Args) -> dict:
    rng = np.random.default_rng(args.seed)
    specs = paper_fleet(args.n_uavs)
    cities = [City.random(rng) for _ in specs]
    sim = FleetSim(specs, cities, backend=backend)
    sim.reset(args.seed)
    actions = rng.integers(0, 17, size=(args.slots, sim.n))
    energy = np.zeros(sim.n)
    distance = np.zeros(sim.n)
    violations = np.zeros(sim.n, int)
    speed = []
    prev = sim._pos.copy()
    t0 = time.perf_counter()
    for a in tqdm(actions, desc=f"{backend:>9}", unit="slot"):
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
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {b: fly(b, args) for b in BACKENDS}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    keys = ["wall_s", "uav_slots_per_s", "energy_kj_mean", "mean_power_w", "distance_m_mean",
            "mean_speed_mps", "violations_total"]
    print(f"{'':>18}" + "".join(f"{b:>12}" for b in BACKENDS))
    for k in keys:
        print(f"{k:>18}" + "".join(f"{summary[b][k]:>12.4g}" for b in BACKENDS))
    print(f"written: {args.out / 'summary.json'}")
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
