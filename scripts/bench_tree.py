"""The physics benchmark's method for any version of the code: compare two trees.

    git worktree add /tmp/old 8cee17d
    PYTHONPATH=/tmp/old python scripts/bench_tree.py before      # the old mjsim
    python scripts/bench_tree.py after                           # this tree's

Uses only what every version of ``FleetSim`` has (``step``, ``reset``,
``model``, ``data``, ``n_ticks``, ``decimation``): each slot of a 20-UAV run
of random actions is paired with a bare ``mj_step`` replay of the same slot
(its start state and actuator commands), 9 rounds, the median ratio, CPU time.
Run the two alternately, twice each, to see the difference beside the noise.
"""

import json
import sys
import time

import mujoco
import numpy as np

from mjsim.actions import N_ACTIONS
from mjsim.city import random_cities
from mjsim.fleet import paper_fleet
from mjsim.sim import FleetSim


def main(label: str, n: int = 20, slots: int = 144, rounds: int = 9) -> dict:
    sim = FleetSim(paper_fleet(n), random_cities(0, n), backend="mujoco")
    actions = np.random.default_rng(0).integers(0, N_ACTIONS, size=(slots, n))
    sim.reset(0)
    states = []
    for a in actions:  # also the warm-up: kernels compiled, caches warm
        d = sim.data
        states.append((d.qpos.copy(), d.qvel.copy(), d.ctrl.copy()))
        sim.step(a)
    steps = sim.n_ticks * sim.decimation
    bare = mujoco.MjData(sim.model)
    sim.reset(0)
    full_t, bare_t = np.zeros(slots), np.zeros(slots)
    clock = time.process_time
    for i, a in enumerate(actions):
        t0 = clock()
        sim.step(a)
        full_t[i] = clock() - t0
        bare.qpos[:], bare.qvel[:], bare.ctrl[:] = states[i]
        t0 = clock()
        for _ in range(steps):
            mujoco.mj_step(sim.model, bare)
        bare_t[i] = clock() - t0
    pairs = zip(np.array_split(full_t, rounds), np.array_split(bare_t, rounds))
    ratio = [f.sum() / b.sum() for f, b in pairs]
    rate = [n * len(f) / f.sum() for f in np.array_split(full_t, rounds)]
    result = {"tree": label, "overhead_ratio": float(np.median(ratio)), "uav_slots_per_s": float(np.median(rate))}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "this")
