"""Check the analytic rotor power model (eq. 7) against simulated flight.

For every UAV of the paper fleet, fly steady level flight at 0, 2, ..., 20
m/s in the MuJoCo backend, measure the power from the simulated rotors and
fluid drag, and compare it with eq. (7) evaluated with the same airframe's
"physical" constants at the flown speed. Then fly random action sequences
and report the gap during manoeuvres, where the speed-only model cannot
account for accelerating and tilting.

    python scripts/validate_power.py --out out/power
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro
from tqdm import tqdm

from mjsim import power
from mjsim.city import City
from mjsim.fleet import paper_fleet
from mjsim.sim import POWER_TERMS, FleetSim


@dataclass
class Args:
    out: Path = Path("out/power")
    """Folder for summary.json and power_validation.png."""
    n_uavs: int = 20
    """UAVs j = 1..n of the paper fleet."""
    max_speed: float = 20.0
    """Top of the steady-speed sweep, m/s."""
    speed_step: float = 2.0
    """Spacing of the steady-speed sweep, m/s."""
    settle_slots: int = 4
    """Slots held at the target speed before measuring."""
    measure_slots: int = 3
    """Slots averaged for each steady-state point."""
    transient_slots: int = 150
    """Slots of random atomic actions for the transient comparison."""
    seed: int = 0


def flight_power(state) -> np.ndarray:
    return sum(state.power_terms[k] for k in POWER_TERMS)


def steady_sweep(args: Args, specs) -> dict:
    # A large empty area so that the fastest sweep never reaches a border.
    size = 3000.0
    cities = [City(size=size, start=(200.0, size / 2)) for _ in specs]
    sim = FleetSim(specs, cities, backend="mujoco")
    phys = sim.power_params  # the MuJoCo backend's airframe constants
    speeds = np.arange(0.0, args.max_speed + 1e-9, args.speed_step)
    measured = np.zeros((len(speeds), sim.n))
    flown = np.zeros_like(measured)
    analytic = np.zeros_like(measured)
    for i, v in enumerate(tqdm(speeds, desc="steady flight", unit="speed")):
        sim.reset(args.seed)
        # Accelerate in steps of at most 4 m/s per slot, then settle and measure.
        n_ramp = int(np.ceil(v / 4.0))
        for r in range(1, n_ramp + 1):
            sim.step_velocity(np.tile([v * r / n_ramp, 0.0], (sim.n, 1)))
        target = np.tile([v, 0.0], (sim.n, 1))
        for _ in range(args.settle_slots):
            state = sim.step_velocity(target)
        p, s = [], []
        for _ in range(args.measure_slots):
            state = sim.step_velocity(target)
            p.append(flight_power(state))
            s.append(np.linalg.norm(sim._rec_vel[..., :2], axis=-1).mean(axis=0))
        measured[i] = np.mean(p, axis=0)
        flown[i] = np.mean(s, axis=0)
        analytic[i] = power.propulsion_power(flown[i], params=phys)
    return {"speeds": speeds, "measured": measured, "flown": flown, "analytic": analytic}


def transient_gap(args: Args, specs) -> dict:
    cities = [City() for _ in specs]
    sim = FleetSim(specs, cities, backend="mujoco")
    phys = sim.power_params  # the MuJoCo backend's airframe constants
    rng = np.random.default_rng(args.seed)
    sim.reset(args.seed)
    errors, ok = [], []
    for _ in tqdm(range(args.transient_slots), desc="random actions", unit="slot"):
        state = sim.step(rng.integers(0, 17, size=sim.n))
        speed = np.linalg.norm(sim._rec_vel[..., :2], axis=-1)  # (ticks, U)
        model = power.propulsion_power(speed, params=phys).mean(axis=0)
        meas = flight_power(state)
        errors.append(np.abs(meas - model) / model)
        ok.append(~state.violated)
    errors, ok = np.array(errors), np.array(ok)
    return {"errors": errors, "valid": ok}


def plot(path: Path, sweep: dict, specs) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
    cmap = plt.get_cmap("viridis")
    fine = np.linspace(0, sweep["speeds"][-1], 200)
    n = len(specs)
    for j, s in enumerate(specs):
        colour = cmap(j / max(n - 1, 1))
        phys = power.PowerParams.physical(s.disc_area, s.weight)
        ax.plot(fine, power.propulsion_power(fine, params=phys), color=colour, lw=1)
        ax.plot(sweep["flown"][:, j], sweep["measured"][:, j], "o", ms=3, color=colour)
        rel = 100 * (sweep["measured"][:, j] - sweep["analytic"][:, j]) / sweep["analytic"][:, j]
        ax2.plot(sweep["speeds"], rel, "-o", ms=2, lw=0.8, color=colour)
    ax.set(xlabel="horizontal speed V (m/s)", ylabel="flight power (W)",
           title="eq. (7), physical constants (lines) vs MuJoCo (dots)")
    ax2.axhline(0, color="k", lw=0.5)
    ax2.axhspan(-2, 2, color="0.9", zorder=0)
    ax2.set(xlabel="commanded speed (m/s)", ylabel="simulated - analytic (%)",
            title="steady level flight, relative difference")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(1, n))
    fig.colorbar(sm, ax=ax2, label="UAV j (disc area 0.5 + 0.03 j m$^2$)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def check(args: Args) -> None:
    """Reject arguments that would crash late or write NaN."""
    if not 0 < args.speed_step <= args.max_speed:
        raise SystemExit(f"--speed-step must lie in (0, --max-speed], got {args.speed_step}")
    if not 0 < args.max_speed <= 20.0:
        raise SystemExit(f"--max-speed must lie in (0, 20] m/s (the fleet's V_max), got {args.max_speed}")
    for name in ("settle_slots", "measure_slots", "transient_slots"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")


def main(args: Args) -> dict:
    warnings.filterwarnings("ignore", module="glfw")
    check(args)
    specs = paper_fleet(args.n_uavs)
    args.out.mkdir(parents=True, exist_ok=True)
    sweep = steady_sweep(args, specs)
    trans = transient_gap(args, specs)
    rel = np.abs(sweep["measured"] - sweep["analytic"]) / sweep["analytic"]
    summary = {
        "max_relative_error": float(rel.max()),
        "transient_mean_relative_error": float(trans["errors"][trans["valid"]].mean()),
        "transient_max_relative_error": float(trans["errors"][trans["valid"]].max()),
        "worst_steady_point": {
            "uav": int(np.unravel_index(rel.argmax(), rel.shape)[1]) + 1,
            "speed": float(sweep["speeds"][np.unravel_index(rel.argmax(), rel.shape)[0]]),
        },
        "speeds": sweep["speeds"].tolist(),
        "measured_power": sweep["measured"].T.round(3).tolist(),
        "analytic_power": sweep["analytic"].T.round(3).tolist(),
        "n_uavs": len(specs),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot(args.out / "power_validation.png", sweep, specs)
    print(json.dumps({k: summary[k] for k in ("max_relative_error", "transient_mean_relative_error",
                                             "transient_max_relative_error", "worst_steady_point")}, indent=2))
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
