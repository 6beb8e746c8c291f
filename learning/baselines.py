"""Policies that need no learning: random, and the manual lawnmower route.

Both act for a whole fleet at once: ``act(obs)`` takes observations
``(U, D)`` and returns atomic-action indices ``(U,)``. They see the
environment only through the observation layout (name -> slice) and the
numbers a script hands them; they never import the simulator.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


class RandomPolicy:
    """Uniformly random atomic actions."""

    def __init__(self, n_uavs: int, n_actions: int = 17, seed: int | None = None):
        if n_uavs < 1 or n_actions < 1:
            raise ValueError("n_uavs and n_actions must be positive")
        self.n_uavs, self.n_actions = int(n_uavs), int(n_actions)
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.integers(0, self.n_actions, size=self.n_uavs)


def lawnmower_route(area_size: float, blocks: int = 5) -> np.ndarray:
    """Block centres of a 5 x 5 grid in boustrophedon order, (blocks^2, 2):
    along +x on the first row, back along -x on the next, and so on."""
    side = area_size / blocks
    c = (np.arange(blocks) + 0.5) * side
    rows = [np.stack([c if r % 2 == 0 else c[::-1], np.full(blocks, c[r])], axis=1) for r in range(blocks)]
    return np.concatenate(rows)


class ManualPolicy:
    """The manual policy of the paper's Fig. 3(b): a lawnmower route over the
    5 x 5 blocks, flown with atomic actions, steering past buildings.

    Each slot it picks, among the 17 actions, the one whose next velocity is
    closest to a desired velocity (towards the current waypoint at a cruise
    speed, through the waypoints; slower on detours), discarding actions whose heading lacks the
    clearance, read off the rangefinders, to fly this slot and the next and
    then brake. When the way to the waypoint is blocked it heads along the
    open ray direction closest to it; a waypoint it cannot reach (inside a
    building, or no progress for a while) is skipped.
    """

    def __init__(
        self,
        layout: Mapping[str, slice],
        action_table: np.ndarray,
        ray_directions: np.ndarray,
        area_size: float,
        max_speed: np.ndarray,
        max_accel: np.ndarray,
        observe_radius: np.ndarray,
        cruise_speed: float = 10.0,
        arrive_radius: float = 20.0,
        margin: float = 8.0,
        patience: int = 25,
        blocks: int = 5,
    ):
        """
        Args:
            layout: observation part name -> slice ("position", "velocity", "obstacles").
            action_table: (A, 2) acceleration per unit alpha_c of each action.
            ray_directions: (8, 2) unit vectors of the rangefinders.
            area_size: side L of the square area, m (positions are normalised by it).
            max_speed: (U,) V_max, m/s (velocities are normalised by it).
            max_accel: (U,) alpha_c, m/s^2.
            observe_radius: (U,) R_j, m (rangefinder readings are normalised by it).
            cruise_speed: speed between waypoints, m/s (near the power-minimising 8-10 m/s).
            arrive_radius: a waypoint closer than this is reached, m.
            margin: clearance kept from buildings beyond the braking distance, m.
            patience: slots without getting closer before a waypoint is skipped.
            blocks: the route's grid is blocks x blocks.
        """
        for name in ("position", "velocity", "obstacles"):
            if name not in layout:
                raise ValueError(f"layout lacks {name!r}; has {', '.join(layout)}")
        self.layout = dict(layout)
        self.table = np.asarray(action_table, float)
        self.rays = np.asarray(ray_directions, float)
        self.size = float(area_size)
        self.vmax = np.asarray(max_speed, float)
        self.alpha = np.asarray(max_accel, float)
        self.observe = np.asarray(observe_radius, float)
        n = len(self.alpha)
        if not (self.vmax.shape == self.observe.shape == (n,)):
            raise ValueError("max_speed, max_accel and observe_radius must all have shape (U,)")
        if cruise_speed <= 0 or arrive_radius <= 0 or margin < 0 or patience < 1:
            raise ValueError("cruise_speed, arrive_radius, patience must be positive and margin >= 0")
        self.cruise, self.arrive, self.margin, self.patience = cruise_speed, arrive_radius, margin, patience
        self.route = lawnmower_route(self.size, blocks)
        self.ray_angle = np.arctan2(self.rays[:, 1], self.rays[:, 0])
        self.reset()

    def reset(self) -> None:
        self.index = None
        self.best = np.full(len(self.alpha), np.inf)
        self.stall = np.zeros(len(self.alpha), int)

    def _clearance(self, ranges: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """Free distance along headings (U, C, 2): the smaller reading of the two
        rays bracketing each heading (the wedge between them may hold a corner)."""
        ang = np.arctan2(headings[..., 1], headings[..., 0])
        step = 2 * np.pi / len(self.rays)
        k0 = np.floor(np.mod(ang - self.ray_angle[0], 2 * np.pi) / step).astype(int) % len(self.rays)
        k1 = (k0 + 1) % len(self.rays)
        r0 = np.take_along_axis(ranges, k0.reshape(len(ranges), -1), axis=1).reshape(k0.shape)
        r1 = np.take_along_axis(ranges, k1.reshape(len(ranges), -1), axis=1).reshape(k1.shape)
        on_ray = np.isclose(np.mod(ang - self.ray_angle[0], step), 0.0, atol=1e-9)
        return np.where(on_ray, r0, np.minimum(r0, r1))

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, float)
        u = len(self.alpha)
        if obs.shape[0] != u:
            raise ValueError(f"expected observations for {u} UAVs, got {obs.shape[0]}")
        pos = obs[:, self.layout["position"]] * self.size
        vel = obs[:, self.layout["velocity"]] * self.vmax[:, None]
        ranges = obs[:, self.layout["obstacles"]] * self.observe[:, None]
        if self.index is None:  # every UAV starts the route at its first block
            self.index = np.zeros(u, int)
        # Advance past reached or hopeless waypoints.
        for _ in range(len(self.route)):
            d = self.route[self.index] - pos
            dist = np.hypot(d[:, 0], d[:, 1])
            improved = dist < self.best - 1.0
            self.stall = np.where(improved, 0, self.stall)
            self.best = np.minimum(self.best, dist)
            done = (dist < self.arrive) | (self.stall > self.patience)
            if not done.any():
                break
            self.index = np.where(done, (self.index + 1) % len(self.route), self.index)
            self.best = np.where(done, np.inf, self.best)
            self.stall = np.where(done, 0, self.stall)
        self.stall += 1
        d = self.route[self.index] - pos
        dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        goal = d / dist[:, None]
        # Head straight for the waypoint when the way is open, else along the
        # open ray closest to it.
        direct_free = self._clearance(ranges, goal[:, None])[:, 0] >= np.minimum(dist, 40.0)
        open_ray = ranges >= np.minimum(dist, 40.0)[:, None]
        score = np.where(open_ray, goal @ self.rays.T, -np.inf)
        detour = self.rays[np.argmax(score, axis=1)]
        heading = np.where(direct_free[:, None], goal, detour)
        # Cruise through waypoints (the route only turns there); detours slower.
        speed = np.where(direct_free, self.cruise, min(self.cruise, 6.0))
        v_des = heading * speed[:, None]
        # Candidate next velocities (eqs. 4-5) and their safety.
        v_next = vel[:, None] + self.table[None] * self.alpha[:, None, None]
        n = np.linalg.norm(v_next, axis=-1)
        over = n > self.vmax[:, None]
        v_next = np.where(over[..., None], v_next / np.maximum(n, 1e-9)[..., None] * self.vmax[:, None, None],
                          v_next)
        s_next = np.linalg.norm(v_next, axis=-1)
        s_now = np.linalg.norm(vel, axis=1)
        need = s_now[:, None] + s_next + s_next**2 / (2 * self.alpha[:, None]) + self.margin
        moving = s_next > 1e-6
        clear = self._clearance(ranges, np.where(moving[..., None], v_next, 1.0))
        unsafe = moving & (clear < need)
        cost = ((v_next - v_des[:, None]) ** 2).sum(-1) + np.where(unsafe, 1e6 + s_next, 0.0)
        return np.argmin(cost, axis=1)
