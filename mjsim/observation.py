"""The state s_t of eq. (18) with a named layout, built for all UAVs at once.

Layout (in order; every part normalised by :meth:`ObservationLayout.normalise`):

    part       shape       raw (SI)                          normalised by
    position   (2,)        p_j(t), m                         L
    velocity   (2,)        V_j(t), m/s                       V_max (bound +-1.25: overshoot)
    energy     (1,)        e_j(t), J spent this episode      ENERGY_SCALE (bound 10)
    ue_info    (N, 4)      N nearest observed UEs, nearest first, zero-padded:
                           dx, dy (UE - UAV), m              R_j (so in [-1, 1])
                           backlog, bytes                    the backlog cap
                           rate, bit/s                       rate(0), the best link
    ue_count   (1,)        observed UEs                      K
    obstacles  (8,)        O(t), m                           R_j (1 = nothing within R_j)
    dwell      (5, 5)      T(t): s spent in each block       horizon (s)
    covered    (5, 5)      C(t): 1 where the block's centre has been within R*_j
    processed  (5, 5)      M(t): KB processed in each block  PROCESSED_SCALE_KB (bound 10)
    teammates  (M, 5)      the M nearest UAVs of its area,   only with ``teammates=M`` > 0:
                           nearest first, zero-padded:
                           dx, dy (teammate - UAV), m        L (so in [-1, 1])
                           dvx, dvy (teammate - UAV), m/s    V_max (bound +-2.5)
                           present, 1 (0 for padding)
    wind       (2,)        w_j: the mean horizontal wind     V_max (bound +-WIND_BOUND)
                           met over the last slot, m/s;
                           only with ``wind=True``

UE coordinates in ``ue_info`` are relative to the UAV, *instead of* absolute:
a sub-policy that sees only ``ue_info`` and ``obstacles`` (skills 1-2 of the
design) must know where the users are relative to itself, and a policy that
also sees ``position`` recovers absolute coordinates as position + dx R_j / L.
Every observed UE lies strictly within R_j, so dx, dy lie in (-1, 1); a
padding row is all zeros, and is told from a UE right under the UAV by its
rate (a real UE's rate feature is > 0) and by ``ue_count``.

Blocks are numbered row-major from the area's (0, 0) corner: block b covers
x in [(b % 5) L / 5, ...), y in [(b // 5) L / 5, ...); the (5, 5) parts are
[row = y block, column = x block] when reshaped.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

from mjsim import checks

BLOCKS = 5
ENERGY_SCALE = 150 * 300.0
"""J: a 150-slot episode at 300 W."""
PROCESSED_SCALE_KB = 10_000.0
"""KB: scale of the per-block processed-task counter."""
TEAMMATE_FEATURES = ("dx", "dy", "dvx", "dvy", "present")
"""Columns of ``teammates``: offset from the UAV (x, y), velocity relative to it (x, y), 1 for a teammate."""
UE_FEATURES = ("dx", "dy", "backlog", "rate")
"""Columns of ``ue_info``: offset from the UAV (x, y), backlog, uplink rate."""
N_RAYS = 8
VELOCITY_BOUND = 1.25
"""|V| / V_max bound of the observation Box."""
ENERGY_BOUND = 10.0
"""e / ENERGY_SCALE bound: an episode can outspend the scale."""
PROCESSED_BOUND = 10.0
WIND_BOUND = 3.0
"""|w| / V_max bound of the optional wind estimate: 60 m/s for a 20 m/s airframe, beyond any wind flown."""


@dataclass(frozen=True, eq=False)
class ObservationScale:
    """The normalisers of the parts, per UAV where the fleet differs."""

    area_size: float
    """L, m."""
    max_speed: np.ndarray
    """(U,) V_max, m/s."""
    observe_radius: np.ndarray
    """(U,) R_j, m."""
    n_ues: int
    """K, UEs per area."""
    horizon: int
    """T, slots per episode (of 1 s)."""
    backlog_cap: float
    """Lambda_max, bytes."""
    best_rate: float
    """Uplink rate right under the UAV, bit/s."""

    def __post_init__(self) -> None:
        checks.positive("area_size", self.area_size)
        for name in ("max_speed", "observe_radius"):
            v = np.asarray(getattr(self, name), float)
            if v.ndim != 1 or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"{name} must be a (U,) array of positive finite numbers, got {v!r}")
            object.__setattr__(self, name, v)
        checks.integer("n_ues", self.n_ues, minimum=1)
        checks.integer("horizon", self.horizon, minimum=1)
        checks.positive("backlog_cap", self.backlog_cap)
        checks.positive("best_rate", self.best_rate)


@dataclass(frozen=True)
class ObservationLayout:
    """Name -> slice and shape of the flat observation vector; builds it from raw parts."""

    n_near: int = 10
    """How many nearest observed UEs enter ``ue_info``."""
    blocks: int = BLOCKS
    teammates: int = 0
    """M: how many nearest UAVs of the same area enter ``teammates`` (0: no such part, the paper's state)."""
    wind: bool = False
    """Append ``wind``, the UAV's estimate of the wind it flies in (docs/physics.md#wind); off, the
    layout is the paper's state and every index is what it was."""

    def __post_init__(self) -> None:
        for name in ("n_near", "blocks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        v = self.teammates
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"teammates must be an integer >= 0, got {v!r}")
        if not isinstance(self.wind, (bool, np.bool_)):
            raise ValueError(f"wind must be True or False, got {self.wind!r}")

    @cached_property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Part name -> shape of one UAV's part, in layout order."""
        b = (self.blocks, self.blocks)
        return {"position": (2,), "velocity": (2,), "energy": (1,), "ue_info": (self.n_near, len(UE_FEATURES)),
                "ue_count": (1,), "obstacles": (N_RAYS,), "dwell": b, "covered": b, "processed": b,
                **({"teammates": (self.teammates, len(TEAMMATE_FEATURES))} if self.teammates else {}),
                **({"wind": (2,)} if self.wind else {})}

    @cached_property
    def parts(self) -> tuple[tuple[str, int], ...]:
        """(name, flat length) of each part, in layout order."""
        return tuple((name, int(np.prod(shape))) for name, shape in self.shapes.items())

    @cached_property
    def slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for name, n in self.parts:
            out[name] = slice(start, start + n)
            start += n
        return out

    @cached_property
    def size(self) -> int:
        return sum(n for _, n in self.parts)

    def __getitem__(self, name: str) -> slice:
        s = self.slices
        if name not in s:
            raise KeyError(f"unknown observation part {name!r}; valid: {', '.join(s)}")
        return s[name]

    def indices(self, names: str | Sequence[str]) -> np.ndarray:
        """Flat indices of a sub-state: the parts ``names`` concatenated in the order given.

        ``obs[..., layout.indices(["ue_info", "obstacles"])]`` is the local state
        of a skill that sees only those parts.
        """
        names = [names] if isinstance(names, str) else list(names)
        if not names:
            raise ValueError("names must name at least one observation part")
        if len(set(names)) != len(names):
            raise ValueError(f"names must not repeat a part, got {names}")
        return np.concatenate([np.arange(self[n].start, self[n].stop) for n in names])

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """View the parts of observations ``(..., size)`` by name, each flat ``(..., n)``."""
        return {name: obs[..., sl] for name, sl in self.slices.items()}

    def unflatten(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The parts of observations ``(..., size)`` by name, each in its shape ``(..., *shape)``."""
        obs = np.asarray(obs)
        lead = obs.shape[:-1]
        return {name: obs[..., self.slices[name]].reshape(lead + shape) for name, shape in self.shapes.items()}

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-element (low, high) of the normalised observation."""
        low, high = self._bounds
        return low.copy(), high.copy()

    @cached_property
    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        low, high = np.zeros(self.size, np.float32), np.ones(self.size, np.float32)
        # V_max bounds the speed; the MuJoCo controller may overshoot it a little.
        low[self["velocity"]], high[self["velocity"]] = -VELOCITY_BOUND, VELOCITY_BOUND
        high[self["energy"]] = ENERGY_BOUND
        high[self["processed"]] = PROCESSED_BOUND
        if self.teammates:
            mate_low = low[self["teammates"]].reshape(self.shapes["teammates"])  # a view
            mate_high = high[self["teammates"]].reshape(self.shapes["teammates"])
            mate_low[:, :2] = -1.0
            mate_low[:, 2:4], mate_high[:, 2:4] = -2 * VELOCITY_BOUND, 2 * VELOCITY_BOUND
        if self.wind:
            low[self["wind"]], high[self["wind"]] = -WIND_BOUND, WIND_BOUND
        ue_low = low[self["ue_info"]].reshape(self.shapes["ue_info"])  # a view
        ue_low[:, :2] = -1.0  # dx, dy over R_j
        return low, high

    def normalise(self, raw: Mapping[str, np.ndarray], scale: ObservationScale) -> np.ndarray:
        """The normalised observations ``(U, size)`` (float32) from raw SI parts.

        ``raw`` holds every part, per UAV: position (U, 2) m, velocity (U, 2)
        m/s, energy (U,) J, ue_info (U, n_near, 4) as from :func:`nearest_ues`,
        ue_count (U,), obstacles (U, 8) m, dwell (U, 25) s, covered (U, 25),
        processed (U, 25) KB; with ``teammates`` the teammates (U, M, 5) as from :func:`nearest_teammates`,
        with ``wind`` the wind estimate (U, 2) m/s. Values are not clipped (see :meth:`observe`).
        """
        missing = [n for n in self.shapes if n not in raw]
        if missing:
            raise ValueError(f"raw parts missing: {', '.join(missing)}")
        u = len(raw["position"])
        ue = np.asarray(raw["ue_info"], float)
        if ue.shape != (u,) + self.shapes["ue_info"]:
            raise ValueError(f"ue_info must have shape {(u,) + self.shapes['ue_info']}, got {ue.shape}")
        ue_n = np.empty_like(ue)
        ue_n[..., :2] = ue[..., :2] / scale.observe_radius[:, None, None]
        ue_n[..., 2] = ue[..., 2] * (1 / scale.backlog_cap)
        ue_n[..., 3] = ue[..., 3] * (1 / scale.best_rate)
        obs = np.empty((u, self.size), np.float32)
        obs[:, self["position"]] = raw["position"] / scale.area_size
        obs[:, self["velocity"]] = raw["velocity"] / scale.max_speed[:, None]
        obs[:, self["energy"]] = (raw["energy"] / ENERGY_SCALE)[:, None]
        obs[:, self["ue_info"]] = ue_n.reshape(u, -1)
        obs[:, self["ue_count"]] = (raw["ue_count"] / scale.n_ues)[:, None]
        obs[:, self["obstacles"]] = raw["obstacles"] / scale.observe_radius[:, None]
        obs[:, self["dwell"]] = raw["dwell"] / scale.horizon
        obs[:, self["covered"]] = raw["covered"]
        obs[:, self["processed"]] = raw["processed"] / PROCESSED_SCALE_KB
        if self.teammates:
            mates = np.asarray(raw["teammates"], float)
            if mates.shape != (u,) + self.shapes["teammates"]:
                raise ValueError(f"teammates must have shape {(u,) + self.shapes['teammates']}, got {mates.shape}")
            mates_n = mates.copy()
            mates_n[..., :2] /= scale.area_size
            mates_n[..., 2:4] /= scale.max_speed[:, None, None]
            obs[:, self["teammates"]] = mates_n.reshape(u, -1)
        if self.wind:
            obs[:, self["wind"]] = raw["wind"] / scale.max_speed[:, None]
        return obs

    def observe(self, raw: Mapping[str, np.ndarray], scale: ObservationScale) -> np.ndarray:
        """:meth:`normalise`, clipped to :meth:`bounds` (the bounds leave room for
        the controller's small overshoot of V_max; clipping only guards the Box)."""
        low, high = self._bounds
        return np.clip(self.normalise(raw, scale), low, high)


class BlockTracker:
    """The 5 x 5 block statistics T, C, M of every UAV."""

    def __init__(self, size: float, coverage_radius: np.ndarray, blocks: int = BLOCKS):
        self.size, self.blocks = float(size), blocks
        self.cover = np.asarray(coverage_radius, float)
        side = self.size / blocks
        c = (np.arange(blocks) + 0.5) * side
        cx, cy = np.meshgrid(c, c)  # row-major: index = row * blocks + col, row along y
        self.centres = np.stack([cx.ravel(), cy.ravel()], axis=1)  # (B, 2)
        self.reset()

    def reset(self) -> None:
        n, nb = len(self.cover), self.blocks * self.blocks
        self.dwell = np.zeros((n, nb))
        self.covered = np.zeros((n, nb))
        self.processed_kb = np.zeros((n, nb))

    def block_of(self, xy: np.ndarray) -> np.ndarray:
        ij = np.clip((xy / (self.size / self.blocks)).astype(int), 0, self.blocks - 1)
        return ij[:, 1] * self.blocks + ij[:, 0]

    def update(self, xy: np.ndarray, processed_kb: np.ndarray, dt: float) -> None:
        rows = np.arange(len(xy))
        b = self.block_of(xy)
        self.dwell[rows, b] += dt
        self.processed_kb[rows, b] += processed_kb
        d2 = ((self.centres[None] - xy[:, None]) ** 2).sum(-1)
        self.covered[d2 < self.cover[:, None] ** 2] = 1.0


def nearest_teammates(xy: np.ndarray, velocity: np.ndarray, uavs_per_area: int, m: int) -> np.ndarray:
    """(U, m, 5) each UAV's ``m`` nearest teammates (the other UAVs of its area, UAV j flying area
    j // uavs_per_area), nearest first (the lower index on a tie): offset and velocity relative to the UAV
    (m, m/s) and 1; rows past the area's other UAVs are zeros."""
    out = np.zeros((len(xy), m, len(TEAMMATE_FEATURES)))
    if int(uavs_per_area) > 1 and m > 0:
        _teammates_kernel(np.ascontiguousarray(xy, float), np.ascontiguousarray(velocity, float),
                          int(uavs_per_area), out)
    return out


@numba.njit(cache=True)
def _teammates_kernel(xy, vel, n, out):
    m = out.shape[1]
    taken = np.zeros(n, np.bool_)
    for i in range(xy.shape[0]):
        a0 = (i // n) * n
        taken[:] = False
        taken[i - a0] = True
        for slot in range(min(m, n - 1)):
            best, d_best = -1, np.inf
            for r in range(n):  # the nearest not yet listed; strictly nearer, so a tie keeps the lower index
                if not taken[r]:
                    dx, dy = xy[a0 + r, 0] - xy[i, 0], xy[a0 + r, 1] - xy[i, 1]
                    d = dx * dx + dy * dy
                    if d < d_best:
                        best, d_best = r, d
            taken[best] = True
            j = a0 + best
            out[i, slot, 0], out[i, slot, 1] = xy[j, 0] - xy[i, 0], xy[j, 1] - xy[i, 1]
            out[i, slot, 2], out[i, slot, 3] = vel[j, 0] - vel[i, 0], vel[j, 1] - vel[i, 1]
            out[i, slot, 4] = 1.0


def nearest_ues(ue_xy, backlog, rate, observed, uav_xy, n_near):
    """Features of the ``n_near`` nearest observed UEs, nearest first, zero-padded.

    Returns (U, n_near, 4) raw features (dx, dy = UE - UAV in m, backlog
    bytes, rate bits/s) and the number of observed UEs (U,). Equal distances
    keep the UEs' index order.
    """
    ue_xy, uav_xy = np.asarray(ue_xy, float), np.asarray(uav_xy, float)
    observed = np.asarray(observed, bool)
    u, k = observed.shape
    if ue_xy.shape != (u, k, 2) or uav_xy.shape != (u, 2):
        raise ValueError(f"ue_xy must have shape {(u, k, 2)} and uav_xy {(u, 2)}, got {ue_xy.shape}, {uav_xy.shape}")
    feats = np.zeros((u, int(n_near), 4))
    count = _nearest_kernel(ue_xy, np.asarray(backlog, float), np.asarray(rate, float), observed, uav_xy, feats)
    return feats, count


@numba.njit(cache=True)
def _nearest_kernel(ue_xy, backlog, rate, observed, uav_xy, out):
    # One pass per UAV over its K UEs; only the observed few are sorted (a
    # stable sort, so ties keep the index order): on arrays this small that is
    # much cheaper than numpy's argpartition + argsort + gathers (docs/performance.md).
    u, k = observed.shape
    n_near = out.shape[1]
    count = np.zeros(u, np.int64)
    idx = np.empty(k, np.int64)
    d2 = np.empty(k)
    for j in range(u):
        m = 0
        for i in range(k):
            if observed[j, i]:
                dx = ue_xy[j, i, 0] - uav_xy[j, 0]
                dy = ue_xy[j, i, 1] - uav_xy[j, 1]
                d2[m] = dx * dx + dy * dy
                idx[m] = i
                m += 1
        count[j] = m
        order = np.argsort(d2[:m], kind="mergesort")
        for r in range(min(m, n_near)):
            i = idx[order[r]]
            out[j, r, 0] = ue_xy[j, i, 0] - uav_xy[j, 0]
            out[j, r, 1] = ue_xy[j, i, 1] - uav_xy[j, 1]
            out[j, r, 2] = backlog[j, i]
            out[j, r, 3] = rate[j, i]
    return count
