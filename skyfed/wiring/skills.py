"""Pretrain the six SHDRLN skill networks (DSNs) by discrete SAC, each on its own reward.

    python scripts/pretrain_skills.py --episodes 100 --seed 0 --new-cities-every-episode \
        --sac.target-entropy 1.417 --sac.alpha-lr 0.003 --out assets/models/skills

For each skill (section V-C; rewards, local states and termination rules in
learning/skills.py) one network shared by the whole fleet learns from every
UAV's experience (learning.shdrln.SkillLearner): each episode resets the
environment with its own seed, the fleet flies the skill's actions for
--horizon slots and every slot's transitions of all UAVs feed one update.
The skills are trained one after another, each from its own seed stream.

Writes in --out:

* ``skill_<name>.pt`` (learning.checkpoint): the DSN's weights, with meta
  naming the skill, its local state's parts and size, the observation
  layout, the SAC settings, episodes and seed. scripts/train.py --algo shdrln
  reads them from --skills-dir and refuses one made for another layout.
* ``skills.csv``: per skill and episode: the mean skill reward per slot, eta,
  W_T, c_T, the mean length of the skill's runs, seconds, and the mean losses.
* ``provenance.json``: the exact command, seed, git commit, episodes, wall
  time per skill, versions and machine.

Arguments and --out are checked before any work; the files appear together
(with manifest.json) when the run finishes.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from learning import registry
from learning.batched import keep_freed_memory
from learning.checkpoint import layout_meta, save_checkpoint
from learning.dsn import DSN_INPUTS
from learning.loop import run_episode
from learning.outcome import DEFAULT_OUTCOME_HEAD
from learning.registry import skill_expectation
from learning.sac import SacConfig
from learning.schedule import UpdateSchedule
from learning.shdrln import SkillLearner, SkillTraining
from learning.skills import ALL_SKILL_NAMES, SKILL_NAMES, skill_set
from mjsim.checks import choice, integer
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet
from mjsim.sim import BACKENDS
from skyfed import cli
from skyfed.wiring.policies import fleet_spec, skill_context
from skyfed.wiring.provenance import git_commit
from skyfed.wiring.training import cell, episode_cities, episode_seed

#: Columns of skills.csv before the learner's losses.
BASE_COLUMNS = ("skill", "episode", "skill_reward", "eta", "waiting_time", "coverage", "mean_run_slots",
                "seconds")


@dataclass
class Args:
    skills: list[str] = field(default_factory=lambda: list(SKILL_NAMES))
    """Skills to train (default: the paper's six; ``serve``, eq. (20)'s reward itself, beyond them)."""
    episodes: int = 30
    """Episodes per skill."""
    seed: int = 0
    """Seeds the cities, every episode's UEs and each skill's learner."""
    out: Path = Path("out/skills")
    """Output folder (the shipped weights live in assets/models/skills)."""
    backend: str = "kinematic"
    """Physics backend: kinematic or mujoco."""
    n_uavs: int = 20
    """UAVs j = 1..n of the paper fleet feeding every skill's experience."""
    horizon: int = 150
    """Slots per episode (T)."""
    new_cities_every_episode: bool = False
    """Draw new cities at every episode (train.py's streams), so the skills meet many cities."""
    sac: SacConfig = field(default_factory=SacConfig)
    """Discrete SAC settings of every skill's learner (``--sac.outcome-head`` with ``--dsn-input fleet``)."""
    dsn_input: str = "local"
    """What the DSNs read (learning/dsn.py): local (the skill's local state, the paper's) or fleet (the UAV's
    velocity, velocity step and airframe numbers before it, scored by an outcome network)."""
    train_freq: int = 1
    """Warm slots between two rounds of updates."""
    gradient_steps: int = 1
    """Gradient steps per round, each on a fresh batch."""
    torch_threads: int = 1
    """torch intra-op threads."""
    overwrite: bool = False
    """Replace the files of an earlier run in --out (refused otherwise)."""


def outputs_of(args: Args) -> list[str]:
    return [f"skill_{s}.pt" for s in args.skills] + ["skills.csv", "provenance.json"]


def check_args(args: Args) -> None:
    with cli.arguments():
        cli.distinct("--skills", args.skills, ALL_SKILL_NAMES)
        integer("--episodes", args.episodes, minimum=1)
        integer("--seed", args.seed, minimum=0)
        choice("--backend", args.backend, BACKENDS)
        integer("--n-uavs", args.n_uavs, minimum=1)
        integer("--horizon", args.horizon, minimum=1)
        integer("--torch-threads", args.torch_threads, minimum=1)
        choice("--dsn-input", args.dsn_input, DSN_INPUTS)
        integer("--train-freq", args.train_freq, minimum=1)
        integer("--gradient-steps", args.gradient_steps, minimum=1)
        if args.dsn_input == "local" and args.sac.outcome_head != DEFAULT_OUTCOME_HEAD:
            raise ValueError(f"--sac.outcome-head {args.sac.outcome_head} needs --dsn-input fleet: the paper's "
                             "local DSN scores action indices")
    cli.checked("--n-uavs", paper_fleet, args.n_uavs)


def make_env(args: Args, episode: int | None) -> FleetEnv:
    """The fleet's env: the cities of --seed, or with ``episode`` given, that episode's own."""
    fleet = paper_fleet(args.n_uavs)
    cities = None if episode is None else episode_cities(args.seed, episode, len(fleet))
    return FleetEnv(fleet, backend=args.backend, seed=args.seed, cities=cities, horizon=args.horizon)


def train_skill(skill, index: int, env: FleetEnv, args: Args, bar) -> tuple[SkillLearner, list[dict]]:
    """``args.episodes`` episodes of one skill; returns the learner and one row per episode."""
    fleet = registry.dsn_fleet(fleet_spec(env)) if args.dsn_input == "fleet" else None
    if args.dsn_input == "fleet" and fleet is None:
        cli.fail("--dsn-input fleet needs an env that says what its actions do (agent_spec's action_table and "
                 "velocity_step)")
    learner = SkillLearner(skill, env.layout.slices, env.num_envs, args.sac, seed=args.seed + 1000 * (index + 1),
                           fleet=fleet, schedule=UpdateSchedule(args.train_freq, args.gradient_steps))
    context = skill_context(env)  # the fleet's, whatever the cities
    rows = []
    for ep in range(args.episodes):
        t0 = time.perf_counter()
        if args.new_cities_every_episode and ep > 0:
            env = make_env(args, ep)
        episode = run_episode(env, SkillTraining(learner, context), episode_seed(args.seed, ep),
                              lambda s: bar.update(1))
        m, stats = episode.metrics, episode.stats
        reward = stats.pop("skill_reward")
        stats.pop("runs_ended", None)
        rows.append({"skill": skill.name, "episode": ep + 1, "skill_reward": reward,
                     "eta": m["eta"], "waiting_time": m["waiting_time"], "coverage": m["coverage"],
                     "mean_run_slots": learner.mean_run_slots(), "seconds": time.perf_counter() - t0, **stats})
        bar.set_postfix(skill=skill.name, reward=f"{rows[-1]['skill_reward']:.3g}", refresh=False)
    return learner, rows


def _recipe(args: Args) -> dict:
    """The DSNs' input and update schedule, where they are not the paper's (local DSNs, one update a slot: what
    the shipped skills are, whose records name neither); the DSNs' meta and the provenance then name them."""
    if args.dsn_input == "local" and args.train_freq == 1 and args.gradient_steps == 1:
        return {}
    return {"dsn_input": args.dsn_input, "train_freq": args.train_freq, "gradient_steps": args.gradient_steps}


def main(args: Args) -> dict:
    check_args(args)
    run = cli.prepare_out(args, outputs_of(args), "pretrain_skills.py")
    torch.set_num_threads(args.torch_threads)
    keep_freed_memory()
    t_start = time.perf_counter()
    # The code that runs is the code at the start (the tree may change during a long run).
    commit = git_commit()
    env = make_env(args, 0 if args.new_cities_every_episode else None)
    skills = skill_set(ALL_SKILL_NAMES)  # an index per skill whatever --skills holds: each its own seed
    rows, wall = [], {}
    total = len(args.skills) * args.episodes * args.horizon
    with cli.progress(total=total, unit="slot", desc="pretrain skills") as bar:
        for name in args.skills:
            t0 = time.perf_counter()
            index = skills.index(name)
            learner, skill_rows = train_skill(skills[index], index, env, args, bar)
            rows += skill_rows
            wall[name] = time.perf_counter() - t0
            meta = {**skill_expectation(skills[index], env.layout), "layout": layout_meta(env.layout.slices),
                    "max_slots": skills[index].max_slots, "episodes": args.episodes, "seed": args.seed,
                    "backend": args.backend, "n_uavs": args.n_uavs, "horizon": args.horizon,
                    "new_cities_every_episode": args.new_cities_every_episode, "sac": learner.config()["sac"],
                    "commit": commit, **_recipe(args)}
            save_checkpoint(run.path(f"skill_{name}.pt"), {"dsn": learner.dsn_state()}, meta)
    extra = []
    for r in rows:
        extra += [k for k in r if k not in BASE_COLUMNS and k not in extra]
    header = [*BASE_COLUMNS, *extra]
    run.write_csv("skills.csv", header, [[cell(r.get(k)) for k in header] for r in rows])
    cli.add_provenance(run, commit=commit, episodes=args.episodes, skills=args.skills, backend=args.backend,
                       n_uavs=args.n_uavs, horizon=args.horizon,
                       new_cities_every_episode=args.new_cities_every_episode, sac=dataclasses.asdict(args.sac),
                       **_recipe(args),
                       wall_time_s={"total": time.perf_counter() - t_start, **wall})
    run.finish()
    for name in args.skills:
        last = [r for r in rows if r["skill"] == name][-min(args.episodes, 5):]
        print(f"{name:>18}: skill reward {np.mean([r['skill_reward'] for r in last]):.4g} per slot, "
              f"eta {np.mean([r['eta'] for r in last]):.3g}, c_T {np.mean([r['coverage'] for r in last]):.3g} "
              f"(last {len(last)} episodes), {wall[name]:.1f} s")
    print(f"written: {args.out}/{', '.join(outputs_of(args))}, manifest.json")
    return {"rows": rows, "wall_time_s": wall}

