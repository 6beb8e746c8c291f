"""Running cells in ``DIR/cells/ID/``: the markers, the runners of training and evaluation cells, resume.

A cell writes its settings to ``started.json`` before it works and is
finished when ``cell.json`` (written last and atomically) holds them with
its result; :func:`run_cell` skips a cell finished with its current
settings, continues one begun with them and starts any other again.
``DIR/experiment.json`` (:func:`identity`) says what the cells in DIR were
made for.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, redirect_stdout
from pathlib import Path

import numpy as np

from mjsim import outputs
from skyfed import api, cli
from skyfed.wiring import curves as plot_curves
from skyfed.wiring import evaluation as evaluate
from skyfed.wiring import policies, shards
from skyfed.wiring.provenance import machine

from . import reports
from .cells import Cell, Context, jsonable, shardable, train_args
from .settings import (
    CURVE_KEYS,
    EVALUATION,
    OVERRIDE_SETS,
    SWAP_SEED_WORD,
    TIMING_OVERRIDES,
    TIMING_OVERRIDES_BELOW,
)
from .swaps import model_factory, registered, similarity_halves, visited_kl

MARKER = "cell.json"
#: DIR/.locks: the cells' locks (:func:`hold_cell`).
LOCKS = ".locks"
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
    """A finished cell's record, or None (missing, unreadable, or not a record: a dict of settings and result)."""
    record = read_json(cell_dir / MARKER)
    if not isinstance(record, dict) or not isinstance(record.get("settings"), dict) \
            or not isinstance(record.get("result"), dict):
        return None
    return record


def incomplete(cell: Cell, record: dict) -> str | None:
    """What a finished cell's record lacks of what its runner returns (None: complete): a cell whose
    results are missing is run again, never dropped from the experiment's files."""
    result = record["result"]
    if cell.kind == "train":
        curve = result.get("curve")
        if not isinstance(curve, dict) or not isinstance(curve.get("eta"), list) or not curve["eta"]:
            return "no learning curve"
        return None
    metrics = result.get("metrics")
    labels = [label for label, _ in cell.spec.policies]
    missing = [label for label in labels if not isinstance(metrics, dict) or not isinstance(metrics.get(label), dict)]
    return f"no metrics for {', '.join(missing)}" if missing else None


def reset_dir(path: Path) -> None:
    """An empty folder at ``path`` (an unfinished cell's leftovers removed)."""
    shutil.rmtree(path, ignore_errors=True)
    path.mkdir(parents=True)


@contextmanager
def cell_log(cell_dir: Path) -> Iterator[None]:
    """Send what the scripts print (tables, 'written: ...') to the cell's log.txt; progress bars stay on stderr."""
    with open(cell_dir / "log.txt", "a") as f, redirect_stdout(f):
        yield


def _train_run(ctx: Context, cell: Cell, run_dir: Path, shard: int | None = None) -> None:
    """train.py into ``run_dir``, continuing a checkpoint there."""
    resume = (run_dir / policies.CHECKPOINT).is_file()
    if not resume:
        shutil.rmtree(run_dir, ignore_errors=True)
    fleet = None if cell.spec.fleet is None else list(cell.spec.fleet)
    with _as_command():
        api.train(train_args(ctx, cell.spec, run_dir, resume=resume, shard=shard), fleet=fleet)


def _export(run_dir: Path, out: Path) -> None:
    # float32: the evaluations fly exactly the trained weights.
    with _as_command():
        api.export(run_dir, out, dtype="float32", overwrite=True)


@contextmanager
def _as_command() -> Iterator[None]:
    """A bad input met through the API (a --resume refusal, a damaged checkpoint) ends experiments.py as
    it ends a command: one ``error:`` line and exit 2."""
    try:
        yield
    except cli.UsageError as e:
        cli.fail(str(e))


def _shard_done(cell_dir: Path, shard: int) -> bool:
    d = shard_dir(cell_dir, shard)
    return (d / "run" / outputs.MANIFEST).is_file() and (d / "model" / outputs.MANIFEST).is_file()


def shard_dir(cell_dir: Path, shard: int) -> Path:
    """CELL/shard-I: shard I's train.py run (run/) and exported model (model/)."""
    return cell_dir / f"shard-{shard}"


def run_train(ctx: Context, cell: Cell, cell_dir: Path, results: dict) -> dict | None:
    """Train (continuing a checkpoint that run_cell kept; as ctx.shards shards where the cell can be
    sharded), export the model; the per-episode metrics. None: only --only-shard's shard ran."""
    spec = cell.spec
    run_dir = cell_dir / "run"
    sharded = shardable(ctx, spec)
    with cell_log(cell_dir):
        if not sharded:
            _train_run(ctx, cell, run_dir)
            _export(run_dir, cell_dir / "model")
        else:
            todo = range(ctx.shards) if ctx.only_shard is None else [ctx.only_shard]
            for i in todo:
                if _shard_done(cell_dir, i):  # trained and exported already (by --only-shard, or a Ray task)
                    continue
                _train_run(ctx, cell, shard_dir(cell_dir, i) / "run", shard=i)
                _export(shard_dir(cell_dir, i) / "run", shard_dir(cell_dir, i) / "model")
            if ctx.only_shard is not None:
                return None
            runs = [shard_dir(cell_dir, i) / "run" for i in range(ctx.shards)]
            shards.merge_runs(runs, run_dir, overwrite=True)
            shards.merge_models([shard_dir(cell_dir, i) / "model" / policies.SHIPPED for i in range(ctx.shards)],
                                cell_dir / "model", [json.loads((r / "config.json").read_text())["shard"]
                                                     for r in runs])
    metrics = plot_curves.read_columns(run_dir / "metrics.csv", (*CURVE_KEYS, "seconds"))
    per_uav = plot_curves.read_columns(run_dir / "per_uav.csv", ("episode", "eta"))
    episode = per_uav["episode"].astype(np.int64)
    config = json.loads((run_dir / "config.json").read_text())
    return {"curve": {k: metrics[k].tolist() for k in CURVE_KEYS if k in metrics},
            "per_uav_eta": [per_uav["eta"][episode == e].tolist() for e in np.unique(episode)],
            "seconds": metrics["seconds"].tolist(), "machine": machine(), "precision": config.get("precision"),
            "shards": ctx.shards if sharded else 1}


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
        out["kl"] = {label: visited_kl(p.agent, p.states, cell.settings["kl_states"], p.decided).tolist()
                     for label, p in built.items()}
    return out


RUNNERS = {"train": run_train, "evaluate": run_eval}


@contextmanager
def hold_cell(ctx: Context, cell: Cell) -> Iterator[None]:
    """Own a cell for the rest of this process (OS locks in DIR/.locks/, outside the cell's folder, so
    that resetting the folder cannot drop them): the whole cell, or with --only-shard that shard alone,
    so that two processes may train two shards of one cell but never the same one, nor the whole cell
    while a shard trains."""
    locks = ctx.out / LOCKS
    locks.mkdir(parents=True, exist_ok=True)
    what = f"cell {cell.id} of {ctx.out}"
    sharded = cell.kind == "train" and shardable(ctx, cell.spec)
    held = []
    try:
        if ctx.only_shard is None:
            held.append(locks / f"{cell.id}.lock")
            outputs.hold_lock(held[-1], what)
        shards = ([ctx.only_shard] if ctx.only_shard is not None else range(ctx.shards)) if sharded else []
        for i in shards:
            held.append(locks / f"{cell.id}.shard-{i}.lock")
            outputs.hold_lock(held[-1], f"shard {i} of {what}")
        yield
    finally:
        # Released when the cell is done, so that a worker process that ran it (a Ray worker runs
        # many tasks) does not keep other tasks off its folder.
        for path in held:
            outputs.release_lock(path)


def run_cell(ctx: Context, cell: Cell, results: dict) -> tuple[dict, str]:
    """Run ``cell`` unless it finished with these settings; its record (as read back from cell.json) and
    whether it "ran" or was "skipped".

    An unfinished cell begun with these settings (its started.json) keeps its
    files, so that a training cell continues from its checkpoint; any other
    earlier content is removed first.
    """
    with hold_cell(ctx, cell):
        return _run_cell(ctx, cell, results)


def _run_cell(ctx: Context, cell: Cell, results: dict) -> tuple[dict | None, str]:
    cell_dir = ctx.cells_dir / cell.id
    done = read_marker(cell_dir)
    if (cell_dir / MARKER).exists() and done is None:
        cli.note(f"{cell_dir / MARKER}: not a finished cell's record (damaged); running cell {cell.id} again")
    if done is not None and done.get("settings") == cell.settings:
        lack = incomplete(cell, done)
        if lack is None:
            return done, "skipped"
        cli.note(f"{cell_dir / MARKER}: {lack}; running cell {cell.id} again")
        done = {}
    # Finished or begun with other settings (or by a version that did not record them): nothing of it
    # can be reused; a checkpoint would make train.py continue, or refuse, another run.
    if done is not None or read_json(cell_dir / STARTED) != cell.settings:
        reset_dir(cell_dir)
    outputs.write_json(cell_dir / STARTED, cell.settings)
    t0 = time.perf_counter()
    result = RUNNERS[cell.kind](ctx, cell, cell_dir, results)
    if result is None:  # --only-shard: one shard trained, the cell is not finished
        return None, "shard"
    record = {"cell": cell.id, "kind": cell.kind, "settings": cell.settings, "result": result,
              "seconds": time.perf_counter() - t0, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    outputs.write_json(cell_dir / MARKER, record)
    if cell.kind == "train" and not ctx.keep_checkpoints:
        # The model is exported and the marker written: the checkpoint (replay, optimisers) is no longer needed.
        for run in (cell_dir / "run", *cell_dir.glob("shard-*/run")):
            (run / policies.CHECKPOINT).unlink(missing_ok=True)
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


# ------------------------------------------------------------------ a run of cells
#: DIR/experiment.json: what the cells in DIR were made for (a resume must match it).
IDENTITY_FILE = "experiment.json"


def identity(ctx: Context) -> dict:
    """What the cells of DIR are made for: experiment, preset (name and values), backend, the overrides."""
    return jsonable({"experiment": ctx.name, "preset": ctx.preset_name, "backend": ctx.backend,
                     "preset_values": dataclasses.asdict(ctx.preset),
                     "overrides": OVERRIDE_SETS[ctx.preset.hyperparameters],
                     "timing_overrides": TIMING_OVERRIDES, "timing_overrides_below": TIMING_OVERRIDES_BELOW,
                     "evaluation": EVALUATION})


def read_identity(path: Path) -> dict:
    """An experiment folder's experiment.json; ValueError naming the file when it cannot be read or is not
    an experiment's record."""
    try:
        have = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"--resume: {path} cannot be read ({type(e).__name__}: {e}); pass --overwrite to start "
                         "again") from None
    if not isinstance(have, dict) or "experiment" not in have:
        raise ValueError(f"--resume: {path} is not an experiment's record (a JSON object naming its experiment, "
                         f"preset and backend; it holds {type(have).__name__}); pass --overwrite to start again")
    return have


def prepare(ctx: Context, names: Sequence[str], resume: bool, overwrite: bool,
            cells: bool = False) -> outputs.OutputDir:
    """Check --out before any work, as the other CLIs do; refuse an earlier run unless ``resume`` or
    ``overwrite`` (--resume, --overwrite). Returns the output folder that ``names`` will be written through.
    ``cells``: a --cells run, which writes none of the experiment's files and so does not own --out."""
    out = ctx.out
    earlier = (out / IDENTITY_FILE).is_file() or (ctx.cells_dir.is_dir() and any(ctx.cells_dir.iterdir()))
    with cli.arguments():
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} exists and is not a folder")
        if earlier and not (resume or overwrite):
            raise ValueError(f"--out {out} holds an earlier experiment's cells; pass --resume to continue it, "
                             "--overwrite to start again, or choose another folder")
        ident = out / IDENTITY_FILE
        if ident.exists() and not ident.is_file():
            raise ValueError(f"--out {out}: {ident} is not a file (an experiment folder records what it was "
                             "made for there)")
        if resume and ident.is_file():
            have, want = read_identity(ident), identity(ctx)
            for key in want:
                if have.get(key) != want[key]:
                    flag = {"experiment": "NAME", "preset": "--preset", "backend": "--backend"}.get(key, key)
                    raise ValueError(f"--resume: --out {out} was made with {flag} {have.get(key)!r}, "
                                     f"this run has {want[key]!r}")
        # A resumed run replaces its own earlier files; a fresh one refuses anybody's.
        replace = overwrite or (resume and (out / IDENTITY_FILE).is_file())
        # --cells runs write none of the experiment's own files: several may share --out, each owning its cells.
        run = outputs.prepare_out(out, replace, names, script="experiments.py", flag="--out", lock=not cells)
    if overwrite:
        shutil.rmtree(ctx.cells_dir, ignore_errors=True)
        (out / IDENTITY_FILE).unlink(missing_ok=True)
    if not (out / IDENTITY_FILE).is_file():
        outputs.write_json(out / IDENTITY_FILE, identity(ctx))
    return run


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
            if record is None:  # a shard of it trained (--only-shard)
                log.append([cell.id, cell.kind, status, ""])
                bar.update(1)
                continue
            results[cell.id] = record["result"]
            log.append([cell.id, cell.kind, status, reports.cell(float(record["seconds"]))])
            bar.update(1)
    return results, log


def run_some(ctx: Context, cells: Sequence[Cell], wanted: Sequence[Cell], run: outputs.OutputDir) -> dict:
    """--cells: run ``wanted`` (finished ones are skipped) and write none of the experiment's files."""
    results, _ = run_cells(ctx, wanted, f"{ctx.name} ({ctx.preset_name}, {ctx.backend}), cells")
    run.discard()
    if ctx.only_shard is not None:
        print(f"{ctx.name}: shard {ctx.only_shard} of {ctx.shards} of cells {', '.join(c.id for c in wanted)} "
              f"trained in {ctx.cells_dir}; a run without --only-shard trains the others and merges them")
        return jsonable({"cells": {c.id: results.get(c.id) for c in wanted}})
    left = [c.id for c in cells if (read_marker(ctx.cells_dir / c.id) or {}).get("settings") != c.settings]
    print(f"{ctx.name}: cells {', '.join(c.id for c in wanted)} finished in {ctx.cells_dir}; "
          + (f"{len(left)} of {len(cells)} still to run" if left else "all cells finished")
          + "; the experiment's files come from a run without --cells (--resume)")
    return jsonable({"cells": {c.id: results[c.id] for c in wanted}})

