"""Training speed: seconds per SHDRLN episode of a 20-UAV fleet, one SPN update per slot, and per
episode of the fleet-shared flat SAC (one network for every UAV, one update per slot).

    python scripts/bench.py train --episodes 2 --json

The SPN's warm-up is set to one skill transition, so updates run from the
first slots on, as they do for the rest of a long run; the DSNs keep their
initial weights (pretrained ones cost the same). The first episode is a
warm-up (numba kernels, allocator, optimiser state); the reported figure is
the median of the timed episodes, on each backend. The shared SAC fleet
(the sizes of docs/learning.md's recipe: two hidden layers of 256, batches
of 256) is timed on the kinematic backend in the same run, with its ratio to
the SHDRLN episode there, and so is the same fleet with the Legendre outcome
head (``--sharing shared-outcome --sac.outcome-head legendre``), with its ratio
to the shared one. ``flight_seconds_per_episode`` flies the same SHDRLN
fleet with no update at all, and ``flight_share`` is its part of an episode.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from learning.batched import keep_freed_memory, resolve_device
from learning.loop import run_episode
from learning.sac import SacConfig
from learning.shdrln import DEFAULT_SPN_CONFIG
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet
from skyfed.api import make_agent

#: A warm-up no run reaches: the SPN never updates.
NEVER = 10**12


def _episode(env: FleetEnv, agent, seed: int) -> float:
    t0 = time.perf_counter()
    run_episode(env, agent, seed)
    return time.perf_counter() - t0


def _shared_episode(env: FleetEnv, config: SacConfig, sharing: str, episodes: int, device: str) -> float:
    """Median seconds per episode of a fleet-shared SAC agent, after a warm-up episode."""
    agent = make_agent("sac", env, config, seed=0, sharing=sharing, device=device)
    _episode(env, agent, seed=0)
    return float(np.median([_episode(env, agent, seed=1 + e) for e in range(int(episodes))]))


def train(episodes: int = 2, n_uavs: int = 20, backends=("mujoco", "kinematic"), threads: int = 1,
          bf16: bool = False, device: str = "cpu") -> dict:
    """Seconds per SHDRLN training episode (wall clock, the figure a user waits for), the networks
    learning on ``device`` (``learning.batched.resolve_device``)."""
    if int(episodes) < 1 or int(n_uavs) < 1 or int(threads) < 1:
        raise ValueError(f"episodes, n_uavs and threads must be positive, got {episodes!r}, {n_uavs!r}, {threads!r}")
    torch.set_num_threads(int(threads))
    keep_freed_memory()
    config = dataclasses.replace(DEFAULT_SPN_CONFIG, warmup=1, bf16=bool(bf16))
    result = {"benchmark": "train", "algo": "shdrln", "n_uavs": int(n_uavs), "episodes": int(episodes),
              "threads": int(threads), "bf16": bool(bf16), "device": str(resolve_device(device)), "clock": "wall"}
    for backend in backends:
        env = FleetEnv(paper_fleet(n_uavs), backend=backend, seed=0)
        agent = make_agent("shdrln", env, config, seed=0, skills_dir=None, device=device)  # untrained skills: same cost
        _episode(env, agent, seed=0)  # warm-up
        times = [_episode(env, agent, seed=1 + e) for e in range(int(episodes))]
        key = "" if backend == "mujoco" else f"{backend}_"
        result[f"{key}seconds_per_episode"] = float(np.median(times))
        result[f"{key}updates_per_episode"] = env.horizon
        # The same fleet and flight with a warm-up it never ends: what an overlap of flight with
        # updates could hide at best (docs/performance.md).
        flight_only = make_agent("shdrln", env, dataclasses.replace(config, warmup=NEVER), seed=0, skills_dir=None,
                                 device=device)
        _episode(env, flight_only, seed=0)
        flights = [_episode(env, flight_only, seed=1 + e) for e in range(int(episodes))]
        result[f"{key}flight_seconds_per_episode"] = float(np.median(flights))
        result[f"{key}flight_share"] = result[f"{key}flight_seconds_per_episode"] / result[f"{key}seconds_per_episode"]
        if backend == "kinematic":
            recipe = SacConfig(hidden=(256, 256), batch_size=256, warmup=1, bf16=bool(bf16))
            t = _shared_episode(env, recipe, "shared", episodes, device)
            result["kinematic_shared_sac_seconds_per_episode"] = t
            result["shared_sac_over_shdrln"] = t / result["kinematic_seconds_per_episode"]
            legendre = _shared_episode(env, dataclasses.replace(recipe, outcome_head="legendre"), "shared-outcome",
                                       episodes, device)
            result["kinematic_legendre_sac_seconds_per_episode"] = legendre
            result["legendre_over_shared_sac"] = legendre / t
    return result

