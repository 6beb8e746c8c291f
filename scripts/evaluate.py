"""Evaluate navigation policies on the MEC task: the paper's Table III and Fig. 5.

    python scripts/evaluate.py --policy random manual --backend kinematic --episodes 5 --seed 0 --out out/eval

Writes DIR/summary.json ({policy: {"eta": [mean, std], "waiting_time": [...],
"coverage": [...], "per_uav": {...}}}), DIR/table.csv, DIR/per_uav.csv and
DIR/per_uav.png, and prints the table. Means and standard deviations are over
episodes of the whole fleet.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro
from tqdm import tqdm

from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet
from mjsim.sim import BACKENDS
from policies import check_policy, make_policy

METRICS = ("eta", "waiting_time", "coverage")
UNITS = {"eta": "KB/J", "waiting_time": "s", "coverage": ""}
PAPER_TABLE_III = {"random": (1.92, 59.5, 0.50), "manual": (2.51, 40.4, 0.89)}


@dataclass
class Args:
    policy: list[str] = field(default_factory=lambda: ["random", "manual"])
    """Policies to evaluate (see scripts/policies.py: random, manual)."""
    backend: str = "kinematic"
    """Physics backend: mujoco or kinematic."""
    episodes: int = 5
    """Episodes per policy."""
    seed: int = 0
    """Seeds the cities, the UEs of every episode and the random policy."""
    out: Path = Path("out/eval")
    """Output folder."""
    n_uavs: int = 20
    """UAVs j = 1..n of the paper fleet."""
    power_model: str | None = None
    """Kinematic backend's eq. (7) constants: paper (default) or physical (as MuJoCo measures)."""
    horizon: int = 150
    """Slots per episode (T)."""


def run_policy(name: str, env: FleetEnv, args: Args, bar) -> dict:
    """Episodes seed, seed + 1, ... of one policy (each reset replays its seed exactly)."""
    policy = make_policy(name, env, args.seed)
    fleet = {m: [] for m in METRICS}
    per_uav = {m: [] for m in METRICS}
    for ep in range(args.episodes):
        obs, _ = env.reset(seed=args.seed + ep)
        policy.reset()
        for _ in range(env.horizon):
            obs, _, _, _, _ = env.step(policy.act(obs))
            bar.update(1)
        m = env.metrics()
        for k in METRICS:
            fleet[k].append(m[k])
            per_uav[k].append(m["per_uav"][k])
    out = {k: [float(np.mean(v)), float(np.std(v))] for k, v in fleet.items()}
    out["per_uav"] = {k: np.mean(v, axis=0).round(5).tolist() for k, v in per_uav.items()}
    out["per_uav_std"] = {k: np.std(v, axis=0).round(5).tolist() for k, v in per_uav.items()}
    return out


def plot(path: Path, summary: dict, backend: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    names = list(summary)
    width = 0.8 / len(names)
    for ax, m in zip(axes, METRICS):
        for i, name in enumerate(names):
            y = np.array(summary[name]["per_uav"][m])
            err = np.array(summary[name]["per_uav_std"][m])
            x = np.arange(1, len(y) + 1) + (i - (len(names) - 1) / 2) * width
            ax.bar(x, y, width, yerr=err, label=name, capsize=1.5)
        ax.set(xlabel="UAV j", ylabel=f"{m} ({UNITS[m]})" if UNITS[m] else m)
        ax.set_xticks(range(1, len(y) + 1, 2))
    axes[0].legend()
    fig.suptitle(f"per-UAV metrics, {backend} backend (mean and std over episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(args: Args) -> dict:
    for name in args.policy:
        check_policy(name)
    if args.episodes < 1 or args.horizon < 1:
        raise SystemExit("--episodes and --horizon must be >= 1")
    if args.backend not in BACKENDS:
        raise SystemExit(f"unknown backend {args.backend!r}; valid: {', '.join(BACKENDS)}")
    if args.backend == "mujoco" and args.power_model not in (None, "physical"):
        raise SystemExit("--power-model applies to the kinematic backend (MuJoCo measures its power)")
    args.out.mkdir(parents=True, exist_ok=True)
    total = len(args.policy) * args.episodes * args.horizon
    env = FleetEnv(paper_fleet(args.n_uavs), backend=args.backend, seed=args.seed, power_model=args.power_model,
                   horizon=args.horizon)
    summary = {}
    with tqdm(total=total, desc=f"evaluate ({args.backend})", unit="slot") as bar:
        for name in args.policy:
            summary[name] = run_policy(name, env, args, bar)
            # Written after every policy, so a crash keeps what was measured.
            (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    with open(args.out / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy"] + [f"{m}_{s}" for m in METRICS for s in ("mean", "std")])
        for name, r in summary.items():
            w.writerow([name] + [f"{x:.6g}" for m in METRICS for x in r[m]])
    with open(args.out / "per_uav.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "uav"] + list(METRICS))
        for name, r in summary.items():
            for j in range(args.n_uavs):
                w.writerow([name, j + 1] + [f"{r['per_uav'][m][j]:.6g}" for m in METRICS])
    plot(args.out / "per_uav.png", summary, args.backend)
    constants = f", {args.power_model} power constants" if args.power_model else ""
    print(f"\n{args.backend} backend{constants}, {args.n_uavs} UAVs, {args.episodes} episodes "
          "(paper's Table III in brackets)")
    print(f"{'policy':>8} | {'eta (KB/J)':>18} | {'W_T (s)':>18} | {'c_T':>16}")
    for name, r in summary.items():
        paper = PAPER_TABLE_III.get(name)
        cells = []
        for i, m in enumerate(METRICS):
            ref = f" [{paper[i]:g}]" if paper else ""
            cells.append(f"{r[m][0]:.3g} +- {r[m][1]:.2g}{ref}")
        print(f"{name:>8} | {cells[0]:>18} | {cells[1]:>18} | {cells[2]:>16}")
    print(f"written: {args.out}/summary.json, table.csv, per_uav.csv, per_uav.png")
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
