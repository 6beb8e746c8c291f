"""A fleet trained as UAV shards, merged into the run folder and model a whole-fleet run makes.

Each shard is a train.py run with ``--shard I --shards N`` (mjsim/shard.py):
its UAVs fly inside the whole fleet's env and draw the whole fleet's random
streams, so they learn exactly what they learn in the whole fleet.
:func:`merge_runs` then writes what one run of the whole fleet writes:

* ``per_uav.csv``: the shards' rows, by episode and UAV, to the last bit;
* ``metrics.csv``: eta, W_T and c_T rebuilt from the shards' ``parts.csv``
  with the env's own arithmetic (:func:`mjsim.shard.fleet_metrics_from_parts`),
  the mean return and violations from the per-UAV rows, all to the last bit;
  ``seconds`` the shards' sum (core-seconds); the agent's statistics the
  UAV-weighted means of the shards' (their sums where the agent sums over
  UAVs), equal in value, not always in the last bit;
* ``averages.csv`` and ``learning_curves.png`` from those rows;
* ``config.json``: the first shard's, without its shard, and every shard's
  own under ``shards``; no checkpoint (each shard keeps its own).

:func:`merge_models` joins the shards' exported models into the model the
whole fleet's export gives (each UAV's actor is its shard's).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from learning.checkpoint import load_checkpoint, save_checkpoint
from learning.shdrln import ShdrlnAgent
from mjsim import outputs
from mjsim.shard import PARTS, fleet_metrics_from_parts
from skyfed import migrations
from skyfed.wiring import training as train
from skyfed.wiring.policies import SHIPPED

__all__ = ["merge_runs", "merge_models", "ShardError"]

#: Agent statistics that are sums over the fleet's UAVs (a merge adds them); the others are means.
SUMMED_STATS = ShdrlnAgent.SUMMED_STATS
#: metrics.csv's columns a merge rebuilds exactly.
EXACT = ("eta", "waiting_time", "coverage", "reward", "violations")


class ShardError(ValueError):
    """Shard run folders that do not make one fleet (one line naming the folder and what is wrong)."""


def _read_csv(path: Path) -> list[dict[str, str]]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ShardError(f"{path}: cannot be read ({type(e).__name__}: {e})") from None


def _config(run_dir: Path) -> dict:
    path = run_dir / "config.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ShardError(f"{path}: cannot be read ({type(e).__name__}: {e})") from None


def check_shards(run_dirs: Sequence[Path]) -> list[dict]:
    """The shards' config.json files, checked to be every shard of one finished fleet run."""
    if not run_dirs:
        raise ShardError("no shard run folders given")
    configs = []
    for d in run_dirs:
        d = Path(d)
        if not (d / outputs.MANIFEST).is_file():
            raise ShardError(f"{d}: not a finished train.py run (no {outputs.MANIFEST})")
        c = _config(d)
        if c.get("shard") is None:
            raise ShardError(f"{d}: not a shard (train.py ran without --shard)")
        configs.append(c)
    first = configs[0]
    n = first["shard"]["shards"]
    have = sorted(c["shard"]["shard"] for c in configs)
    if have != list(range(n)):
        raise ShardError(f"the folders hold shards {have} of {n}; a merge needs each of 0..{n - 1} once")
    base = {k: v for k, v in first["args"].items() if k not in ("shard", "run_dir", "resume", "overwrite",
                                                              "torch_threads")}
    for d, c in zip(run_dirs, configs):
        mine = {k: v for k, v in c["args"].items() if k in base}
        diff = sorted(k for k in base if mine.get(k) != base[k])
        if diff or c["algo_config"] != first["algo_config"] or c.get("precision") != first.get("precision"):
            what = ", ".join(diff) or "hyperparameters or precision"
            raise ShardError(f"{d}: a shard of another run than {run_dirs[0]} (differs in {what})")
    return configs


def _merged_rows(run_dirs, configs) -> tuple[list[dict], list[dict]]:
    """The whole fleet's metrics rows and per-UAV rows from the shards' files."""
    per_uav, parts, metrics, counts = [], [], [], []
    for d, c in zip(run_dirs, configs):
        per_uav += _read_csv(Path(d) / "per_uav.csv")
        parts += _read_csv(Path(d) / train.SHARD_PARTS)
        metrics.append({int(r["episode"]): r for r in _read_csv(Path(d) / "metrics.csv")})
        counts.append(c["shard"]["count"])
    episodes = sorted(metrics[0])
    if any(sorted(m) != episodes for m in metrics):
        raise ShardError(f"the shards in {', '.join(map(str, run_dirs))} did not train the same episodes")
    key = lambda r: (int(r["episode"]), int(r["uav"]))  # noqa: E731
    per_uav.sort(key=key)
    parts.sort(key=key)
    shard = configs[0]["shard"]
    total = shard["n_uavs"]
    uav_rows = [{k: (int(v) if k in ("episode", "uav") else float(v)) for k, v in r.items()} for r in per_uav]
    rows = []
    for i, ep in enumerate(episodes):
        mine = uav_rows[i * total:(i + 1) * total]
        got = parts[i * total:(i + 1) * total]
        if len(mine) != total or len(got) != total or any(r["episode"] != ep for r in mine):
            raise ShardError(f"episode {ep}: the shards' per_uav.csv and parts.csv do not hold all {total} UAVs")
        sums = {k: np.array([float(r[k]) for r in got]) for k in PARTS}
        row = {"episode": ep, **fleet_metrics_from_parts(sums, shard["n_ues"], shard["horizon_s"]),
               "reward": float(np.array([r["reward"] for r in mine]).mean()),
               "violations": float(np.array([r["violations"] for r in mine]).mean()),
               "seconds": float(sum(float(m[ep]["seconds"]) for m in metrics))}
        stats = [k for k in metrics[0][ep] if k not in train.BASE_COLUMNS]
        for k in stats:
            values = [m[ep].get(k, "") for m in metrics]
            if any(v == "" for v in values):
                continue
            v = np.array(values, float)
            row[k] = float(v.sum() if k in SUMMED_STATS else (v * counts).sum() / sum(counts))
        rows.append(row)
    return rows, uav_rows


def merge_runs(run_dirs: Sequence[Path], out: Path, overwrite: bool = False) -> Path:
    """Write into ``out`` the run folder of the whole fleet from its shards' run folders (ShardError, one line,
    when they are not every shard of one finished run)."""
    run_dirs = [Path(d) for d in run_dirs]
    configs = check_shards(run_dirs)
    rows, uav_rows = _merged_rows(run_dirs, configs)
    names = ("metrics.csv", "per_uav.csv", "averages.csv", "learning_curves.png", "config.json")
    out = Path(out)
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise ShardError(f"{out}: holds files already; merge into an empty folder or overwrite")
    out.mkdir(parents=True, exist_ok=True)
    train.write_tables(out, rows, uav_rows)
    first = configs[0]
    args = first["args"]
    title = f"{args['algo']}, {args['backend']} backend, {first['shard']['n_uavs']} UAVs, seed {args['seed']}"
    train.plot_curves(out / "learning_curves.png", rows, f"{title} (merged from {len(configs)} shards)")
    merged = {**{k: v for k, v in first.items() if k != "shard"},
              "args": {**args, "shard": None, "shards": 1, "n_uavs": first["shard"]["n_uavs"],
                       "run_dir": str(out)},
              "merged_from": [str(d) for d in run_dirs],
              "shards": [{"shard": c["shard"], "commit": c.get("commit"), "machine": c.get("machine"),
                          "resumed_at_episodes": c.get("resumed_at_episodes")} for c in configs]}
    outputs.write_json(out / "config.json", merged)
    outputs.write_json(out / outputs.MANIFEST, {"script": "skyfed.wiring.shards.merge_runs", "files": sorted(names),
                                                "shards": [str(d) for d in run_dirs]})
    return out


def _join(parts: Sequence, path: str):
    """The shards' policy trees joined: per-UAV tensors concatenated on the UAV axis, shared ones (the DSNs)
    checked equal."""
    head = parts[0]
    if isinstance(head, dict):
        return {k: _join([p[k] for p in parts], f"{path}.{k}") for k in head}
    if isinstance(head, list):
        return [_join([p[i] for p in parts], f"{path}[{i}]") for i in range(len(head))]
    if isinstance(head, torch.Tensor):
        if ".dsns" in path or path.startswith("dsns"):
            if any(not torch.equal(head, p) for p in parts[1:]):
                raise ShardError(f"the shards' models differ in the shared tensor {path}")
            return head.clone()
        return torch.cat(list(parts), dim=0)
    if any(p != head for p in parts[1:]):
        raise ShardError(f"the shards' models differ in {path}: {[p for p in parts]}")
    return head


def merge_models(model_paths: Sequence[Path], out: Path, shards: Sequence[dict]) -> Path:
    """One model.pt for the whole fleet from its shards' exported models (``shards``: their config.json
    ``shard`` entries, in the same order)."""
    loaded = [migrations.upgrade(*load_checkpoint(Path(p)), p) for p in model_paths]
    order = np.argsort([s["shard"] for s in shards])
    loaded = [loaded[i] for i in order]
    policy = {"policy": _join([state["policy"] for state, _ in loaded], "")}
    total = shards[0]["n_uavs"]
    meta = dict(loaded[0][1])
    meta["n_agents"] = total
    meta["agent"] = {**meta["agent"], **{k: total for k in ("n_agents", "n_uavs") if k in meta["agent"]}}
    meta["run"] = {k: v for k, v in meta.get("run", {}).items() if k != "shard"}
    meta["merged_from"] = [str(p) for p in model_paths]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out / SHIPPED, policy, meta)
    return out / SHIPPED
