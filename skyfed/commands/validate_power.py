"""The rotor power model (eq. 7) against simulated flight, and the energy account.

Three parts, each saying what it can and cannot show:

1. Steady level flight at 0, 2, ..., 20 m/s for every UAV of the paper fleet.
   The MuJoCo backend's power is momentum and blade-element theory fed the
   *simulated* thrust, tilt, inflow and fluid drag; eq. (7) is the same
   theory in closed form at the flown speed. Their agreement is a
   consistency check of the implementation (both would shift together with a
   wrong induced-power factor). The independent parts are MuJoCo's: the drag
   of its fluid model against eq. (7)'s parasite term, and the thrust it takes
   to hold the flight.
2. A transient run of random atomic actions in random cities: the gap
   between eq. (7) and the measured power while manoeuvring, the energy
   balance (thrust work = drag work + change of kinetic and potential energy,
   from MuJoCo's own forces and states), the peak horizontal acceleration
   over alpha_c, and how often rotors are in the vortex-ring band where
   momentum theory does not hold.
3. The speed within one slot for the largest action (slot_profile.png).
4. With ``--wind-speeds``: the fleet flying a fixed ground velocity in steady
   winds of those speeds from every ``--wind-directions`` angle, and in the
   same winds with Dryden turbulence: the simulated power against eq. (7) at
   the velocity through the air (wind_validation.png).

    python scripts/validate_power.py --out out/power
    python scripts/validate_power.py --wind-speeds 0 2 4 6 8 10 12 --out out/power-wind

summary.json, power_validation.png and slot_profile.png land in --out; an
--out holding an earlier run needs --overwrite.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mjsim import actions as act
from mjsim import checks, outputs, power
from mjsim.actions import N_ACTIONS
from mjsim.city import City, random_cities
from mjsim.outputs import dumps_json
from mjsim.sim import POWER_TERMS, FleetSim
from mjsim.wind import WindConfig
from skyfed import cli

OUTPUTS = ("summary.json", "power_validation.png", "slot_profile.png")


@dataclass
class Args(cli.FleetFlags):
    out: Path = Path("out/power")
    """Folder for summary.json, power_validation.png and slot_profile.png."""
    max_speed: float = 20.0
    """Top of the steady-speed sweep, m/s (at most the fleet's V_max, 20)."""
    speed_step: float = 2.0
    """Spacing of the steady-speed sweep, m/s."""
    settle_slots: int = 4
    """Slots held at the target speed before measuring."""
    measure_slots: int = 3
    """Slots averaged for each steady-state point."""
    transient_slots: int = 150
    """Slots of random atomic actions for the transient comparison."""
    wind_speeds: tuple[float, ...] = ()
    """Steady wind speeds (m/s) of the wind validation (part 4; none: skipped)."""
    wind_directions: tuple[float, ...] = (0.0, 90.0, 180.0)
    """Where those winds blow from, degrees (0: from +x, a head wind for the +x flight)."""
    wind_ground_speed: float = 8.0
    """Ground speed (m/s, along +x) the fleet holds in the wind validation."""
    wind_turbulence: float = 1.0
    """Dryden intensity scale of the turbulent rerun of each wind (0: none)."""


def outputs_of(args: Args) -> tuple[str, ...]:
    """The files a run writes in --out (besides manifest.json)."""
    return OUTPUTS + (("wind_validation.png",) if args.wind_speeds else ())


def flight_power(state) -> np.ndarray:
    return sum(state.power_terms[k] for k in POWER_TERMS)


def hold(sim, target: np.ndarray, settle_slots: int) -> None:
    """Accelerate to the velocity ``target`` (U, 2) in steps of at most 4 m/s per slot, then hold it for
    ``settle_slots`` slots (the state a steady measurement starts from)."""
    n_ramp = int(np.ceil(np.abs(target).max() / 4.0))
    for r in range(1, n_ramp + 1):
        sim.step_velocity(target * r / n_ramp)
    for _ in range(settle_slots):
        sim.step_velocity(target)


def steady_sweep(args: Args, specs) -> dict:
    # A large empty area so that the fastest sweep never reaches a border.
    size = 3000.0
    cities = [City(size=size, start=(200.0, size / 2)) for _ in specs]
    sim = FleetSim(specs, cities, backend="mujoco")
    phys = sim.power_params  # the MuJoCo backend's airframe constants
    speeds = np.arange(0.0, args.max_speed + 1e-9, args.speed_step)
    shape = (len(speeds), sim.n)
    measured, flown, analytic = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    drag_sim, drag_eq7 = np.zeros(shape), np.zeros(shape)
    for i, v in enumerate(cli.progress(speeds, desc="steady flight", unit="speed")):
        sim.reset(args.seed)
        target = np.tile([v, 0.0], (sim.n, 1))
        hold(sim, target, args.settle_slots)
        p, s, d = [], [], []
        for _ in range(args.measure_slots):
            state = sim.step_velocity(target)
            p.append(flight_power(state))
            s.append(np.linalg.norm(sim.tick_velocity()[..., :2], axis=-1).mean(axis=0))
            d.append(state.power_terms["parasite"])
        measured[i], flown[i], drag_sim[i] = np.mean(p, axis=0), np.mean(s, axis=0), np.mean(d, axis=0)
        analytic[i] = power.propulsion_power(flown[i], params=phys)
        drag_eq7[i] = 0.5 * phys.air_density * phys.drag_area * flown[i] ** 3
    return {"speeds": speeds, "measured": measured, "flown": flown, "analytic": analytic,
            "drag_sim": drag_sim, "drag_eq7": drag_eq7}


def transient_run(args: Args, specs) -> dict:
    sim = FleetSim(specs, random_cities(args.seed, len(specs)), backend="mujoco")
    phys = sim.power_params
    rng = np.random.default_rng(args.seed)
    sim.reset(args.seed)
    errors, ok, closure, peak, vortex = [], [], [], [], []
    for _ in cli.progress(range(args.transient_slots), desc="random actions", unit="slot"):
        state = sim.step(rng.integers(0, N_ACTIONS, size=sim.n))
        speed = np.linalg.norm(sim.tick_velocity()[..., :2], axis=-1)  # (ticks, U)
        model = power.propulsion_power(speed, params=phys).mean(axis=0)
        errors.append(np.abs(flight_power(state) - model) / model)
        acc = state.energy_account
        closure.append(acc["thrust_work"] + acc["drag_work"] - acc["mechanical_change"])
        ok.append(~state.violated)
        peak.append(state.peak_accel / sim.max_accel)
        vortex.append(state.vortex_ring)
    return {"errors": np.array(errors), "valid": np.array(ok), "closure": np.array(closure),
            "peak": np.array(peak), "vortex_ring": np.array(vortex)}


def wind_case(args: Args, specs, speed: float, direction: float, turbulence: float) -> dict:
    """The fleet holding ``wind_ground_speed`` along +x in one wind: measured flight power and eq. (7) at
    every control tick's airspeed, averaged over the measured slots (per UAV)."""
    size = 3000.0
    cities = [City(size=size, start=(200.0, size / 2)) for _ in specs]
    wind = WindConfig(speed=speed, direction=direction, turbulence=turbulence)
    sim = FleetSim(specs, cities, backend="mujoco", wind=wind)
    phys = sim.power_params
    sim.reset(args.seed)
    target = np.tile([args.wind_ground_speed, 0.0], (sim.n, 1))
    hold(sim, target, args.settle_slots)
    measured, model, airspeed, ground = [], [], [], []
    for _ in range(args.measure_slots):
        state = sim.step_velocity(target)
        air = np.linalg.norm(sim.tick_air_velocity()[..., :2], axis=-1)  # (ticks, U)
        measured.append(flight_power(state))
        model.append(power.propulsion_power(air, params=phys).mean(axis=0))
        airspeed.append(air.mean(axis=0))
        ground.append(np.linalg.norm(state.mean_velocity, axis=1))
    m, a = np.mean(measured, axis=0), np.mean(model, axis=0)
    return {"speed": speed, "direction": direction, "turbulence": turbulence, "measured": m, "eq7": a,
            "airspeed": np.mean(airspeed, axis=0), "ground_speed": np.mean(ground, axis=0),
            "relative_error": np.abs(m - a) / a, "signed_error": (m - a) / a}


def wind_sweep(args: Args, specs) -> list[dict]:
    """Every wind of part 4, steady and turbulent."""
    cases = [(s, d, k) for k in sorted({0.0, float(args.wind_turbulence)}) for d in args.wind_directions
             for s in args.wind_speeds]
    return [wind_case(args, specs, s, d, k) for s, d, k in cli.progress(cases, desc="wind", unit="case")]


def plot_wind(path: Path, cases: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
    turbulences = sorted({c["turbulence"] for c in cases})
    directions = sorted({c["direction"] for c in cases})
    cmap = plt.get_cmap("tab10")
    for i, d in enumerate(directions):
        for k in turbulences:
            mine = sorted((c for c in cases if c["direction"] == d and c["turbulence"] == k), key=lambda c: c["speed"])
            style = dict(color=cmap(i), ls="-" if k == 0 else "--", marker="o" if k == 0 else "x", ms=4)
            label = f"from {d:g} deg" + ("" if k == 0 else f", turbulence x{k:g}")
            ax.plot([c["speed"] for c in mine], [c["measured"][0] for c in mine], label=label, **style)
            ax2.plot([c["speed"] for c in mine], [100 * c["relative_error"].max() for c in mine], label=label, **style)
    ax.set(xlabel="wind speed (m/s)", ylabel="flight power, UAV 1 (W)",
           title="holding 8 m/s over the ground (+x) in wind: simulated power")
    ax2.axhspan(0, 2, color="0.9", zorder=0)
    ax2.set(xlabel="wind speed (m/s)", ylabel="|simulated - eq. (7) at the airspeed| (%), worst UAV",
            title="against eq. (7) at each control tick's airspeed")
    ax.legend(fontsize=7)
    fig.tight_layout()
    outputs.write_figure(path, fig, dpi=110)


def slot_profile(specs) -> dict:
    """Speed within a slot, per control tick, for the largest action: UAV
    with the largest alpha_c, from rest, then reversing at V_max."""
    spec = max(specs, key=lambda s: s.max_accel)
    sim = FleetSim([spec], [City(size=3000.0, start=(1500.0, 1500.0))], backend="mujoco")
    state = sim.reset(0)
    plan = [9, 9, 9, 13]  # full +x from rest, into V_max, then full -x
    t, v, target = [], [], []
    for k, a in enumerate(plan):
        goal = act.clip_speed(state.velocity + act.accelerations(np.array([a]), sim.max_accel), sim.max_speed)
        state = sim.step(np.array([a]))
        vx = sim.tick_velocity()[:, 0, 0]
        t.append(k + np.arange(len(vx)) * sim.dt_ctrl)
        v.append(vx)
        target.append(goal[0, 0])
    return {"t": np.concatenate(t), "vx": np.concatenate(v), "target": np.array(target),
            "alpha": spec.max_accel, "cap": sim.profile.accel_cap, "uav": specs.index(spec) + 1}


def plot_sweep(path: Path, sweep: dict, specs) -> None:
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
           title="eq. (7), physical constants (lines) vs the same theory\nfed MuJoCo's thrust, tilt and drag (dots)")
    ax2.axhline(0, color="k", lw=0.5)
    ax2.axhspan(-2, 2, color="0.9", zorder=0)
    ax2.set(xlabel="commanded speed (m/s)", ylabel="simulated - analytic (%)",
            title="steady level flight, relative difference (consistency check)")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(1, n))
    fig.colorbar(sm, ax=ax2, label="UAV j (disc area 0.5 + 0.03 j m$^2$)")
    fig.tight_layout()
    outputs.write_figure(path, fig, dpi=110)


def plot_profile(path: Path, prof: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    t, vx = prof["t"], prof["vx"]
    ax.plot(t, vx, lw=1.5, label="flown (every control tick)")
    n = len(prof["target"])
    ax.step(np.arange(n + 1), np.concatenate([prof["target"][:1], prof["target"]]), where="pre", ls="--",
            color="k", lw=1, label="the slot's target V(t) + a dt (clipped at V_max)")
    ax.plot(np.arange(1, n + 1), prof["target"], "ko", ms=4)
    ax.set(xlabel="time (s, slots of 1 s)", ylabel="v_x (m/s)",
           title=f"UAV {prof['uav']}: full action +x x3, then -x (alpha_c {prof['alpha']:g} m/s$^2$)")
    ax.legend(fontsize=8)
    a = np.diff(vx) / np.diff(t)
    ax2.plot(0.5 * (t[1:] + t[:-1]), a / prof["alpha"], lw=1.2)
    for y in (1.0, -1.0):
        ax2.axhline(y, color="0.5", lw=0.8, ls=":")
    for y in (1.3, -1.3):
        ax2.axhline(y, color="r", lw=0.8, ls="--")
    ax2.set(xlabel="time (s)", ylabel="a_x / alpha_c", title="horizontal acceleration (dotted: alpha_c, red: 1.3)")
    fig.tight_layout()
    outputs.write_figure(path, fig, dpi=110)


def check_args(args: Args) -> list:
    """Every argument, before any work: a bad one exits 2 naming its flag. Returns the fleet."""
    with cli.arguments():
        checks.in_range("--max-speed", args.max_speed, 0.0, 20.0, low_open=True)
        checks.in_range("--speed-step", args.speed_step, 0.0, args.max_speed, low_open=True)
        for flag in ("settle_slots", "measure_slots", "transient_slots"):
            checks.integer("--" + flag.replace("_", "-"), getattr(args, flag), minimum=1)
        for s in args.wind_speeds:
            checks.in_range("--wind-speeds", s, 0.0, 60.0)
        for d in args.wind_directions:
            checks.in_range("--wind-directions", d, -360.0, 360.0)
        checks.in_range("--wind-ground-speed", args.wind_ground_speed, 0.0, 20.0)
        checks.in_range("--wind-turbulence", args.wind_turbulence, 0.0, 10.0)
    return args.checked_fleet()


def main(args: Args) -> dict:
    warnings.filterwarnings("ignore", module="glfw")
    specs = check_args(args)
    run = cli.prepare_out(args, outputs_of(args), "validate_power.py")
    sweep = steady_sweep(args, specs)
    trans = transient_run(args, specs)
    prof = slot_profile(specs)
    rel = np.abs(sweep["measured"] - sweep["analytic"]) / sweep["analytic"]
    moving = sweep["speeds"] > 0
    drag_rel = np.abs(sweep["drag_sim"][moving] - sweep["drag_eq7"][moving]) / sweep["drag_eq7"][moving]
    ok = trans["valid"]
    worst = np.unravel_index(rel.argmax(), rel.shape)
    summary = {
        "max_relative_error": float(rel.max()),
        "max_relative_error_meaning": "steady level flight: eq. (7) vs the same momentum/blade-element theory fed "
                                      "the simulated thrust, tilt and drag (a consistency check)",
        "parasite_max_relative_error": float(drag_rel.max()),
        "transient_mean_relative_error": float(trans["errors"][ok].mean()),
        "transient_max_relative_error": float(trans["errors"][ok].max()),
        "energy_balance_max_error_j": float(np.abs(trans["closure"][ok]).max()),
        "energy_balance_mean_abs_error_j": float(np.abs(trans["closure"][ok]).mean()),
        "peak_accel_over_alpha_c": float(trans["peak"][ok].max()),
        "peak_accel_over_alpha_c_p99": float(np.percentile(trans["peak"][ok], 99)),
        "vortex_ring_fraction": float(trans["vortex_ring"].mean()),
        "transient_violation_fraction": float(1.0 - ok.mean()),
        "worst_steady_point": {"uav": int(worst[1]) + 1, "speed": float(sweep["speeds"][worst[0]])},
        "speeds": sweep["speeds"].tolist(),
        "measured_power": sweep["measured"].T.round(3).tolist(),
        "analytic_power": sweep["analytic"].T.round(3).tolist(),
        "n_uavs": len(specs),
        "seed": args.seed,
    }
    if args.wind_speeds:
        cases = wind_sweep(args, specs)
        summary["wind"] = [{"speed": c["speed"], "direction": c["direction"], "turbulence": c["turbulence"],
                            "max_relative_error": float(c["relative_error"].max()),
                            "mean_relative_error": float(c["relative_error"].mean()),
                            "mean_signed_relative_error": float(c["signed_error"].mean()),
                            "airspeed_uav1": float(c["airspeed"][0]), "ground_speed_uav1": float(c["ground_speed"][0]),
                            "measured_power_uav1": float(c["measured"][0]), "eq7_power_uav1": float(c["eq7"][0])}
                           for c in cases]
        summary["wind_max_relative_error"] = max(w["max_relative_error"] for w in summary["wind"])
        plot_wind(run.path("wind_validation.png"), cases)
    run.write_json("summary.json", summary)
    plot_sweep(run.path("power_validation.png"), sweep, specs)
    plot_profile(run.path("slot_profile.png"), prof)
    run.finish()
    keys = ("max_relative_error", "parasite_max_relative_error", "transient_mean_relative_error",
            "energy_balance_max_error_j", "peak_accel_over_alpha_c", "vortex_ring_fraction", "worst_steady_point")
    print(dumps_json({k: summary[k] for k in keys}))
    return summary
