"""Flower speed (``bench.py flower``): seconds per federation round of one-UAV nodes.

    python scripts/bench.py flower --json                       # 3 SuperNodes on loopback, warm SuperExecs
    python scripts/bench.py flower --baseline subprocess --json # and Flower's own isolation, same run
    python scripts/bench.py flower --engine simulation --nodes 20 --json

``deployment`` (the default) runs ``skyfed flower_demo`` (a SuperLink,
the SuperNodes and ``flwr run`` of the checked-in app, every process its
own) and reports the median of its rounds' seconds, against the in-process
runtime on the same nodes and rounds in the same run (``overhead``: Flower's
round over the in-process one, local training included in both). With
``--baseline subprocess`` the same deployment runs a second time with
Flower's default isolation (a cold ``flwr-clientapp`` process per message),
and ``speedup_vs_subprocess`` is its median round over the warm one's.

``simulation`` runs the rounds on Flower's simulation engine in this
process (no processes, no TLS, no polling of a SuperLink), against the
in-process runtime on the same rounds and seeds: it measures what Flower's
message path costs without the deployment around it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from flower_app.skyfed_nodes import NodeSpec, make_factory

from federation.flower.server_app import FlowerSettings
from federation.flower.simulation import inprocess_reference, simulate_run

#: The demo as a process of its own (``python -m skyfed flower_demo``): found through the installed package,
#: wherever this script lies.
DEMO = [sys.executable, "-m", "skyfed", "flower_demo"]
ENGINES = ("deployment", "simulation")
BASELINES = ("none", "subprocess")


def deployment(nodes: int = 3, rounds: int = 3, isolation: str = "warm", timeout: float = 900.0) -> dict:
    """One run of skyfed flower_demo (one UAV per node): its summary."""
    with tempfile.TemporaryDirectory(prefix="bench-flower-") as tmp:
        argv = [*DEMO, "--nodes", str(nodes), "--rounds", str(rounds), "--isolation", isolation,
                "--timeout", str(timeout), "--out", str(Path(tmp) / "flower"), "--json"]
        p = subprocess.run(argv, capture_output=True, text=True, timeout=timeout + 120)
        if p.returncode != 0:
            raise RuntimeError(f"flower_demo.py failed ({p.returncode}): {p.stderr.strip()[-2000:]}")
        return json.loads(p.stdout)


def simulation(nodes: int = 20, rounds: int = 3, strategy: str = "dfrl", seed: int = 0) -> dict:
    """Rounds of ``nodes`` one-UAV nodes on Flower's simulation engine and on the in-process runtime."""
    torch.set_num_threads(1)
    spec = NodeSpec()
    s = FlowerSettings(n_uavs=nodes, n_nodes=nodes, rounds=rounds, strategy=strategy, G=min(10, nodes),
                       M=128, seed=seed, batch_size=spec.batch_size)
    result, sim_seconds = simulate_run(s, make_factory(spec))
    final, _, inproc_seconds = inprocess_reference(s, make_factory(spec))
    rs = result.rounds
    flower_round = float(np.median([r["seconds"] for r in rs]))
    return {"round_seconds": flower_round, "bytes_per_round": float(np.mean([r["bytes"] for r in rs])),
            "inprocess_round_seconds": inproc_seconds / rounds,
            "overhead": flower_round / (inproc_seconds / rounds),
            "flower_seconds_total": sim_seconds, "inprocess_seconds_total": inproc_seconds,
            "max_abs_diff_vs_inprocess": float(np.nanmax(np.abs(result.final - final)))}


def flower(nodes: int = 3, rounds: int = 3, engine: str = "deployment", baseline: str = "none") -> dict:
    """The ``bench.py flower`` result (module docstring)."""
    out = {"benchmark": "flower", "engine": engine, "nodes": nodes, "uavs_per_node": 1, "rounds": rounds,
           "strategy": "dfrl"}
    if engine == "simulation":
        return {**out, **simulation(nodes, rounds)}
    run = deployment(nodes, rounds, "warm")
    median = float(np.median(run["round_seconds"]))
    out.update(isolation="warm", round_seconds=median, round_seconds_each=run["round_seconds"],
               bytes_per_round=float(np.mean(run["bytes_per_round"])),
               inprocess_round_seconds=run["inprocess_round_seconds"],
               overhead=median / run["inprocess_round_seconds"],
               max_abs_diff_vs_inprocess=run["max_abs_diff_vs_inprocess"])
    if baseline == "subprocess":
        cold = deployment(nodes, rounds, "subprocess")
        cold_median = float(np.median(cold["round_seconds"]))
        out.update(subprocess_round_seconds=cold_median, subprocess_round_seconds_each=cold["round_seconds"],
                   speedup_vs_subprocess=cold_median / median,
                   subprocess_max_abs_diff_vs_inprocess=cold["max_abs_diff_vs_inprocess"])
    return out
