"""Reproduce the paper's section V: one command per table or figure, at three scales, resumable.

    python scripts/experiments.py fig4 --preset quick --backend kinematic --out out/exp/fig4
    python scripts/experiments.py fig4 --preset quick --backend kinematic --out out/exp/fig4 --resume

An experiment is a list of cells, each one training run (``scripts/train.py``)
or one evaluation (``scripts/evaluate.py``), run in order. Cell ``ID`` works
in ``DIR/cells/ID/`` (a training cell: ``run/`` is train.py's run folder,
``model/`` the export_policy.py model the evaluations fly; an evaluation
cell: ``eval/`` is evaluate.py's output folder). Before it works it writes
its resolved settings to ``started.json``; it is finished when
``DIR/cells/ID/cell.json`` exists: written last and atomically, it holds the
settings, its results and the machine it ran on. A cell's settings hold
everything its result depends on: an evaluation's include the settings of
every cell it reads (the models it flies, the KL matrix it ranks by), and
every cell that flies the shipped skills (table3's, every SHDRLN fleet)
records their sha256, so a retrained model or re-pretrained skills rerun
whatever used them. Then the experiment writes its PNGs, CSVs,
``summary.json`` (results and the resolved settings of every cell; strict
JSON), ``cells.csv`` (every cell, whether it ran or was skipped, its seconds)
and ``provenance.json`` (command, commit, versions, machine, wall time) into
DIR, then ``manifest.json`` (mjsim/outputs.py: a killed run leaves the
earlier complete files or none). ``DIR/experiment.json`` records what the
cells were made for. The files are made by scripts/experiment_reports.py.

``--resume`` skips every cell finished with its current settings and reruns
the others: an unfinished one begun with the same settings continues (a
training cell from its checkpoint with train.py's own --resume, so its
metrics are those of an uninterrupted run), any other starts again. Its
summary equals an uninterrupted run's. It refuses a DIR made for another
experiment, preset, backend or settings, and table5 refuses cells timed on
another machine or with other --torch-threads. Without --resume a DIR
holding an earlier run (cells, an experiment.json, a manifest or one of the
files) is refused unless --overwrite, which removes it first. A finished
training cell's checkpoint (replay buffers: up to ~800 MB at 20 UAVs) is
deleted once its model is exported, unless --keep-checkpoints.

The experiments, their cells, the files each writes besides summary.json,
cells.csv and provenance.json, and the quick preset's expected wall time:
scripts/experiment_reports.py.

Learning hyperparameters are train.py's defaults except :data:`OVERRIDES`
(the README's runs: target entropies, the shipped skills). Trained fleets
are evaluated on their training cities (the paper's fixed task areas:
evaluate.py --seed = the training seed) in episodes they never flew, acting
greedily as evaluate.py does (:data:`EVALUATION`); Table IV flies its normal and
swapped fleets both greedily and sampled. ``--policy-rate`` sets eq. (28)'s
policy step of every DFRL cell (train.py's flag).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import cli
import evaluate
import experiment_reports as reports
import export_policy
import numpy as np
import plot_curves
import torch
import train
import tyro
from experiment_policies import dsn_depth, model_factory, registered, similarity_halves, skills_digest, visited_kl
from experiment_reports import LABELS, TABLE4_SWAPS, TABLE5_METHODS, fig10_values, machine

import policies
from learning.checkpoint import versions
from mjsim import outputs
from mjsim.checks import choice, in_range, integer
from mjsim.fleet import UavSpec, paper_spec
from mjsim.sim import BACKENDS

ROOT = Path(__file__).resolve().parent.parent
SKILLS_DIR = policies.SKILLS_DIR

# ------------------------------------------------------------------ settings
#: Learning hyperparameters that differ from train.py's defaults, per algorithm: the
#: README's temperature setting. Target entropy 0.5 ln 17 (SAC) or 0.5 ln 6 (the SPN),
#: since with the paper's -1 the temperature only falls; and alpha starting at 1 with
#: a 10 x faster learning rate, since from the paper's 0.01 at 3e-4 alpha needs some
#: 50 episodes to reach a level that matters against Q values in the hundreds, and
#: the policy collapses first. Change them here; every cell records what it used.
OVERRIDES: dict[str, dict] = {
    "sac": {"target_entropy": 1.417, "init_alpha": 1.0, "alpha_lr": 3e-3},
    "shdrln": {"target_entropy": 0.896, "init_alpha": 1.0, "alpha_lr": 3e-3},
    "d3qn": {},
}
#: Table V's cells only, on top of OVERRIDES: learn from the first slots on, so
#: that a few timed episodes measure training (updates) rather than the warm-up's
#: untrained flight (SAC: batches of 128 from 128 transitions; the SPN: from 8
#: skill transitions, some 30 slots).
TIMING_OVERRIDES: dict[str, dict] = {"sac": {"warmup": 128}, "shdrln": {"warmup": 8}}
#: TIMING_OVERRIDES apply where Table V times fewer episodes than this, the paper's 50: over 50
#: episodes train.py's warm-up (1,000 transitions: 50 slots at 20 UAVs) hardly counts, and the
#: paper timed its own defaults.
TIMING_OVERRIDES_BELOW = 50
#: How trained fleets fly in the evaluations (evaluate.py's default: greedy).
EVALUATION = {"sample_actions": False}
#: fig6 / table4: at most this many evenly spaced decision states per UAV enter its KL row.
KL_STATES = 4096
#: fig10's group-size sweep: the HuG's coverage radius (the paper's 100 m).
GROUP_SWEEP_COVERAGE = 100.0
#: A fixed word in the seed of Table IV's network draws, [evaluation seed, SWAP_SEED_WORD, policy
#: index], that keeps their stream apart from the other streams derived from the same seed
#: (train.episode_seed's [seed, episode], evaluate.py's seed + episode).
SWAP_SEED_WORD = 11

#: Method key -> (train.py --algo, --federation); experiment_reports.LABELS names them.
METHODS = {"shdrln": ("shdrln", "none"), "sac": ("sac", "none"), "d3qn": ("d3qn", "none"),
           "shdrln-dfrl": ("shdrln", "dfrl"), "shdrln-fedavg": ("shdrln", "fedavg"),
           "sac-dfrl": ("sac", "dfrl"), "sac-fedavg": ("sac", "fedavg")}
METRICS = evaluate.METRICS
#: Per-episode columns of metrics.csv a training cell keeps.
CURVE_KEYS = ("eta", "waiting_time", "coverage", "reward", "violations", "fed_mean_kl", "fed_exchanged")


# ------------------------------------------------------------------ presets
@dataclass(frozen=True)
class Episodes:
    """Episodes per cell."""

    train: int
    """Training episodes of the fleets of fig4, fig5, fig6 and table4."""
    sweep: int
    """Training episodes of every run of fig7, fig8 and fig9."""
    fig10: int
    """Training episodes of every fig10 run (its eta is the mean over them, as the paper's)."""
    timing: int
    """Table V: episodes trained and episodes tested per cell (the seconds are scaled to 50)."""
    test: int
    """Test episodes per policy (table3, fig5, fig6, table4; the paper's 100)."""


@dataclass(frozen=True)
class Sweeps:
    """The sweeps of fig7, fig8, fig9 and Table V."""

    seeds: tuple[int, ...]
    """Seeds of every run of fig7, fig8 and fig9."""
    fig8_G: tuple[int, ...]
    """fig8's G values, each >= 2 (the paper's 20, 15, 10, 5 of 20 UAVs)."""
    fig9_V: tuple[float, ...]
    """fig9's link success probabilities V (the paper's 0, 0.1, 0.25, 0.5, 1)."""
    table5_L: tuple[int, ...]
    """Table V's summed depths L: hidden layers of the SPN plus those of the DSNs (the paper's 6, 7, 8)."""


@dataclass(frozen=True)
class Fig10:
    """fig10's methods and sweeps."""

    methods: tuple[str, ...]
    """Its methods (keys of METHODS)."""
    group: int
    """HuG size (UAVs besides the standard one) of the coverage, speed and compute sweeps (the paper's 19)."""
    coverage: tuple[float, ...]
    """(a): the HuG's coverage radius R*, m (the paper's 60-100)."""
    group_sizes: tuple[int, ...]
    """(b): HuG sizes, at coverage radius 100 m (the paper's 4, 9, 14, 19, 24)."""
    group_G: int
    """(b): DFRL's G (the paper's 5)."""
    speed: tuple[float, ...]
    """(c): the HuG's V_max, m/s (the paper's 10-30)."""
    compute_ghz: tuple[float, ...]
    """(d): the HuG's f_max, GHz (the paper's 6-10)."""


@dataclass(frozen=True)
class Preset:
    """The scale of every experiment."""

    n_uavs: int
    """UAVs of every trained fleet (the paper fleet j = 1..n) and of their evaluations."""
    baseline_uavs: int
    """UAVs of table3, which trains nothing (so the paper's 20 cost little)."""
    horizon: int
    """Slots per episode (T)."""
    seeds: tuple[int, ...]
    """Seeds of fig4's curves (each seed its own cities); the first also seeds every single-seed cell."""
    checkpoint_every: int
    """Episodes between a training cell's checkpoints (what a killed cell loses at most)."""
    dfrl_G: int
    """DFRL's group size G (eq. 27) wherever the experiment does not sweep it (the paper's 10 of 20)."""
    episodes: Episodes
    sweeps: Sweeps
    fig10: Fig10


PRESETS = {
    "smoke": Preset(n_uavs=2, baseline_uavs=2, horizon=5, seeds=(0,), checkpoint_every=1, dfrl_G=2,
                    episodes=Episodes(train=2, sweep=2, fig10=1, timing=1, test=1),
                    sweeps=Sweeps(seeds=(0,), fig8_G=(2,), fig9_V=(0.0, 1.0), table5_L=(6,)),
                    fig10=Fig10(methods=("shdrln-dfrl", "sac"), group=1, coverage=(100.0,), group_sizes=(1,),
                                group_G=2, speed=(30.0,), compute_ghz=(10.0,))),
    "quick": Preset(n_uavs=4, baseline_uavs=20, horizon=150, seeds=(0, 1, 2), checkpoint_every=5, dfrl_G=2,
                    episodes=Episodes(train=20, sweep=15, fig10=8, timing=3, test=10),
                    sweeps=Sweeps(seeds=(0,), fig8_G=(4, 3, 2), fig9_V=(0.0, 0.1, 0.25, 0.5, 1.0),
                                  table5_L=(6, 7, 8)),
                    fig10=Fig10(methods=("shdrln-dfrl", "shdrln", "sac"), group=3, coverage=(60.0, 80.0, 100.0),
                                group_sizes=(1, 3, 5), group_G=2, speed=(10.0, 20.0, 30.0),
                                compute_ghz=(6.0, 8.0, 10.0))),
    "paper": Preset(n_uavs=20, baseline_uavs=20, horizon=150, seeds=(0, 1, 2), checkpoint_every=25, dfrl_G=10,
                    episodes=Episodes(train=500, sweep=500, fig10=500, timing=50, test=100),
                    sweeps=Sweeps(seeds=(0, 1, 2), fig8_G=(20, 15, 10, 5), fig9_V=(0.0, 0.1, 0.25, 0.5, 1.0),
                                  table5_L=(6, 7, 8)),
                    fig10=Fig10(methods=("shdrln-dfrl", "shdrln-fedavg", "shdrln", "sac-dfrl", "sac"), group=19,
                                coverage=(60.0, 70.0, 80.0, 90.0, 100.0), group_sizes=(4, 9, 14, 19, 24),
                                group_G=5, speed=(10.0, 15.0, 20.0, 25.0, 30.0),
                                compute_ghz=(6.0, 7.0, 8.0, 9.0, 10.0))),
}


def check_preset(name: str, p: Preset) -> None:
    """A preset's values fit together (ValueError naming the preset and the field)."""
    where = f"--preset {name}:"
    if p.n_uavs < 2:
        raise ValueError(f"{where} n_uavs must be >= 2 (Table IV's halves of the fleet), got {p.n_uavs}")
    fields = {"baseline_uavs": p.baseline_uavs, "horizon": p.horizon, "checkpoint_every": p.checkpoint_every,
              "fig10.group": p.fig10.group,
              **{f"episodes.{f.name}": getattr(p.episodes, f.name) for f in dataclasses.fields(p.episodes)}}
    for f, v in fields.items():
        integer(f"{where} {f}", v, minimum=1)
    tuples = {"seeds": p.seeds, **{f"sweeps.{f.name}": getattr(p.sweeps, f.name) for f in dataclasses.fields(p.sweeps)},
              **{f"fig10.{f}": getattr(p.fig10, f) for f in ("methods", "coverage", "group_sizes", "speed",
                                                              "compute_ghz")}}
    for f, v in tuples.items():
        if not v or len(set(v)) != len(v):
            raise ValueError(f"{where} {f} must be a non-empty tuple of distinct values, got {v}")
    for s in (*p.seeds, *p.sweeps.seeds):
        integer(f"{where} seeds", s, minimum=0)
    # DFRL's group holds each UAV itself first (federation.aggregate.top_g): G = 1 shares nothing.
    integer(f"{where} dfrl_G", p.dfrl_G, minimum=2, maximum=p.n_uavs)
    integer(f"{where} fig10.group_G", p.fig10.group_G, minimum=2)
    for g in p.sweeps.fig8_G:
        integer(f"{where} sweeps.fig8_G", g, minimum=2, maximum=p.n_uavs)
    for v in p.sweeps.fig9_V:
        in_range(f"{where} sweeps.fig9_V", v, 0.0, 1.0)
    for m in p.fig10.methods:
        choice(f"{where} fig10.methods entry", m, [k for k in METHODS if k != "d3qn"])


# ------------------------------------------------------------------ cells
@dataclass(frozen=True)
class TrainSpec:
    """One train.py run."""

    algo: str
    seed: int
    episodes: int
    n_uavs: int
    federation: str = "none"
    G: int | None = None
    link_success: float = 1.0
    config: tuple[tuple[str, object], ...] = ()
    """Hyperparameters set on top of OVERRIDES (table5's depth and warm-up)."""
    fleet: tuple[UavSpec, ...] | None = None
    """Custom UAVs (fig10); None: paper_fleet(n_uavs)."""


@dataclass(frozen=True)
class EvalSpec:
    """One evaluate.py run over several policies.

    ``policies``: (label, source) pairs, a source being ``{"baseline": NAME}``
    (a name of scripts/policies.py's POLICIES), ``{"model": CELL}`` (the
    model a training cell exported) or ``{"model": CELL, "swap": "all" |
    "top" | "bottom", "kl": [CELL, LABEL]}`` (Table IV: the fleet's decision
    networks swapped at random among all of them, or among each UAV's most /
    least similar half by the KL matrix that evaluation cell CELL measured
    for LABEL).
    """

    policies: tuple[tuple[str, dict], ...]
    seed: int
    episodes: int
    n_uavs: int
    kl: bool = False
    """Record the visited states and measure each trained fleet's KL matrix (:func:`visited_kl`)."""
    sample_actions: bool = EVALUATION["sample_actions"]
    """Trained fleets draw their actions instead of taking the most likely (evaluate.py --sample-actions)."""


@dataclass(frozen=True)
class Cell:
    """One unit of work, finished atomically: ``settings`` (JSON) is what it was made with."""

    id: str
    spec: TrainSpec | EvalSpec
    settings: dict

    @property
    def kind(self) -> str:
        """"train" (a train.py run) or "evaluate" (an evaluate.py run): the key of its runner in RUNNERS."""
        return "train" if isinstance(self.spec, TrainSpec) else "evaluate"


@dataclass(frozen=True)
class Context:
    """What every cell and report of one invocation shares."""

    name: str
    preset_name: str
    preset: Preset
    backend: str
    out: Path
    torch_threads: int = 1
    keep_checkpoints: bool = False
    policy_rate: float | None = None
    """train.py --policy-rate of every DFRL cell (None: eq. (28) as printed)."""

    @property
    def cells_dir(self) -> Path:
        """DIR/cells: one folder per cell, named by its id."""
        return self.out / "cells"


def _jsonable(obj) -> dict:
    """``obj`` as it reads back from a strict JSON file (tuples as lists, NaN as null)."""
    return json.loads(outputs.dumps_json(obj, indent=None))


def hyperparameters(algo: str, changes: dict | None = None):
    """train.py's default hyperparameters of ``algo`` with OVERRIDES and ``changes`` applied (None if it has none)."""
    default = policies.AGENTS[algo].make_default()
    if default is None:
        return None
    return dataclasses.replace(default, **{**OVERRIDES.get(algo, {}), **(changes or {})})


def train_args(ctx: Context, spec: TrainSpec, run_dir: Path, resume: bool = False, skills_dir: Path = SKILLS_DIR):
    """The train.Args of a training cell."""
    kw = dict(algo=spec.algo, backend=ctx.backend, n_uavs=spec.n_uavs, episodes=spec.episodes, seed=spec.seed,
              run_dir=Path(run_dir), checkpoint_every=min(ctx.preset.checkpoint_every, spec.episodes),
              resume=resume, overwrite=not resume, skills_dir=Path(skills_dir), horizon=ctx.preset.horizon,
              torch_threads=ctx.torch_threads, federation=spec.federation, G=spec.G,
              link_success=float(spec.link_success))
    if spec.federation == "dfrl":
        kw["policy_rate"] = ctx.policy_rate
    config = hyperparameters(spec.algo, dict(spec.config))
    if config is not None:
        kw[spec.algo] = config
    return train.Args(**kw)


def skills_settings() -> dict:
    """What a cell that flies the shipped skills records of them: their sha256 and the DSNs' depth."""
    return {"sha256": skills_digest(), "dsn_hidden_layers": dsn_depth()}


def train_cell(ctx: Context, cell_id: str, spec: TrainSpec) -> Cell:
    """A training cell with its resolved settings: train.py's resolved federation and hyperparameters,
    the fleet, the skills it flies (SHDRLN) and the command that repeats it (run folder and skills
    relative to DIR and the repository)."""
    args = train_args(ctx, spec, Path("DIR/cells") / cell_id / "run", skills_dir=SKILLS_DIR.relative_to(ROOT))
    # The command of a fresh run in an empty folder; with train.py's thread count, since --torch-threads
    # may change between a run and its --resume (as train.py allows) without making its cells stale.
    shown = dataclasses.replace(args, overwrite=False, torch_threads=1)
    settings = {"kind": "train", "algo": spec.algo, "backend": ctx.backend, "n_uavs": spec.n_uavs,
                "horizon": ctx.preset.horizon, "episodes": spec.episodes, "seed": spec.seed,
                "federation": train.federation_settings(args),
                "hyperparameters": policies.config_to_dict(train.algo_config(args)),
                "fleet": "paper" if spec.fleet is None else [dataclasses.asdict(s) for s in spec.fleet],
                "command": train.command_line("train.py", shown)}
    if spec.algo == "shdrln":
        settings["skills"] = skills_settings()
    return Cell(cell_id, spec, _jsonable(settings))


def _reads(source: dict) -> list[str]:
    """The cells a policy source reads: the model it flies, the evaluation whose KL matrix it ranks by."""
    return ([source["model"]] if "model" in source else []) + ([source["kl"][0]] if "kl" in source else [])


def eval_cell(ctx: Context, cell_id: str, spec: EvalSpec, earlier: Sequence[Cell] = ()) -> Cell:
    """An evaluation cell with its resolved settings, which hold the settings of every cell it reads
    (among ``earlier``, the cells before it; ValueError if one is not there): a retrained model reruns it."""
    before = {c.id: c for c in earlier}
    reads = {}
    for _, source in spec.policies:
        for dep in _reads(source):
            if dep not in before:
                raise ValueError(f"cell {cell_id} reads cell {dep}, which does not come before it")
            reads[dep] = before[dep].settings
    settings = {"kind": "evaluate", "policies": dict(spec.policies), "backend": ctx.backend,
                "n_uavs": spec.n_uavs, "horizon": ctx.preset.horizon, "episodes": spec.episodes,
                "seed": spec.seed, "kl": spec.kl, "sample_actions": spec.sample_actions, "reads": reads}
    if spec.kl:
        settings["kl_states"] = KL_STATES
    if any(source.get("baseline", "").startswith("skill:") for _, source in spec.policies):
        settings["skills"] = skills_settings()
    return Cell(cell_id, spec, _jsonable(settings))


def method_cell(ctx: Context, method: str, seed: int, episodes: int, **kw) -> Cell:
    """``train-<method>[-<tag>]-s<seed>``: a method of METHODS trained on the paper fleet (or ``fleet``)."""
    algo, federation = METHODS[method]
    tag = kw.pop("tag", "")
    fleet = kw.pop("fleet", None)
    n = len(fleet) if fleet is not None else ctx.preset.n_uavs
    if federation == "dfrl" and kw.get("G") is None:
        kw["G"] = min(ctx.preset.dfrl_G, n)
    spec = TrainSpec(algo, seed, episodes, n, federation=federation, fleet=fleet, **kw)
    return train_cell(ctx, f"train-{method}{'-' + tag if tag else ''}-s{seed}", spec)


def baselines_cell(ctx: Context, seed: int) -> Cell:
    """``eval-baselines-s<seed>``: random and manual on the trained fleets' cities of ``seed`` (the curves' levels)."""
    spec = EvalSpec((("random", {"baseline": "random"}), ("manual", {"baseline": "manual"})), seed,
                    ctx.preset.episodes.test, ctx.preset.n_uavs)
    return eval_cell(ctx, f"eval-baselines-s{seed}", spec)


# ------------------------------------------------------------------ running cells
MARKER = "cell.json"
#: The settings a cell began with, written before it works: an unfinished cell continues only with these.
STARTED = "started.json"


def read_json(path: Path) -> dict | None:
    """A JSON file's content, or None (missing, or unreadable: a cell's files are written atomically,
    so that means it was never finished)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def read_marker(cell_dir: Path) -> dict | None:
    """A finished cell's record, or None."""
    return read_json(cell_dir / MARKER)


def reset_dir(path: Path) -> None:
    """An empty folder at ``path`` (an unfinished cell's leftovers removed)."""
    shutil.rmtree(path, ignore_errors=True)
    path.mkdir(parents=True)


@contextmanager
def cell_log(cell_dir: Path) -> Iterator[None]:
    """Send what the scripts print (tables, 'written: ...') to the cell's log.txt; progress bars stay on stderr."""
    with open(cell_dir / "log.txt", "a") as f, redirect_stdout(f):
        yield


def run_train(ctx: Context, cell: Cell, cell_dir: Path, results: dict) -> dict:
    """Train (continuing a checkpoint that run_cell kept), export the model; the per-episode metrics."""
    spec = cell.spec
    run_dir = cell_dir / "run"
    resume = (run_dir / policies.CHECKPOINT).is_file()
    if not resume:
        shutil.rmtree(run_dir, ignore_errors=True)
    with cell_log(cell_dir):
        fleet = None if spec.fleet is None else list(spec.fleet)
        train.main(train_args(ctx, spec, run_dir, resume=resume), fleet=fleet)
        # float32: the evaluations fly exactly the trained weights.
        export_policy.main(export_policy.Args(checkpoint=run_dir, out=cell_dir / "model", dtype="float32",
                                              overwrite=True))
    metrics = plot_curves.read_columns(run_dir / "metrics.csv", (*CURVE_KEYS, "seconds"))
    per_uav = plot_curves.read_columns(run_dir / "per_uav.csv", ("episode", "eta"))
    episode = per_uav["episode"].astype(np.int64)
    return {"curve": {k: metrics[k].tolist() for k in CURVE_KEYS if k in metrics},
            "per_uav_eta": [per_uav["eta"][episode == e].tolist() for e in np.unique(episode)],
            "seconds": metrics["seconds"].tolist(), "machine": machine()}


def swap_choices(source: dict, results: dict, n: int) -> list[list[int]]:
    """Table IV: per UAV, the networks it may take (all, or its most / least similar half)."""
    if source["swap"] == "all":
        return [list(range(n)) for _ in range(n)]
    kl_cell, kl_label = source["kl"]
    top, bottom = similarity_halves(np.array(results[kl_cell]["kl"][kl_label], float))
    return top if source["swap"] == "top" else bottom


def run_eval(ctx: Context, cell: Cell, cell_dir: Path, results: dict) -> dict:
    """evaluate.py over the cell's policies; their metrics, test seconds, swaps and KL matrices."""
    spec = cell.spec
    shutil.rmtree(cell_dir / "eval", ignore_errors=True)
    factories, names, choices, built = {}, [], {}, {}
    for i, (label, source) in enumerate(spec.policies):
        if "baseline" in source:
            names.append(source["baseline"])
            continue
        if source.get("swap"):
            choices[label] = swap_choices(source, results, spec.n_uavs)
        seed = int(np.random.SeedSequence([spec.seed, SWAP_SEED_WORD, i]).generate_state(1)[0])
        factories[label] = model_factory(ctx.cells_dir / source["model"] / "model", choices.get(label), seed,
                                         not spec.sample_actions, spec.kl, built, label)
        names.append(label)
    args = evaluate.Args(policy=names, backend=ctx.backend, episodes=spec.episodes, seed=spec.seed,
                         out=cell_dir / "eval", n_uavs=spec.n_uavs, horizon=ctx.preset.horizon, overwrite=True,
                         sample_actions=spec.sample_actions)
    with registered(factories), cell_log(cell_dir):
        summary = evaluate.main(args)
    out = {"metrics": {label: summary[name] for (label, _), name in zip(spec.policies, names)},
           "test_seconds": {label: p.seconds for label, p in built.items()}, "machine": machine()}
    if choices:
        out["choices"] = choices
    if spec.kl:
        out["kl"] = {label: visited_kl(p.agent, p.states, KL_STATES, p.decided).tolist()
                     for label, p in built.items()}
    return out


RUNNERS = {"train": run_train, "evaluate": run_eval}


def run_cell(ctx: Context, cell: Cell, results: dict) -> tuple[dict, str]:
    """Run ``cell`` unless it finished with these settings; its record (as read back from cell.json) and
    whether it "ran" or was "skipped".

    An unfinished cell begun with these settings (its started.json) keeps its
    files, so that a training cell continues from its checkpoint; any other
    earlier content is removed first.
    """
    cell_dir = ctx.cells_dir / cell.id
    done = read_marker(cell_dir)
    if done is not None and done.get("settings") == cell.settings:
        return done, "skipped"
    # Finished or begun with other settings (or by a version that did not record them): nothing of it
    # can be reused; a checkpoint would make train.py continue, or refuse, another run.
    if done is not None or read_json(cell_dir / STARTED) != cell.settings:
        reset_dir(cell_dir)
    outputs.write_json(cell_dir / STARTED, cell.settings)
    t0 = time.perf_counter()
    result = RUNNERS[cell.kind](ctx, cell, cell_dir, results)
    record = {"cell": cell.id, "kind": cell.kind, "settings": cell.settings, "result": result,
              "seconds": time.perf_counter() - t0, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    outputs.write_json(cell_dir / MARKER, record)
    if cell.kind == "train" and not ctx.keep_checkpoints:
        # The model is exported and the marker written: the checkpoint (replay, optimisers) is no longer needed.
        (cell_dir / "run" / policies.CHECKPOINT).unlink(missing_ok=True)
    # What a resumed run reads, so that both build the same summary (NaN as null, tuples as lists).
    return read_marker(cell_dir), "ran"


def check_timing_machine(ctx: Context, cells: list[Cell]) -> None:
    """The finished cells that a run would skip were timed on this machine with these torch threads
    (ValueError naming the first that was not): one table's seconds are never from two machines."""
    here = machine()
    for c in cells:
        done = read_marker(ctx.cells_dir / c.id)
        if done is None or done.get("settings") != c.settings:
            continue  # it will run here
        there = done.get("result", {}).get("machine")
        if reports.timing_machine(there) != reports.timing_machine(here):
            raise ValueError(f"--resume: cell {c.id} was timed on {reports.describe_machine(there)}, this run has "
                             f"{reports.describe_machine(here)}; {ctx.name} does not mix machines or thread "
                             "counts: resume it where it began, with its --torch-threads, or pass --overwrite")


# ------------------------------------------------------------------ the experiments
TABLE3_POLICIES = [(f"Strategy {i} ({n})", f"skill:{n}") for i, n in
                   enumerate(("cover_ues", "cover_backlog", "save_energy", "balance_dwell", "connect_uncovered",
                              "cover_blocks"), start=1)] + [("Random policy", "random"), ("Manual policy", "manual")]


def table3_cells(ctx: Context) -> list[Cell]:
    """Table III: one evaluation per policy (each shipped skill alone, random, manual) on baseline_uavs UAVs."""
    p = ctx.preset
    return [eval_cell(ctx, f"eval-{name.replace(':', '-')}",
                      EvalSpec(((label, {"baseline": name}),), p.seeds[0], p.episodes.test, p.baseline_uavs))
            for label, name in TABLE3_POLICIES]


def fig4_cells(ctx: Context) -> list[Cell]:
    """Fig. 4: SHDRLN, SAC and D3QN per seed, each seed followed by random and manual on its cities."""
    p = ctx.preset
    cells = []
    for seed in p.seeds:
        cells += [method_cell(ctx, m, seed, p.episodes.train) for m in ("shdrln", "sac", "d3qn")]
        cells.append(baselines_cell(ctx, seed))
    return cells


def fig5_cells(ctx: Context) -> list[Cell]:
    """Fig. 5: the three fleets, then one evaluation of them with random and manual."""
    p, seed = ctx.preset, ctx.preset.seeds[0]
    methods = ("shdrln", "sac", "d3qn")
    cells = [method_cell(ctx, m, seed, p.episodes.train) for m in methods]
    sources = tuple((LABELS[m], {"model": f"train-{m}-s{seed}"}) for m in methods) \
        + (("random", {"baseline": "random"}), ("manual", {"baseline": "manual"}))
    return cells + [eval_cell(ctx, "eval-methods", EvalSpec(sources, seed, p.episodes.test, p.n_uavs), cells)]


def fig6_cells(ctx: Context) -> list[Cell]:
    """Fig. 6: an SHDRLN and an SAC fleet, then one evaluation that measures their KL matrices."""
    p, seed = ctx.preset, ctx.preset.seeds[0]
    cells = [method_cell(ctx, m, seed, p.episodes.train) for m in ("shdrln", "sac")]
    sources = tuple((LABELS[m], {"model": f"train-{m}-s{seed}"}) for m in ("shdrln", "sac"))
    spec = EvalSpec(sources, seed, p.episodes.test, p.n_uavs, kl=True)
    return cells + [eval_cell(ctx, "eval-kl", spec, cells)]


def table4_cells(ctx: Context) -> list[Cell]:
    """Table IV: the two fleets, their normal evaluation (with KL matrices), then the four swapped fleets,
    normal and swapped flown in the same mode, greedy and then sampled (reports.TABLE4_MODES)."""
    p, seed = ctx.preset, ctx.preset.seeds[0]
    cells = [method_cell(ctx, m, seed, p.episodes.train) for m in ("shdrln", "sac")]
    normal = tuple((f"Normal {LABELS[m]}", {"model": f"train-{m}-s{seed}"}) for m in ("shdrln", "sac"))
    # Both modes swap by the greedy fleet's KL halves, so the two modes choose among the same networks.
    swaps = tuple((label, {"model": f"train-{m}-s{seed}", "swap": how, "kl": ["eval-normal", f"Normal {LABELS[m]}"]})
                  for label, m, how in TABLE4_SWAPS)
    for suffix, sample in reports.TABLE4_MODES.items():
        cells.append(eval_cell(ctx, f"eval-normal{suffix}", EvalSpec(normal, seed, p.episodes.test, p.n_uavs,
                                                                     kl=not sample, sample_actions=sample), cells))
        # Their own cell: the random network choices must not depend on the normal evaluation.
        cells.append(eval_cell(ctx, f"eval-swap{suffix}", EvalSpec(swaps, seed, p.episodes.test, p.n_uavs,
                                                                   sample_actions=sample), cells))
    return cells


def fig7_cells(ctx: Context) -> list[Cell]:
    """Fig. 7: per sweep seed, SHDRLN and SAC with no sharing, FedAvg and DFRL, then the levels."""
    p = ctx.preset
    cells = []
    for seed in p.sweeps.seeds:
        cells += [method_cell(ctx, m, seed, p.episodes.sweep)
                  for m in ("shdrln", "shdrln-fedavg", "shdrln-dfrl", "sac", "sac-fedavg", "sac-dfrl")]
        cells.append(baselines_cell(ctx, seed))
    return cells


def fig8_cells(ctx: Context) -> list[Cell]:
    """Fig. 8: SHDRLN and SAC with DFRL for every G of the sweep, per sweep seed."""
    p = ctx.preset
    return [method_cell(ctx, f"{algo}-dfrl", seed, p.episodes.sweep, G=G, tag=f"G{G}")
            for seed in p.sweeps.seeds for algo in ("shdrln", "sac") for G in p.sweeps.fig8_G]


def timing_overrides(p: Preset) -> dict[str, dict]:
    """TIMING_OVERRIDES where Table V times fewer than TIMING_OVERRIDES_BELOW episodes, else none."""
    return TIMING_OVERRIDES if p.episodes.timing < TIMING_OVERRIDES_BELOW else {}


def table5_cells(ctx: Context) -> list[Cell]:
    """Table V: per L and method, a timed training cell and a timed test of its model."""
    p, seed = ctx.preset, ctx.preset.seeds[0]
    width = policies.AGENTS["sac"].make_default().hidden[0]
    cells = []
    for L in p.sweeps.table5_L:
        # L = the SPN's hidden layers + the DSNs'; SAC's actor and critics get the SPN's, so both
        # algorithms train the same networks and differ by SHDRLN's skills (DSN forwards, S-ER).
        hidden = (width,) * (L - dsn_depth())
        for m in TABLE5_METHODS:
            algo = METHODS[m][0]
            config = tuple({**timing_overrides(p).get(algo, {}), "hidden": hidden}.items())
            cells.append(method_cell(ctx, m, seed, p.episodes.timing, tag=f"L{L}", config=config))
            spec = EvalSpec(((LABELS[m], {"model": f"train-{m}-L{L}-s{seed}"}),), seed, p.episodes.timing, p.n_uavs)
            cells.append(eval_cell(ctx, f"test-{m}-L{L}", spec, cells))
    return cells


def fig9_cells(ctx: Context) -> list[Cell]:
    """Fig. 9: per sweep seed, SHDRLN + DFRL for every link success V, then the levels."""
    p = ctx.preset
    cells = []
    for seed in p.sweeps.seeds:
        cells += [method_cell(ctx, "shdrln-dfrl", seed, p.episodes.sweep, link_success=V, tag=f"V{V:g}")
                  for V in p.sweeps.fig9_V]
        cells.append(baselines_cell(ctx, seed))
    return cells


def fig10_fleet(sweep: str, value: float, group: int) -> tuple[UavSpec, ...]:
    """The standard UAV (Table II's UAV 1) first, then a homogeneous group that differs from it in one parameter.

    The group keeps the standard UAV's observe radius R, except where its
    coverage radius R* exceeds R (R* may not exceed R): there R = R*. The
    group-size sweep flies the paper's 100 m group.
    """
    su = paper_spec(1)
    if sweep in ("coverage", "group"):
        radius = float(value) if sweep == "coverage" else GROUP_SWEEP_COVERAGE
        hug = dataclasses.replace(su, coverage_radius=radius, observe_radius=max(su.observe_radius, radius))
        group = group if sweep == "coverage" else int(value)
    elif sweep == "speed":
        hug = dataclasses.replace(su, max_speed=float(value))
    else:
        hug = dataclasses.replace(su, cpu_hz=float(value) * 1e9)
    return (su, *([hug] * group))


def fig10_cells(ctx: Context) -> list[Cell]:
    """Fig. 10: per sweep value and method, the standard UAV with its homogeneous group (:func:`fig10_fleet`)."""
    p, seed = ctx.preset, ctx.preset.seeds[0]
    cells = []
    for sweep, values in fig10_values(p).items():
        for v in values:
            fleet = fig10_fleet(sweep, v, p.fig10.group)
            G = min(p.fig10.group_G if sweep == "group" else p.dfrl_G, len(fleet))
            for m in p.fig10.methods:
                kw = {"G": G} if METHODS[m][1] == "dfrl" else {}
                cells.append(method_cell(ctx, m, seed, p.episodes.fig10, fleet=fleet, tag=f"{sweep}{v:g}", **kw))
    return cells


@dataclass(frozen=True)
class Experiment:
    """One table or figure of section V: its cells, and how its files are made from their results."""

    description: str
    files: tuple[str, ...]
    cells: Callable[[Context], list[Cell]]
    report: Callable[[Context, list[Cell], dict, outputs.OutputDir], dict]
    timed: bool = False
    """Its results are seconds: all its cells must run on one machine with one thread count."""


EXPERIMENTS = {
    "table3": Experiment("Table III: each pretrained skill flown alone, random and manual (eta, W_T, c_T)",
                         ("table3.csv", "table3.png"), table3_cells, reports.table3_report),
    "fig4": Experiment("Fig. 4: learning curves of SHDRLN, SAC and D3QN over seeds, with manual and random",
                       ("fig4.png", "fig4.csv", "fig4_blocks.csv"), fig4_cells, reports.fig4_report),
    "fig5": Experiment("Fig. 5: per-UAV eta, W_T, c_T of SHDRLN, SAC, D3QN, random and manual in test episodes",
                       ("fig5.png", "fig5.csv"), fig5_cells, reports.fig5_report),
    "fig6": Experiment("Fig. 6: KL heatmaps between the UAVs' policies of an SHDRLN and an SAC fleet",
                       ("fig6_shdrln.png", "fig6_sac.png", "fig6.csv"), fig6_cells, reports.fig6_report),
    "table4": Experiment("Table IV: policy swapping, SHDRLN (1) and SAC (1)-(3) next to the normal fleets",
                         ("table4.csv", "table4.png"), table4_cells, reports.table4_report),
    "fig7": Experiment("Fig. 7: SHDRLN and SAC learning curves with no sharing, FedAvg and DFRL",
                       ("fig7_shdrln.png", "fig7_shdrln.csv", "fig7_sac.png", "fig7_sac.csv", "fig7_blocks.csv"),
                       fig7_cells, reports.fig7_report),
    "fig8": Experiment("Fig. 8: DFRL with several group sizes G: eta and mean KL over training, SHDRLN and SAC",
                       ("fig8_shdrln.png", "fig8_shdrln.csv", "fig8_shdrln_kl.png", "fig8_sac.png", "fig8_sac.csv",
                        "fig8_sac_kl.png", "fig8_blocks.csv"), fig8_cells, reports.fig8_report),
    "table5": Experiment("Table V: training and testing seconds (per 50 episodes) against the summed depth L",
                         ("table5.csv", "table5.png"), table5_cells, reports.table5_report, timed=True),
    "fig9": Experiment("Fig. 9: SHDRLN + DFRL learning curves for link success V",
                       ("fig9.png", "fig9.csv", "fig9_blocks.csv"), fig9_cells, reports.fig9_report),
    "fig10": Experiment("Fig. 10: a standard UAV among homogeneous groups differing in one parameter: its eta",
                        ("fig10.png", "fig10.csv"), fig10_cells, reports.fig10_report),
}
#: Written by every experiment besides its own files.
COMMON_FILES = ("summary.json", "cells.csv", "provenance.json")
#: DIR/experiment.json: what the cells in DIR were made for (a resume must match it).
IDENTITY_FILE = "experiment.json"


# ------------------------------------------------------------------ the command line
def _description() -> str:
    names = "\n".join(f"  {name:<7} {e.description}" for name, e in EXPERIMENTS.items())
    return (f"{__doc__.splitlines()[0]}\n\nexperiments (NAME):\n{names}\n\npresets: smoke (seconds, for tests), "
            "quick (all ten in under 2 hours here), paper (20 UAVs, 500 episodes, 150 slots)")


@dataclass
class Args:
    name: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="NAME")]
    """The experiment: table3, fig4, fig5, fig6, table4, fig7, fig8, table5, fig9 or fig10."""
    preset: str = "quick"
    """Scale: smoke, quick or paper."""
    backend: str = "kinematic"
    """Physics backend of every cell: kinematic or mujoco."""
    out: Path | None = None
    """Output folder (default: out/experiments/NAME-PRESET-BACKEND, with -rateR for a --policy-rate)."""
    resume: bool = False
    """Continue the experiment in --out: finished cells are skipped, an unfinished one rerun."""
    overwrite: bool = False
    """Start again in an --out holding an earlier run (its cells and files are removed)."""
    keep_checkpoints: bool = False
    """Keep each finished training cell's checkpoint.pt (by default deleted once its model is exported)."""
    torch_threads: int = 1
    """torch intra-op threads of every cell."""
    cells: list[str] | None = None
    """Run only these cells (and the unfinished cells they read), so that one run of a preset can be
    started alone; the experiment's files are written by a later run without --cells (with --resume)."""
    policy_rate: float | None = None
    """Step size of eq. (28)'s policy term in every DFRL cell (train.py --policy-rate; default: tau, as
    printed, which saturates the SPN's softmax within a round). Only the DFRL cells depend on it, so
    a copy of an as-printed run resumed with a rate reruns those alone."""


def out_dir(args: Args) -> Path:
    """--out, or its default out/experiments/NAME-PRESET-BACKEND."""
    if args.out is not None:
        return Path(args.out)
    rate = "" if args.policy_rate is None else f"-rate{args.policy_rate:g}"
    return Path("out/experiments") / f"{args.name}-{args.preset}-{args.backend}{rate}"


def check_args(args: Args) -> tuple[Experiment, Context]:
    """Every argument, before any work: a bad one exits 2 with one line naming it."""
    with cli.arguments():
        choice("NAME", args.name, EXPERIMENTS)
        choice("--preset", args.preset, PRESETS)
        choice("--backend", args.backend, BACKENDS)
        integer("--torch-threads", args.torch_threads, minimum=1)
        if args.policy_rate is not None:
            in_range("--policy-rate", args.policy_rate, 0.0, 1.0)
        if args.resume and args.overwrite:
            raise ValueError("--resume and --overwrite exclude each other (continue the run, or start again)")
        out = out_dir(args)
        if any(c in str(out) for c in ",="):
            raise ValueError(f"--out {out}: the path must not contain ',' or '=' "
                             "(scripts/plot_curves.py's --run syntax)")
        preset = PRESETS[args.preset]
        check_preset(args.preset, preset)
        exp = EXPERIMENTS[args.name]
        # Every experiment flies the shipped skills (table3 alone, the others inside SHDRLN).
        try:
            depth = dsn_depth()
            skills_digest()
        except (OSError, ValueError) as e:
            raise ValueError(f"the shipped skills in {SKILLS_DIR} cannot be read: {e}") from None
        if args.name == "table5" and min(preset.sweeps.table5_L) <= depth:
            raise ValueError(f"--preset {args.preset}: sweeps.table5_L {preset.sweeps.table5_L} must exceed the "
                             f"DSNs' {depth} hidden layers")
    return exp, Context(args.name, args.preset, preset, args.backend, out, args.torch_threads, args.keep_checkpoints,
                        args.policy_rate)


def identity(ctx: Context) -> dict:
    """What the cells of DIR are made for: experiment, preset (name and values), backend, the overrides."""
    return _jsonable({"experiment": ctx.name, "preset": ctx.preset_name, "backend": ctx.backend,
                      "preset_values": dataclasses.asdict(ctx.preset), "overrides": OVERRIDES,
                      "timing_overrides": TIMING_OVERRIDES, "timing_overrides_below": TIMING_OVERRIDES_BELOW,
                      "evaluation": EVALUATION})


def prepare(args: Args, exp: Experiment, ctx: Context) -> outputs.OutputDir:
    """Check --out before any work, as the other CLIs do; refuse an earlier run unless --resume / --overwrite."""
    out, names = ctx.out, (*exp.files, *COMMON_FILES)
    earlier = (out / IDENTITY_FILE).is_file() or (ctx.cells_dir.is_dir() and any(ctx.cells_dir.iterdir()))
    with cli.arguments():
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} exists and is not a folder")
        if earlier and not (args.resume or args.overwrite):
            raise ValueError(f"--out {out} holds an earlier experiment's cells; pass --resume to continue it, "
                             "--overwrite to start again, or choose another folder")
        if args.resume and (out / IDENTITY_FILE).is_file():
            have, want = json.loads((out / IDENTITY_FILE).read_text()), identity(ctx)
            for key in want:
                if have.get(key) != want[key]:
                    flag = {"experiment": "NAME", "preset": "--preset", "backend": "--backend"}.get(key, key)
                    raise ValueError(f"--resume: --out {out} was made with {flag} {have.get(key)!r}, "
                                     f"this run has {want[key]!r}")
        # A resumed run replaces its own earlier files; a fresh one refuses anybody's.
        replace = args.overwrite or (args.resume and (out / IDENTITY_FILE).is_file())
        run = outputs.prepare_out(out, replace, names, script="experiments.py", flag="--out")
    if args.overwrite:
        shutil.rmtree(ctx.cells_dir, ignore_errors=True)
        (out / IDENTITY_FILE).unlink(missing_ok=True)
    if not (out / IDENTITY_FILE).is_file():
        outputs.write_json(out / IDENTITY_FILE, identity(ctx))
    return run


def command(args: Args, ctx: Context) -> str:
    """The command line that repeats this invocation (provenance.json), flags at their defaults left out."""
    flags = [f"--preset {ctx.preset_name}", f"--backend {ctx.backend}", f"--out {ctx.out}"]
    flags += [f for f, on in (("--resume", args.resume), ("--overwrite", args.overwrite),
                              ("--keep-checkpoints", args.keep_checkpoints)) if on]
    if args.torch_threads != 1:
        flags.append(f"--torch-threads {args.torch_threads}")
    if args.policy_rate is not None:
        flags.append(f"--policy-rate {args.policy_rate:g}")
    if args.cells is not None:
        flags.append("--cells " + " ".join(args.cells))
    return " ".join(["python scripts/experiments.py", ctx.name, *flags])


def chosen_cells(cells: Sequence[Cell], names: Sequence[str]) -> list[Cell]:
    """The cells named by --cells and, before them, every cell they read (in the experiment's order);
    ValueError naming --cells and the valid ids for an unknown name."""
    by_id = {c.id: c for c in cells}
    unknown = [n for n in names if n not in by_id]
    if unknown or not names:
        raise ValueError(f"--cells {' '.join(unknown) or '(none)'}: not a cell of this experiment; "
                         f"valid: {', '.join(by_id)}")
    needed, todo = set(), list(names)
    while todo:
        cell_id = todo.pop()
        if cell_id not in needed:
            needed.add(cell_id)
            todo.extend(by_id[cell_id].settings.get("reads", {}))
    return [c for c in cells if c.id in needed]


def run_cells(ctx: Context, cells: Sequence[Cell], desc: str) -> tuple[dict, list[list]]:
    """Run (or skip, when finished) each of ``cells`` in order: their results by id, and a cells.csv row each."""
    results, log = {}, []
    with cli.progress(total=len(cells), desc=desc, unit="cell", dynamic_ncols=True) as bar:
        for cell in cells:
            bar.set_postfix_str(cell.id)
            record, status = run_cell(ctx, cell, results)
            results[cell.id] = record["result"]
            log.append([cell.id, cell.kind, status, reports.cell(float(record["seconds"]))])
            bar.update(1)
    return results, log


def run_some(ctx: Context, cells: Sequence[Cell], wanted: Sequence[Cell], run: outputs.OutputDir) -> dict:
    """--cells: run ``wanted`` (finished ones are skipped) and write none of the experiment's files."""
    results, _ = run_cells(ctx, wanted, f"{ctx.name} ({ctx.preset_name}, {ctx.backend}), cells")
    run.discard()
    left = [c.id for c in cells if (read_marker(ctx.cells_dir / c.id) or {}).get("settings") != c.settings]
    print(f"{ctx.name}: cells {', '.join(c.id for c in wanted)} finished in {ctx.cells_dir}; "
          + (f"{len(left)} of {len(cells)} still to run" if left else "all cells finished")
          + "; the experiment's files come from a run without --cells (--resume)")
    return _jsonable({"cells": {c.id: results[c.id] for c in wanted}})


def main(args: Args) -> dict:
    """Run (or continue) one experiment; returns its summary."""
    exp, ctx = check_args(args)
    cells = exp.cells(ctx)
    ids = [c.id for c in cells]
    if len(set(ids)) != len(ids):
        raise RuntimeError(f"{ctx.name}: cell ids repeat: {sorted({i for i in ids if ids.count(i) > 1})}")
    if args.cells is not None:
        with cli.arguments():
            wanted = chosen_cells(cells, args.cells)
    run = prepare(args, exp, ctx)
    torch.set_num_threads(ctx.torch_threads)
    started, t0 = time.strftime("%Y-%m-%dT%H:%M:%S%z"), time.perf_counter()
    if args.cells is not None:
        return run_some(ctx, cells, wanted, run)
    if exp.timed:
        with cli.arguments():
            check_timing_machine(ctx, cells)
    results, log = run_cells(ctx, cells, f"{ctx.name} ({ctx.preset_name}, {ctx.backend})")
    summary = {"experiment": ctx.name, "description": exp.description, "preset": ctx.preset_name,
               "backend": ctx.backend, "preset_values": dataclasses.asdict(ctx.preset), "overrides": OVERRIDES,
               "evaluation": EVALUATION, "policy_rate": ctx.policy_rate, "cells": {c.id: c.settings for c in cells},
               "results": exp.report(ctx, cells, results, run)}
    run.write_json("summary.json", summary)
    run.write_csv("cells.csv", ["cell", "kind", "status", "seconds"], log)
    run.write_json("provenance.json", {
        "command": command(args, ctx), "argv": sys.argv, "commit": train.git_commit(),
        "versions": versions(), "machine": machine(), "started": started,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "seconds": time.perf_counter() - t0,
        "cells_ran": sum(r[2] == "ran" for r in log), "cells_skipped": sum(r[2] == "skipped" for r in log)})
    run.finish()
    print(f"{ctx.name}: {len(cells)} cells ({sum(r[2] == 'skipped' for r in log)} skipped) in "
          f"{time.perf_counter() - t0:.1f} s; written: {ctx.out}/{', '.join((*exp.files, *COMMON_FILES))}, "
          "manifest.json")
    return _jsonable(summary)


if __name__ == "__main__":
    cli.run(main, Args, description=_description())
