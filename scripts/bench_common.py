"""What the simulator benchmarks (``bench.py physics``, ``env``, ``render``, ``scaling``) share:
their clocks, round plan, statistics and paired timing.

Method: after a warm-up (numba kernels compiled, caches and GL context warm),
candidate and baseline alternate slot by slot (frame by frame) over the same
slots, the candidate first for even slots, so that both see the same content
and the same machine load; the pairs are summed into short rounds of
consecutive slots. Each ratio is the median of the per-round ratios, with its
spread (``<key>_iqr``, ``<key>_min``, ``<key>_max``); each rate is the median
of the per-round rates. Times are this process's CPU time unless ``--clock
wall``.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable

import numpy as np

from mjsim import checks
from mjsim.city import random_cities
from mjsim.fleet import paper_spec
from mjsim.sim import FleetSim

ROUNDS, QUICK_ROUNDS = 9, 7
"""Default number of rounds: enough for a median that one disturbed round cannot move far."""
WARMUP_SLOTS = 3
"""Slots (or frames) run before the timed rounds: kernels compiled, caches warm."""
KINEMATIC_SLOT_FACTOR = 20
"""The kinematic backend's slots are far cheaper: its rounds run this many times more slots (docs/performance.md)."""
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
"""``cpu``: this process's CPU time, all its threads (immune to time lost to
other processes on a shared machine); ``wall``: elapsed time."""


# ------------------------------------------------------------------ statistics
def median_spread(values) -> dict[str, float]:
    """Median, quartiles (numpy's linear interpolation), IQR, min and max of per-round values."""
    v = np.asarray(values, float)
    if v.ndim != 1 or v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"values must be a non-empty 1-D array of finite numbers, got {values!r}")
    q25, med, q75 = np.percentile(v, [25.0, 50.0, 75.0])
    return {"median": float(med), "q25": float(q25), "q75": float(q75), "iqr": float(q75 - q25),
            "min": float(v.min()), "max": float(v.max())}


def put_ratio(result: dict, key: str, per_round) -> None:
    """``result[key]`` = the median of the per-round ratios; its spread beside it."""
    s = median_spread(per_round)
    result[key] = s["median"]
    for k in ("iqr", "min", "max"):
        result[f"{key}_{k}"] = s[k]


def median(values) -> float:
    return median_spread(values)["median"]


def interleave(n_items: int, candidate: Callable[[int], float], baseline: Callable[[int], float]):
    """Seconds of ``candidate(i)`` and ``baseline(i)`` for items (slots or frames)
    i = 0..n_items-1, run alternately, the candidate first for even i: a pair
    spans a few milliseconds, so a change in machine load hits both alike."""
    gc.collect()
    cand, base = np.zeros(n_items), np.zeros(n_items)
    for i in range(n_items):
        if i % 2:
            base[i] = baseline(i)
            cand[i] = candidate(i)
        else:
            cand[i] = candidate(i)
            base[i] = baseline(i)
    return cand, base


def round_sums(item_seconds: np.ndarray, rounds: int) -> np.ndarray:
    """Seconds per round: consecutive items summed in ``rounds`` equal groups."""
    t = np.asarray(item_seconds, float)
    if rounds < 1 or t.size % rounds:
        raise ValueError(f"{t.size} items do not split into {rounds} equal rounds")
    return t.reshape(rounds, -1).sum(axis=1)


# --------------------------------------------------------------------- helpers
def repeated_paper_fleet(n: int) -> list:
    """``n`` UAVs: Table II's fleet of 20, repeated beyond 20 (UAV i has spec
    j = i mod 20 + 1). The same as ``paper_fleet(n)`` up to 20 UAVs; larger
    fleets stay flyable (paper specs beyond j = 20 do not fit the airframe
    template) and their per-UAV costs compare with the 20-UAV figure."""
    return [paper_spec(i % 20 + 1) for i in range(n)]


def paper_world(n: int, seed: int):
    return repeated_paper_fleet(n), random_cities(seed, n)


def time_slots(sim: FleetSim, actions: np.ndarray, clock: Callable[[], float]) -> float:
    t0 = clock()
    for a in actions:
        sim.step(a)
    return clock() - t0


def plan(quick: bool, rounds: int | None, per_round: int | None, default: int, quick_default: int):
    """Rounds and items per round: as given, else the benchmark's defaults (fewer with --quick)."""
    return rounds or (QUICK_ROUNDS if quick else ROUNDS), per_round or (quick_default if quick else default)


def check_common(n_uavs: int | None, seed: int, rounds: int | None, per_round: int | None, per_name: str,
                 clock: str) -> None:
    checks.integer("--seed", seed, 0)
    checks.choice("--clock", clock, CLOCKS)
    if rounds is not None:
        checks.integer("--rounds", rounds, 1)
    if per_round is not None:
        checks.integer(per_name, per_round, 1)
    if n_uavs is not None:
        checks.integer("--n-uavs", n_uavs, 1)
