"""Fly a policy over episodes and keep what every evaluation reads of them: the one evaluation loop.

evaluate.py's tables, baselines_on_run.py's levels and manual_route.py's
route figures all come from :func:`fly_episodes` and read each episode through
:meth:`Episode.fleet_row`; evaluate.py averages them with :func:`mean_std`,
baselines_on_run.py in blocks of episodes, manual_route.py over all of them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from learning.loop import fly_episode
from mjsim.env import VIOLATIONS, FleetEnv


@dataclass(frozen=True)
class Episode:
    """One flown episode of a fleet of U UAVs."""

    seed: int
    """The seed its reset was given (its UEs and tasks)."""
    metrics: dict
    """``env.metrics()`` at its end: eta, W_T, c_T, the fleet's and (``per_uav``) every UAV's."""
    mean_speed: np.ndarray
    """(U,) m/s: the mean over slots of each slot's mean ground speed."""
    violations: np.ndarray
    """(U,) slots in which each UAV broke a constraint (and was rolled back)."""
    metres_flown: np.ndarray
    """(U,) m between the positions at the slots' ends, from the episode's start."""
    end_speeds: np.ndarray
    """(T, U) m/s: the speed at the end of every slot."""
    seconds: float
    """Wall time of the episode."""
    causes: np.ndarray | None = None
    """(U, C) the violations by cause, a column per ``mjsim.env.VIOLATIONS`` (the first, none, stays 0)."""

    def fleet_row(self) -> dict[str, float]:
        """The episode as one number per figure (:data:`FLEET_FIGURES`): the fleet's eta, W_T and c_T, and
        its flight averaged over the UAVs."""
        m = self.metrics
        return {"eta": m["eta"], "waiting_time": m["waiting_time"], "coverage": m["coverage"],
                "violations": float(self.violations.mean()), "metres_flown": float(self.metres_flown.mean()),
                "end_speed": float(np.mean(self.end_speeds)), "speed": float(self.mean_speed.mean()),
                "seconds": self.seconds}


FLEET_FIGURES = ("eta", "waiting_time", "coverage", "violations", "metres_flown", "end_speed", "speed", "seconds")
"""What :meth:`Episode.fleet_row` gives: eta (KB/J), W_T (s), c_T, violating slots per UAV, metres flown
per UAV, the mean end-of-slot speed and the mean ground speed (m/s), and the episode's wall time (s)."""


def mean_std(rows: Sequence[Mapping[str, float]], keys: Iterable[str]) -> dict[str, list[float]]:
    """``[mean, std]`` over the episodes' ``rows`` of each of ``keys``."""
    return {k: [float(np.mean([r[k] for r in rows])), float(np.std([r[k] for r in rows]))] for k in keys}


def fly_episodes(policy, env: FleetEnv, seeds: Iterable[int], on_slot: Callable[[], None] | None = None,
                 before_episode: Callable[[int], None] | None = None) -> Iterator[Episode]:
    """Fly ``policy`` in ``env`` once per seed (each reset replays its seed exactly), yielding each
    episode when it ends; ``on_slot`` is called after every slot (a progress bar), ``before_episode``
    with the seed before each reset (a policy's statistics)."""
    for seed in seeds:
        if before_episode is not None:
            before_episode(seed)
        t0 = time.perf_counter()
        before = env.sim.start.copy()
        speed_sum = np.zeros(env.num_envs)
        violations = np.zeros(env.num_envs)
        causes = np.zeros((env.num_envs, len(VIOLATIONS)), np.int64)
        flown = np.zeros(env.num_envs)
        end_speeds = []
        for s in fly_episode(policy, env, seed):
            speed_sum += np.linalg.norm(env.state.mean_velocity, axis=1)
            violations += s.info["slot_violated"]
            causes[np.arange(env.num_envs), s.info["slot_violation"]] += 1
            flown += np.linalg.norm(env.state.position - before, axis=1)
            before = env.state.position.copy()
            end_speeds.append(np.linalg.norm(env.state.velocity, axis=1))
            if on_slot is not None:
                on_slot()
        causes[:, 0] = 0  # "none" is no violation
        yield Episode(seed, env.metrics(), speed_sum / env.horizon, violations, flown, np.array(end_speeds),
                      time.perf_counter() - t0, causes)
