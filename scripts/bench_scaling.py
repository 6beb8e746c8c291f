"""Fleet-size scaling (``bench.py scaling``): the cost per UAV-slot of fleets of each size flying
the same slots per round, in rotating order, against the first size's."""

from __future__ import annotations

import gc

import numpy as np
from bench_common import (
    CLOCKS,
    KINEMATIC_SLOT_FACTOR,
    WARMUP_SLOTS,
    check_common,
    median,
    paper_world,
    plan,
    put_ratio,
    round_sums,
    time_slots,
)

from mjsim import checks
from mjsim.actions import N_ACTIONS
from mjsim.sim import BACKENDS, FleetSim


def check_sizes(sizes, backend: str) -> None:
    """The checks of ``--sizes`` (distinct positive fleet sizes, at least one) and ``--backend``."""
    checks.choice("--backend", backend, BACKENDS)
    if not sizes:
        raise ValueError("--sizes must name at least one fleet size")
    if len(set(sizes)) != len(sizes):
        raise ValueError(f"--sizes must not repeat a size, got {' '.join(map(str, sizes))}")
    for s in sizes:
        checks.integer("--sizes", s, 1)


def scaling(*, quick: bool = False, clock: str = "cpu", seed: int = 0, rounds: int | None = None,
            sizes: tuple[int, ...] = (20, 40, 80), backend: str = "mujoco", slots: int | None = None) -> dict:
    """Run the fleet-size scaling benchmark (the options of ``bench.py scaling``); returns its result."""
    check_common(None, seed, rounds, slots, "--slots", clock)
    check_sizes(sizes, backend)
    timer = CLOCKS[clock]
    rounds, m = plan(quick, rounds, slots, 6, 2)
    m *= KINEMATIC_SLOT_FACTOR if backend == "kinematic" else 1
    sims, actions = [], []
    for n in sizes:
        sim = FleetSim(*paper_world(n, seed), backend=backend)
        a = np.random.default_rng(seed).integers(0, N_ACTIONS, size=(WARMUP_SLOTS + rounds * m, n))
        sim.reset(seed)
        time_slots(sim, a[:WARMUP_SLOTS], timer)
        sims.append(sim)
        actions.append(a)
    k = len(sims)
    seconds = np.zeros((k, rounds * m))
    gc.collect()
    for i in range(rounds * m):
        for j in np.roll(np.arange(k), -i):  # rotate which size goes first
            seconds[j, i] = time_slots(sims[j], actions[j][WARMUP_SLOTS + i:WARMUP_SLOTS + i + 1], timer)
    rates = np.stack([sizes[j] * m / round_sums(seconds[j], rounds) for j in range(k)])
    result = {"benchmark": "scaling", "clock": clock, "backend": backend, "sizes": list(sizes),
              "rounds": rounds, "slots_per_round": m}
    for j, n in enumerate(sizes):
        result[f"uav_slots_per_s_{n}"] = median(rates[j])
    for j, n in enumerate(sizes[1:], start=1):
        put_ratio(result, f"per_uav_slot_ratio_{n}", rates[j] / rates[0])
    return result
