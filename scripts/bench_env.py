"""Environment speed (``bench.py env``): the full ``FleetEnv`` step (physics, MEC, observation)
against the physics alone over the same slots of one episode, on each backend, and on the
kinematic backend the floors under the MEC overhead (the UE walk, the whole MEC step); and the
same fleet flying five UAVs to an area against one (``shared_area_cost``, per UAV-slot)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from bench_common import (
    CLOCKS,
    WARMUP_SLOTS,
    check_common,
    interleave,
    median,
    paper_world,
    plan,
    put_ratio,
    round_sums,
    time_slots,
)

from mjsim.actions import N_ACTIONS
from mjsim.sim import BACKENDS, FleetSim

#: UAVs to an area in the shared-area comparison.
SHARED_UAVS_PER_AREA = 5


def _time_ue_walk(fleet_env, clock: Callable[[], float]) -> float:
    """Seconds of one slot's UE walk (MecModel's eq. 9 step) of ``fleet_env``, UAVs where they are."""
    mec, xy = fleet_env.mec, fleet_env.state.position
    t0 = clock()
    mec._move_ues(xy)  # a probe: only the env's own steps are timed after it
    return clock() - t0


def _time_mec_step(mec, xy: np.ndarray, energy: np.ndarray, clock: Callable[[], float]) -> float:
    """Seconds of one ``MecModel.step`` (UE walk, uploads, compute schedule, metrics)."""
    t0 = clock()
    mec.step(xy, energy)
    return clock() - t0


def env(*, quick: bool = False, clock: str = "cpu", seed: int = 0, rounds: int | None = None,
        n_uavs: int = 20, slots: int | None = None) -> dict:
    """Run the environment benchmark (the options of ``bench.py env``); returns its result."""
    from mjsim.env import FleetEnv

    check_common(n_uavs, seed, rounds, slots, "--slots", clock)
    timer = CLOCKS[clock]
    rounds, m = plan(quick, rounds, slots, 16, 4)
    n = n_uavs
    total = WARMUP_SLOTS + rounds * m
    result = {"benchmark": "env", "clock": clock, "n_uavs": n, "slots": rounds * m, "rounds": rounds,
              "slots_per_round": m}
    for backend in BACKENDS:
        specs, cities = paper_world(n, seed)
        fleet_env = FleetEnv(specs, backend=backend, seed=seed, cities=cities, horizon=total)
        physics_only = FleetSim(specs, cities, backend=backend)
        actions = np.random.default_rng(seed).integers(0, N_ACTIONS, size=(total, n))
        fleet_env.reset(seed=seed)
        physics_only.reset(seed)

        def run_env(i, actions=actions, fleet_env=fleet_env):
            t0 = timer()
            fleet_env.step(actions[WARMUP_SLOTS + i])
            return timer() - t0

        def run_physics(i, sim=physics_only, a=actions):
            return time_slots(sim, a[WARMUP_SLOTS + i:WARMUP_SLOTS + i + 1], timer)

        # Warm-up on the episode's first slots; both then go on with the same slots.
        for i in range(-WARMUP_SLOTS, 0):
            run_env(i)
        time_slots(physics_only, actions[:WARMUP_SLOTS], timer)
        t_env, t_phys = interleave(rounds * m, run_env, run_physics)
        t_env, t_phys = round_sums(t_env, rounds), round_sums(t_phys, rounds)
        key = "" if backend == "mujoco" else "kinematic_"
        result[f"{key}uav_slots_per_s"] = median(n * m / t_env)
        if n % SHARED_UAVS_PER_AREA == 0:
            # The same UAVs, SHARED_UAVS_PER_AREA to an area (issue #38's 4 x 5 against 20 x 1), in rounds
            # against the paper's layout: the cost of a UAV-slot with shared users, separation and teammates.
            shared = FleetEnv(specs, backend=backend, seed=seed, cities=cities[: n // SHARED_UAVS_PER_AREA],
                              horizon=total, uavs_per_area=SHARED_UAVS_PER_AREA)
            shared.reset(seed=seed)
            fleet_env.reset(seed=seed)  # a fresh episode: both fly the same slots of one
            for i in range(-WARMUP_SLOTS, 0):
                run_env(i, fleet_env=shared)
                run_env(i)
            t_shared, t_paper = interleave(rounds * m, lambda i, e=shared: run_env(i, fleet_env=e), run_env)
            put_ratio(result, f"{key}shared_area_cost", round_sums(t_shared, rounds) / round_sums(t_paper, rounds))
        put_ratio(result, f"{key}mec_overhead", (t_env - t_phys) / t_phys)
        result[f"{key}mec_ms_per_slot"] = median(1e3 * (t_env - t_phys) / m)
        if backend == "kinematic":
            from mjsim.mec import MecModel

            # The floors under kinematic_mec_overhead, each in rounds against
            # the same physics slots: eq. (9)'s walk of the U K UEs alone
            # (random directions, building test, links), then the whole MEC
            # model of eqs. (9)-(16) on its own, UAVs held where the env's
            # episode left them.
            mec = MecModel(specs, cities, horizon=rounds * m + 1)
            xy, energy = fleet_env.state.position.copy(), fleet_env.state.energy.copy()
            mec.reset(np.random.default_rng(seed), xy)
            floors = {"kinematic_ue_walk_floor": lambda i, e=fleet_env: _time_ue_walk(e, timer),
                      "kinematic_mec_step_floor": lambda i, mec=mec, xy=xy, e=energy: _time_mec_step(mec, xy, e,
                                                                                                     timer)}
            for name, probe in floors.items():
                t_probe, t_phys = interleave(rounds * m, probe, run_physics)
                put_ratio(result, name, round_sums(t_probe, rounds) / round_sums(t_phys, rounds))
    return result
