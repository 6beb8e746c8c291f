"""Evaluate navigation policies on the MEC task: the paper's Table III and Fig. 5.

    python scripts/evaluate.py --policy random manual --backend kinematic --episodes 5 --seed 0 --out out/eval

``--policy`` takes baseline names (random, manual, greedy) and checkpoints of
scripts/train.py (a ``.pt`` file, or a run folder for its latest
checkpoint), mixed as you like; each summary row is keyed by the label as
given. A checkpoint's agent acts greedily (``act(obs, greedy=True)``) and
learns nothing; one made for another fleet size or observation layout is
refused with one line naming the file, before any work.

Writes DIR/summary.json ({policy: {"eta": [mean, std], "waiting_time": [...],
"coverage": [...], "speed": [...] (mean ground speed, m/s), "waiting_time_covered": [...],
"constraints_met": {"cpu_min": fraction of episodes, "waiting_max": ..., "coverage_min": ...}, "per_uav": {...}}}),
DIR/table.csv, DIR/per_uav.csv and
DIR/per_uav.png, and prints the table. Means and standard deviations are over
episodes of the whole fleet. summary.json is strict JSON: a metric that is
undefined (NaN) is null, and an empty cell in the CSVs.

All arguments and DIR are checked before any work (a bad one exits 2 with
one line naming the flag). A DIR holding an earlier run is refused unless
``--overwrite``; the files appear together with DIR/manifest.json when the run
finishes, and a killed run leaves the earlier ones untouched (its partial
summary.json, rewritten after every policy, is in DIR/.partial-PID/).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mjsim import outputs
from mjsim.checks import choice, integer
from mjsim.env import VIOLATIONS, FleetEnv
from mjsim.fleet import UavSpec
from mjsim.sim import BACKENDS
from mjsim.wind import WindConfig
from skyfed import cli
from skyfed.wiring import curves as plot_curves
from skyfed.wiring.episodes import fly_episodes, mean_std
from skyfed.wiring.oracle import OraclePolicy
from skyfed.wiring.policies import POLICIES, check_policy, make_policy, observation_options, read_policy_checkpoints

METRICS = ("eta", "waiting_time", "coverage")
UNITS = {"eta": "KB/J", "waiting_time": "s", "coverage": "", "speed": "m/s"}
COVERED_WAITING = "waiting_time_covered"
"""Eq. (14)'s task time averaged over the covered UEs only, reported beside W_T: eq. (14) counts
every never-covered UE with the whole horizon, so W_T >= (1 - c_T) T, below which most of the
paper's Tables III-IV lie."""
SPEED = "speed"
"""Mean ground speed, m/s: each slot's displacement over Delta t, averaged over slots and UAVs; eq. (7)'s
energy per metre is least at each airframe's own speed, so this says where a policy's energy goes."""
PER_UAV_METRICS = METRICS + (SPEED,)
"""What per_uav.csv and per_uav.png give for each UAV."""
WAITING_MAX_S = 50.0
"""W_T^max of (17h), Table II."""
COVERAGE_MIN = 0.6
"""c_T^min of (17i), Table II."""
CONSTRAINTS = ("cpu_min", "waiting_max", "coverage_min")
"""(17g) f_min <= f_t (f_min = f_max / W_j, Table II gives none), (17h) W_T <= 50 s, (17i) c_T >= 0.6."""
#: The paper's Table III rows of the baselines: (mean, std) of eta, W_T and c_T.
PAPER_TABLE_III_STATS = {"random": ((1.92, 0.135), (59.46, 0.494), (0.50, 0.007)),
                         "manual": ((2.51, 0.133), (40.38, 2.085), (0.89, 0.029))}
#: Their means as the printed table shows them (W_T to 0.1 s).
PAPER_TABLE_III = {name: (eta[0], round(w[0], 1), c[0]) for name, (eta, w, c) in PAPER_TABLE_III_STATS.items()}
#: Every file a run writes in --out (besides manifest.json).
OUTPUTS = ("summary.json", "table.csv", "per_uav.csv", "per_uav.png")


@dataclass
class Args:
    policy: list[str] = field(default_factory=lambda: ["random", "manual"])
    """Policies to evaluate: random, manual, greedy, skill:<name>, or train.py checkpoints (a .pt file or a
    run folder)."""
    backend: str = "kinematic"
    """Physics backend: mujoco or kinematic."""
    episodes: int = 5
    """Episodes per policy."""
    seed: int = 0
    """Seeds the cities, the UEs of every episode and the random policy."""
    out: Path = Path("out/eval")
    """Output folder."""
    n_uavs: int = 20
    """How many UAVs: Table II's j = --first-uav, ..., --first-uav + n - 1."""
    first_uav: int = 1
    """Table II's index of the first UAV (e.g. 21 with --n-uavs 11: airframes j = 21..31, which a fleet trained
    on j = 1..20 never flew; a fleet-shared model flies any of them)."""
    power_model: str | None = None
    """Kinematic backend's eq. (7) constants: paper (default) or physical (as MuJoCo measures)."""
    horizon: int = 150
    """Slots per episode (T)."""
    overwrite: bool = False
    """Replace the files of an earlier run in --out (refused otherwise)."""
    sample_actions: bool = False
    """Trained agents draw their actions from their policies (seeded) instead of taking the
    most likely one; SHDRLN's skills are trained to be executed that way."""
    wind: WindConfig = field(default_factory=WindConfig)
    """The wind over every area (train.py's --wind.*); default still air."""
    uavs_per_area: int = 1
    """UAVs flying each area, sharing its users (UAV j flies area j // K; 1: the paper's, one each)."""
    ues_per_area: int = 100
    """UEs in each area (the paper: 100)."""
    area_size: float = 500.0
    """Side of each area, m (the paper: 500)."""


def run_policy(policy, env: FleetEnv, seed: int, episodes: int, on_slot=None) -> dict:
    """Episodes seed, seed + 1, ... of one policy (each reset replays its seed exactly): the mean and
    std of every metric, the share of episodes meeting each constraint, and the per-UAV means and stds."""
    flown = list(fly_episodes(policy, env, range(seed, seed + episodes), on_slot))
    rows = [episode.fleet_row() for episode in flown]
    out = mean_std(rows, METRICS)
    w = np.array([episode.metrics[COVERED_WAITING] for episode in flown])
    w = w[np.isfinite(w)]  # an episode that covered no UE has no covered waiting time
    out[COVERED_WAITING] = [float(np.mean(w)), float(np.std(w))] if len(w) else [math.nan, math.nan]
    out.update(mean_std(rows, (SPEED,)))
    met = [constraints_met(episode.metrics, env.mec.min_cpu_hz) for episode in flown]
    out["constraints_met"] = {c: float(np.mean([m[c] for m in met])) for c in CONSTRAINTS}
    # Violating slots per UAV and episode, and by cause (the envelope's and the wind's among them).
    out.update(mean_std(rows, ("violations",)))
    # A cause the layout cannot meet (UAV-UAV with one UAV per area) is left out, as before there was one.
    causes = [(k, name) for k, name in enumerate(VIOLATIONS) if k and (name != "uav" or env.uavs_per_area > 1)]
    out["violations_by_cause"] = {name: float(np.mean([e.causes[:, k].mean() for e in flown])) for k, name in causes}
    per_uav = {k: [episode.metrics["per_uav"][k] for episode in flown] for k in METRICS}
    per_uav[SPEED] = [episode.mean_speed for episode in flown]
    out["per_uav"] = {k: np.mean(v, axis=0).round(5).tolist() for k, v in per_uav.items()}
    out["per_uav_std"] = {k: np.std(v, axis=0).round(5).tolist() for k, v in per_uav.items()}
    if isinstance(policy, OraclePolicy):  # it read the simulator beyond the observation: said in every output
        out["privileged"] = True
    return out


#: The columns of table.csv: per policy, every metric's mean and std and the share of episodes meeting
#: each constraint.
TABLE_COLUMNS = (["policy"] + [f"{m}_{s}" for m in (*METRICS, SPEED, COVERED_WAITING) for s in ("mean", "std")]
                 + [f"met_{c}" for c in CONSTRAINTS] + ["violations_mean", "violations_std"])
#: The columns of per_uav.csv: per policy and UAV (Table II's j), the per-UAV means.
PER_UAV_COLUMNS = ["policy", "uav", *PER_UAV_METRICS]


def table_rows(summary: dict) -> list[list]:
    """One row of :data:`TABLE_COLUMNS` per policy of a summary (:func:`run_policy`'s results by name)."""
    return [[name] + [x for m in (*METRICS, SPEED, COVERED_WAITING) for x in r[m]]
            + [r["constraints_met"][c] for c in CONSTRAINTS] + list(r["violations"]) for name, r in summary.items()]


def per_uav_rows(summary: dict, first_uav: int = 1) -> list[list]:
    """One row of :data:`PER_UAV_COLUMNS` per policy and UAV, the UAVs numbered from ``first_uav``."""
    return [[name, first_uav + j] + [r["per_uav"][m][j] for m in PER_UAV_METRICS]
            for name, r in summary.items() for j in range(len(r["per_uav"][PER_UAV_METRICS[0]]))]


def constraints_met(metrics: dict, min_cpu_hz: np.ndarray) -> dict[str, bool]:
    """Whether one episode's fleet meets each of (17g)-(17i) (see :data:`CONSTRAINTS`).

    (17g) holds when no completed task's mean CPU rate F / T_c fell below its UAV's f_min.
    """
    cpu = np.asarray(metrics["per_uav"]["min_task_cpu_hz"])
    return {"cpu_min": bool(np.all(cpu >= np.asarray(min_cpu_hz) * (1 - 1e-9))),
            "waiting_max": bool(metrics["waiting_time"] <= WAITING_MAX_S),
            "coverage_min": bool(metrics["coverage"] >= COVERAGE_MIN)}


def plot(path: Path, summary: dict, backend: str, first_uav: int = 1) -> None:
    """Bars of every per-UAV metric, the x axis Table II's index j (from ``first_uav``)."""
    plt = plot_curves.pyplot()
    fig, axes = plt.subplots(1, len(PER_UAV_METRICS), figsize=(18, 3.8))
    names = list(summary)
    width = 0.8 / len(names)
    for ax, m in zip(axes, PER_UAV_METRICS):
        for i, name in enumerate(names):
            y = np.array(summary[name]["per_uav"][m])
            err = np.array(summary[name]["per_uav_std"][m])
            x = np.arange(first_uav, first_uav + len(y)) + (i - (len(names) - 1) / 2) * width
            ax.bar(x, y, width, yerr=err, label=name, capsize=1.5)
        ax.set(xlabel="UAV j", ylabel=f"{m} ({UNITS[m]})" if UNITS[m] else m)
        ax.set_xticks(range(first_uav, first_uav + len(y), 2))
    axes[0].legend()
    fig.suptitle(f"per-UAV metrics, {backend} backend (mean and std over episodes)")
    fig.tight_layout()
    outputs.write_figure(path, fig, dpi=110)


def cell(x) -> str:
    """A cell of the evaluation's tables: 6 significant digits (:func:`mjsim.outputs.csv_cell`)."""
    return outputs.csv_cell(x, digits=6)


def check_args(args: Args) -> tuple[list[UavSpec], dict]:
    """Every argument, before any work: a bad one exits 2 naming its flag.

    Returns the fleet and the checkpoints named by --policy (label -> (state,
    meta)), each read once and checked against this fleet and layout.
    """
    with cli.arguments():
        if not args.policy:
            raise ValueError(f"--policy needs at least one name; valid: {', '.join(POLICIES)} or a checkpoint path")
        for name in args.policy:
            check_policy(name)
        cli.distinct("--policy", args.policy, args.policy)
        choice("--backend", args.backend, BACKENDS)
        integer("--episodes", args.episodes, minimum=1)
        integer("--seed", args.seed, minimum=0)
        integer("--horizon", args.horizon, minimum=1)
        integer("--n-uavs", args.n_uavs, minimum=1)
        integer("--first-uav", args.first_uav, minimum=1)
        cli.check_power_model(args.backend, args.power_model)
        cli.check_areas(args, args.n_uavs)
    fleet = cli.paper_fleet(args.n_uavs, args.first_uav)
    with cli.arguments():
        cli.check_area_starts(fleet, args.uavs_per_area)
        loaded = read_policy_checkpoints(args.policy, len(fleet))
    return fleet, loaded


def main(args: Args) -> dict:
    fleet, loaded = check_args(args)
    run = cli.prepare_out(args, OUTPUTS, "evaluate.py")
    total = len(args.policy) * args.episodes * args.horizon
    envs: dict[tuple, FleetEnv] = {}

    def env_for(name: str) -> FleetEnv:
        # One env per observation the policies read (the baselines read the paper's); each flies the same
        # cities, users and wind, drawn from the same seeds.
        # The baselines read the env's default observation: every teammate, no wind estimate.
        options = observation_options(loaded[name][1]) if name in loaded else {"teammates": args.uavs_per_area - 1}
        key = (options["teammates"], options.get("observe_wind", False))
        if key not in envs:
            envs[key] = FleetEnv(fleet, backend=args.backend, seed=args.seed, power_model=args.power_model,
                                 horizon=args.horizon, wind=args.wind, **cli.area_kwargs(args), **options)
        return envs[key]

    summary = {}
    with cli.progress(total=total, desc=f"evaluate ({args.backend})", unit="slot") as bar:
        for name in args.policy:
            env = env_for(name)
            policy = make_policy(name, env, args.seed, loaded, sample=args.sample_actions)
            summary[name] = run_policy(policy, env, args.seed, args.episodes, lambda: bar.update(1))
            # Rewritten after every policy, so a crash keeps what was measured (in the staging folder).
            run.write_json("summary.json", summary)
    run.write_csv("table.csv", TABLE_COLUMNS, [[row[0]] + [cell(x) for x in row[1:]] for row in table_rows(summary)])
    run.write_csv("per_uav.csv", PER_UAV_COLUMNS, [row[:2] + [cell(x) for x in row[2:]]
                                                   for row in per_uav_rows(summary, args.first_uav)])
    plot(run.path("per_uav.png"), summary, args.backend, args.first_uav)
    run.finish()
    constants = f", {args.power_model} power constants" if args.power_model else ""
    wind = args.wind
    if not wind.still:
        constants += f", wind {wind.speed:g} m/s from {wind.direction:g} deg (turbulence x{wind.turbulence:g})"
    shared = args.uavs_per_area > 1  # the paper's Table III is of one UAV per area
    if shared:
        constants += f", {args.uavs_per_area} UAVs per area"
    print(f"\n{args.backend} backend{constants}, {args.n_uavs} UAVs (j = {args.first_uav}.."
          f"{args.first_uav + args.n_uavs - 1}), {args.episodes} episodes"
          + ("" if shared else " (paper's Table III in brackets)"))
    shown = {name: name + (" (privileged)" if r.get("privileged") else "") for name, r in summary.items()}
    w = max(8, *map(len, shown.values()))
    print(f"{'policy':>{w}} | {'eta (KB/J)':>18} | {'W_T (s)':>18} | {'c_T':>16} | {'W_T covered':>14} | "
          f"{'met f_min, W_T<=50, c_T>=0.6':>28} | {'speed (m/s)':>12}")
    for name, r in summary.items():
        paper = None if shared else PAPER_TABLE_III.get(name)
        cells = []
        for i, m in enumerate(METRICS):
            ref = f" [{paper[i]:g}]" if paper else ""
            cells.append(f"{r[m][0]:.3g} +- {r[m][1]:.2g}{ref}")
        covered = f"{r[COVERED_WAITING][0]:.3g} +- {r[COVERED_WAITING][1]:.2g}"
        met = ", ".join(f"{r['constraints_met'][c]:.0%}" for c in CONSTRAINTS)
        speed = f"{r[SPEED][0]:.3g} +- {r[SPEED][1]:.2g}"
        print(f"{shown[name]:>{w}} | {cells[0]:>18} | {cells[1]:>18} | {cells[2]:>16} | {covered:>14} | {met:>28} | "
              f"{speed:>12}")
    fractions = oracle_fractions(summary)
    if fractions:
        print("eta as a fraction of the privileged oracle's: "
              + ", ".join(f"{name} {share:.2f}" for name, share in fractions.items()))
    print(f"written: {args.out}/{', '.join(OUTPUTS)}, manifest.json")
    return summary


def oracle_fractions(summary: dict) -> dict[str, float]:
    """Each other policy's mean eta over the oracle's, where the summary holds the oracle (empty otherwise)."""
    if "oracle" not in summary or summary["oracle"]["eta"][0] <= 0:
        return {}
    ref = summary["oracle"]["eta"][0]
    return {name: r["eta"][0] / ref for name, r in summary.items() if name != "oracle"}

