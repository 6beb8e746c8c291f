"""Train a fleet of UAVs (SHDRLN, flat discrete SAC, D3QN, or SB3's PPO and DQN) on the MEC task; resumable.

    python scripts/train.py --algo sac --backend kinematic --n-uavs 20 --episodes 50 --seed 0 \\
        --run-dir out/train/sac-s0 --checkpoint-every 10
    python scripts/train.py ... --episodes 100 --resume      # continue the same run to episode 100

Each episode resets the environment with its own seed (derived from --seed
and the episode number, so no environment state needs saving), lets the
agent act for --horizon slots and hands it every transition (one update per
slot once its replay is warm). The vector env's autoreset step is never
taken.

Writes in --run-dir (each file atomically, rewritten as the run goes, so a
killed run leaves complete files):

* ``metrics.csv``: one row per episode: episode, eta (KB/J), waiting_time (s),
  coverage, reward (the fleet's mean return per UAV), violations (mean per
  UAV), seconds, then the agent's per-slot losses and statistics (alpha,
  entropy, ...) averaged over the episode's slots (empty before updates start).
* ``per_uav.csv``: episode, uav, eta, waiting_time, coverage, reward, violations.
* ``averages.csv``: means over blocks of 10 episodes (the paper's Fig. 4).
* ``learning_curves.png``: eta, W_T, c_T and reward per episode, raw and
  10-episode average (at the end, and at checkpoints at most once a minute).
* ``config.json``: the resolved arguments and hyperparameters, seed, git
  commit, library versions, machine, and the episodes each resume started at.
* ``checkpoint.pt``: the latest checkpoint (every --checkpoint-every episodes
  and at the end; :mod:`learning.checkpoint`): the agent's full state (nets,
  optimisers, replay, RNGs), the episode counter, the global RNG states and
  the metrics so far.
* ``manifest.json``: written last, when the run reaches --episodes.

``--resume`` continues from ``checkpoint.pt`` up to --episodes: the run ends
with exactly the metrics of an uninterrupted run with the same arguments
(every column but ``seconds``); episodes finished after the last checkpoint
are run again. A checkpoint made with other arguments (algorithm, fleet,
backend, seed, horizon, hyperparameters) is refused with one line.

``--federation fedavg|dfrl`` runs one federation round after every episode
(Algorithm 1, line 29; :mod:`federation`) on the network :data:`AGENTS`
names (the SAC actor, the SHDRLN SPN; D3QN has none and is refused), over a
link on which each UAV's exchange (its upload and its download) happens with
probability --link-success per round (--link-mode separate: its upload and
its download each, independently). The round's mean KL, exchanges, rejected
uploads and seconds go into metrics.csv (``fed_*`` columns, after the base
ones), every episode's KL matrix into ``kl.npz``, the last one as
``kl_heatmap.png`` (Fig. 6) and the mean KL per episode as ``mean_kl.png`` (Fig. 8b/8d). The
runtime draws only from its own generators (link, virtual states, eq. (28)'s
batches), so with --link-success 0 a run has exactly the metrics of
``--federation none`` (no runtime at all, and none of these columns or
files). Its state (link generator, server copies, sampler, KL history) is in
the checkpoint; a resume with other federation flags is refused.

``--new-cities-every-episode`` draws a new city for every UAV at each episode
(from the seed and the episode number), so a trained fleet can be evaluated
on cities it never saw (scripts/evaluate.py with another --seed). It builds a
new environment per episode (its cost: docs/learning.md, "New cities").

``--sharing shared`` flies the fleet with one network reading each UAV's
observation and airframe (sac, d3qn, shdrln; docs/learning.md);
``--train-freq``/``--gradient-steps`` set the update schedule and
``--n-step`` the return length (sac, d3qn). ``--init-from RUN`` starts from
another run's agent (same algorithm, settings and fleet), e.g. to go on
training a kinematic fleet on the mujoco backend, a still-air fleet in
wind with ``--observe-wind``, or a fleet that flew one UAV per area over
shared areas (learning/widen.py).

Arguments and --run-dir are checked before any work (a bad one exits 2 with
one line naming the flag); a --run-dir holding an earlier run is refused
unless --overwrite (start again) or --resume.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from federation import plots as fed_plots
from federation.link import DEFAULT_LINK_MODE, LINK_MODES
from federation.training import COLUMNS as FEDERATION_COLUMNS
from federation.training import OUTPUTS as FEDERATION_OUTPUTS
from federation.training import FederatedTraining
from federation.uav_update import UavUpdateConfig
from federation.virtual_states import DEFAULT_M, DEFAULT_SAMPLER
from learning import registry
from learning.batched import PRECISIONS, keep_freed_memory, resolve_device, resolve_precision
from learning.checkpoint import CheckpointError, check_expected, load_checkpoint, save_checkpoint
from learning.loop import seed_of
from learning.outcome import DEFAULT_OUTCOME_HEAD
from learning.schedule import UpdateSchedule
from learning.sharing import (
    DEFAULT_SHARING,
    FIXED_COLUMN_REASON,
    FIXED_COLUMN_SHARING,
    OUTCOME_SHARING,
    SHARING,
    is_shared,
)
from learning.skills import ALL_SKILL_NAMES, chosen_skills
from learning.trainer import BLOCK, Callback, Trainer, block_averages
from learning.widen import appended_parts, widen_inputs
from mjsim import outputs
from mjsim.checks import choice, in_range, integer, positive
from mjsim.city import random_cities
from mjsim.env import FleetEnv
from mjsim.fleet import UavSpec, random_table2_fleet
from mjsim.reward import RewardWeights
from mjsim.shard import PARTS, FleetShard, shard_range
from mjsim.sim import BACKENDS
from mjsim.wind import WindConfig
from skyfed import cli, migrations
from skyfed.wiring.policies import (
    AGENTS,
    CHECKPOINT,
    build_agent,
    checkpoint_file,
    config_to_dict,
    fleet_expectation,
)
from skyfed.wiring.provenance import provenance

METRICS = ("eta", "waiting_time", "coverage", "reward")
LABELS = {"eta": "eta (KB/J)", "waiting_time": "W_T (s)", "coverage": "c_T", "reward": "return per UAV"}
#: metrics.csv's first columns; the agent's statistics follow.
BASE_COLUMNS = ("episode", "eta", "waiting_time", "coverage", "reward", "violations", "seconds")
PER_UAV_COLUMNS = ("episode", "uav", "eta", "waiting_time", "coverage", "reward", "violations")
OUTPUTS = ("metrics.csv", "per_uav.csv", "averages.csv", "learning_curves.png", "config.json", CHECKPOINT)
#: A shard's extra file (--shard): the per-UAV sums its merge rebuilds the fleet's metrics from.
SHARD_PARTS = "parts.csv"
FEDERATIONS = ("none", "fedavg", "dfrl")
VIRTUAL_STATES = ("box", "recent")
#: The federation settings a resume must repeat, after --federation itself.
FEDERATION_FLAGS = ("G", "M", "epochs", "tau", "policy_rate", "link_success", "link_mode", "virtual_states",
                    "upload_max_norm")
#: Least wall time between two redraws of learning_curves.png during a run (s).
PLOT_EVERY_S = 60.0
#: Arguments a resumed run must share with its checkpoint (the rest may change).
IDENTITY = ("algo", "backend", "n_uavs", "seed", "horizon", "new_cities_every_episode", "power_model")


def _config_fields():
    """One field per registered algorithm with hyperparameters: the nested ``--<algo>.*`` flags."""
    return [(name, entry.config_type, field(default_factory=entry.make_default))
            for name, entry in AGENTS.items() if entry.config_type is not None]


#: --algo when none is given.
DEFAULT_ALGO = "shdrln"


@dataclass
class _Args:
    algo: str = DEFAULT_ALGO
    """Learning algorithm (a name of learning.registry.ALGORITHMS: shdrln, sac, d3qn; ppo, dqn: Stable-Baselines3's,
    one policy for the fleet)."""
    backend: str = "kinematic"
    """Physics backend: kinematic or mujoco."""
    n_uavs: int = 20
    """UAVs of the paper fleet: Table II's j = --first-uav, ..., --first-uav + n - 1."""
    first_uav: int | None = None
    """Table II's index of the fleet's first UAV (default 1; e.g. 12 with --n-uavs 20 trains on j = 12..31).
    Left out of the recorded command and identity when not given, so that earlier runs and cells still match."""
    episodes: int = 50
    """Episodes to train in total (a resumed run continues up to this many)."""
    seed: int = 0
    """Seeds the cities, every episode's UEs and the agent."""
    run_dir: Path = Path("out/train")
    """Folder of the run's files and checkpoint."""
    checkpoint_every: int = 10
    """Write checkpoint.pt every this many episodes (and at the end)."""
    resume: bool = False
    """Continue the run in --run-dir from its checkpoint up to --episodes."""
    overwrite: bool = False
    """Start again in a --run-dir holding an earlier run (its files are removed)."""
    new_cities_every_episode: bool = False
    """Draw new cities at every episode (a new environment each time)."""
    skills_dir: Path = Path("assets/models/skills")
    """Pretrained skill networks (skill_<name>.pt) for shdrln."""
    skills: list[str] | None = None
    """SHDRLN's skills, in order (default: the paper's six; ``serve``, eq. (20)'s reward itself, beyond them),
    each read from --skills-dir. Left out of the recorded command and identity when not given."""
    horizon: int = 150
    """Slots per episode (T)."""
    power_model: str | None = None
    """Kinematic backend's eq. (7) constants: paper (default) or physical."""
    torch_threads: int = 1
    """torch intra-op threads (more than one stalls when another process holds a core)."""
    device: str = "cpu"
    """Where the networks learn: cpu, cuda (or cuda:N) or auto (cuda where torch sees a GPU). Replay,
    observations and the random draws stay on the CPU; a run may resume on another device."""
    precision: str | None = None
    """Matrix multiplies in float32, bf16 (autocast) or auto (bf16 only on a CPU with native bf16, AMX or
    AVX512-BF16, float32 elsewhere); config.json records what it resolved to. None: as the algorithm's
    --<algo>.bf16 says (off by default)."""
    federation: str = "none"
    """Federation after every episode: none (no runtime), fedavg or dfrl (sac and shdrln only)."""
    G: int | None = None
    """DFRL group size: the G most similar policies each UAV's aggregate averages (default: the whole fleet, G = U,
    as Fig. 7's server aggregates all UAVs' SPNs)."""
    M: int = DEFAULT_M
    """Virtual states on which the server compares policies (eq. 26)."""
    epochs: int = UavUpdateConfig.epochs
    """E, epochs of DFRL's UAV-side update (eq. 28), each of a few replay batches."""
    tau: float = UavUpdateConfig.tau
    """Update rate of eq. (28), in (0, 1]."""
    policy_rate: float | None = None
    """Step size of eq. (28)'s policy-difference term (default: --tau, as printed; see docs/federation.md)."""
    link_success: float = 1.0
    """V: the probability that a UAV's exchange (upload and download) happens, per UAV and round."""
    link_mode: str = DEFAULT_LINK_MODE
    """exchange: one draw per UAV and round decides its upload and download; separate: independent upload and
    download draws, each with probability V (a UAV then exchanges with probability V^2)."""
    virtual_states: str = DEFAULT_SAMPLER
    """Virtual states: box (uniform in the observation box, as the paper's server generates them) or recent (the
    UAVs' latest episode's states)."""
    upload_max_norm: float = 1e3
    """The server rejects an upload whose parameter vector's norm exceeds this."""
    reward: RewardWeights = field(default_factory=RewardWeights)
    """phi_1..phi_4 of eq. (20), the reward the agents learn from (default: Table II's)."""
    wind: WindConfig = field(default_factory=WindConfig)
    """The wind over every area: --wind.speed m/s at the flight altitude, --wind.direction degrees it blows
    from (counter-clockwise from +x), --wind.turbulence the Dryden intensities' scale (0: steady); default
    still air."""
    random_wind: tuple[float, float] | None = None
    """LO HI: every episode's mean wind drawn uniformly in [LO, HI] m/s, blowing from a direction drawn
    uniformly over 360 degrees (seeded by the run's seed and the episode), with --wind.turbulence and
    --wind.shear as given; --wind.speed and --wind.direction are then unused."""
    still_air_share: float = 0.0
    """Under --random-wind, the chance that an episode flies in still air instead (no mean wind, no shear, so no
    turbulence): keeps a fleet that learns the wind from forgetting the calm it will also meet."""
    observe_wind: bool = False
    """Append each UAV's wind estimate to its observation: the mean horizontal wind it met over the last slot,
    which an autopilot estimates from its GPS velocity against its airspeed (docs/physics.md#wind). Left out
    of the run's identity when off, so that earlier runs still match."""
    sharing: str = DEFAULT_SHARING
    """independent: networks and a replay per UAV (the paper's); shared: one network for the fleet, reading each
    UAV's observation and airframe numbers, and one replay of every UAV's transitions (sac, d3qn, shdrln);
    shared-blind: shared with the airframe numbers held at zero (the ablation of reading them); shared-speed: shared
    with the UAV's speed over its own least-energy speed as one more input (sac, d3qn); shared-outcome: shared with
    networks that score each action by the velocity it leads to (sac; --sac.outcome-head picks how)."""
    train_freq: int = 1
    """Update every this many slots once the replay is warm (the paper: 1)."""
    gradient_steps: int = 1
    """Gradient steps per update round (the paper: 1)."""
    init_from: Path | None = None
    """Start from the agent of another train.py run (its checkpoint or folder: networks, optimiser, replay), e.g. to
    go on training a kinematic fleet on the mujoco backend; the same algorithm, settings and fleet size. A fleet
    that did not observe the wind may start an --observe-wind run, and one that flew one UAV per area (blind to
    the wind) an --uavs-per-area run: its networks take the new columns (wind, teammates) at zero weight, so
    that it starts as it flew. Episodes, metrics and seeds start afresh."""
    n_step: int = 1
    """Slots per stored return: n-step targets r_t + ... + gamma^(n-1) r_(t+n-1) + gamma^n V(s_(t+n)) (sac, d3qn;
    the paper: 1)."""
    shard: int | None = None
    """Train only shard --shard (0-based) of --shards near-equal consecutive parts of the fleet, flown inside
    the whole fleet's env (mjsim/shard.py), so that its UAVs learn exactly what they learn in the whole fleet:
    per_uav.csv names their fleet indices, parts.csv holds what the merge (experiments.py --shards, or
    skyfed.wiring.shards.merge_runs) rebuilds the fleet's metrics from. Independent sac, or shdrln with
    --shdrln.shardable; no federation."""
    shards: int = 1
    """The parts --shard counts in (1: the whole fleet)."""
    uavs_per_area: int = 1
    """UAVs flying each area, sharing its users (UAV j flies area j // K; 1: the paper's, one each); the
    observation then holds each UAV's teammates. Left out of the run's identity at 1."""
    ues_per_area: int = 100
    """UEs in each area (the paper: 100)."""
    area_size: float = 500.0
    """Side of each area, m (the paper: 500)."""
    team_reward: float = 0.0
    """With several UAVs per area, the share (0..1) of each UAV's coverage, efficiency and waiting terms moved to
    its area's mean, so that the UAVs of an area learn from what the team does for its users; each keeps its own
    penalty (1: the area's mean of those terms for all; 0: each UAV its own eq. (20) reward, the paper's). Left
    out of the run's identity at 0."""
    random_airframes: bool = False
    """Each episode, every UAV gets an airframe of Table II's formulas at its own index drawn uniformly between the
    fleet's first and last j (real-valued, so between Table II's rows), instead of the same j every episode (a shared
    sac or d3qn network). per_uav.csv's rows are then slots, not airframes."""


# The hyperparameters of every registered algorithm, as nested flags (--sac.actor-lr, ...): what the
# experiments engine and the tests build runs from.
Args = dataclasses.make_dataclass("Args", _config_fields(), bases=(_Args,))
Args.__doc__ = __doc__.split("\n")[0]


def args_for(algo: str) -> type:
    """The arguments of a run of ``algo`` alone: the common flags and that algorithm's ``--<algo>.*``
    (what train.py parses, so that ``--help`` lists one algorithm's hyperparameters and another's
    flag is refused rather than ignored). An unregistered ``algo`` gets the common flags only, and
    :func:`check_args` names the valid ones."""
    kind = dataclasses.make_dataclass("Args", [f for f in _config_fields() if f[0] == algo], bases=(_Args,))
    kind.__doc__ = f"{Args.__doc__} (--algo NAME --help lists NAME's hyperparameters)"
    return kind


# --------------------------------------------------------------------- checks
def check_args(args) -> list[UavSpec]:
    """Every argument, before any work: a bad one exits 2 naming its flag. Returns the fleet."""
    with cli.arguments():
        registry.algorithm(args.algo)
        choice("--backend", args.backend, BACKENDS)
        integer("--n-uavs", args.n_uavs, minimum=1)
        if args.first_uav is not None:
            integer("--first-uav", args.first_uav, minimum=1)
        integer("--episodes", args.episodes, minimum=1)
        integer("--seed", args.seed, minimum=0)
        integer("--checkpoint-every", args.checkpoint_every, minimum=1)
        integer("--horizon", args.horizon, minimum=1)
        integer("--torch-threads", args.torch_threads, minimum=1)
        resolve_device(args.device, "--device")
        cli.check_power_model(args.backend, args.power_model)
        cli.check_areas(args, args.n_uavs)
        in_range("--team-reward", args.team_reward, 0.0, 1.0)
        if args.team_reward and args.uavs_per_area == 1:
            raise ValueError(f"--team-reward {args.team_reward}: an area of one UAV has no team (give "
                             "--uavs-per-area > 1)")
        if args.uavs_per_area > 1 and args.shard is not None:
            raise ValueError("--shard: the UAVs of a shared area (--uavs-per-area > 1) act on each other's users, "
                             "so a shard cannot learn apart from its fleet")
        if args.random_wind is not None:
            lo, hi = args.random_wind
            in_range("--random-wind", lo, 0.0, 60.0)
            in_range("--random-wind", hi, lo, 60.0)
        in_range("--still-air-share", args.still_air_share, 0.0, 1.0)
        if args.still_air_share and args.random_wind is None:
            raise ValueError(f"--still-air-share {args.still_air_share}: a share of still-air episodes is drawn "
                             "among random winds (give --random-wind LO HI)")
        if args.resume and args.overwrite:
            raise ValueError("--resume and --overwrite exclude each other (continue the run, or start again)")
        check_federation(args)
        check_learning_schedule(args)
        if algo_config(args) is not None:
            registry.check_finite(algo_config(args), f"--{args.algo}.")
        apply_precision(args)
        check_shard(args)
        if args.skills is not None:
            if not registry.algorithm(args.algo).skill_set:
                raise ValueError(f"--skills: {args.algo} flies no skills (only shdrln does)")
            cli.distinct("--skills", args.skills, ALL_SKILL_NAMES)
        if args.algo == "shdrln" and not args.resume and not Path(args.skills_dir).is_dir():
            raise ValueError(f"--skills-dir {args.skills_dir} is not a folder (pretrain the skills with "
                             "scripts/pretrain_skills.py)")
    fleet = cli.paper_fleet(args.n_uavs, args.first_uav)
    with cli.arguments():
        cli.check_area_starts(fleet, args.uavs_per_area)
    return fleet



def check_federation(args) -> None:
    """The federation flags (ValueError naming the flag); their values are checked with federation off too."""
    choice("--federation", args.federation, FEDERATIONS)
    if args.G is not None:
        integer("--G", args.G, minimum=1, maximum=args.n_uavs)
    integer("--M", args.M, minimum=1)
    integer("--epochs", args.epochs, minimum=1)
    in_range("--tau", args.tau, 0.0, 1.0, low_open=True)
    if args.policy_rate is not None:
        in_range("--policy-rate", args.policy_rate, 0.0, 1.0)
    in_range("--link-success", args.link_success, 0.0, 1.0)
    choice("--link-mode", args.link_mode, LINK_MODES)
    choice("--virtual-states", args.virtual_states, VIRTUAL_STATES)
    positive("--upload-max-norm", args.upload_max_norm)
    if args.federation != "none" and AGENTS[args.algo].federates is None:
        raise ValueError(f"--federation {args.federation}: --algo {args.algo} has no network to federate "
                         f"(valid with {', '.join(k for k, e in AGENTS.items() if e.federates)})")


def check_learning_schedule(args) -> None:
    """--sharing, --train-freq, --gradient-steps, --n-step and --init-from (ValueError naming the flag)."""
    entry = AGENTS[args.algo]
    choice("--sharing", args.sharing, SHARING)
    if args.sharing != DEFAULT_SHARING:
        if not entry.sharing:
            raise ValueError(f"--sharing {args.sharing}: --algo {args.algo} has one policy for the fleet already "
                             f"(--sharing is for {', '.join(k for k, e in AGENTS.items() if e.sharing)})")
        if args.sharing not in entry.sharing:
            raise ValueError(f"--sharing {args.sharing}: --algo {args.algo} has {', '.join(entry.sharing)}")
    integer("--train-freq", args.train_freq, minimum=1)
    integer("--gradient-steps", args.gradient_steps, minimum=1)
    if not entry.sharing and (args.train_freq, args.gradient_steps) != (1, 1):
        raise ValueError(f"--train-freq/--gradient-steps: --algo {args.algo} sets its own schedule "
                         f"(--{args.algo}.* flags)")
    if args.init_from is not None and not checkpoint_file(args.init_from).is_file():
        raise ValueError(f"--init-from {args.init_from}: no checkpoint there (a train.py run folder or its "
                         f"{CHECKPOINT})")
    integer("--n-step", args.n_step, minimum=1)
    if args.n_step != 1 and not entry.n_step:
        raise ValueError(f"--n-step {args.n_step}: --algo {args.algo} has no n-step returns "
                         f"(valid with {', '.join(k for k, e in AGENTS.items() if e.n_step)})")
    if args.random_airframes and args.sharing in FIXED_COLUMN_SHARING:
        raise ValueError(f"--random-airframes with --sharing {args.sharing}: {FIXED_COLUMN_REASON} (use --sharing "
                         "shared)")
    if args.random_airframes and not (entry.new_airframes and is_shared(args.sharing)):
        raise ValueError(f"--random-airframes: needs one network for the fleet that reads the airframes "
                         f"(--sharing shared or shared-blind with --algo "
                         f"{' or '.join(k for k, e in AGENTS.items() if e.new_airframes)}); "
                         f"this run has --algo {args.algo} --sharing {args.sharing}")
    head = algo_config(args).outcome_head if entry.outcome_head else DEFAULT_OUTCOME_HEAD
    if head != DEFAULT_OUTCOME_HEAD and args.sharing != OUTCOME_SHARING:
        raise ValueError(f"--{args.algo}.outcome-head {head}: only --sharing {OUTCOME_SHARING}'s networks score "
                         f"actions by the velocity they lead to; this run has --sharing {args.sharing}")
    check_together(args)
    if is_shared(args.sharing) and args.federation != "none":
        raise ValueError(f"--federation {args.federation} averages per-UAV networks; --sharing {args.sharing} has "
                         "one network for the fleet (use --sharing independent)")


#: The algorithms whose fleets can run as shards (their agents draw per UAV row).
SHARDABLE_ALGOS = ("sac", "shdrln")


def check_shard(args) -> None:
    """--shard and --shards (ValueError naming the flag): shardable learning only."""
    integer("--shards", args.shards, minimum=1, maximum=args.n_uavs)
    if args.shard is None:
        if args.shards != 1:
            raise ValueError(f"--shards {args.shards}: give --shard, the part to train (0 to {args.shards - 1})")
        return
    integer("--shard", args.shard, minimum=0, maximum=args.shards - 1)
    if args.federation != "none":
        raise ValueError(f"--shard: --federation {args.federation} couples the UAVs (each round aggregates them "
                         "all), so a federated fleet cannot run as shards")
    if args.algo not in SHARDABLE_ALGOS:
        raise ValueError(f"--shard: --algo {args.algo} cannot run as shards (valid with "
                         f"{', '.join(SHARDABLE_ALGOS)})")
    if args.sharing != DEFAULT_SHARING:
        raise ValueError(f"--shard: --sharing {args.sharing} trains one network on every UAV; shards need "
                         f"--sharing {DEFAULT_SHARING}")
    if args.algo == "shdrln" and not algo_config(args).shardable:
        raise ValueError("--shard with --algo shdrln needs --shdrln.shardable (the SPN's draws and warm-up "
                         "per UAV, so that a shard learns what its UAVs learn in the whole fleet)")
    if args.random_airframes or args.init_from is not None:
        raise ValueError("--shard: --random-airframes and --init-from are not offered with shards")


def shard_of(args) -> tuple[int, int] | None:
    """(first, count): the fleet rows --shard trains, or None for the whole fleet."""
    return None if args.shard is None else shard_range(args.n_uavs, args.shard, args.shards)


def apply_precision(args) -> None:
    """--precision into the algorithm's ``bf16`` field (ValueError naming the flag where it cannot be)."""
    if args.precision is None:
        return
    choice("--precision", args.precision, PRECISIONS)
    resolved = resolve_precision(args.precision)
    if not AGENTS[args.algo].bf16:
        # auto is the best this machine and algorithm have: float32 for one without a bf16 setting.
        if args.precision == "bf16":
            raise ValueError(f"--precision {args.precision}: --algo {args.algo} has no bf16 setting "
                             f"(it runs in float32; valid with {', '.join(k for k, e in AGENTS.items() if e.bf16)})")
        return
    setattr(args, args.algo, dataclasses.replace(algo_config(args), bf16=resolved == "bf16"))


def run_precision(args) -> str:
    """What the run's matrix multiplies run in: bf16 or float32."""
    return "bf16" if AGENTS[args.algo].bf16 and algo_config(args).bf16 else "float32"


#: Bytes of one replay entry beyond its two observations (action, reward, done, duration), generously.
_ENTRY_EXTRA_BYTES = 32
#: The share of the machine's memory a run's replay may take.
REPLAY_MEMORY_SHARE = 0.8


def check_together(args) -> None:
    """Values valid alone but not together (ValueError naming the flags): PPO's rollout must end with the
    episode, and the replay must fit the machine's memory (the estimate in the message)."""
    entry, config = AGENTS[args.algo], algo_config(args)
    n_steps = config.n_steps if entry.rollout else None  # None: the rollout is the episode
    if n_steps is not None and args.horizon % int(n_steps):
        raise ValueError(f"--{args.algo}.n-steps {n_steps} does not divide --horizon {args.horizon} (an episode "
                         "must end with a rollout)")
    if not entry.replay_size:
        return
    size = config.buffer_size
    from mjsim.observation import ObservationLayout

    rings = 1 if is_shared(args.sharing) else args.n_uavs
    need = rings * int(size) * (2 * 4 * (ObservationLayout().size + 8) + _ENTRY_EXTRA_BYTES)
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > REPLAY_MEMORY_SHARE * have:
        raise ValueError(f"--{args.algo}.buffer-size {size}: {rings} replay ring(s) of {size} entries need about "
                         f"{need / 2**30:.3g} GiB, more than {REPLAY_MEMORY_SHARE:.0%} of this machine's "
                         f"{have / 2**30:.3g} GiB")


#: The learning settings a run's identity records (what a checkpoint from before they were flags
#: stands for: skyfed.migrations.LEARNING_SETTINGS_V1).
LEARNING_SETTINGS = ("sharing", "train_freq", "gradient_steps", "n_step")


def federation_settings(args) -> dict | None:
    """The resolved federation flags (None for --federation none): config.json's and the checkpoint's."""
    if args.federation == "none":
        return None
    # No G given: the whole fleet, as Fig. 7's server "aggregates all UAVs' SPN model parameters"
    # (Table II has no G; Fig. 8 sweeps it).
    G = args.G if args.G is not None else args.n_uavs
    settings = {"federation": args.federation, "G": int(G), "M": int(args.M), "epochs": int(args.epochs),
                "tau": float(args.tau), "link_success": float(args.link_success),
                "virtual_states": args.virtual_states, "upload_max_norm": float(args.upload_max_norm),
                "policy_rate": None if args.policy_rate is None else float(args.policy_rate)}
    # At V = 0 and 1 every mode gives the same exchanges: those of the mode an absent one stands for.
    if 0.0 < float(args.link_success) < 1.0:
        settings["link_mode"] = args.link_mode
    # Each left out where it has the value earlier runs had, so that their settings still match.
    return migrations.leave_out_implied(settings, migrations.IMPLIED_FEDERATION_SETTINGS)


def algo_config(args):
    """The hyperparameter dataclass of ``args.algo`` (None when it has none)."""
    return getattr(args, args.algo, None) if AGENTS[args.algo].config_type is not None else None


def identity(args) -> dict:
    """The arguments that define a run (a resume must match them)."""
    out = {k: getattr(args, k) for k in IDENTITY}
    out["config"] = config_to_dict(algo_config(args))
    out["federation"] = federation_settings(args)
    out["reward"] = args.reward.as_dict()
    out.update({k: getattr(args, k) for k in LEARNING_SETTINGS})
    # Each left out where it has the value earlier runs had, so that their identities still match.
    out.update(migrations.leave_out_implied({
        "init_from": None if args.init_from is None else str(args.init_from),
        "first_uav": 1 if args.first_uav is None else args.first_uav,
        # The paper's six named in full are the skill set an absent --skills stands for.
        "skills": chosen_skills(args.skills),
        "random_airframes": bool(args.random_airframes),
        "shard": None if args.shard is None else [args.shard, args.shards],
        # Any still air (no speed, no shear) is the still air an absent wind stands for.
        "wind": migrations.STILL_AIR if args.wind.still else dataclasses.asdict(args.wind),
        "random_wind": None if args.random_wind is None else list(args.random_wind),
        "still_air_share": float(args.still_air_share),
        "observe_wind": bool(args.observe_wind),
        "uavs_per_area": int(args.uavs_per_area), "ues_per_area": int(args.ues_per_area),
        "area_size": float(args.area_size), "team_reward": float(args.team_reward)},
        migrations.IMPLIED_RUN_SETTINGS))
    return json.loads(json.dumps(out))


def _flag_of(key: str, have, want, algo: str) -> tuple[str, object, object]:
    """The flag behind a mismatched identity entry, and the two values to show."""
    if key == "config":
        return f"--{algo}.*", have, want
    if key == "reward":
        return "--reward.*", have, want
    if key == "federation":
        have, want = have or {"federation": "none"}, want or {"federation": "none"}
        for k in ("federation", *FEDERATION_FLAGS):
            if have.get(k) != want.get(k):
                implied = migrations.IMPLIED_FEDERATION_SETTINGS.get(k)
                return "--" + k.replace("_", "-"), have.get(k, implied), want.get(k, implied)
    implied = migrations.IMPLIED_RUN_SETTINGS.get(key)  # an identity leaves out a setting at its implied value
    return ("--" + key.replace("_", "-"), implied if have is None else have, implied if want is None else want)


def prepare_run_dir(args) -> Path:
    """Check --run-dir before any work: writable; empty unless --overwrite; a checkpoint for --resume."""
    run_dir = Path(args.run_dir)
    with cli.arguments():
        if args.resume:
            outputs.prepare_out(run_dir, True, (), script="train.py", flag="--run-dir")
            # Held now: a temporary here is a killed writer's (kill -9), never a live one's.
            outputs.remove_stale_temporaries(run_dir)
            if not (run_dir / CHECKPOINT).is_file():
                raise ValueError(f"--resume: --run-dir {run_dir} holds no {CHECKPOINT} to continue from")
        else:
            outputs.prepare_out(run_dir, args.overwrite, (*OUTPUTS, *FEDERATION_OUTPUTS, SHARD_PARTS),
                                script="train.py", flag="--run-dir")
    return run_dir


def read_resume_checkpoint(args, run_dir: Path, env: FleetEnv) -> tuple[dict, dict]:
    """The run's checkpoint, refused (exit 2, one line) when made for another fleet, layout or run."""
    path = run_dir / CHECKPOINT
    want = identity(args)
    try:
        state, meta = migrations.upgrade(*load_checkpoint(path, {"algo": args.algo}), path)
        run = dict(meta.get("run", {}))
        # A setting only recorded where used (--init-from) must be absent from both or present in both.
        refuse_mismatch(path, run, want, [*sorted(set(run) - set(want)), *want], args.algo)
        # After the flags, so that a run resumed with another observation hears which flag made it.
        check_expected(path, meta, fleet_expectation(env))
    except CheckpointError as e:
        cli.fail(str(e))
    if meta["episode"] > args.episodes:
        cli.fail(f"--episodes {args.episodes}: the checkpoint {path} is already at episode {meta['episode']}")
    return state, meta


def refuse_mismatch(path: Path, run: dict, want: dict, keys, algo: str) -> None:
    """CheckpointError (one line naming the flag) at the first of ``keys`` whose recorded value differs;
    for the hyperparameters and reward weights, every differing field with both values."""
    for key in keys:
        if run.get(key) != want.get(key):
            have, value = run.get(key), want.get(key)
            if key == "wind":  # its fields are compared one by one: an absent one as what it stands for
                still = migrations.IMPLIED_RUN_SETTINGS["wind"]
                have, value = have or still, value or still
            if key in ("config", "reward", "wind") and isinstance(have, dict) and isinstance(value, dict):
                prefix = f"--{algo}." if key == "config" else f"--{key}."
                fields = [k for k in sorted(set(have) | set(value)) if have.get(k) != value.get(k)]
                diffs = "; ".join(f"{prefix}{k.replace('_', '-')} {have.get(k)!r}, this run has {value.get(k)!r}"
                                  for k in fields)
                raise CheckpointError(f"checkpoint {path}: was made with {diffs}")
            flag, have, value = _flag_of(key, have, value, algo)
            raise CheckpointError(f"checkpoint {path}: was made with {flag} {have!r}, this run has {value!r}")


#: Observation parts that --init-from may add to a fleet trained without them (learning/widen.py), each zero
#: in what such a fleet met: the teammates of a fleet that flew one UAV per area (all zeros is "no teammate"),
#: the wind estimate of a fleet trained in still air.
WIDENABLE_PARTS = ("teammates", "wind")


def read_init_checkpoint(args, env: FleetEnv) -> tuple[dict, tuple[int, int] | None]:
    """--init-from's checkpoint state, refused (exit 2, one line) unless it holds a full agent of this algorithm,
    sharing, schedule, n-step, hyperparameters and fleet; and where this run's observation appends
    :data:`WIDENABLE_PARTS` to the checkpoint's, ``(at, width)`` of the columns to widen it by."""
    path = checkpoint_file(args.init_from)
    expect = fleet_expectation(env)
    layout = expect.pop("layout")
    del expect["obs_dim"]  # the layout below says it
    widen = None
    try:
        state, meta = migrations.upgrade(*load_checkpoint(path, {"algo": args.algo, **expect}), path)
        added = appended_parts(meta.get("layout"), layout)
        if added is not None and set(added[2]) <= set(WIDENABLE_PARTS):
            widen = added[:2]
        else:
            check_expected(path, meta, {"layout": layout})
        if "agent" not in state:
            raise CheckpointError(f"checkpoint {path}: holds no training state (an exported model has no critics or "
                                  "optimiser; give the run folder)")
        run = dict(meta.get("run", {}))
        adds_wind = widen is not None and "wind" in added[2]
        if adds_wind and (run.get("wind", migrations.STILL_AIR) != migrations.STILL_AIR
                          or run.get("random_wind") is not None):
            raise CheckpointError(f"checkpoint {path}: flew in wind without observing it; its replay's wind columns "
                                  "cannot be filled in (widening to --observe-wind takes a still-air run)")
        # An absent skill set (in either) is the paper's six; a fleet that did not observe the wind may.
        keys = ("config", *LEARNING_SETTINGS, "skills", *(() if adds_wind else ("observe_wind",)))
        refuse_mismatch(path, run, identity(args), keys, args.algo)
    except CheckpointError as e:
        cli.fail(f"--init-from: {e}")
    return state, widen


# ------------------------------------------------------------------ the run
def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of ``episode`` (0-based) of a run seeded ``seed``: independent streams per pair."""
    return seed_of(seed, episode)


def episode_cities(seed: int, episode: int, n: int, size: float = 500.0):
    """The ``n`` cities (one per area) of ``episode`` under --new-cities-every-episode (never those of a
    plain --seed), of side ``size``."""
    return random_cities(np.random.SeedSequence([seed, episode, 1]), n, size=size)


def episode_airframes(args, episode: int) -> list[UavSpec]:
    """The fleet of ``episode`` under --random-airframes: every UAV's Table II index drawn in the run's range."""
    first = args.first_uav or 1
    return random_table2_fleet(args.n_uavs, first, first + args.n_uavs - 1,
                               np.random.SeedSequence([args.seed, episode, 2]))


def episode_wind(args, episode: int) -> WindConfig:
    """The wind of ``episode`` (0-based): --wind, or under --random-wind its own mean speed and direction (or
    still air, at --still-air-share)."""
    if args.random_wind is None:
        return args.wind
    lo, hi = args.random_wind
    rng = np.random.default_rng(np.random.SeedSequence([args.seed, episode, 3]))
    speed, direction = rng.uniform(lo, hi), rng.uniform(0.0, 360.0)
    # Drawn after the wind, so that a share of 0 leaves every earlier run's winds as they were.
    if args.still_air_share and rng.uniform() < args.still_air_share:
        return dataclasses.replace(args.wind, speed=0.0, direction=0.0, shear=0.0)
    return dataclasses.replace(args.wind, speed=float(speed), direction=float(direction))


def make_env(fleet, args, episode: int | None, wind: WindConfig | None = None) -> FleetEnv | FleetShard:
    """The run's env (a shard's rows of it under --shard); with ``episode`` given (new cities per
    episode), that episode's cities; in ``wind`` (default --wind)."""
    areas = cli.area_kwargs(args)
    size = areas.pop("area_size")
    cities = None if episode is None else episode_cities(args.seed, episode, len(fleet) // args.uavs_per_area, size)
    env = FleetEnv(fleet, backend=args.backend, seed=args.seed, cities=cities, horizon=args.horizon,
                   power_model=args.power_model, weights=args.reward, wind=args.wind if wind is None else wind,
                   observe_wind=args.observe_wind, area_size=size if cities is None else None,
                   team_reward=args.team_reward, **areas)
    rows = shard_of(args)
    return env if rows is None else FleetShard(env, *rows)


cell = outputs.csv_cell
"""metrics.csv's cells: floats exact, so that resumed and straight runs compare."""


def write_tables(run_dir: Path, rows: list[dict], uav_rows: list[dict]) -> None:
    """metrics.csv, per_uav.csv and averages.csv from the rows so far (atomically)."""
    extra = []
    for r in rows:
        extra += [k for k in r if k not in BASE_COLUMNS and k not in FEDERATION_COLUMNS and k not in extra]
    fed = [k for k in FEDERATION_COLUMNS if any(k in r for r in rows)]
    header = [*BASE_COLUMNS, *fed, *extra]
    outputs.write_csv(run_dir / "metrics.csv", header, [[cell(r.get(k)) for k in header] for r in rows])
    outputs.write_csv(run_dir / "per_uav.csv", PER_UAV_COLUMNS,
                      [[cell(r[k]) for k in PER_UAV_COLUMNS] for r in uav_rows])
    avg = block_averages(rows)
    cols = ["first_episode", "last_episode", *METRICS, "violations"]
    outputs.write_csv(run_dir / "averages.csv", cols, [[cell(a[k]) for k in cols] for a in avg])


def plot_curves(path: Path, rows: list[dict], title: str) -> None:
    """eta, W_T, c_T and reward per episode: raw and the 10-episode block average."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = np.array([r["episode"] for r in rows])
    avg = block_averages(rows)
    mid = np.array([(a["first_episode"] + a["last_episode"]) / 2 for a in avg])
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.6))
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.15, top=0.86, wspace=0.3)  # tight_layout costs more
    for ax, k in zip(axes, METRICS):
        ax.plot(ep, [r[k] for r in rows], lw=0.8, alpha=0.45, label="episode")
        ax.plot(mid, [a[k] for a in avg], "o-", lw=1.8, ms=3, label=f"{BLOCK}-episode average")
        ax.set(xlabel="episode", ylabel=LABELS[k])
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    outputs.write_figure(path, fig, dpi=80)


def run_config(args, agent, resumes: list[int], fed: FederatedTraining | None = None) -> dict:
    """config.json: what the run was, precisely enough to repeat it."""
    argv = {k: v for k, v in dataclasses.asdict(args).items() if k not in AGENTS}
    return {**provenance("train.py", args), "args": argv, "precision": run_precision(args),
            "device": str(resolve_device(args.device)),
            "algo_config": config_to_dict(algo_config(args)), "agent": agent.config(),
            "federation": None if fed is None else fed.config(),
            "seed": args.seed, "episode_seeds": "numpy SeedSequence([seed, episode]) (learning.loop.seed_of)",
            "resumed_at_episodes": resumes}


def write_federation(run_dir: Path, fed: FederatedTraining, title: str, figures: bool) -> None:
    """kl.npz (every round so far); with ``figures``, the heatmap of the last round and the mean-KL curve."""
    if not fed.episodes:
        return
    outputs.write_bytes(run_dir / "kl.npz", fed_plots.kl_npz(fed.episodes, fed.matrices))
    if figures:
        last = fed.matrices[-1]
        outputs.write_figure(run_dir / "kl_heatmap.png", fed_plots.kl_heatmap(
            last, title=f"{title}, episode {fed.episodes[-1]}: mean KL {fed_plots.mean_kl(last):.3g}"), dpi=100)
        outputs.write_figure(run_dir / "mean_kl.png", fed_plots.mean_kl_curve(
            {fed.settings["federation"]: (fed.episodes, fed.matrices)}, title=f"{title}: policy similarity"), dpi=100)


class Progress(Callback):
    """The progress bar: a slot per step, the last episode's eta, W_T and c_T (and mean KL) beside it."""

    def __init__(self, federated: bool):
        self.bar, self.federated = None, federated

    def on_slot(self, trainer, slot) -> None:
        self.bar.update(1)

    def on_row(self, trainer, row) -> None:
        live = {"KL": f"{row['fed_mean_kl']:.3g}"} if self.federated else {}
        self.bar.set_postfix(eta=f"{row['eta']:.3g}", W_T=f"{row['waiting_time']:.3g}",
                             c_T=f"{row['coverage']:.3g}", **live, refresh=False)


class ShardParts(Callback):
    """A shard's parts.csv: each episode's per-UAV sums (mjsim.shard.PARTS) that the merge rebuilds the
    fleet's eta, W_T and c_T from; in the checkpoint, so that a resumed shard writes them all."""

    name = "shard_parts"
    COLUMNS = ("episode", "uav", *PARTS)

    def __init__(self, run_dir: Path, first_uav: int):
        self.run_dir, self.first_uav, self.rows = run_dir, first_uav, []

    def on_episode(self, trainer, episode: int, result) -> dict:
        parts = result.metrics["parts"]
        self.rows += [[episode, self.first_uav + j, *(parts[k][j].item() for k in PARTS)]
                      for j in range(len(parts["energy_j"]))]
        return {}

    def on_row(self, trainer, row) -> None:
        outputs.write_csv(self.run_dir / SHARD_PARTS, self.COLUMNS, [[cell(v) for v in r] for r in self.rows])

    def state_dict(self) -> dict:
        return {"rows": [list(r) for r in self.rows]}

    def load_state_dict(self, state: dict) -> None:
        self.rows = [list(r) for r in state["rows"]]


class Estimate(Callback):
    """One line on stderr after the first ``after`` trained episodes this process flew (episodes whose row
    holds the agent's update statistics; all episodes for an agent that reports none): seconds per
    episode and the estimated time left and in total, so that a long run says early what it costs. The
    warm-up's episodes, which update nothing, would make the estimate too short."""

    def __init__(self, title: str, episodes: int, after: int = 10):
        self.title, self.episodes, self.after = title, episodes, after
        self.seconds, self.flown, self.said = [], 0, False

    def on_row(self, trainer, row) -> None:
        self.flown += 1
        trained = any(k not in BASE_COLUMNS and k not in FEDERATION_COLUMNS for k in row)
        if self.said or not (trained or self.flown > 2 * self.after):
            return
        self.seconds.append(float(row["seconds"]))
        if len(self.seconds) < self.after:
            return
        self.said = True
        per = float(np.mean(self.seconds))
        left = (self.episodes - int(row["episode"])) * per
        ends = time.strftime("%H:%M %Z", time.localtime(time.time() + left))
        cli.note(f"{self.title}: {per:.3g} s per trained episode over episodes {int(row['episode']) - self.after + 1}-"
                 f"{int(row['episode'])}; {left / 60:.1f} min left for the {self.episodes - int(row['episode'])} "
                 f"to go (ends about {ends})")


class RunFiles(Callback):
    """The run folder as the run goes: the tables every episode, checkpoint.pt every --checkpoint-every
    episodes (and after the last), the figures at checkpoints at most once a minute."""

    def __init__(self, run_dir: Path, args, fed: FederatedTraining | None, title: str, fed_title: str | None):
        self.run_dir, self.args, self.fed, self.title, self.fed_title = run_dir, args, fed, title, fed_title
        self.plotted = time.perf_counter()

    def on_row(self, trainer, row) -> None:
        write_tables(self.run_dir, trainer.rows, trainer.uav_rows)
        if self.fed is not None:
            write_federation(self.run_dir, self.fed, self.fed_title, figures=False)
        episode, args = row["episode"], self.args
        if episode % args.checkpoint_every == 0 or episode == args.episodes:
            meta = {"algo": args.algo, **fleet_expectation(trainer.env), "episode": episode, "seed": args.seed,
                    "config": config_to_dict(algo_config(args)), "run": identity(args),
                    "agent": trainer.agent.config()}
            save_checkpoint(self.run_dir / CHECKPOINT, trainer.state_dict(), meta)
            # Drawing is slow next to an episode's bookkeeping: redrawn at checkpoints at most once a minute.
            if time.perf_counter() - self.plotted > PLOT_EVERY_S and episode < args.episodes:
                plot_curves(self.run_dir / "learning_curves.png", trainer.rows, self.title)
                if self.fed is not None:
                    write_federation(self.run_dir, self.fed, self.fed_title, figures=True)
                self.plotted = time.perf_counter()


def main(args, fleet: list[UavSpec] | None = None) -> dict:
    """Train as ``args`` says; returns the metrics rows, their block averages and the run folder.

    ``fleet``: the UAVs to fly instead of paper_fleet(--n-uavs), as many as
    --n-uavs (scripts/experiments.py's fig10; no flag sets it). It is recorded
    in config.json but not in the checkpoint's identity: a resume must be
    given the same fleet.
    """
    paper = check_args(args)
    custom = fleet is not None
    if custom and len(fleet) != args.n_uavs:
        cli.fail(f"--n-uavs {args.n_uavs}: the fleet given has {len(fleet)} UAVs")
    if custom and args.random_airframes:
        cli.fail("--random-airframes draws Table II's airframes each episode; it cannot fly a fleet given as specs")
    fleet = list(fleet) if custom else paper
    run_dir = prepare_run_dir(args)
    torch.set_num_threads(args.torch_threads)
    keep_freed_memory()  # the updates' MiB-sized buffers would otherwise be page-faulted in afresh every slot
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    env = make_env(fleet, args, 0 if args.new_cities_every_episode else None)
    resumed = read_resume_checkpoint(args, run_dir, env) if args.resume else None
    # Read before any file is removed; a resume continues from its own checkpoint instead.
    initial, widen = read_init_checkpoint(args, env) if args.init_from is not None and resumed is None else (None, None)
    try:
        # A resumed agent's skills come from its checkpoint, not from --skills-dir.
        agent = build_agent(args.algo, env, algo_config(args), args.seed, None if args.resume else args.skills_dir,
                            sharing=args.sharing, schedule=UpdateSchedule(args.train_freq, args.gradient_steps),
                            n_step=args.n_step, device=str(resolve_device(args.device)), skills=args.skills)
    except CheckpointError as e:
        cli.fail(f"--skills-dir: {e}")
    settings = federation_settings(args)
    fed = None if settings is None else FederatedTraining(settings, env, agent, args.seed)
    def env_for(ep: int) -> FleetEnv:
        nonlocal env
        wind = episode_wind(args, ep)
        if args.random_airframes:
            env = make_env(episode_airframes(args, ep), args, ep if args.new_cities_every_episode else None, wind)
            agent.set_airframes(env.airframe_features())
        elif (args.new_cities_every_episode and ep > 0) or args.random_wind is not None:
            env = make_env(fleet, args, ep if args.new_cities_every_episode else None, wind)
        return env

    airframes = "" if args.first_uav in (None, 1) else f" (j = {args.first_uav}..{args.first_uav + args.n_uavs - 1})"
    if args.random_airframes:
        airframes += ", random airframes"
    title = f"{args.algo}, {args.backend} backend, {args.n_uavs} UAVs{airframes}, seed {args.seed}"
    fed_title = None if fed is None else f"{args.algo} + {args.federation}, {args.n_uavs} UAVs"
    rows = shard_of(args)
    if rows is not None:
        title += f", shard {args.shard} of {args.shards} (UAVs {rows[0] + 1}..{rows[0] + rows[1]})"
    parts = None if rows is None else ShardParts(run_dir, rows[0] + 1)
    progress, files = Progress(fed is not None), RunFiles(run_dir, args, fed, title, fed_title)
    callbacks = [c for c in (fed, parts, progress, files, Estimate(title, args.episodes)) if c is not None]
    trainer = Trainer(agent, env_for, lambda ep: episode_seed(args.seed, ep), args.episodes, callbacks,
                      first_uav=1 if rows is None else rows[0] + 1)
    # Loaded in full before anything in the folder is touched: a checkpoint whose tensors do not fit
    # this run's networks leaves the run as it was.
    loads = []
    if initial is not None:
        def init() -> None:
            if widen is not None:  # the new columns start at zero weight: the old fleet wherever they read zero
                initial["agent"] = widen_inputs(initial["agent"], agent.state_dict(), *widen)
            agent.load_state_dict(initial["agent"])
        loads.append(("--init-from", args.init_from, init))
    if resumed is not None:
        loads.append(("--resume", run_dir / CHECKPOINT, lambda: trainer.load_state_dict(resumed[0])))
    for flag, path, load in loads:
        try:
            load()
        except (RuntimeError, ValueError, KeyError, TypeError, IndexError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            cli.fail(f"{flag}: checkpoint {path} does not fit this run's agent ({type(e).__name__}: {first[:300]})")
    # Start clean: no earlier checkpoint a later --resume could pick up by mistake.
    for name in (outputs.MANIFEST,) if args.resume else (*OUTPUTS, *FEDERATION_OUTPUTS, SHARD_PARTS, outputs.MANIFEST):
        (run_dir / name).unlink(missing_ok=True)
    config = run_config(args, agent, trainer.resumes, fed)
    if rows is not None:  # what the merge (skyfed/wiring/shards.py) needs beside the shard's files
        config["shard"] = {"shard": args.shard, "shards": args.shards, "first": rows[0], "count": rows[1],
                           "n_uavs": args.n_uavs, "n_ues": env.fleet.mec.n_ues,
                           "horizon_s": args.horizon * env.fleet.mec.dt}
    if custom:  # the recorded command cannot repeat it: the specs themselves
        config["fleet"] = [dataclasses.asdict(s) for s in fleet]
    outputs.write_json(run_dir / "config.json", config)
    files.plotted = time.perf_counter()
    with cli.progress(total=args.episodes * args.horizon, initial=trainer.start * args.horizon, unit="slot",
              desc=f"train {args.algo} ({args.backend})", dynamic_ncols=True) as progress.bar:
        rows = trainer.run()
    write_tables(run_dir, rows, trainer.uav_rows)
    plot_curves(run_dir / "learning_curves.png", rows, title)
    written = OUTPUTS if parts is None else (*OUTPUTS, SHARD_PARTS)
    if fed is not None:
        write_federation(run_dir, fed, fed_title, figures=True)
        written = (*OUTPUTS, *FEDERATION_OUTPUTS)
    outputs.write_json(run_dir / outputs.MANIFEST, {"script": "train.py", "files": sorted(written),
                                                    "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    last = block_averages(rows)[-1]
    print(f"\n{title}: episodes {last['first_episode']}-{last['last_episode']} average: "
          f"eta {last['eta']:.3g} KB/J, W_T {last['waiting_time']:.3g} s, c_T {last['coverage']:.3g}, "
          f"return {last['reward']:.4g}, violations {last['violations']:.3g} per UAV")
    if fed is not None:
        sec = [r["fed_seconds"] for r in rows[-BLOCK:]]
        print(f"federation {args.federation}: last mean KL {fed_plots.mean_kl(fed.matrices[-1]):.3g}, "
              f"{np.mean(sec):.3g} s per round over the last {len(sec)} episodes")
    print(f"written: {run_dir}/{', '.join(written)}, manifest.json")
    return {"rows": rows, "averages": block_averages(rows), "run_dir": str(run_dir)}

