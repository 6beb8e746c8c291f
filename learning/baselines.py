"""Policies that need no learning: random, and the manual lawnmower route.

Both act for a whole fleet at once: ``act(obs)`` takes observations
``(U, D)`` and returns atomic-action indices ``(U,)``. They see the
environment only through the observation layout (name -> slice) and the
numbers a script hands them; they never import the simulator. The manual
route plans around what each UAV's rangefinders have sensed: an
:class:`OccupancyGrid` per UAV and an A* planner (:func:`plan_path`).
"""

from __future__ import annotations

import heapq
from collections.abc import Mapping
from dataclasses import dataclass

import numba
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


def route_parts(n_waypoints: int, uavs_per_area: int, n_uavs: int) -> np.ndarray:
    """(U, 2) the [first, end) waypoints of each UAV's part of its area's route: the n UAVs of an area (UAV j
    is its j % n-th) split the route into n consecutive parts of near-equal length, part i holding waypoints
    floor(i W / n) to floor((i + 1) W / n); the lawnmower's rows stay whole strips as far as they can. One UAV
    per area flies the whole route."""
    n = int(uavs_per_area)
    if n < 1 or n > n_waypoints or n_uavs % n:
        raise ValueError(f"uavs_per_area={uavs_per_area!r} must divide the {n_uavs} UAVs and be 1..{n_waypoints} "
                         f"(one waypoint at least each)")
    i = np.arange(n_uavs) % n
    return np.stack([i * n_waypoints // n, (i + 1) * n_waypoints // n], axis=1)


def lawnmower_route(area_size: float, blocks: int = 5) -> np.ndarray:
    """Block centres of a 5 x 5 grid in boustrophedon order, (blocks^2, 2):
    along +x on the first row, back along -x on the next, and so on."""
    side = area_size / blocks
    c = (np.arange(blocks) + 0.5) * side
    rows = [np.stack([c if r % 2 == 0 else c[::-1], np.full(blocks, c[r])], axis=1) for r in range(blocks)]
    return np.concatenate(rows)


# ----------------------------------------------------------------- sensed map
class OccupancyGrid:
    """What each UAV has sensed of its city: a coarse grid of rangefinder hits.

    Cell ``(i, j)`` covers x in [i c, (i + 1) c), y in [j c, (j + 1) c). A
    reading short of the observe radius marks the cell holding its hit point;
    for every cell the grid keeps the distance from its centre to the nearest
    hit cell's centre (capped at ``reach``), stamped around each new hit, so
    a clearance query is one lookup. Unsensed cells count as free (the UAV
    sees a building before it gets there), and hits are never cleared, since
    buildings do not move.
    """

    def __init__(self, n_uavs: int, area_size: float, cell: float = 2.5, reach: float = 14.0):
        if n_uavs < 1 or not area_size > 0 or not cell > 0 or not reach > cell:
            raise ValueError("n_uavs, area_size and cell must be positive and reach > cell")
        self.n_uavs, self.size, self.cell, self.reach = int(n_uavs), float(area_size), float(cell), float(reach)
        self.n = int(np.ceil(self.size / self.cell))
        r = int(np.ceil(self.reach / self.cell))
        ox, oy = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
        d = np.hypot(ox, oy) * self.cell
        keep = d <= self.reach
        self._stencil, self._stencil_dist = np.stack([ox[keep], oy[keep]], axis=1), d[keep].astype(np.float32)
        # A hit point lies anywhere in its cell: distances are known to half a diagonal.
        self.slack = self.cell / np.sqrt(2.0)
        centre = (np.arange(self.n) + 0.5) * self.cell
        edge = np.minimum(centre, self.size - centre)
        self.edge = np.minimum.outer(edge, edge).astype(np.float32)
        self.reset()

    def reset(self) -> None:
        """Forget everything sensed."""
        self.hit = np.zeros((self.n_uavs, self.n, self.n), bool)
        self.dist = np.full((self.n_uavs, self.n, self.n), self.reach, np.float32)

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Integer cell ``(..., 2)`` holding each point ``(..., 2)`` (clipped into the grid)."""
        return np.clip(np.floor(np.asarray(xy) / self.cell).astype(np.int64), 0, self.n - 1)

    def update(self, pos: np.ndarray, ranges: np.ndarray, rays: np.ndarray, observe: np.ndarray) -> np.ndarray:
        """Mark the hits of readings ``ranges`` (U, K) in m along ``rays`` (K, 2) from
        ``pos`` (U, 2); a reading at the observe radius (U,) is a miss. Returns the
        number of newly marked cells per UAV (U,)."""
        hit = ranges < observe[:, None] * (1.0 - 1e-4)
        pts = pos[:, None, :] + ranges[..., None] * rays[None]
        hit &= np.all((pts >= 0.0) & (pts <= self.size), axis=-1)
        u, k = np.nonzero(hit)
        return self.mark(u, self.cell_of(pts[u, k]))

    def mark(self, uav: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Mark cells ``(n, 2)`` of UAVs ``uav`` (n,) as hits; returns the newly marked count per UAV (U,)."""
        u, ij = np.asarray(uav, np.int64), np.asarray(cells, np.int64).reshape(-1, 2)
        new = ~self.hit[u, ij[:, 0], ij[:, 1]]
        u, ij = u[new], ij[new]
        if len(u):
            self.hit[u, ij[:, 0], ij[:, 1]] = True
            _stamp(self.dist, u, ij, self._stencil, self._stencil_dist)
        return np.bincount(u, minlength=self.n_uavs)

    def clearance(self, uav: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Lower bound of the distance (m) from points ``xy`` (..., 2) of UAVs ``uav``
        (broadcast to ``xy[..., 0]``) to anything sensed or to the area's edge."""
        ij = self.cell_of(xy)
        sensed = self.dist[uav, ij[..., 0], ij[..., 1]] - self.slack
        x, y = xy[..., 0], xy[..., 1]
        edge = np.minimum(np.minimum(x, self.size - x), np.minimum(y, self.size - y))
        return np.minimum(sensed, edge)

    def clearance_map(self, uav: int) -> np.ndarray:
        """:meth:`clearance` at every cell centre of one UAV's grid (n, n)."""
        return np.minimum(self.dist[uav] - np.float32(self.slack), self.edge)


@numba.njit(cache=True)
def _stamp(dist, uav, cells, stencil, stencil_dist):
    """Lower ``dist`` (U, n, n) around each new hit cell ``cells[m]`` of UAV ``uav[m]``."""
    n = dist.shape[1]
    for m in range(len(uav)):
        for s in range(len(stencil)):
            i, j = cells[m, 0] + stencil[s, 0], cells[m, 1] + stencil[s, 1]
            if 0 <= i < n and 0 <= j < n and stencil_dist[s] < dist[uav[m], i, j]:
                dist[uav[m], i, j] = stencil_dist[s]


_STEPS = np.array([[1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1]])


@numba.njit(cache=True)
def _astar(clear, start_i, start_j, goal_x, goal_y, goal_radius, block, soft, soft_weight, block_cost):
    """A* over the 8-connected grid ``clear`` (n, n) of clearances (m).

    Entering a cell costs its step length (1 or sqrt 2 cells) times
    1 + soft_weight ((soft - clear) / soft)^2 where clear < soft, plus
    block_cost where clear < block (costly rather than forbidden, so that a UAV
    already inside that margin can get out). The goal is any cell with
    clear >= block whose centre lies within goal_radius (cells) of
    (goal_x, goal_y) (cell units, centres at integers). Returns the path's
    flat cell indices (i n + j), start first; empty if no goal cell exists.
    """
    n = clear.shape[0]
    g = np.full(n * n, np.inf)
    parent = np.full(n * n, -1, np.int64)
    closed = np.zeros(n * n, np.bool_)
    start = start_i * n + start_j
    g[start] = 0.0
    heap = [(max(0.0, np.hypot(start_i - goal_x, start_j - goal_y) - goal_radius), start)]
    found = -1
    while len(heap) > 0:
        _, c = heapq.heappop(heap)
        if closed[c]:
            continue
        closed[c] = True
        ci, cj = c // n, c % n
        if clear[ci, cj] >= block and np.hypot(ci - goal_x, cj - goal_y) <= goal_radius:
            found = c
            break
        for k in range(8):
            ni, nj = ci + _STEPS[k, 0], cj + _STEPS[k, 1]
            if ni < 0 or nj < 0 or ni >= n or nj >= n:
                continue
            nc = ni * n + nj
            if closed[nc]:
                continue
            cl = clear[ni, nj]
            mult = 1.0
            if cl < soft:
                mult += soft_weight * ((soft - cl) / soft) ** 2
            if cl < block:
                mult += block_cost
            step = 1.0 if k % 2 == 0 else np.sqrt(2.0)
            ng = g[c] + step * mult
            if ng < g[nc]:
                g[nc] = ng
                parent[nc] = c
                h = max(0.0, np.hypot(ni - goal_x, nj - goal_y) - goal_radius)
                heapq.heappush(heap, (ng + h, nc))
    if found < 0:
        return np.empty(0, np.int64)
    length, c = 1, found
    while c != start:
        c = parent[c]
        length += 1
    path = np.empty(length, np.int64)
    c = found
    for m in range(length - 1, -1, -1):
        path[m] = c
        c = parent[c]
    return path


def plan_path(clear: np.ndarray, start: np.ndarray, goal: np.ndarray, goal_radius: float, cell: float,
              block: float, soft: float, soft_weight: float = 4.0) -> tuple[np.ndarray, bool]:
    """Shortest path over a clearance grid from ``start`` to within ``goal_radius``
    of ``goal`` (points in m), keeping away from what was sensed.

    Cells closer than ``block`` (m) to an obstacle are crossed only to leave a
    start inside that margin; cells closer than ``soft`` cost more (see
    :func:`_astar`). Returns the path's cells (P, 2), start first, and whether
    the goal is reachable: False when no goal cell is free or the best path has
    to cross a blocked cell after leaving the start's margin.
    """
    clear = np.ascontiguousarray(clear, np.float32)
    n = clear.shape[0]
    si, sj = np.clip(np.floor(np.asarray(start, float) / cell).astype(np.int64), 0, n - 1)
    gx, gy = np.asarray(goal, float) / cell - 0.5
    flat = _astar(clear, si, sj, gx, gy, goal_radius / cell, block, soft, soft_weight, 1000.0)
    cells = np.stack([flat // n, flat % n], axis=1)
    if len(cells) == 0:
        return cells, False
    blocked = clear[cells[:, 0], cells[:, 1]] < block
    escaped = np.cumsum(~blocked) > 0  # past the first free cell
    return cells, not np.any(blocked & escaped)



class RangeView:
    """What the current rangefinder readings say about where each UAV can fly.

    Between two rays anything may hide, so towards a point the free distance
    is the shorter of the two readings around its direction, unless the way
    stays within ``band`` of one ray's line, which then answers alone (so that
    a UAV can fly along a narrow gap). A ray that hit something in this slot
    and the last, at points less than ``face_gap`` apart, has seen a face
    along the line through them; the face may run on, unseen, to the next ray,
    so that line bounds the free distance in both wedges beside the ray.
    """

    def __init__(self, ray_directions: np.ndarray, n_uavs: int, band: float = 0.75, face_gap: float = 12.0):
        self.rays = np.asarray(ray_directions, float)
        self.angle = np.arctan2(self.rays[:, 1], self.rays[:, 0])
        self.n_uavs, self.band, self.face_gap = int(n_uavs), float(band), float(face_gap)
        self.reset()

    def reset(self) -> None:
        shape = (self.n_uavs, len(self.rays))
        self.hit, self.point = np.zeros(shape, bool), np.zeros(shape + (2,))
        self.face_ok, self.face_dir = np.zeros(shape, bool), np.zeros(shape + (2,))
        self.pos, self.ranges = np.zeros((self.n_uavs, 2)), np.zeros(shape)

    def update(self, pos: np.ndarray, ranges: np.ndarray, observe: np.ndarray) -> None:
        """Take this slot's readings (U, K) in m from ``pos`` (U, 2); ``observe`` (U,) is a miss."""
        hit = ranges < observe[:, None] * (1.0 - 1e-4)
        point = pos[:, None] + ranges[..., None] * self.rays
        step = point - self.point
        length = np.linalg.norm(step, axis=-1)
        both = hit & self.hit
        fresh = both & (length > 0.5) & (length < self.face_gap)
        # A UAV hovering sees the same point again: the face it had stays.
        keep = both & (length <= 0.5) & self.face_ok
        self.face_dir = np.where(fresh[..., None], step / np.maximum(length, 1e-9)[..., None], self.face_dir)
        self.face_ok = fresh | keep
        self.hit, self.point, self.pos, self.ranges = hit, point, pos, ranges

    def free(self, offset: np.ndarray) -> np.ndarray:
        """Free distance (U, ...) from each UAV towards the points ``pos + offset`` (U, ..., 2)."""
        flat = np.ascontiguousarray(offset, float).reshape(self.n_uavs, -1, 2)
        out = _free(flat, self.ranges, float(self.angle[0]), self.band, self.face_ok, self.face_dir,
                    self.point - self.pos[:, None])
        return out.reshape(offset.shape[:-1])


@numba.njit(cache=True)
def _free(offset, ranges, angle0, band, face_ok, face_dir, face_point):
    """:meth:`RangeView.free` for offsets (U, M, 2); ``face_point`` relative to each UAV."""
    u_n, m_n = offset.shape[0], offset.shape[1]
    k = ranges.shape[1]
    step = 2.0 * np.pi / k
    out = np.empty((u_n, m_n))
    for u in range(u_n):
        for m in range(m_n):
            x, y = offset[u, m, 0], offset[u, m, 1]
            dist = np.sqrt(x * x + y * y)
            rel = np.arctan2(y, x) - angle0
            rel -= 2.0 * np.pi * np.floor(rel / (2.0 * np.pi))
            k0 = int(rel // step) % k
            k1 = (k0 + 1) % k
            delta = rel - k0 * step  # from ray k0, in [0, step)
            r0, r1 = ranges[u, k0], ranges[u, k1]
            free = min(r0, r1)
            # A way that keeps within the band of one ray's line: that ray answers.
            if dist * np.sin(delta) <= band:
                free = max(free, r0)
            if dist * np.sin(step - delta) <= band:
                free = max(free, r1)
            ux, uy = x / max(dist, 1e-9), y / max(dist, 1e-9)
            for kk in (k0, k1):
                if not face_ok[u, kk]:
                    continue
                nx, ny = -face_dir[u, kk, 1], face_dir[u, kk, 0]
                den = nx * ux + ny * uy
                if abs(den) > 1e-9:
                    t = (nx * face_point[u, kk, 0] + ny * face_point[u, kk, 1]) / den
                    if 0.0 < t < free:
                        free = t
            out[u, m] = free
    return out


# ------------------------------------------------------------------ the route
@dataclass(frozen=True)
class ManualConfig:
    """Tuning of :class:`ManualPolicy` (distances in m, speeds in m/s, times in slots)."""

    arrive_radius: float = 20.0
    """A waypoint closer than this is reached."""
    cell: float = 2.5
    """Side of the sensed grid's cells."""
    block_radius: float = 4.0
    """The planner does not cross cells closer than this to a hit (walls sensed a few cells apart close up)."""
    soft_radius: float = 12.0
    """The planner pays extra for cells closer than this to a hit."""
    min_clearance: float = 2.0
    """An action whose predicted flight comes closer than this to a hit (or to the edge) is not taken."""
    margin: float = 3.0
    """Free distance kept, by the current readings, beyond the stopping point."""
    ray_band: float = 0.75
    """A way that stays this close to one ray's line is judged by that ray alone."""
    lookahead: float = 15.0
    """The UAV steers at the path point this far ahead."""
    turn_speed_ratio: float = 0.6
    """Before a sharp turn (over 45 degrees) the UAV slows to this share of its cruise speed."""
    horizon: float = 60.0
    """A newly blocked path is replanned when the block is this close along it."""
    patience: int = 30
    """Slots without getting 1 m closer before a waypoint is skipped."""
    stuck_slots: int = 5
    """Slots within 2 m of one spot after which the UAV replans and relaxes its margins."""
    teammate_gap: float = 6.0
    """With several UAVs per area: an action whose next slot comes closer than this to a teammate's is not
    taken (about five times the hulls' 1.1-1.2 m contact distance)."""

    def __post_init__(self) -> None:
        for name in ("arrive_radius", "cell", "block_radius", "soft_radius", "lookahead", "horizon", "teammate_gap"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not 0 < self.turn_speed_ratio <= 1:
            raise ValueError(f"turn_speed_ratio must be in (0, 1], got {self.turn_speed_ratio!r}")
        for name in ("min_clearance", "margin", "ray_band"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("patience", "stuck_slots"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")
        if self.soft_radius <= self.block_radius:
            raise ValueError("soft_radius must exceed block_radius")


class ManualPolicy:
    """The manual policy of the paper's Fig. 3(b): a lawnmower route over the
    5 x 5 block centres, flown with atomic actions around the buildings it senses.

    Each UAV maps its rangefinder hits into an :class:`OccupancyGrid` and
    plans with A* (:func:`plan_path`) to its current waypoint, replanning
    when a new hit blocks the next ``horizon`` metres of its path, when it
    strays from the path or when it stops moving. A waypoint is reached within ``arrive_radius``;
    one the sensed walls shut off is skipped at once, and one it gets no
    closer to for ``patience`` slots is skipped too. Each slot, for all UAVs
    at once, it takes the action whose next velocity (eqs. 4-5) is closest to
    the cruise velocity towards the path point ``lookahead`` ahead, among the
    actions whose predicted flight and stopping point (1 s slots) keep
    ``min_clearance`` from the sensed grid and lie, with ``margin`` to spare,
    within the current readings (:class:`RangeView`). A UAV stuck in
    one spot halves those margins until it moves.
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
        config: ManualConfig | None = None,
        route: np.ndarray | None = None,
        *,
        cruise_speed: np.ndarray | float,
        cruise_by_heading: np.ndarray | None = None,
        command_wind: np.ndarray | None = None,
        uavs_per_area: int = 1,
    ):
        """
        Args:
            layout: observation part name -> slice ("position", "velocity", "obstacles").
            action_table: (A, 2) acceleration per unit alpha_c of each action.
            ray_directions: (K, 2) unit vectors of the rangefinders, evenly spaced counter-clockwise.
            area_size: side L of the square area, m (positions are normalised by it).
            max_speed: (U,) V_max, m/s (velocities are normalised by it).
            max_accel: (U,) alpha_c, m/s^2.
            observe_radius: (U,) R_j, m (rangefinder readings are normalised by it).
            config: tuning (default :class:`ManualConfig`).
            route: (W, 2) waypoints in m (default: :func:`lawnmower_route` of the area).
            cruise_speed: (U,) or one speed in the open, m/s, capped at each V_max. A route of
                fixed length flies best at each airframe's speed of least energy per metre (eq. 7),
                which :meth:`from_env` gives it.
            cruise_by_heading: (U, H) the ground speed in the open for H track directions, evenly spaced
                counter-clockwise from +x (in a wind, the speed of least energy per metre over the ground
                depends on the track); None: ``cruise_speed`` whatever the track.
            command_wind: (U, 2) m/s what the wind adds to a commanded velocity over the ground (where the
                actions set the velocity through the air): the route commands its ground velocity less it
                and predicts its flight with it. None: the commands are ground velocities.
            uavs_per_area: UAVs flying each area (UAV j is the j % n-th of area j // n): each flies its part of
                the route (:func:`route_parts`) and keeps ``teammate_gap`` from its teammates, which tell it
                where they are and what they chose (the ones before it in the area choose first).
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
        if not (self.vmax.shape == self.observe.shape == (n,)) or n == 0:
            raise ValueError("max_speed, max_accel and observe_radius must all have shape (U,), U >= 1")
        if self.table.ndim != 2 or self.table.shape[1] != 2:
            raise ValueError(f"action_table must have shape (A, 2), got {self.table.shape}")
        k = len(self.rays)
        self.ray_angle = np.arctan2(self.rays[:, 1], self.rays[:, 0])
        spacing = np.mod(np.diff(self.ray_angle, append=self.ray_angle[0]), 2 * np.pi)
        if k < 3 or not np.allclose(spacing, 2 * np.pi / k):
            raise ValueError("ray_directions must be K >= 3 unit vectors evenly spaced counter-clockwise")
        self.cfg = ManualConfig() if config is None else config
        self.cruise = np.broadcast_to(np.asarray(cruise_speed, float), (n,)).copy()
        if not np.all(np.isfinite(self.cruise)) or np.any(self.cruise <= 0):
            raise ValueError(f"cruise_speed must be positive and finite, got {cruise_speed!r}")
        self.cruise = np.minimum(self.cruise, self.vmax)
        self.by_heading = None if cruise_by_heading is None else np.asarray(cruise_by_heading, float)
        if self.by_heading is not None and (self.by_heading.ndim != 2 or len(self.by_heading) != n
                                            or not np.all(self.by_heading > 0)):
            raise ValueError(f"cruise_by_heading must be (U, H) positive speeds, U = {n}")
        self.command_wind = None if command_wind is None else np.broadcast_to(np.asarray(command_wind, float),
                                                                              (n, 2)).copy()
        self.route = lawnmower_route(self.size) if route is None else np.asarray(route, float)
        if self.route.ndim != 2 or self.route.shape[1] != 2 or len(self.route) == 0 or \
                np.any((self.route < 0) | (self.route > self.size)):
            raise ValueError("route must be (W, 2) waypoints inside the area")
        self.parts = route_parts(len(self.route), uavs_per_area, n)
        self.uavs_per_area = int(uavs_per_area)
        # The speed in the open is capped at the sensed clearance less min_clearance, and clearance
        # reads at most the grid's reach: a reach short of the cruise speed would cap it below cruise.
        fastest = float(self.cruise.max() if self.by_heading is None else self.by_heading.max())
        reach = max(self.cfg.soft_radius, fastest + self.cfg.min_clearance) + self.cfg.cell
        self.grid = OccupancyGrid(n, self.size, self.cfg.cell, reach)
        self.view = RangeView(self.rays, n, self.cfg.ray_band)
        self.reset_stats()
        self._active = False
        self.reset()

    @classmethod
    def from_env(cls, env, config: ManualConfig | None = None, route: np.ndarray | None = None,
                 cruise_speed: np.ndarray | float | None = None) -> ManualPolicy:
        """The route for a fleet env that describes it as plain data (``env.route_spec()``: the
        observation layout, action table, rangefinder directions, area side, each UAV's V_max,
        alpha_c, R_j and speed of least energy per metre). It cruises at that speed unless
        ``cruise_speed`` says otherwise: what evaluate.py's ``manual`` flies."""
        args, kwargs = cls.route_arguments(env.route_spec(), cruise_speed)
        return cls(*args, config=config, route=route, **kwargs)

    @staticmethod
    def route_arguments(d: Mapping, cruise_speed: np.ndarray | float | None = None) -> tuple[tuple, dict]:
        """The constructor's positional arguments and cruise keywords from ``env.route_spec()`` ``d``: each
        UAV's least-energy speed (in wind, the forecast's least-energy ground speed for each track) unless
        ``cruise_speed`` is given, and what the wind adds to the commands."""
        args = (d["layout"], d["action_table"], d["ray_directions"], d["area_size"], d["max_speed"],
                d["max_accel"], d["observe_radius"])
        speed = d["least_energy_speed"] if cruise_speed is None else cruise_speed
        return args, {"cruise_speed": speed,
                      "cruise_by_heading": d.get("cruise_by_heading") if cruise_speed is None else None,
                      "command_wind": d.get("command_wind"), "uavs_per_area": int(d.get("uavs_per_area", 1))}

    # ------------------------------------------------------------- bookkeeping
    def reset(self) -> None:
        """Start a new episode: the route's first waypoint, nothing sensed."""
        self._close_episode()
        u = len(self.alpha)
        self.grid.reset()
        self.view.reset()
        self.index = self.parts[:, 0].copy()
        self.best = np.full(u, np.inf)
        self.stall = np.zeros(u, int)
        self.anchor = np.full((u, 2), np.nan)
        self.still = np.zeros(u, int)
        self.need_plan = np.ones(u, bool)
        self.path_xy = np.zeros((u, 1, 2))
        self.path_clear = np.zeros((u, 1))
        self.path_len = np.zeros(u, int)
        self.ptr = np.zeros(u, int)

    def reset_stats(self) -> None:
        """Zero the counters of :meth:`waypoint_stats`."""
        shape = (len(self.alpha), len(self.route))
        self._reached, self._skipped, self._unfinished = (np.zeros(shape, int) for _ in range(3))

    def _close_episode(self) -> None:
        if self._active:
            self._unfinished[np.arange(len(self.index)), self.index] += 1
        self._active = False

    def waypoint_stats(self) -> dict[str, np.ndarray]:
        """How the route went, per waypoint (W,), summed over UAVs and over the
        episodes since construction or :meth:`reset_stats`: ``reached``,
        ``skipped`` (shut off by sensed walls, or no progress), ``unfinished``
        (the waypoint a UAV was heading for when its episode ended, the
        running episode included); the same per UAV as ``*_per_uav`` (U, W);
        and the ``waypoints`` themselves (W, 2)."""
        unfinished = self._unfinished.copy()
        if self._active:
            unfinished[np.arange(len(self.index)), self.index] += 1
        out = {"waypoints": self.route.copy()}
        for name, per_uav in (("reached", self._reached), ("skipped", self._skipped), ("unfinished", unfinished)):
            out[name], out[f"{name}_per_uav"] = per_uav.sum(axis=0), per_uav.copy()
        return out

    def _finish(self, done: np.ndarray, reached: np.ndarray) -> None:
        """Count and leave the waypoints of UAVs ``done`` (reached or skipped)."""
        rows = np.arange(len(done))
        self._reached[rows[done & reached], self.index[done & reached]] += 1
        self._skipped[rows[done & ~reached], self.index[done & ~reached]] += 1
        first, end = self.parts[:, 0], self.parts[:, 1]
        self.index = np.where(done, first + (self.index + 1 - first) % (end - first), self.index)
        self.best = np.where(done, np.inf, self.best)
        self.stall = np.where(done, 0, self.stall)
        self.need_plan |= done

    def _advance(self, pos: np.ndarray, on_route: np.ndarray | None = None) -> None:
        """Reach or skip the waypoints of the UAVs ``on_route`` (default: all)."""
        on = np.ones(len(pos), bool) if on_route is None else on_route
        for _ in range(int((self.parts[:, 1] - self.parts[:, 0]).max())):
            dist = np.linalg.norm(self.route[self.index] - pos, axis=1)
            self.stall = np.where(on & (dist < self.best - 1.0), 0, self.stall)
            self.best = np.where(on, np.minimum(self.best, dist), self.best)
            reached = on & (dist < self.cfg.arrive_radius)
            done = reached | (on & (self.stall > self.cfg.patience))
            if not done.any():
                break
            self._finish(done, reached)
        self.stall += on

    def _goals(self) -> np.ndarray:
        """(U, 2) where each UAV is heading: its route's current waypoint."""
        return self.route[self.index]

    def _on_route(self, obs: np.ndarray, pos: np.ndarray) -> np.ndarray | None:
        """Which UAVs fly their route this slot (None: all of them)."""
        return None

    # ---------------------------------------------------------------- planning
    def _watch(self, pos: np.ndarray) -> None:
        """Flag UAVs to replan: stuck in one spot, off their path, or their path newly blocked."""
        cfg = self.cfg
        moved = ~(np.linalg.norm(pos - self.anchor, axis=1) <= 2.0)  # NaN anchor: moved
        self.anchor = np.where(moved[:, None], pos, self.anchor)
        self.still = np.where(moved, 0, self.still + 1)
        self.need_plan |= (self.still > 0) & (self.still % cfg.stuck_slots == 0)
        has = self.path_len > 0
        if not has.any():
            return
        rows = np.arange(len(pos))
        # Move along the path to its point nearest the UAV (within a window ahead).
        last = np.maximum(self.path_len - 1, 0)
        window = np.minimum(self.ptr[:, None] + np.arange(2 * int(cfg.lookahead / cfg.cell) + 2), last[:, None])
        d = np.linalg.norm(self.path_xy[rows[:, None], window] - pos[:, None], axis=-1)
        self.ptr = np.where(has, window[rows, np.argmin(d, axis=1)], 0)
        self.need_plan |= has & (d.min(axis=1) > cfg.lookahead)
        # A hit that blocks the path's next stretch calls for a new path; one
        # farther on is seen again when the UAV gets there.
        ahead = np.minimum(self.ptr[:, None] + np.arange(int(cfg.horizon / cfg.cell) + 1), last[:, None])
        clear = self.grid.clearance(rows[:, None], self.path_xy[rows[:, None], ahead])
        blocked = (clear < cfg.block_radius) & (self.path_clear[rows[:, None], ahead] >= cfg.block_radius)
        self.need_plan |= has & blocked.any(axis=1)

    def _plan(self, u: int, pos: np.ndarray) -> None:
        """Plan UAV ``u``'s path to its waypoint, skipping waypoints the sensed walls shut off."""
        cfg = self.cfg
        clear = self.grid.clearance_map(u)
        for _ in range(len(self.route)):
            cells, ok = plan_path(clear, pos, self._goals()[u], cfg.arrive_radius - cfg.cell, cfg.cell,
                                  cfg.block_radius, cfg.soft_radius)
            if ok:
                break
            if not self._unreachable(u):
                self.path_len[u], self.need_plan[u] = 0, False
                return
        else:  # every waypoint shut off: fly straight at the current one
            self.path_len[u], self.need_plan[u] = 0, False
            return
        if len(cells) > self.path_xy.shape[1]:
            grow = len(cells) - self.path_xy.shape[1]
            self.path_xy = np.pad(self.path_xy, ((0, 0), (0, grow), (0, 0)))
            self.path_clear = np.pad(self.path_clear, ((0, 0), (0, grow)))
        self.path_xy[u, : len(cells)] = (cells + 0.5) * cfg.cell
        self.path_clear[u, : len(cells)] = clear[cells[:, 0], cells[:, 1]]
        self.path_len[u], self.ptr[u], self.need_plan[u] = len(cells), 0, False

    def _unreachable(self, u: int) -> bool:
        """UAV ``u``'s goal is shut off by the sensed walls: skip its waypoint; True to plan again."""
        done = np.arange(len(self.index)) == u
        self._finish(done, np.zeros_like(done))
        return True

    # ------------------------------------------------------------------ flying
    def _desired_velocity(self, pos: np.ndarray) -> np.ndarray:
        """Towards the path point ``lookahead`` ahead: cruise in the open, slower near
        what was sensed and before a sharp turn."""
        cfg, rows = self.cfg, np.arange(len(pos))
        has = self.path_len > 0
        last = np.maximum(self.path_len - 1, 0)
        look = max(1, int(round(cfg.lookahead / cfg.cell)))
        goal = self._goals()
        target = np.where(has[:, None], self.path_xy[rows, np.minimum(self.ptr + look, last)], goal)
        far = np.where(has[:, None], self.path_xy[rows, np.minimum(self.ptr + 2 * look, last)], goal)
        d = target - pos
        # At the path's end, head through the waypoint.
        d = np.where(np.linalg.norm(d, axis=1, keepdims=True) < 1.0, goal - pos, d)
        heading = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        ahead = far - target
        n_ahead = np.linalg.norm(ahead, axis=1)
        turning = (n_ahead > 1.0) & ((heading * ahead).sum(1) < np.cos(np.pi / 4) * n_ahead)
        clear = self.grid.clearance(rows, pos)
        cruise = self.cruise
        if self.by_heading is not None:
            h = self.by_heading.shape[1]
            k = np.rint(np.mod(np.arctan2(heading[:, 1], heading[:, 0]), 2 * np.pi) / (2 * np.pi) * h).astype(int) % h
            cruise = self.by_heading[rows, k]
        speed = np.clip(clear - cfg.min_clearance, np.minimum(3.0, cruise), cruise)
        speed = np.where(turning, np.minimum(speed, cfg.turn_speed_ratio * cruise), speed)
        return heading * speed[:, None]

    def _choose(self, pos, vel, v_des) -> np.ndarray:
        """The action whose next velocity is closest to ``v_des`` (over the ground) among the safe ones;
        when none is safe, the one that keeps farthest from what was sensed."""
        cfg, rows = self.cfg, np.arange(len(pos))
        v_next = vel[:, None] + self.table[None] * self.alpha[:, None, None]
        n = np.linalg.norm(v_next, axis=-1, keepdims=True)
        v_next = np.where(n > self.vmax[:, None, None], v_next / np.maximum(n, 1e-9) * self.vmax[:, None, None],
                          v_next)
        if self.command_wind is not None:  # the commands are through the air: the flight is them plus the wind
            vel = vel + self.command_wind
            v_next = v_next + self.command_wind[:, None]
        s_next = np.linalg.norm(v_next, axis=-1)
        unit = v_next / np.maximum(s_next, 1e-9)[..., None]
        # 1 s slots: this slot flies V(t) (already set), the next V(t+1), then the UAV brakes at alpha_c.
        p1 = (pos + vel)[:, None, None]
        p2 = p1 + v_next[:, :, None]
        p3 = p2 + (unit * (s_next**2 / (2 * self.alpha[:, None]))[..., None])[:, :, None]
        f = np.array([0.5, 1.0])[:, None]
        samples = np.concatenate([p1 + f * (p2 - p1), p2 + f * (p3 - p2)], axis=2)
        clear = self.grid.clearance(rows[:, None, None], samples).min(axis=-1)
        relax = np.where(self.still >= cfg.stuck_slots, 0.5, 1.0)
        floor = np.minimum(relax * cfg.min_clearance, self.grid.clearance(rows, pos) - 0.5)
        deficit = np.maximum(floor[:, None] - clear, 0.0)
        # Every point of the way, the committed stretch included, within the readings.
        way = np.concatenate([np.broadcast_to(p1, samples[:, :, :1].shape), samples], axis=2) - pos[:, None, None]
        reach = np.linalg.norm(way, axis=-1)
        short = reach + relax[:, None, None] * cfg.margin - self.view.free(way)
        deficit += np.where(reach > 1e-6, np.maximum(short, 0.0), 0.0).max(axis=-1)
        error = ((v_next - v_des[:, None]) ** 2).sum(-1)
        if self.uavs_per_area > 1:
            return self._choose_in_turn(error, deficit, p1[:, 0, 0], p2[:, :, 0], vel)
        cost = error + np.where(deficit > 0, 1e6 + 1e3 * deficit, 0.0)
        return np.argmin(cost, axis=1)

    def _choose_in_turn(self, error, deficit, p1, p2, vel) -> np.ndarray:
        """The UAVs of each area choose in index order (all areas at once): each keeps ``teammate_gap`` from
        its teammates' next slot, the ones before it as they chose it, the ones after it flying on at their
        velocity, at the slot's start, middle and end. ``p1`` (U, 2) is where this slot ends, ``p2`` (U, A, 2)
        where each action's next slot ends, ``vel`` (U, 2) each UAV's velocity over the ground."""
        k, u = self.uavs_per_area, len(p1)
        team = (np.arange(u) // k)[:, None] * k + np.arange(k)
        mates = team[~np.eye(k, dtype=bool)[np.arange(u) % k]].reshape(u, k - 1)  # (U, k - 1) the others
        plan = p1 + vel  # kept velocity (over the ground: ``vel`` has the wind in it already)
        f = np.array([0.0, 0.5, 1.0])[:, None]
        choice = np.zeros(u, int)
        for rank in range(k):
            rows = np.arange(rank, u, k)
            m = mates[rows]  # (R, k - 1)
            mine = p1[rows, None, None] + f * (p2[rows][:, :, None] - p1[rows, None, None])  # (R, A, 3, 2)
            theirs = p1[m][:, :, None] + f * (plan[m] - p1[m])[:, :, None]  # (R, k - 1, 3, 2)
            gap = np.linalg.norm(mine[:, :, None] - theirs[:, None], axis=-1).min(axis=-1)  # (R, A, k - 1)
            short = deficit[rows] + np.maximum(self.cfg.teammate_gap - gap, 0.0).max(axis=-1)
            choice[rows] = np.argmin(error[rows] + np.where(short > 0, 1e6 + 1e3 * short, 0.0), axis=1)
            plan[rows] = p2[rows, choice[rows]]
        return choice

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Atomic actions (U,) for observations (U, D)."""
        obs = np.asarray(obs, float)
        u = len(self.alpha)
        if obs.ndim != 2 or obs.shape[0] != u:
            raise ValueError(f"expected observations for {u} UAVs, got shape {obs.shape}")
        pos = obs[:, self.layout["position"]] * self.size
        vel = obs[:, self.layout["velocity"]] * self.vmax[:, None]
        ranges = obs[:, self.layout["obstacles"]] * self.observe[:, None]
        self._active = True
        self.grid.update(pos, ranges, self.rays, self.observe)
        self.view.update(pos, ranges, self.observe)
        self._advance(pos, self._on_route(obs, pos))
        self._watch(pos)
        for j in np.flatnonzero(self.need_plan):
            self._plan(int(j), pos[j])
        return self._choose(pos, vel, self._desired_velocity(pos))


# ------------------------------------------------------------------ the greedy route
@dataclass(frozen=True)
class GreedyConfig:
    """Tuning of :class:`GreedyPolicy` (backlogs in units of the observation's backlog cap).

    Tuned on the training cities only (seed 0, episodes 1-5, kinematic; docs/mec.md): min_backlog 0.1,
    0.2, 0.3, 0.5, 1, 2, 4; switch_gain 1, 1.25, 1.5, 2, 3; hold_share 0.2, 0.4, 0.5, 0.8."""

    min_backlog: float = 0.3
    """A spot is worth leaving the route for when the observed backlog a UAV would cover there is at least
    this (the sum of the UEs' backlog features within R*_j of it)."""
    switch_gain: float = 1.25
    """A new spot replaces the current one only when it scores this many times better (no dithering between
    two clusters of about the same worth)."""
    hold_share: float = 0.2
    """Within this share of R*_j of its spot the UAV hovers instead of cruising."""

    def __post_init__(self) -> None:
        if not self.min_backlog > 0:
            raise ValueError(f"min_backlog must be positive, got {self.min_backlog!r}")
        if not self.switch_gain >= 1:
            raise ValueError(f"switch_gain must be >= 1, got {self.switch_gain!r}")
        if not 0 < self.hold_share < 1:
            raise ValueError(f"hold_share must be in (0, 1), got {self.hold_share!r}")


class GreedyPolicy(ManualPolicy):
    """The lawnmower route, left for the observed users whose backlog a UAV can cover for the fewest joules.

    It sees only what a learner sees: its position and velocity, the eight ranges (the manual route's
    occupancy grid and A* planner fly it around the buildings) and the observed UEs' offsets and
    backlogs. Every slot each UAV scores the spots where its observed UEs stand, and where it is:
    ``B(c) / (e_m |c - p| + P_h)``, the observed backlog within R*_j of spot c (each UE's weighted by
    1 - (d / R*_j)^2, as a UE near the rim uploads slowly) over the energy of flying there at its
    least-energy speed (e_m: eq. (7)'s energy per metre there) plus one slot of hovering. It flies to
    the best spot worth :attr:`GreedyConfig.min_backlog` and hovers there
    while it stays best; with nothing worth flying to it goes on with the route where it left it.
    """

    def __init__(self, *args, coverage_radius: np.ndarray, energy_per_metre: np.ndarray, hover_power: np.ndarray,
                 greedy: GreedyConfig | None = None, **kwargs):
        """
        Args:
            args, kwargs: as :class:`ManualPolicy`.
            coverage_radius: (U,) R*_j, m.
            energy_per_metre: (U,) J/m at the cruise speed (eq. (7) with P_c, over the speed).
            hover_power: (U,) W of hovering (eq. (7) at V = 0, with P_c).
            greedy: tuning (default :class:`GreedyConfig`).
        """
        self.spot = None  # ManualPolicy.__init__ resets before this class's state exists
        super().__init__(*args, **kwargs)
        n = len(self.alpha)
        self.cover = np.broadcast_to(np.asarray(coverage_radius, float), (n,)).copy()
        self.e_m = np.broadcast_to(np.asarray(energy_per_metre, float), (n,)).copy()
        self.p_h = np.broadcast_to(np.asarray(hover_power, float), (n,)).copy()
        for name, v in (("coverage_radius", self.cover), ("energy_per_metre", self.e_m), ("hover_power", self.p_h)):
            if not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        if "ue_info" not in self.layout:
            raise ValueError(f"layout lacks 'ue_info'; has {', '.join(self.layout)}")
        self.greedy = GreedyConfig() if greedy is None else greedy
        self.spot = np.full((n, 2), np.nan)
        self.spot_score = np.zeros(n)

    @classmethod
    def from_env(cls, env, config: ManualConfig | None = None, route: np.ndarray | None = None,
                 cruise_speed: np.ndarray | float | None = None, greedy: GreedyConfig | None = None) -> GreedyPolicy:
        """The greedy route for a fleet env that describes it (``env.route_spec()``), cruising at each
        airframe's least-energy speed unless ``cruise_speed`` says otherwise."""
        d = env.route_spec()
        args, kwargs = cls.route_arguments(d, cruise_speed)
        return cls(*args, config=config, route=route, **kwargs, coverage_radius=d["coverage_radius"],
                   energy_per_metre=d["energy_per_metre"], hover_power=d["hover_power_w"], greedy=greedy)

    def reset(self) -> None:
        super().reset()
        if self.spot is not None:
            self.spot[:] = np.nan
            self.spot_score[:] = 0.0

    def _users(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The observed UEs: positions (U, N, 2) m, backlog features (U, N) and which rows are real."""
        n_near = (self.layout["ue_info"].stop - self.layout["ue_info"].start) // 4
        ue = obs[:, self.layout["ue_info"]].reshape(len(obs), n_near, 4)
        pos = obs[:, self.layout["position"]] * self.size
        real = ue[..., 3] > 0  # a padding row has no link (rate 0)
        return pos[:, None] + ue[..., :2] * self.observe[:, None, None], np.where(real, ue[..., 2], 0.0), real

    def _worth(self, xy: np.ndarray, backlog: np.ndarray, pos: np.ndarray, spots: np.ndarray) -> np.ndarray:
        """(U, S) scores of spots (U, S, 2) for UAVs at ``pos`` (U, 2) and the UEs of :meth:`_users`: the
        backlog within R*_j of each spot, every UE's weighted by 1 - (d / R*_j)^2 at its distance d, over the
        joules of flying there and hovering one slot; 0 where that weighted backlog is below min_backlog."""
        reach = np.linalg.norm(spots[:, :, None] - xy[:, None], axis=-1) / self.cover[:, None, None]
        # A UE at the disc's rim uploads at a fraction of the rate under the UAV (eq. (11) falls with the
        # distance): its backlog counts less the farther out it stands, nothing beyond R*_j.
        covered = (np.maximum(1.0 - reach**2, 0.0) * backlog[:, None]).sum(-1)
        cost = self.e_m[:, None] * np.linalg.norm(spots - pos[:, None], axis=-1) + self.p_h[:, None]
        return np.where(covered >= self.greedy.min_backlog, covered / cost, 0.0)

    def scores(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each UAV's candidate spots (U, N + 1, 2): where its observed UEs stand, and where it is (last);
        and their scores (:meth:`_worth`; a padding row's is 0)."""
        return self._scores(obs, *self._users(obs))

    def _scores(self, obs, xy, backlog, real) -> tuple[np.ndarray, np.ndarray]:
        pos = obs[:, self.layout["position"]] * self.size
        spots = np.concatenate([xy, pos[:, None]], axis=1)
        candidate = np.concatenate([real, np.ones((len(obs), 1), bool)], axis=1)
        return spots, np.where(candidate, self._worth(xy, backlog, pos, spots), 0.0)

    def _choose_spots(self, obs: np.ndarray, pos: np.ndarray) -> None:
        xy, backlog, real = self._users(obs)  # once a slot: the oracle's reads the simulator
        spots, score = self._scores(obs, xy, backlog, real)
        rows = np.arange(len(obs))
        best = np.argmax(score, axis=1)
        top = score[rows, best]
        # The current spot's worth now (its backlog may have drained as the UAV served it).
        have = ~np.isnan(self.spot[:, 0])
        current = np.where(have, self._worth(xy, backlog, pos, np.nan_to_num(self.spot)[:, None])[:, 0], 0.0)
        switch = (top > 0) & (top > self.greedy.switch_gain * current)
        drop = (current <= 0) & ~switch
        moved = switch & ~(have & np.all(np.isclose(spots[rows, best], self.spot), axis=1))
        self.spot = np.where(switch[:, None], spots[rows, best], np.where(drop[:, None], np.nan, self.spot))
        self.spot_score = np.where(switch, top, np.where(drop, 0.0, current))
        # A new spot, or back to the route: a path to plan; the route resumes its waypoint afresh.
        self.need_plan |= moved | (drop & have)
        self.best = np.where(drop & have, np.inf, self.best)
        self.stall = np.where(drop & have, 0, self.stall)

    def _goals(self) -> np.ndarray:
        route = super()._goals()
        return np.where(np.isnan(self.spot), route, self.spot)

    def _unreachable(self, u: int) -> bool:
        if np.isnan(self.spot[u, 0]):
            return super()._unreachable(u)
        self.spot[u] = np.nan  # a spot the walls shut off: back to the route
        self.spot_score[u] = 0.0
        return True

    def _desired_velocity(self, pos: np.ndarray) -> np.ndarray:
        v = super()._desired_velocity(pos)
        off = self.spot - pos
        hold = np.linalg.norm(off, axis=1) < self.greedy.hold_share * self.cover
        # Hovering over the spot: drift back towards it at most at 1 m/s per metre off, capped at 2 m/s.
        drift = off * np.minimum(1.0, 2.0 / np.maximum(np.linalg.norm(off, axis=1), 1e-9))[:, None]
        return np.where(hold[:, None], np.nan_to_num(drift), v)

    def _on_route(self, obs: np.ndarray, pos: np.ndarray) -> np.ndarray:
        self._choose_spots(obs, pos)
        return np.isnan(self.spot[:, 0])
