"""Reproduce the paper's section V: one command per table or figure, at three scales, resumable.

    python scripts/experiments.py fig4 --preset quick --backend kinematic --out out/exp/fig4
    python scripts/experiments.py fig4 --preset quick --backend kinematic --out out/exp/fig4 --resume

An experiment is a list of cells, each one training run (``scripts/train.py``)
or one evaluation (``scripts/evaluate.py``), run in order. Cell ``ID`` works
in ``DIR/cells/ID/`` (a training cell: ``run/`` is train.py's run folder,
``model/`` the export_policy.py model the evaluations fly; an evaluation
cell: ``eval/`` is evaluate.py's output folder) and is finished when
``DIR/cells/ID/cell.json`` exists: written last and atomically, it holds the
cell's resolved settings and its results. Then the experiment writes its
PNGs, CSVs, ``summary.json`` (results and the resolved settings of every
cell; strict JSON), ``cells.csv`` (every cell, whether it ran or was
skipped, its seconds) and ``provenance.json`` (command, commit, versions,
machine, wall time) into DIR, then ``manifest.json`` (mjsim/outputs.py: a
killed run leaves the earlier complete files or none). ``DIR/experiment.json``
records what the cells were made for.

``--resume`` skips every finished cell and reruns an unfinished one (a
training cell continues from its checkpoint with train.py's own --resume, so
its metrics are those of an uninterrupted run); its summary equals an
uninterrupted run's. It refuses a DIR made for another experiment, preset,
backend or settings. Without --resume a DIR holding an earlier run (cells, an
experiment.json, a manifest or one of the files) is refused unless
--overwrite, which removes it first. A finished training cell's checkpoint
(replay buffers: up to ~800 MB at 20 UAVs) is deleted once its model is
exported, unless --keep-checkpoints.

The experiments: their cells, and their files besides summary.json,
cells.csv and provenance.json:

* table3: one evaluation per policy (each shipped skill alone, random,
  manual) on ``baseline_uavs`` UAVs; table3.csv (beside the paper's
  numbers), table3.png.
* fig4: SHDRLN, SAC and D3QN per seed, and random and manual on each seed's
  cities (the levels); fig4.png and fig4.csv (scripts/plot_curves.py: mean
  and std over seeds per episode), fig4_blocks.csv (10-episode blocks).
* fig5: the three fleets and one evaluation of all five methods; fig5.png
  (evaluate.py's per-UAV figure), fig5.csv.
* fig6: an SHDRLN and an SAC fleet, one evaluation that records the states
  flown; fig6_shdrln.png, fig6_sac.png (federation/plots.py heatmaps; row
  p, column j: KL(pi_p || pi_j) averaged over the test states UAV p
  visited, experiment_policies.visited_kl), fig6.csv.
* table4: the two fleets; their normal evaluation, which also measures that
  KL matrix; the four swapped fleets (experiment_policies.py): in SHDRLN (1)
  and SAC (1) every UAV draws among all U networks at each decision, in SAC
  (2) among its ceil(U/2) most similar by row j of the SAC fleet's matrix
  (its own first), in SAC (3) among the rest; table4.csv (with the change
  against the normal fleet, and the paper's numbers), table4.png.
* fig7: SHDRLN and SAC with no sharing, FedAvg and DFRL (G = dfrl_G), per
  sweep seed, plus the levels; fig7_shdrln.png/.csv, fig7_sac.png/.csv,
  fig7_blocks.csv.
* fig8: DFRL for every G of fig8_G, SHDRLN and SAC; fig8_shdrln.png/.csv and
  fig8_sac.png/.csv (eta), fig8_shdrln_kl.png and fig8_sac_kl.png (mean KL
  per episode), fig8_blocks.csv (with the mean KL per block).
* table5: per L, SAC, SHDRLN and SHDRLN (DFRL) trained for
  ``timing_episodes`` and tested as many. L = the SPN's hidden layers + the
  DSNs' (3 in the shipped skills), and SAC's actor and critics get the SPN's
  depth, so both train the same networks (in the paper SAC trains faster
  than SHDRLN at every L, which a SAC twice as deep could not). table5.csv
  (seconds in all, per episode, per episode after the first, scaled to 50
  episodes, the paper's), table5.png; the machine in summary.json.
* fig9: SHDRLN + DFRL for every V of fig9_V, plus the levels; fig9.png/.csv,
  fig9_blocks.csv.
* fig10: per sweep value and method, a fleet of the standard UAV (Table II's
  UAV 1, flown as UAV 1) and a homogeneous group equal to it but in one
  parameter (:func:`fig10_fleet`); the standard UAV's eta averaged over all
  its training episodes, as the paper's; fig10.png (a)-(d), fig10.csv.

Learning hyperparameters are train.py's defaults except :data:`OVERRIDES`
(the README's runs: target entropies, the shipped skills); Table V's cells
add :data:`TIMING_OVERRIDES`. Trained fleets are evaluated on their
training cities (the paper's fixed task areas: evaluate.py --seed = the
training seed) in episodes they never flew, acting greedily as evaluate.py
does (:data:`EVALUATION`).

Expected wall time of the quick preset on this 2-core machine (one core
taken by other work), kinematic backend, from measured costs: 4-UAV
training episodes 1-1.5 s before the learners' warm-up (SAC, D3QN: 1,000
transitions, about 7 episodes; SHDRLN: 128 skill transitions, about 4),
then about 9.5 s (SHDRLN), 8.5 s (SAC), 4 s (D3QN); 20-UAV evaluation
episodes 0.5-2 s, 4-UAV ones 0.1-0.5 s. The MuJoCo backend adds about
0.5 s per 4-UAV episode (some 8 minutes over all ten).

    table3   8 evaluations, 20 UAVs x 10 episodes              ~3 min
    fig4     9 runs x 20 episodes (3 seeds) + 3 evaluations     ~17 min
    fig5     3 runs x 20 episodes + 1 evaluation                ~6 min
    fig6     2 runs x 20 episodes + 1 evaluation                ~5 min
    table4   2 runs x 20 episodes + 2 evaluations               ~5 min
    fig7     6 runs x 15 episodes (1 seed) + 1 evaluation       ~10 min
    fig8     8 runs x 15 episodes (1 seed)                      ~13 min
    table5   9 runs x 3 episodes + 9 timed tests                ~6 min
    fig9     5 runs x 15 episodes (1 seed) + 1 evaluation       ~10 min
    fig10    36 runs x 8 episodes (12 fleets x 3 methods)       ~22 min
    all ten                                                     ~100 min

fig4 keeps 3 seeds (its curves are the paper's main learning result); the
sweeps fig7-fig9 use one seed in quick, since three would triple their ~33
minutes and break the 2-hour budget: read their curves as single runs. The
paper preset (20 UAVs, 500 episodes, 3 seeds, the paper's sweep values) is
the paper's scale: at 25-45 s per 20-UAV episode one run takes 4-6 hours,
each experiment days to weeks.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, redirect_stdout
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import cli
import evaluate
import export_policy
import numpy as np
import plot_curves
import torch
import train
import tyro
from experiment_policies import RecordingPolicy, similarity_halves, swap_decisions, visited_kl
from tqdm import tqdm

import policies
from federation import plots as fed_plots
from learning.checkpoint import versions
from mjsim import outputs
from mjsim.checks import choice, in_range, integer
from mjsim.fleet import UavSpec, paper_spec
from mjsim.sim import BACKENDS

ROOT = Path(__file__).resolve().parent.parent
SKILLS_DIR = policies.SKILLS_DIR

# ------------------------------------------------------------------ settings
#: Learning hyperparameters that differ from train.py's defaults, per algorithm: the
#: README's runs (SAC's target entropy 0.5 ln 17, SHDRLN's 0.5 ln 6: with the paper's
#: -1 the temperature only falls). Change them here; every cell records what it used.
OVERRIDES: dict[str, dict] = {
    "sac": {"target_entropy": 1.417},
    "shdrln": {"target_entropy": 0.896},
    "d3qn": {},
}
#: Table V's cells only, on top of OVERRIDES: learn from the first slots on, so
#: that a few timed episodes measure training (updates) rather than the warm-up's
#: untrained flight (SAC: batches of 128 from 128 transitions; the SPN: from 8
#: skill transitions, some 30 slots).
TIMING_OVERRIDES: dict[str, dict] = {"sac": {"warmup": 128}, "shdrln": {"warmup": 8}}
#: How trained fleets fly in the evaluations (evaluate.py's default: greedy).
EVALUATION = {"sample_actions": False}
#: fig6 / table4: at most this many evenly spaced visited states per UAV enter its KL row.
KL_STATES = 4096
#: fig10's group-size sweep: the HuG's coverage radius (the paper's 100 m).
GROUP_SWEEP_COVERAGE = 100.0

#: Method key -> (train.py --algo, --federation) and its label in tables and plots.
METHODS = {"shdrln": ("shdrln", "none"), "sac": ("sac", "none"), "d3qn": ("d3qn", "none"),
           "shdrln-dfrl": ("shdrln", "dfrl"), "shdrln-fedavg": ("shdrln", "fedavg"),
           "sac-dfrl": ("sac", "dfrl"), "sac-fedavg": ("sac", "fedavg")}
LABELS = {"shdrln": "SHDRLN", "sac": "SAC", "d3qn": "D3QN", "shdrln-dfrl": "SHDRLN (DFRL)",
          "shdrln-fedavg": "SHDRLN (FedAvg)", "sac-dfrl": "SAC (DFRL)", "sac-fedavg": "SAC (FedAvg)"}
METRICS = ("eta", "waiting_time", "coverage")
METRIC_LABELS = {"eta": "eta (KB/J)", "waiting_time": "W_T (s)", "coverage": "c_T"}
#: Per-episode columns of metrics.csv a training cell keeps.
CURVE_KEYS = ("eta", "waiting_time", "coverage", "reward", "violations", "fed_mean_kl", "fed_exchanged")

# The paper's numbers, for the CSVs (mean, std).
PAPER_TABLE3 = {
    "Strategy 1 (cover_ues)": ((2.49, 0.111), (45.78, 1.822), (0.67, 0.023)),
    "Strategy 2 (cover_backlog)": ((2.36, 0.145), (44.76, 0.925), (0.66, 0.010)),
    "Strategy 3 (save_energy)": ((1.74, 0.074), (63.96, 0.694), (0.38, 0.009)),
    "Strategy 4 (balance_dwell)": ((1.88, 0.197), (49.20, 2.705), (0.62, 0.030)),
    "Strategy 5 (connect_uncovered)": ((2.12, 0.147), (46.69, 1.745), (0.68, 0.022)),
    "Strategy 6 (cover_blocks)": ((2.40, 0.095), (41.50, 1.839), (0.71, 0.032)),
    "Random policy": ((1.92, 0.135), (59.46, 0.494), (0.50, 0.007)),
    "Manual policy": ((2.51, 0.133), (40.38, 2.085), (0.89, 0.029)),
}
PAPER_TABLE4 = {
    "SHDRLN (1)": ((2.67, 0.144), (40.10, 1.287), (0.75, 0.012)),
    "SAC (1)": ((2.35, 0.171), (44.20, 2.085), (0.65, 0.027)),
    "SAC (2)": ((2.43, 0.117), (47.16, 1.794), (0.60, 0.019)),
    "SAC (3)": ((2.32, 0.097), (50.19, 1.633), (0.59, 0.015)),
    "Normal SHDRLN": ((2.79, 0.127), (34.99, 1.784), (0.78, 0.022)),
    "Normal SAC": ((2.72, 0.134), (37.24, 1.531), (0.74, 0.016)),
}
#: Table V: L -> method -> (training s, testing s) for 50 episodes (RTX 3070, Ryzen 5600X).
PAPER_TABLE5 = {6: {"SAC": (1021, 275), "SHDRLN": (1178, 354), "SHDRLN (DFRL)": (1731, 372)},
                7: {"SAC": (1241, 278), "SHDRLN": (1314, 362), "SHDRLN (DFRL)": (1837, 385)},
                8: {"SAC": (1410, 294), "SHDRLN": (1663, 376), "SHDRLN (DFRL)": (2036, 392)}}
#: Fig. 5: how much the largest per-UAV value exceeds the smallest, in percent.
PAPER_FIG5_SPREAD = {"eta": {"SHDRLN": 36.43, "SAC": 37.76, "D3QN": 37.61, "random": 69.29, "manual": 47.19},
                     "waiting_time": {"SHDRLN": 46.91, "SAC": 38.09, "D3QN": 44.23, "random": 7.62,
                                      "manual": 48.23}}


# ------------------------------------------------------------------ presets
@dataclass(frozen=True)
class Preset:
    """The scale of every experiment."""

    n_uavs: int
    """UAVs of every trained fleet (the paper fleet j = 1..n) and of their evaluations."""
    baseline_uavs: int
    """UAVs of table3, which trains nothing (so the paper's 20 cost little)."""
    horizon: int
    """Slots per episode (T)."""
    episodes: int
    """Training episodes of the fleets of fig4, fig5, fig6 and table4."""
    sweep_episodes: int
    """Training episodes of every run of fig7, fig8 and fig9."""
    fig10_episodes: int
    """Training episodes of every fig10 run (its eta is the mean over them, as the paper's)."""
    timing_episodes: int
    """Table V: episodes trained and episodes tested per cell (the seconds are scaled to 50)."""
    eval_episodes: int
    """Test episodes per policy (table3, fig5, fig6, table4; the paper's 100)."""
    seeds: tuple[int, ...]
    """Seeds of fig4's curves (each seed its own cities); the first also seeds every single-seed cell."""
    sweep_seeds: tuple[int, ...]
    """Seeds of every run of fig7, fig8 and fig9."""
    checkpoint_every: int
    """Episodes between a training cell's checkpoints (what a killed cell loses at most)."""
    dfrl_G: int
    """DFRL's group size G (eq. 27) wherever the experiment does not sweep it (the paper's 10 of 20)."""
    fig8_G: tuple[int, ...]
    """fig8's G values (the paper's 20, 15, 10, 5 of 20 UAVs)."""
    fig9_V: tuple[float, ...]
    """fig9's link success probabilities V (the paper's 0, 0.1, 0.25, 0.5, 1)."""
    table5_L: tuple[int, ...]
    """Table V's summed depths L: hidden layers of the SPN plus those of the DSNs (the paper's 6, 7, 8)."""
    fig10_methods: tuple[str, ...]
    """fig10's methods (keys of METHODS)."""
    fig10_group: int
    """fig10: HuG size (UAVs besides the standard one) of the coverage, speed and compute sweeps (the paper's 19)."""
    fig10_coverage: tuple[float, ...]
    """fig10 (a): the HuG's coverage radius R*, m (the paper's 60-100)."""
    fig10_group_sizes: tuple[int, ...]
    """fig10 (b): HuG sizes, at coverage radius 100 m (the paper's 4, 9, 14, 19, 24)."""
    fig10_group_G: int
    """fig10 (b): DFRL's G (the paper's 5)."""
    fig10_speed: tuple[float, ...]
    """fig10 (c): the HuG's V_max, m/s (the paper's 10-30)."""
    fig10_compute_ghz: tuple[float, ...]
    """fig10 (d): the HuG's f_max, GHz (the paper's 6-10)."""


PRESETS = {
    "smoke": Preset(n_uavs=2, baseline_uavs=2, horizon=5, episodes=2, sweep_episodes=2, fig10_episodes=1,
                    timing_episodes=1, eval_episodes=1, seeds=(0,), sweep_seeds=(0,), checkpoint_every=1,
                    dfrl_G=2, fig8_G=(2, 1), fig9_V=(0.0, 1.0), table5_L=(6,),
                    fig10_methods=("shdrln-dfrl", "sac"), fig10_group=1, fig10_coverage=(100.0,),
                    fig10_group_sizes=(1,), fig10_group_G=2, fig10_speed=(30.0,), fig10_compute_ghz=(10.0,)),
    "quick": Preset(n_uavs=4, baseline_uavs=20, horizon=150, episodes=20, sweep_episodes=15, fig10_episodes=8,
                    timing_episodes=3, eval_episodes=10, seeds=(0, 1, 2), sweep_seeds=(0,), checkpoint_every=5,
                    dfrl_G=2, fig8_G=(4, 3, 2, 1), fig9_V=(0.0, 0.1, 0.25, 0.5, 1.0), table5_L=(6, 7, 8),
                    fig10_methods=("shdrln-dfrl", "shdrln", "sac"), fig10_group=3, fig10_coverage=(60.0, 80.0, 100.0),
                    fig10_group_sizes=(1, 3, 5), fig10_group_G=2, fig10_speed=(10.0, 20.0, 30.0),
                    fig10_compute_ghz=(6.0, 8.0, 10.0)),
    "paper": Preset(n_uavs=20, baseline_uavs=20, horizon=150, episodes=500, sweep_episodes=500, fig10_episodes=500,
                    timing_episodes=50, eval_episodes=100, seeds=(0, 1, 2), sweep_seeds=(0, 1, 2),
                    checkpoint_every=25, dfrl_G=10, fig8_G=(20, 15, 10, 5), fig9_V=(0.0, 0.1, 0.25, 0.5, 1.0),
                    table5_L=(6, 7, 8),
                    fig10_methods=("shdrln-dfrl", "shdrln-fedavg", "shdrln", "sac-dfrl", "sac"), fig10_group=19,
                    fig10_coverage=(60.0, 70.0, 80.0, 90.0, 100.0), fig10_group_sizes=(4, 9, 14, 19, 24),
                    fig10_group_G=5, fig10_speed=(10.0, 15.0, 20.0, 25.0, 30.0),
                    fig10_compute_ghz=(6.0, 7.0, 8.0, 9.0, 10.0)),
}


@functools.lru_cache(maxsize=1)
def dsn_depth() -> int:
    """Hidden layers of the shipped skills' DSNs (the deepest of the six), read from their weights."""
    from learning.shdrln import dsn_from_state
    from learning.skills import SkillSet
    from mjsim.observation import ObservationLayout

    dsns = policies.load_skill_dsns(SKILLS_DIR, SkillSet(), ObservationLayout())
    return max(len(dsn_from_state(s).dims) - 2 for s in dsns.values())


def check_preset(name: str, p: Preset) -> None:
    """A preset's values fit together (ValueError naming the preset and the field)."""
    where = f"--preset {name}:"
    if p.n_uavs < 2:
        raise ValueError(f"{where} n_uavs must be >= 2 (Table IV's halves of the fleet), got {p.n_uavs}")
    for f in ("baseline_uavs", "horizon", "episodes", "sweep_episodes", "fig10_episodes", "timing_episodes",
              "eval_episodes", "checkpoint_every", "fig10_group", "fig10_group_G"):
        integer(f"{where} {f}", getattr(p, f), minimum=1)
    for f in ("seeds", "sweep_seeds", "fig8_G", "fig9_V", "table5_L", "fig10_methods", "fig10_coverage",
              "fig10_group_sizes", "fig10_speed", "fig10_compute_ghz"):
        if not getattr(p, f) or len(set(getattr(p, f))) != len(getattr(p, f)):
            raise ValueError(f"{where} {f} must be a non-empty tuple of distinct values, got {getattr(p, f)}")
    for s in (*p.seeds, *p.sweep_seeds):
        integer(f"{where} seeds", s, minimum=0)
    integer(f"{where} dfrl_G", p.dfrl_G, minimum=1, maximum=p.n_uavs)
    for g in p.fig8_G:
        integer(f"{where} fig8_G", g, minimum=1, maximum=p.n_uavs)
    for v in p.fig9_V:
        in_range(f"{where} fig9_V", v, 0.0, 1.0)
    for m in p.fig10_methods:
        choice(f"{where} fig10_methods entry", m, [k for k in METHODS if k != "d3qn"])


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


@dataclass(frozen=True)
class Cell:
    """One unit of work, finished atomically: ``settings`` (JSON) is what it was made with."""

    id: str
    spec: TrainSpec | EvalSpec
    settings: dict

    @property
    def kind(self) -> str:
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

    @property
    def cells_dir(self) -> Path:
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
    config = hyperparameters(spec.algo, dict(spec.config))
    if config is not None:
        kw[spec.algo] = config
    return train.Args(**kw)


def train_cell(ctx: Context, cell_id: str, spec: TrainSpec) -> Cell:
    """A training cell with its resolved settings: train.py's resolved federation and hyperparameters,
    the fleet, and the command that repeats it (run folder and skills relative to DIR and the repository)."""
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
    return Cell(cell_id, spec, _jsonable(settings))


def eval_cell(ctx: Context, cell_id: str, spec: EvalSpec) -> Cell:
    """An evaluation cell with its resolved settings."""
    settings = {"kind": "evaluate", "policies": dict(spec.policies), "backend": ctx.backend,
                "n_uavs": spec.n_uavs, "horizon": ctx.preset.horizon, "episodes": spec.episodes,
                "seed": spec.seed, "kl": spec.kl, **EVALUATION}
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
                    ctx.preset.eval_episodes, ctx.preset.n_uavs)
    return eval_cell(ctx, f"eval-baselines-s{seed}", spec)


# ------------------------------------------------------------------ running cells
MARKER = "cell.json"


def read_marker(cell_dir: Path) -> dict | None:
    """A finished cell's record, or None (no marker, or one that cannot be read)."""
    try:
        return json.loads((cell_dir / MARKER).read_text())
    except (OSError, ValueError):
        return None


def reset_dir(path: Path) -> None:
    """An empty folder at ``path`` (an unfinished cell's leftovers removed)."""
    shutil.rmtree(path, ignore_errors=True)
    path.mkdir(parents=True)


@contextmanager
def cell_log(cell_dir: Path) -> Iterator[None]:
    """Send what the scripts print (tables, 'written: ...') to the cell's log.txt; progress bars stay on stderr."""
    with open(cell_dir / "log.txt", "a") as f, redirect_stdout(f):
        yield


def _number(text: str | None) -> float | None:
    return None if text in (None, "") else float(text)


def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def run_train(ctx: Context, cell: Cell, cell_dir: Path, results: dict) -> dict:
    """Train (continuing an unfinished cell's checkpoint), export the model; the per-episode metrics."""
    spec = cell.spec
    run_dir = cell_dir / "run"
    resume = (run_dir / policies.CHECKPOINT).is_file()
    if not resume:
        reset_dir(cell_dir)
    with cell_log(cell_dir):
        fleet = None if spec.fleet is None else list(spec.fleet)
        train.main(train_args(ctx, spec, run_dir, resume=resume), fleet=fleet)
        # float32: the evaluations fly exactly the trained weights.
        export_policy.main(export_policy.Args(checkpoint=run_dir, out=cell_dir / "model", dtype="float32",
                                              overwrite=True))
    rows = _read_csv(run_dir / "metrics.csv")
    curve = {k: [_number(r.get(k)) for r in rows] for k in CURVE_KEYS if k in rows[0]}
    per_uav: dict[int, list] = {}
    for r in _read_csv(run_dir / "per_uav.csv"):
        per_uav.setdefault(int(r["episode"]), []).append(_number(r["eta"]))
    return {"curve": curve, "per_uav_eta": [per_uav[e] for e in sorted(per_uav)],
            "seconds": [float(r["seconds"]) for r in rows]}


@contextmanager
def registered(factories: dict[str, Callable]) -> Iterator[None]:
    """Offer ``factories`` to evaluate.py as policy names for the duration of the block."""
    clash = sorted(set(factories) & set(policies.POLICIES))
    if clash:
        raise ValueError(f"policy labels {clash} would hide scripts/policies.py's own")
    policies.POLICIES.update(factories)
    try:
        yield
    finally:
        for name in factories:
            policies.POLICIES.pop(name, None)


def swap_choices(source: dict, results: dict, n: int) -> list[list[int]]:
    """Table IV: per UAV, the networks it may take (all, or its most / least similar half)."""
    if source["swap"] == "all":
        return [list(range(n)) for _ in range(n)]
    kl_cell, kl_label = source["kl"]
    top, bottom = similarity_halves(np.array(results[kl_cell]["kl"][kl_label], float))
    return top if source["swap"] == "top" else bottom


def model_factory(ctx: Context, source: dict, choices, seed: int, keep_states: bool, built: dict, label: str):
    """A POLICIES-style factory (env, seed) -> :class:`RecordingPolicy` of a training cell's model,
    its decisions swapped when ``choices`` is given; the policy it builds is kept in ``built[label]``."""
    model_dir = ctx.cells_dir / source["model"] / "model"

    def make(env, _seed):
        state, meta = policies.read_agent_checkpoint(model_dir, policies.fleet_expectation(env))
        agent = policies.agent_from_checkpoint(state, meta, env)
        if choices is not None:
            swap_decisions(agent, choices, seed)
        policy = RecordingPolicy(agent, greedy=not EVALUATION["sample_actions"], keep_states=keep_states)
        built[label] = policy
        return policy

    return make


def run_eval(ctx: Context, cell: Cell, cell_dir: Path, results: dict) -> dict:
    """evaluate.py over the cell's policies; their metrics, test seconds, swaps and KL matrices."""
    spec = cell.spec
    reset_dir(cell_dir)
    factories, names, choices, built = {}, [], {}, {}
    for i, (label, source) in enumerate(spec.policies):
        if "baseline" in source:
            names.append(source["baseline"])
            continue
        if source.get("swap"):
            choices[label] = swap_choices(source, results, spec.n_uavs)
        seed = int(np.random.SeedSequence([spec.seed, 11, i]).generate_state(1)[0])
        factories[label] = model_factory(ctx, source, choices.get(label), seed, spec.kl, built, label)
        names.append(label)
    args = evaluate.Args(policy=names, backend=ctx.backend, episodes=spec.episodes, seed=spec.seed,
                         out=cell_dir / "eval", n_uavs=spec.n_uavs, horizon=ctx.preset.horizon, overwrite=True,
                         sample_actions=EVALUATION["sample_actions"])
    with registered(factories), cell_log(cell_dir):
        summary = evaluate.main(args)
    out = {"metrics": {label: summary[name] for (label, _), name in zip(spec.policies, names)},
           "test_seconds": {label: p.seconds for label, p in built.items()}}
    if choices:
        out["choices"] = choices
    if spec.kl:
        out["kl"] = {label: visited_kl(p.agent, p.states, KL_STATES).tolist() for label, p in built.items()}
    return out


RUNNERS = {"train": run_train, "evaluate": run_eval}


def run_cell(ctx: Context, cell: Cell, results: dict) -> tuple[dict, str]:
    """Run ``cell`` unless it finished with these settings; its record (as read back from cell.json) and
    whether it "ran" or was "skipped"."""
    cell_dir = ctx.cells_dir / cell.id
    done = read_marker(cell_dir)
    if done is not None and done.get("settings") == cell.settings:
        return done, "skipped"
    if done is not None:  # made with other settings: nothing of it can be reused
        reset_dir(cell_dir)
    cell_dir.mkdir(parents=True, exist_ok=True)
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


# ------------------------------------------------------------------ report helpers
def _nan(x) -> float:
    return float("nan") if x is None else float(x)


def _mean_std(values) -> list[float]:
    """[mean, std] over the finite values (NaN, NaN when there are none)."""
    v = np.array([_nan(x) for x in values], float)
    v = v[np.isfinite(v)]
    return [float(v.mean()), float(v.std())] if v.size else [float("nan"), float("nan")]


def _cell(x) -> str:
    """A CSV cell: 6 significant digits; empty when undefined."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def curve_summary(results: dict, ids: list[str]) -> dict:
    """The runs ``ids`` (one per seed) in 10-episode blocks (train.py's averages.csv blocks): per block
    the mean over seeds and its std, the last block, and the mean over all episodes and seeds."""
    per_seed, kl = [], []
    for i in ids:
        c = results[i]["curve"]
        rows = [{"episode": e + 1, **{k: _nan(c[k][e]) for k in (*train.METRICS, "violations")}}
                for e in range(len(c["eta"]))]
        per_seed.append(train.block_averages(rows))
        kl.append([_nan(x) for x in c.get("fed_mean_kl", [])])
    keys = (*METRICS, "violations")
    blocks = []
    for b in range(min(len(x) for x in per_seed)):
        first, last = per_seed[0][b]["first_episode"], per_seed[0][b]["last_episode"]
        entry = {"first_episode": first, "last_episode": last,
                 **{k: _mean_std([x[b][k] for x in per_seed]) for k in keys}}
        if all(kl):
            entry["mean_kl"] = _mean_std([np.nanmean(k[first - 1:last]) if np.isfinite(k[first - 1:last]).any()
                                          else None for k in kl])
        blocks.append(entry)
    overall = {k: _mean_std([x for i in ids for x in results[i]["curve"][k]]) for k in keys}
    return {"runs": list(ids), "seeds": len(ids), "blocks": blocks, "last_block": blocks[-1], "all_episodes": overall}


def write_blocks(run: outputs.OutputDir, name: str, curves: dict[str, dict]) -> None:
    """``name``: one row per label and block: the means over seeds (and their std) of curve_summary."""
    cols = [*METRICS, "violations", "mean_kl"]
    header = ["label", "seeds", "first_episode", "last_episode"] + [f"{k}_{s}" for k in cols for s in ("mean", "std")]
    rows = []
    for label, c in curves.items():
        for b in c["blocks"]:
            rows.append([label, c["seeds"], b["first_episode"], b["last_episode"]]
                        + [_cell(x) for k in cols for x in b.get(k, [None, None])])
    run.write_csv(name, header, rows)


def levels(results: dict, cells: list[Cell]) -> dict:
    """Random and manual on the seeds' cities (baselines cells): [mean over seeds, std over seeds] per metric."""
    out = {}
    for name in ("manual", "random"):
        out[name] = {k: _mean_std([results[c.id]["metrics"][name][k][0] for c in cells]) for k in METRICS}
    return out


def plot_runs(run: outputs.OutputDir, name: str, runs: dict[str, list[str]], ctx: Context,
              level: dict | None = None) -> None:
    """scripts/plot_curves.py over training cells (label -> cell ids, one per seed): ``name``.png and .csv."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        level_args = []
        if level:
            outputs.write_json(tmp / "levels.json", level)
            level_args = [f"{k}={tmp / 'levels.json'}" for k in level]
        spec = [f"{label}={','.join(str(ctx.cells_dir / i / 'run') for i in ids)}" for label, ids in runs.items()]
        with open(os.devnull, "w") as null, redirect_stdout(null):
            plot_curves.main(plot_curves.Args(run=spec, level=level_args, out=tmp / "plot", block=train.BLOCK))
        shutil.copyfile(tmp / "plot" / "curves.png", run.path(f"{name}.png"))
        shutil.copyfile(tmp / "plot" / "curves.csv", run.path(f"{name}.csv"))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> None:
    fig.tight_layout()
    with outputs.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def bar_chart(path: Path, rows: dict[str, dict], title: str, paper: dict | None = None) -> None:
    """eta, W_T and c_T per row (mean +- std bars); the paper's means as black ticks where given."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(max(10, 1.3 * len(rows) + 4), 4.2))
    x = np.arange(len(rows))
    for i, (ax, k) in enumerate(zip(axes, METRICS)):
        ax.bar(x, [_nan(r[k][0]) for r in rows.values()], yerr=[_nan(r[k][1]) for r in rows.values()],
               color=[f"C{j}" for j in range(len(rows))], capsize=3)
        if paper:
            ref = [paper[label][i][0] if label in paper else np.nan for label in rows]
            ax.plot(x, ref, "k_", ms=22, mew=2, label="paper")
        ax.set_xticks(x, list(rows), rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(METRIC_LABELS[k])
    if paper:
        axes[0].legend(fontsize=8)
    fig.suptitle(title)
    _save(plt, fig, path)


def table_rows(rows: dict[str, dict], paper: dict) -> tuple[list[str], list[list[str]]]:
    """CSV header and rows: mean and std of each metric, then the paper's."""
    header = ["label"] + [f"{k}_{s}" for k in METRICS for s in ("mean", "std")] \
        + [f"paper_{k}_{s}" for k in METRICS for s in ("mean", "std")]
    out = []
    for label, r in rows.items():
        ref = paper.get(label)
        out.append([label] + [_cell(_nan(x)) for k in METRICS for x in r[k]]
                   + [_cell(x) if ref else "" for i in range(3) for x in (ref[i] if ref else (None, None))])
    return header, out


def machine() -> dict:
    """The CPU (model name from /proc/cpuinfo), cores and torch threads this ran on."""
    model = platform.processor() or None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"cpu": model, "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(), "gpu": gpu}


# ------------------------------------------------------------------ the experiments
TABLE3_POLICIES = [(f"Strategy {i} ({n})", f"skill:{n}") for i, n in
                   enumerate(("cover_ues", "cover_backlog", "save_energy", "balance_dwell", "connect_uncovered",
                              "cover_blocks"), start=1)] + [("Random policy", "random"), ("Manual policy", "manual")]


def table3_cells(ctx: Context) -> list[Cell]:
    p = ctx.preset
    return [eval_cell(ctx, f"eval-{name.replace(':', '-')}",
                      EvalSpec(((label, {"baseline": name}),), p.seeds[0], p.eval_episodes, p.baseline_uavs))
            for label, name in TABLE3_POLICIES]


def table3_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    rows = {label: {k: m[k] for k in METRICS} for c in cells for label, m in results[c.id]["metrics"].items()}
    run.write_csv("table3.csv", *table_rows(rows, PAPER_TABLE3))
    bar_chart(run.path("table3.png"), rows, f"Table III: {ctx.preset.baseline_uavs} UAVs, {ctx.backend}, "
              f"{ctx.preset.eval_episodes} test episodes", PAPER_TABLE3)
    return {"rows": rows, "paper": PAPER_TABLE3}


def fig4_cells(ctx: Context) -> list[Cell]:
    p = ctx.preset
    cells = []
    for seed in p.seeds:
        cells += [method_cell(ctx, m, seed, p.episodes) for m in ("shdrln", "sac", "d3qn")]
        cells.append(baselines_cell(ctx, seed))
    return cells


def _episodes_to(curve: dict, level: float) -> int | None:
    """The last episode of the first block whose mean eta reaches ``level`` (None: never)."""
    for b in curve["blocks"]:
        if b["eta"][0] >= level:
            return b["last_episode"]
    return None


def fig4_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    p = ctx.preset
    runs = {LABELS[m]: [f"train-{m}-s{s}" for s in p.seeds] for m in ("shdrln", "sac", "d3qn")}
    level = levels(results, [c for c in cells if c.id.startswith("eval-baselines")])
    plot_runs(run, "fig4", runs, ctx, level)
    curves = {label: curve_summary(results, ids) for label, ids in runs.items()}
    write_blocks(run, "fig4_blocks.csv", curves)
    return {"curves": curves, "levels": level,
            "episodes_to_manual": {label: _episodes_to(c, level["manual"]["eta"][0]) for label, c in curves.items()},
            "paper": {"converged_eta": [2.70, 2.80], "manual_eta": 2.51,
                      "episodes_to_manual": {"SHDRLN": 100, "SAC": 150, "D3QN": 230}}}


def fig5_cells(ctx: Context) -> list[Cell]:
    p, seed = ctx.preset, ctx.preset.seeds[0]
    methods = ("shdrln", "sac", "d3qn")
    cells = [method_cell(ctx, m, seed, p.episodes) for m in methods]
    sources = tuple((LABELS[m], {"model": f"train-{m}-s{seed}"}) for m in methods) \
        + (("random", {"baseline": "random"}), ("manual", {"baseline": "manual"}))
    return cells + [eval_cell(ctx, "eval-methods", EvalSpec(sources, seed, p.eval_episodes, p.n_uavs))]


def fig5_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    metrics = results["eval-methods"]["metrics"]
    # evaluate.py's per-UAV figure of all five methods is Fig. 5.
    shutil.copyfile(ctx.cells_dir / "eval-methods" / "eval" / "per_uav.png", run.path("fig5.png"))
    header = ["method", "uav"] + [f"{k}{s}" for k in METRICS for s in ("", "_std")]
    rows = [[label, j + 1] + [_cell(_nan(m[part][k][j])) for k in METRICS for part in ("per_uav", "per_uav_std")]
            for label, m in metrics.items() for j in range(len(m["per_uav"]["eta"]))]
    run.write_csv("fig5.csv", header, rows)
    spread = {}
    for label, m in metrics.items():
        spread[label] = {}
        for k in METRICS:
            v = np.array([_nan(x) for x in m["per_uav"][k]], float)
            lo, hi = np.nanmin(v), np.nanmax(v)
            spread[label][k] = 100.0 * (hi / lo - 1.0) if lo > 0 else None
    return {"per_uav": {label: {"mean": m["per_uav"], "std": m["per_uav_std"]} for label, m in metrics.items()},
            "fleet": {label: {k: m[k] for k in METRICS} for label, m in metrics.items()},
            "spread_percent": spread, "paper_spread_percent": PAPER_FIG5_SPREAD}


def fig6_cells(ctx: Context) -> list[Cell]:
    p, seed = ctx.preset, ctx.preset.seeds[0]
    cells = [method_cell(ctx, m, seed, p.episodes) for m in ("shdrln", "sac")]
    sources = tuple((LABELS[m], {"model": f"train-{m}-s{seed}"}) for m in ("shdrln", "sac"))
    return cells + [eval_cell(ctx, "eval-kl", EvalSpec(sources, seed, p.eval_episodes, p.n_uavs, kl=True))]


def fig6_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    kl = results["eval-kl"]["kl"]
    rows, means = [], {}
    for method in ("shdrln", "sac"):
        m = np.array(kl[LABELS[method]], float)
        means[LABELS[method]] = fed_plots.mean_kl(m)
        fed_plots.kl_heatmap(run.path(f"fig6_{method}.png"), m,
                             title=f"{LABELS[method]}: KL(pi_p || pi_j) on UAV p's test states, "
                                   f"mean {means[LABELS[method]]:.3g}")
        rows += [[LABELS[method], p + 1, j + 1, _cell(float(m[p, j]))] for p in range(len(m)) for j in range(len(m))]
    run.write_csv("fig6.csv", ["method", "uav_p", "uav_j", "kl"], rows)
    return {"kl": kl, "mean_kl": means,
            "definition": "row p, column j: KL(pi_p || pi_j) averaged over the test states UAV p visited"}


TABLE4_SWAPS = (("SHDRLN (1)", "shdrln", "all"), ("SAC (1)", "sac", "all"), ("SAC (2)", "sac", "top"),
                ("SAC (3)", "sac", "bottom"))


def table4_cells(ctx: Context) -> list[Cell]:
    p, seed = ctx.preset, ctx.preset.seeds[0]
    cells = [method_cell(ctx, m, seed, p.episodes) for m in ("shdrln", "sac")]
    normal = tuple((f"Normal {LABELS[m]}", {"model": f"train-{m}-s{seed}"}) for m in ("shdrln", "sac"))
    cells.append(eval_cell(ctx, "eval-normal", EvalSpec(normal, seed, p.eval_episodes, p.n_uavs, kl=True)))
    swaps = tuple((label, {"model": f"train-{m}-s{seed}", "swap": how, "kl": ["eval-normal", f"Normal {LABELS[m]}"]})
                  for label, m, how in TABLE4_SWAPS)
    # Their own seed stream: the random network choices must not depend on the normal evaluation.
    return cells + [eval_cell(ctx, "eval-swap", EvalSpec(swaps, seed, p.eval_episodes, p.n_uavs))]


def table4_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    metrics = {**results["eval-swap"]["metrics"], **results["eval-normal"]["metrics"]}
    rows = {label: {k: metrics[label][k] for k in METRICS} for label in PAPER_TABLE4}
    change = {}
    for label, algo, _ in TABLE4_SWAPS:
        base = rows[f"Normal {LABELS[algo]}"]
        change[label] = {k: 100.0 * (rows[label][k][0] / base[k][0] - 1.0) if base[k][0] else None for k in METRICS}
    header, body = table_rows(rows, PAPER_TABLE4)
    run.write_csv("table4.csv", header + [f"change_{k}_percent" for k in METRICS],
                  [r + [_cell(change.get(r[0], {}).get(k)) for k in METRICS] for r in body])
    bar_chart(run.path("table4.png"), rows, f"Table IV: policy swapping, {ctx.preset.n_uavs} UAVs, {ctx.backend}, "
              f"{ctx.preset.eval_episodes} test episodes", PAPER_TABLE4)
    return {"rows": rows, "change_vs_normal_percent": change, "choices": results["eval-swap"]["choices"],
            "kl": results["eval-normal"]["kl"], "paper": PAPER_TABLE4}


def fig7_cells(ctx: Context) -> list[Cell]:
    p = ctx.preset
    cells = []
    for seed in p.sweep_seeds:
        cells += [method_cell(ctx, m, seed, p.sweep_episodes)
                  for m in ("shdrln", "shdrln-fedavg", "shdrln-dfrl", "sac", "sac-fedavg", "sac-dfrl")]
        cells.append(baselines_cell(ctx, seed))
    return cells


def fig7_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    seeds = ctx.preset.sweep_seeds
    level = levels(results, [c for c in cells if c.id.startswith("eval-baselines")])
    curves = {}
    for algo in ("shdrln", "sac"):
        runs = {LABELS[m]: [f"train-{m}-s{s}" for s in seeds] for m in (algo, f"{algo}-fedavg", f"{algo}-dfrl")}
        plot_runs(run, f"fig7_{algo}", runs, ctx, level)
        curves.update({label: curve_summary(results, ids) for label, ids in runs.items()})
    write_blocks(run, "fig7_blocks.csv", curves)
    return {"curves": curves, "levels": level,
            "paper": {"eta_2.7_at_episode": {"SHDRLN (DFRL)": 100, "SHDRLN (FedAvg)": 200, "SHDRLN": 300},
                      "eta_2.4_at_episode": {"SAC (DFRL)": 50, "SAC (FedAvg)": 50, "SAC": 100}}}


def fig8_cells(ctx: Context) -> list[Cell]:
    p = ctx.preset
    return [method_cell(ctx, f"{algo}-dfrl", seed, p.sweep_episodes, G=G, tag=f"G{G}")
            for seed in p.sweep_seeds for algo in ("shdrln", "sac") for G in p.fig8_G]


def fig8_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    p = ctx.preset
    curves, out = {}, {}
    for algo in ("shdrln", "sac"):
        runs = {f"{LABELS[algo]} G {G}": [f"train-{algo}-dfrl-G{G}-s{s}" for s in p.sweep_seeds] for G in p.fig8_G}
        plot_runs(run, f"fig8_{algo}", runs, ctx)
        kl_curves = {}
        for label, ids in runs.items():
            per_episode = np.array([[_nan(x) for x in results[i]["curve"]["fed_mean_kl"]] for i in ids], float)
            with np.errstate(all="ignore"):  # an episode whose round held under two copies has no KL in any seed
                kl_curves[label.split(" ", 1)[1]] = np.nanmean(per_episode, axis=0)
            curves[label] = curve_summary(results, ids)
        fed_plots.mean_kl_curve(run.path(f"fig8_{algo}_kl.png"),
                                {g: (np.arange(1, len(v) + 1), v) for g, v in kl_curves.items()},
                                title=f"{LABELS[algo]} (DFRL): mean KL between the UAVs' policies")
        out[LABELS[algo]] = {g: v.tolist() for g, v in kl_curves.items()}
    write_blocks(run, "fig8_blocks.csv", curves)
    return {"curves": curves, "mean_kl_per_episode": out}


TABLE5_METHODS = ("sac", "shdrln", "shdrln-dfrl")


def table5_cells(ctx: Context) -> list[Cell]:
    p, seed = ctx.preset, ctx.preset.seeds[0]
    width = policies.AGENTS["sac"].make_default().hidden[0]
    cells = []
    for L in p.table5_L:
        # L = the SPN's hidden layers + the DSNs'; SAC's actor and critics get the SPN's, so both
        # algorithms train the same networks and differ by SHDRLN's skills (DSN forwards, S-ER).
        hidden = (width,) * (L - dsn_depth())
        for m in TABLE5_METHODS:
            algo = METHODS[m][0]
            config = tuple({**TIMING_OVERRIDES.get(algo, {}), "hidden": hidden}.items())
            cells.append(method_cell(ctx, m, seed, p.timing_episodes, tag=f"L{L}", config=config))
            spec = EvalSpec(((LABELS[m], {"model": f"train-{m}-L{L}-s{seed}"}),), seed, p.timing_episodes, p.n_uavs)
            cells.append(eval_cell(ctx, f"test-{m}-L{L}", spec))
    return cells


def table5_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    p, seed = ctx.preset, ctx.preset.seeds[0]
    rows = []
    for L in p.table5_L:
        for m in TABLE5_METHODS:
            episode_s = results[f"train-{m}-L{L}-s{seed}"]["seconds"]
            train_s = sum(episode_s)
            # Episode 1 also holds the warm-up slots without updates and the process's first-call costs.
            steady = episode_s[1:] or episode_s
            test_s = results[f"test-{m}-L{L}"]["test_seconds"][LABELS[m]]
            paper = PAPER_TABLE5.get(L, {}).get(LABELS[m], (None, None))
            rows.append({"L": L, "method": LABELS[m], "spn_or_actor_hidden_layers": L - dsn_depth(),
                         "dsn_hidden_layers": dsn_depth() if m != "sac" else 0, "episodes": p.timing_episodes,
                         "train_seconds": train_s, "train_seconds_per_episode": train_s / p.timing_episodes,
                         "train_seconds_50": 50.0 * train_s / p.timing_episodes,
                         "train_seconds_per_episode_after_first": float(np.mean(steady)),
                         "test_seconds": test_s, "test_seconds_per_episode": test_s / p.timing_episodes,
                         "test_seconds_50": 50.0 * test_s / p.timing_episodes,
                         "paper_train_seconds_50": paper[0], "paper_test_seconds_50": paper[1]})
    keys = list(rows[0])
    run.write_csv("table5.csv", keys, [[_cell(r[k]) for k in keys] for r in rows])
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    x = np.arange(len(p.table5_L))
    width = 0.8 / len(TABLE5_METHODS)
    for ax, what in zip(axes, ("train", "test")):
        for i, m in enumerate(TABLE5_METHODS):
            y = [r[f"{what}_seconds_per_episode"] for r in rows if r["method"] == LABELS[m]]
            ax.bar(x + (i - 1) * width, y, width, label=LABELS[m])
        ax.set_xticks(x, [f"L = {L}" for L in p.table5_L])
        ax.set_ylabel(f"{what}ing seconds per episode")
    axes[0].legend(fontsize=8)
    mach = machine()
    fig.suptitle(f"Table V: {p.n_uavs} UAVs, {ctx.backend}, {mach['cpu']}, {mach['torch_threads']} torch thread(s)")
    _save(plt, fig, run.path("table5.png"))
    return {"rows": rows, "machine": mach, "paper_machine": "NVIDIA RTX 3070, AMD Ryzen 5600X, 32 GB",
            "timing": "train: sum of train.py's per-episode seconds (episode and federation round); test: first "
                      "reset to last slot of evaluate.py's episodes; both scaled to 50 episodes",
            "timing_overrides": TIMING_OVERRIDES}


def fig9_cells(ctx: Context) -> list[Cell]:
    p = ctx.preset
    cells = []
    for seed in p.sweep_seeds:
        cells += [method_cell(ctx, "shdrln-dfrl", seed, p.sweep_episodes, link_success=V, tag=f"V{V:g}")
                  for V in p.fig9_V]
        cells.append(baselines_cell(ctx, seed))
    return cells


def fig9_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    p = ctx.preset
    runs = {f"V {V:g}": [f"train-shdrln-dfrl-V{V:g}-s{s}" for s in p.sweep_seeds] for V in p.fig9_V}
    level = levels(results, [c for c in cells if c.id.startswith("eval-baselines")])
    plot_runs(run, "fig9", runs, ctx, level)
    curves = {label: curve_summary(results, ids) for label, ids in runs.items()}
    write_blocks(run, "fig9_blocks.csv", curves)
    return {"curves": curves, "levels": level}


FIG10_SWEEPS = {"coverage": "HuG coverage radius R* (m)", "group": "HuG size (UAVs besides the standard one)",
                "speed": "HuG V_max (m/s)", "compute": "HuG f_max (GHz)"}


def fig10_fleet(sweep: str, value: float, group: int) -> tuple[UavSpec, ...]:
    """The standard UAV (Table II's UAV 1) first, then a homogeneous group that differs from it in one parameter.

    A larger coverage radius R* takes the observe radius R along at the paper's
    ratio R / R* = 1.5 (R* may not exceed R); the group-size sweep flies the
    paper's 100 m group.
    """
    su = paper_spec(1)
    ratio = su.observe_radius / su.coverage_radius
    if sweep in ("coverage", "group"):
        radius = float(value) if sweep == "coverage" else GROUP_SWEEP_COVERAGE
        hug = dataclasses.replace(su, coverage_radius=radius, observe_radius=radius * ratio)
        group = group if sweep == "coverage" else int(value)
    elif sweep == "speed":
        hug = dataclasses.replace(su, max_speed=float(value))
    else:
        hug = dataclasses.replace(su, cpu_hz=float(value) * 1e9)
    return (su, *([hug] * group))


def _fig10_values(p: Preset) -> dict[str, tuple]:
    return {"coverage": p.fig10_coverage, "group": p.fig10_group_sizes, "speed": p.fig10_speed,
            "compute": p.fig10_compute_ghz}


def fig10_cells(ctx: Context) -> list[Cell]:
    p, seed = ctx.preset, ctx.preset.seeds[0]
    cells = []
    for sweep, values in _fig10_values(p).items():
        for v in values:
            fleet = fig10_fleet(sweep, v, p.fig10_group)
            G = min(p.fig10_group_G if sweep == "group" else p.dfrl_G, len(fleet))
            for m in p.fig10_methods:
                kw = {"G": G} if METHODS[m][1] == "dfrl" else {}
                cells.append(method_cell(ctx, m, seed, p.fig10_episodes, fleet=fleet, tag=f"{sweep}{v:g}", **kw))
    return cells


def fig10_report(ctx: Context, cells: list[Cell], results: dict, run: outputs.OutputDir) -> dict:
    p, seed = ctx.preset, ctx.preset.seeds[0]
    out, rows = {}, []
    for sweep, values in _fig10_values(p).items():
        out[sweep] = {}
        for v in values:
            out[sweep][f"{v:g}"] = {}
            for m in p.fig10_methods:
                r = results[f"train-{m}-{sweep}{v:g}-s{seed}"]
                su = [_nan(e[0]) for e in r["per_uav_eta"]]
                hug = [_nan(x) for e in r["per_uav_eta"] for x in e[1:]]
                last = su[-min(train.BLOCK, len(su)):]
                entry = {"su_eta_mean": float(np.nanmean(su)), "su_eta_last_block": float(np.nanmean(last)),
                         "hug_eta_mean": float(np.nanmean(hug)) if hug else None,
                         "fleet_eta_mean": _mean_std(r["curve"]["eta"])[0], "n_uavs": len(r["per_uav_eta"][0])}
                out[sweep][f"{v:g}"][LABELS[m]] = entry
                rows.append([sweep, f"{v:g}", LABELS[m]] + [_cell(x) for x in entry.values()])
    run.write_csv("fig10.csv", ["sweep", "value", "method", "su_eta_mean", "su_eta_last_block", "hug_eta_mean",
                                "fleet_eta_mean", "n_uavs"], rows)
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for ax, (sweep, values), tag in zip(axes.flat, _fig10_values(p).items(), "abcd"):
        for m in p.fig10_methods:
            ax.plot(values, [out[sweep][f"{v:g}"][LABELS[m]]["su_eta_mean"] for v in values], "o-", label=LABELS[m])
        ax.set(xlabel=FIG10_SWEEPS[sweep], ylabel="standard UAV's mean eta (KB/J)", title=f"({tag})")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Fig. 10: the standard UAV's eta over {p.fig10_episodes} training episodes, {ctx.backend}")
    _save(plt, fig, run.path("fig10.png"))
    return {"sweeps": out, "standard_uav": dataclasses.asdict(paper_spec(1)),
            "observe_radius": "the HuG's R scales with its R* at the paper's ratio 1.5"}


@dataclass(frozen=True)
class Experiment:
    """One table or figure of section V: its cells, and how its files are made from their results."""

    description: str
    files: tuple[str, ...]
    cells: Callable[[Context], list[Cell]]
    report: Callable[[Context, list[Cell], dict, outputs.OutputDir], dict]


EXPERIMENTS = {
    "table3": Experiment("Table III: each pretrained skill flown alone, random and manual (eta, W_T, c_T)",
                         ("table3.csv", "table3.png"), table3_cells, table3_report),
    "fig4": Experiment("Fig. 4: learning curves of SHDRLN, SAC and D3QN over seeds, with manual and random",
                       ("fig4.png", "fig4.csv", "fig4_blocks.csv"), fig4_cells, fig4_report),
    "fig5": Experiment("Fig. 5: per-UAV eta, W_T, c_T of SHDRLN, SAC, D3QN, random and manual in test episodes",
                       ("fig5.png", "fig5.csv"), fig5_cells, fig5_report),
    "fig6": Experiment("Fig. 6: KL heatmaps between the UAVs' policies of an SHDRLN and an SAC fleet",
                       ("fig6_shdrln.png", "fig6_sac.png", "fig6.csv"), fig6_cells, fig6_report),
    "table4": Experiment("Table IV: policy swapping, SHDRLN (1) and SAC (1)-(3) next to the normal fleets",
                         ("table4.csv", "table4.png"), table4_cells, table4_report),
    "fig7": Experiment("Fig. 7: SHDRLN and SAC learning curves with no sharing, FedAvg and DFRL",
                       ("fig7_shdrln.png", "fig7_shdrln.csv", "fig7_sac.png", "fig7_sac.csv", "fig7_blocks.csv"),
                       fig7_cells, fig7_report),
    "fig8": Experiment("Fig. 8: DFRL with several group sizes G: eta and mean KL over training, SHDRLN and SAC",
                       ("fig8_shdrln.png", "fig8_shdrln.csv", "fig8_shdrln_kl.png", "fig8_sac.png", "fig8_sac.csv",
                        "fig8_sac_kl.png", "fig8_blocks.csv"), fig8_cells, fig8_report),
    "table5": Experiment("Table V: training and testing seconds (per 50 episodes) against the summed depth L",
                         ("table5.csv", "table5.png"), table5_cells, table5_report),
    "fig9": Experiment("Fig. 9: SHDRLN + DFRL learning curves for link success V",
                       ("fig9.png", "fig9.csv", "fig9_blocks.csv"), fig9_cells, fig9_report),
    "fig10": Experiment("Fig. 10: a standard UAV among homogeneous groups differing in one parameter: its eta",
                        ("fig10.png", "fig10.csv"), fig10_cells, fig10_report),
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
    """Output folder (default: out/experiments/NAME-PRESET-BACKEND)."""
    resume: bool = False
    """Continue the experiment in --out: finished cells are skipped, an unfinished one rerun."""
    overwrite: bool = False
    """Start again in an --out holding an earlier run (its cells and files are removed)."""
    keep_checkpoints: bool = False
    """Keep each finished training cell's checkpoint.pt (by default deleted once its model is exported)."""
    torch_threads: int = 1
    """torch intra-op threads of every cell."""


def out_dir(args: Args) -> Path:
    """--out, or its default out/experiments/NAME-PRESET-BACKEND."""
    if args.out is not None:
        return Path(args.out)
    return Path("out/experiments") / f"{args.name}-{args.preset}-{args.backend}"


def check_args(args: Args) -> tuple[Experiment, Context]:
    """Every argument, before any work: a bad one exits 2 with one line naming it."""
    with cli.arguments():
        choice("NAME", args.name, EXPERIMENTS)
        choice("--preset", args.preset, PRESETS)
        choice("--backend", args.backend, BACKENDS)
        integer("--torch-threads", args.torch_threads, minimum=1)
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
        except (OSError, ValueError) as e:
            raise ValueError(f"the shipped skills in {SKILLS_DIR} cannot be read: {e}") from None
        if args.name == "table5" and min(preset.table5_L) <= depth:
            raise ValueError(f"--preset {args.preset}: table5_L {preset.table5_L} must exceed the DSNs' "
                             f"{depth} hidden layers")
    return exp, Context(args.name, args.preset, preset, args.backend, out, args.torch_threads, args.keep_checkpoints)


def identity(ctx: Context) -> dict:
    """What the cells of DIR are made for: experiment, preset (name and values), backend, the overrides."""
    return _jsonable({"experiment": ctx.name, "preset": ctx.preset_name, "backend": ctx.backend,
                      "preset_values": dataclasses.asdict(ctx.preset), "overrides": OVERRIDES,
                      "timing_overrides": TIMING_OVERRIDES, "evaluation": EVALUATION})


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
    flags = [f"--preset {ctx.preset_name}", f"--backend {ctx.backend}", f"--out {ctx.out}"]
    flags += [f for f, on in (("--resume", args.resume), ("--overwrite", args.overwrite),
                              ("--keep-checkpoints", args.keep_checkpoints)) if on]
    if args.torch_threads != 1:
        flags.append(f"--torch-threads {args.torch_threads}")
    return " ".join(["python scripts/experiments.py", ctx.name, *flags])


def main(args: Args) -> dict:
    """Run (or continue) one experiment; returns its summary."""
    exp, ctx = check_args(args)
    run = prepare(args, exp, ctx)
    torch.set_num_threads(ctx.torch_threads)
    started, t0 = time.strftime("%Y-%m-%dT%H:%M:%S%z"), time.perf_counter()
    cells = exp.cells(ctx)
    ids = [c.id for c in cells]
    if len(set(ids)) != len(ids):
        raise RuntimeError(f"{ctx.name}: cell ids repeat: {sorted({i for i in ids if ids.count(i) > 1})}")
    results, log = {}, []
    with tqdm(total=len(cells), desc=f"{ctx.name} ({ctx.preset_name}, {ctx.backend})", unit="cell",
              dynamic_ncols=True) as bar:
        for cell in cells:
            bar.set_postfix_str(cell.id)
            record, status = run_cell(ctx, cell, results)
            results[cell.id] = record["result"]
            log.append([cell.id, cell.kind, status, _cell(float(record["seconds"]))])
            bar.update(1)
    summary = {"experiment": ctx.name, "description": exp.description, "preset": ctx.preset_name,
               "backend": ctx.backend, "preset_values": dataclasses.asdict(ctx.preset), "overrides": OVERRIDES,
               "evaluation": EVALUATION, "cells": {c.id: c.settings for c in cells},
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
    main(tyro.cli(Args, description=_description()))
