"""How the manual (lawnmower) route flies: its cruise speed, and what limits its coverage.

    python scripts/manual_route.py --cruise 10 14 17 20 least-energy --seed 0 --episode-seeds 1000 1001
    python scripts/manual_route.py --cities empty --start route --seed 0 --episode-seeds 1000 1001

Flies the route of every cruise setting in turn (``least-energy``: each
airframe's speed of least energy per metre by eq. (7), what evaluate.py's
``manual`` flies) over the same cities and episodes, and prints one JSON line
per setting: eta, c_T, W_T, and how much of the route was flown (waypoints
reached per UAV of 25, metres flown, mean speed, violating slots per UAV).

``--cities empty`` removes the buildings; ``--turn-speed-ratio 1`` does not
slow down for turns; ``--start route`` starts each UAV
at the route's first waypoint (moved to the nearest point 10 m clear of a
building where it lies inside one) instead of the area's centre. Nothing is
written; arguments are checked before any flight (exit 2, one line).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from learning.baselines import ManualConfig, ManualPolicy, lawnmower_route
from mjsim.checks import choice, integer
from mjsim.city import City, random_cities
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet
from mjsim.sim import BACKENDS
from skyfed import cli
from skyfed.wiring.episodes import FLEET_FIGURES, fly_episodes

LEAST_ENERGY = "least-energy"
CLEAR_M = 10.0
"""A start moved off a building keeps this far from it."""


@dataclass
class Args:
    cruise: list[str] = field(default_factory=lambda: [LEAST_ENERGY])
    """Cruise speeds to fly, m/s, or least-energy (each airframe's own, evaluate.py's manual)."""
    backend: str = "kinematic"
    """Physics backend: kinematic or mujoco."""
    n_uavs: int = 20
    """UAVs j = 1..n of the paper fleet."""
    seed: int = 0
    """Seeds the cities."""
    episode_seeds: list[int] = field(default_factory=lambda: [1000, 1001])
    """Seeds of the episodes (UEs) flown for every setting."""
    cities: str = "paper"
    """paper (the cities of --seed) or empty (no buildings)."""
    start: str = "centre"
    """centre (the area's centre, as every policy starts) or route (the route's first waypoint)."""
    horizon: int = 150
    """Slots per episode (T)."""
    turn_speed_ratio: float = ManualConfig.turn_speed_ratio
    """Share of the cruise speed flown before a sharp turn (1: no slowing for turns)."""


def speeds(values: list[str]) -> list[float | None]:
    """--cruise as numbers, None for least-energy; ValueError naming the flag otherwise."""
    out = []
    for v in values:
        if v == LEAST_ENERGY:
            out.append(None)
            continue
        try:
            x = float(v)
        except ValueError:
            raise ValueError(f"--cruise takes speeds in m/s or {LEAST_ENERGY}, got {v!r}") from None
        if not 0 < x < float("inf"):
            raise ValueError(f"--cruise speeds must be positive, got {v!r}")
        out.append(x)
    return out


def start_point(city: City, point: np.ndarray) -> tuple[float, float]:
    """``point``, or the nearest point of a 2.5 m lattice within 100 m of it that keeps CLEAR_M off the buildings."""
    if not city.blocked(point, margin=CLEAR_M):
        return float(point[0]), float(point[1])
    offsets = np.stack(np.meshgrid(*(np.arange(-100.0, 100.1, 2.5),) * 2), -1).reshape(-1, 2)
    near = np.clip(point + offsets[np.argsort(np.linalg.norm(offsets, axis=1))], CLEAR_M, city.size - CLEAR_M)
    free = near[~city.blocked(near, margin=CLEAR_M)]
    if not len(free):
        raise ValueError("no free start within 100 m of the route's first waypoint")
    return float(free[0, 0]), float(free[0, 1])


def make_cities(args: Args) -> list[City]:
    base = random_cities(args.seed, args.n_uavs)
    if args.cities == "empty":
        base = [City(size=c.size) for c in base]
    if args.start == "centre":
        return base
    first = lawnmower_route(base[0].size)[0]
    return [City(size=c.size, boxes=c.boxes, heights=c.heights, start=start_point(c, first)) for c in base]


def fly(env: FleetEnv, cruise: float | None, episode_seeds: list[int], config: ManualConfig) -> dict:
    """The route at one cruise setting over the episodes: the means of its metrics and flight."""
    policy = ManualPolicy.from_env(env, config=config, cruise_speed=cruise)
    rows = []
    for ep in fly_episodes(policy, env, episode_seeds, before_episode=lambda _: policy.reset_stats()):
        rows.append({**ep.fleet_row(), "reached": policy.waypoint_stats()["reached"].sum() / env.num_envs})
    keys = (*FLEET_FIGURES, "reached")
    # Column means of one array, as numpy floats: the rounding below is that of the figures already published.
    r = dict(zip(keys, np.mean([[row[k] for k in keys] for row in rows], axis=0)))
    return {"eta": round(r["eta"], 3), "c_T": round(r["coverage"], 3), "W_T": round(r["waiting_time"], 1),
            "waypoints_reached": round(r["reached"], 1), "metres_flown": round(r["metres_flown"]),
            "mean_speed": round(r["end_speed"], 2), "violating_slots_per_uav": round(r["violations"], 2)}


def main(args: Args) -> list[dict]:
    with cli.arguments():
        cruise = speeds(args.cruise)
        choice("--backend", args.backend, BACKENDS)
        choice("--cities", args.cities, ("paper", "empty"))
        choice("--start", args.start, ("centre", "route"))
        integer("--n-uavs", args.n_uavs, minimum=1)
        integer("--seed", args.seed, minimum=0)
        integer("--horizon", args.horizon, minimum=1)
        if not args.episode_seeds:
            raise ValueError("--episode-seeds needs at least one seed")
        for s in args.episode_seeds:
            integer("--episode-seeds", s, minimum=0)
        config = cli.checked("--turn-speed-ratio", lambda r: ManualConfig(turn_speed_ratio=r), args.turn_speed_ratio)
    fleet = cli.checked("--n-uavs", paper_fleet, args.n_uavs)
    env = FleetEnv(fleet, backend=args.backend, seed=args.seed, cities=make_cities(args), horizon=args.horizon)
    out = []
    for label, speed in zip(args.cruise, cruise):
        row = {"cruise": label, "backend": args.backend, "cities": args.cities, "start": args.start,
               "horizon": args.horizon, "turn_speed_ratio": args.turn_speed_ratio,
               **fly(env, speed, args.episode_seeds, config)}
        print(json.dumps(row), flush=True)
        out.append(row)
    return out
