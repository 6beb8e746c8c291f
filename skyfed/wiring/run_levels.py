"""The baselines on a training run's own cities and episodes: the levels its learning curve is read against.

    python scripts/baselines_on_run.py --run out/train/sac4 --policy random manual --out out/levels/sac4

A run with ``--new-cities-every-episode`` trains on new cities every episode,
so a level measured on held-out cities differs from the random or manual
flight of those very episodes by the spread between city sets (about 0.1
KB/J for a 4-UAV fleet over 10 episodes). This flies each baseline on the
run's fleet (``--n-uavs``, ``--first-uav``, or the fleet its config.json
records), backend, horizon and reward, with every episode's cities and reset
seed exactly as train.py drew them, and writes one CSV per policy with
metrics.csv's columns (``random.csv``, ...), which plot_curves.py's ``--run``
reads like a run, and ``averages.csv``: each policy's means over blocks of
10 episodes. The random policy's draws are seeded by the run's seed and the
episode, so a repeat gives the same numbers.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from learning.loop import seed_of
from learning.trainer import block_averages
from mjsim.checks import integer
from mjsim.fleet import UavSpec, paper_fleet
from mjsim.reward import RewardWeights
from skyfed import cli, migrations
from skyfed.wiring import training
from skyfed.wiring.episodes import fly_episodes
from skyfed.wiring.policies import POLICIES, make_policy

COLUMNS = ("episode", "eta", "waiting_time", "coverage", "violations", "seconds")
AVERAGED = ("eta", "waiting_time", "coverage", "violations")
#: The train.py arguments an episode's env and seed depend on.
RUN_SETTINGS = ("n_uavs", "seed", "backend", "horizon", "power_model", "new_cities_every_episode", "episodes",
                "uavs_per_area", "ues_per_area", "area_size")


@dataclass
class Args:
    run: Path = Path("out/train")
    """A train.py run folder (its config.json says which fleet, cities and episodes to fly)."""
    policy: list[str] = field(default_factory=lambda: ["random", "manual"])
    """Baselines to fly: random, manual, greedy or skill:<name>."""
    episodes: int | None = None
    """The run's first this many episodes (default: as many as it was asked to train)."""
    out: Path = Path("out/levels")
    """Output folder."""
    overwrite: bool = False
    """Replace the files of an earlier run in --out (refused otherwise)."""


def file_name(policy: str) -> str:
    """The CSV of ``policy`` in --out (``skill:x`` as ``skill-x.csv``)."""
    return policy.replace(":", "-") + ".csv"


def run_settings(run: Path) -> tuple[training.Args, list[UavSpec]]:
    """The train.py arguments and fleet recorded in ``run``/config.json; ValueError naming --run."""
    path = Path(run) / "config.json"
    try:
        config = migrations.upgrade_config(json.loads(path.read_text()), path)
        recorded = config["args"]
        kw = {k: recorded[k] for k in RUN_SETTINGS}
    except FileNotFoundError:
        raise ValueError(f"--run {run}: no config.json (not a train.py run folder)") from None
    except migrations.ConfigError as e:
        raise ValueError(f"--run {run}: {e}") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"--run {run}: {path} is not a train.py run's config ({type(e).__name__}: {e})") from None
    defaults = training.Args()
    for k, v in kw.items():
        want = type(getattr(defaults, k))
        if want in (int, float, bool, str) and (not isinstance(v, want) or (want is not bool and isinstance(v, bool))):
            if not (want is float and isinstance(v, int) and not isinstance(v, bool)):
                raise ValueError(f"--run {run}: {path} field {k!r} is {v!r}, expected {want.__name__}")
    args = training.Args(first_uav=recorded["first_uav"], reward=RewardWeights.of(recorded["reward"]), **kw)
    if "fleet" in config:  # a fleet given to train.main (the experiments' fig10), recorded spec by spec
        return args, [UavSpec(**s) for s in config["fleet"]]
    return args, paper_fleet(args.n_uavs, args.first_uav or 1)


def check_args(args: Args) -> tuple[training.Args, list[UavSpec]]:
    with cli.arguments():
        if not args.policy:
            raise ValueError("--policy needs at least one baseline")
        for name in args.policy:
            if name not in POLICIES:
                raise ValueError(f"--policy {name!r}: not a baseline; valid: {', '.join(POLICIES)}")
        run_args, fleet = run_settings(args.run)
        if args.episodes is not None:
            # The run's episodes are what the levels are read against: more would fly episodes it never had.
            integer("--episodes", args.episodes, minimum=1, maximum=run_args.episodes)
        return run_args, fleet


def main(args: Args) -> dict[str, list[dict]]:
    """Fly every baseline on the run's episodes; returns policy -> one row per episode."""
    run_args, fleet = check_args(args)
    episodes = args.episodes or run_args.episodes
    out = cli.prepare_out(args, [*map(file_name, args.policy), "averages.csv"], "baselines_on_run.py")
    env = training.make_env(fleet, run_args, None)
    results = {name: [] for name in args.policy}
    with cli.progress(total=len(args.policy) * episodes * run_args.horizon, unit="slot",
                      desc=f"baselines on {args.run}", dynamic_ncols=True) as bar:
        # Episodes outside, so that each episode's cities are built once for all the baselines.
        for ep in range(episodes):
            if run_args.new_cities_every_episode:
                env = training.make_env(fleet, run_args, ep)
            for name in args.policy:
                policy = make_policy(name, env, seed_of(run_args.seed, ep, 2))
                [flown] = fly_episodes(policy, env, [training.episode_seed(run_args.seed, ep)], lambda: bar.update(1))
                results[name].append({"episode": ep + 1, **flown.fleet_row()})
    averages = []
    for name, rows in results.items():
        out.write_csv(file_name(name), COLUMNS, [[training.cell(r[k]) for k in COLUMNS] for r in rows])
        averages += [[name, b["first_episode"], b["last_episode"]] + [training.cell(b[k]) for k in AVERAGED]
                     for b in block_averages(rows, AVERAGED)]
    out.write_csv("averages.csv", ["policy", "first_episode", "last_episode", *AVERAGED], averages)
    out.finish()
    for row in averages:
        print(f"{row[0]:>8s} episodes {row[1]}-{row[2]}: eta {float(row[3]):.3f} KB/J, W_T {float(row[4]):.1f} s, "
              f"c_T {float(row[5]):.3f}, violations {float(row[6]):.1f} per UAV")
    print(f"written: {args.out}/{', '.join(map(file_name, args.policy))}, averages.csv")
    return results
