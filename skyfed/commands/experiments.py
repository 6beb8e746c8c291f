"""Reproduce the paper's section V: one command per table or figure, at three scales, resumable.

    python scripts/experiments.py fig4 --preset quick --backend kinematic --out out/exp/fig4
    python scripts/experiments.py fig4 --preset quick --backend kinematic --out out/exp/fig4 --resume

The engine is the folder skyfed/experiment/: how an experiment runs as
cells, what --resume continues and what it refuses (its __init__.py), the
presets (presets.py), the experiments, their cells and files (catalogue.py).
This command checks its arguments and --out, runs the cells and writes
summary.json, cells.csv and provenance.json beside the experiment's files.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import torch
import tyro

from learning.batched import resolve_device
from mjsim.checks import choice, in_range, integer
from mjsim.sim import BACKENDS
from skyfed import cli
from skyfed.experiment.catalogue import COMMON_FILES, EXPERIMENTS, Experiment
from skyfed.experiment.cells import Context, jsonable
from skyfed.experiment.executors import EXECUTORS, run_cells_ray
from skyfed.experiment.presets import PRESETS, check_preset
from skyfed.experiment.running import check_timing_machine, chosen_cells, prepare, run_cells, run_some
from skyfed.experiment.settings import EVALUATION, OVERRIDE_SETS, SKILLS_DIR
from skyfed.experiment.swaps import dsn_depth, skills_digest
from skyfed.wiring.provenance import command_line


def description() -> str:
    names = "\n".join(f"  {name:<7} {e.description}" for name, e in EXPERIMENTS.items())
    return (f"{__doc__.splitlines()[0]}\n\nexperiments (NAME):\n{names}\n\npresets: smoke (seconds, for tests), "
            "quick (all ten in under 2 hours here), paper (20 UAVs, 500 episodes, 150 slots)")


@dataclass
class Args:
    name: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="NAME")]
    """The experiment: table3, fig4, fig5, fig6, table4, fig7, fig8, table5, fig9 or fig10."""
    preset: str = "quick"
    """Scale: smoke, quick, paper (section V as printed) or paper-tuned-temperature (the paper's scale with
    the tuned temperature)."""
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
    device: str = "cpu"
    """Where every training cell's networks learn: cpu, cuda (cuda:N) or auto (train.py --device)."""
    cells: list[str] | None = None
    """Run only these cells (and the unfinished cells they read), so that one run of a preset can be
    started alone; the experiment's files are written by a later run without --cells (with --resume)."""
    policy_rate: float | None = None
    """Step size of eq. (28)'s policy term in every DFRL cell (train.py --policy-rate; default: tau, as
    printed, which saturates the SPN's softmax within a round). Only the DFRL cells depend on it, so
    a copy of an as-printed run resumed with a rate reruns those alone."""
    shards: int = 1
    """Train every cell that can be sharded (no federation; sac, or shdrln with shardable draws, as the
    paper presets have) as this many UAV shards, each a resumable train.py run in CELL/shard-I/, merged
    into the cell's run and model (skyfed/wiring/shards.py); the others run whole."""
    executor: str = "inprocess"
    """Where the cells run: inprocess (one after another here) or ray (tasks of one CPU each on a local Ray,
    or on the cluster --address names; shards of a cell in parallel; the optional extra skyfed[ray])."""
    address: str | None = None
    """--executor ray: an existing Ray cluster's address (default: start a local one of --ray-cpus)."""
    ray_cpus: int | None = None
    """--executor ray without --address: CPUs of the local Ray (default: this machine's)."""
    only_shard: int | None = None
    """With --shards and --cells: train only this shard of each sharded cell and leave the cells
    unfinished, so that shards can run in separate processes; a later run without it merges them."""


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
        resolve_device(args.device, "--device")
        if args.policy_rate is not None:
            in_range("--policy-rate", args.policy_rate, 0.0, 1.0)
        if args.resume and args.overwrite:
            raise ValueError("--resume and --overwrite exclude each other (continue the run, or start again)")
        choice("--executor", args.executor, EXECUTORS)
        if args.executor == "ray":
            import importlib.util

            if importlib.util.find_spec("ray") is None:
                raise ValueError('--executor ray: Ray is not installed (pip install -e ".[ray]")')
        elif args.address is not None or args.ray_cpus is not None:
            raise ValueError("--address and --ray-cpus go with --executor ray")
        if args.ray_cpus is not None:
            integer("--ray-cpus", args.ray_cpus, minimum=1)
        integer("--shards", args.shards, minimum=1, maximum=PRESETS[args.preset].n_uavs
                if args.preset in PRESETS else None)
        if args.only_shard is not None:
            integer("--only-shard", args.only_shard, minimum=0, maximum=args.shards - 1)
            if args.shards == 1 or args.cells is None:
                raise ValueError("--only-shard trains one shard of the cells --cells names: give --shards N "
                                 "and --cells")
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
                        args.policy_rate, args.shards, args.only_shard, args.device)


def command(args: Args, ctx: Context) -> str:
    """The command line that repeats this invocation (provenance.json): its folder, and every other flag
    that is not at its default."""
    return command_line("experiments.py", dataclasses.replace(args, out=ctx.out), changed_only=True,
                        positional=("name",))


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
    run = prepare(ctx, (*exp.files, *COMMON_FILES), args.resume, args.overwrite, cells=args.cells is not None)
    torch.set_num_threads(ctx.torch_threads)
    # The record every command writes (skyfed.cli.Provenance), begun now; its wall time is the whole run's.
    record, t0 = cli.Provenance("experiments.py", args, command=command(args, ctx)), time.perf_counter()
    if args.cells is not None:
        return run_some(ctx, cells, wanted, run)
    if exp.timed:
        with cli.arguments():
            check_timing_machine(ctx, cells)
    if args.executor == "ray":
        results, log = run_cells_ray(ctx, cells, args.address, args.ray_cpus)
    else:
        results, log = run_cells(ctx, cells, f"{ctx.name} ({ctx.preset_name}, {ctx.backend})")
    summary = {"experiment": ctx.name, "description": exp.description, "preset": ctx.preset_name,
               "backend": ctx.backend, "preset_values": dataclasses.asdict(ctx.preset),
               "overrides": OVERRIDE_SETS[ctx.preset.hyperparameters],
               "evaluation": EVALUATION, "policy_rate": ctx.policy_rate, "cells": {c.id: c.settings for c in cells},
               "results": exp.report(ctx, cells, results, run)}
    run.write_json("summary.json", summary)
    run.write_csv("cells.csv", ["cell", "kind", "status", "seconds"], log)
    run.write_json(cli.PROVENANCE, {**record.record(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                    "cells_ran": sum(r[2] == "ran" for r in log),
                                    "cells_skipped": sum(r[2] == "skipped" for r in log)})
    run.finish()
    print(f"{ctx.name}: {len(cells)} cells ({sum(r[2] == 'skipped' for r in log)} skipped) in "
          f"{time.perf_counter() - t0:.1f} s; written: {ctx.out}/{', '.join((*exp.files, *COMMON_FILES))}, "
          "manifest.json")
    return jsonable(summary)
