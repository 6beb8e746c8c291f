"""The state s_t of eq. (18) with a named layout, built for all UAVs at once.

Layout (in order; every part normalised):

    position   2   p_j(t) / L
    velocity   2   V_j(t) / V_max
    energy     1   e_j(t), the energy spent so far this episode / ENERGY_SCALE
    ue_info    4 N nearest observed UEs: x / L, y / L, backlog / cap, rate / rate(0);
                   nearest first, zero-padded
    ue_count   1   observed UEs / K
    obstacles  8   O(t) / R_j (1 = nothing within the observe radius)
    dwell     25   T(t): time spent in each of the 5 x 5 blocks / horizon
    covered   25   C(t): 1 where the block's centre has been within R*_j
    processed 25   M(t): KB processed while in each block / PROCESSED_SCALE_KB

Blocks are numbered row-major from the area's (0, 0) corner: block b covers
x in [(b % 5) L / 5, ...), y in [(b // 5) L / 5, ...).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

BLOCKS = 5
ENERGY_SCALE = 150 * 300.0
"""J: a 150-slot episode at 300 W."""
PROCESSED_SCALE_KB = 10_000.0
"""KB: scale of the per-block processed-task counter."""
UE_FEATURES = ("x", "y", "backlog", "rate")
VELOCITY_BOUND = 1.25
"""|V| / V_max bound of the observation Box."""


@dataclass(frozen=True)
class ObservationLayout:
    """Name -> slice of the flat observation vector."""

    n_near: int = 10
    """How many nearest observed UEs enter ``ue_info``."""
    blocks: int = BLOCKS

    def __post_init__(self) -> None:
        for name in ("n_near", "blocks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")

    @cached_property
    def parts(self) -> tuple[tuple[str, int], ...]:
        nb = self.blocks * self.blocks
        return (("position", 2), ("velocity", 2), ("energy", 1),
                ("ue_info", len(UE_FEATURES) * self.n_near), ("ue_count", 1), ("obstacles", 8),
                ("dwell", nb), ("covered", nb), ("processed", nb))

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

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """View the parts of observations ``(..., size)`` by name."""
        return {name: obs[..., sl] for name, sl in self.slices.items()}

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-element (low, high) of the normalised observation."""
        low, high = np.zeros(self.size, np.float32), np.ones(self.size, np.float32)
        # V_max bounds the speed; the MuJoCo controller may overshoot it a little.
        low[self["velocity"]], high[self["velocity"]] = -VELOCITY_BOUND, VELOCITY_BOUND
        high[self["energy"]] = 10.0  # an episode can outspend the scale
        high[self["processed"]] = 10.0
        return low, high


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


def nearest_ues(ue_xy, backlog, rate, observed, uav_xy, n_near):
    """Features of the ``n_near`` nearest observed UEs, nearest first, zero-padded.

    Returns (U, n_near, 4) raw features (x, y, backlog bytes, rate bits/s) and
    the number of observed UEs (U,).
    """
    u, k = observed.shape
    d2 = ((ue_xy - uav_xy[:, None, :]) ** 2).sum(-1)
    d2 = np.where(observed, d2, np.inf)
    m = min(n_near, k)
    idx = np.argpartition(d2, m - 1, axis=1)[:, :m] if m < k else np.tile(np.arange(k), (u, 1))
    order = np.argsort(np.take_along_axis(d2, idx, axis=1), axis=1)
    idx = np.take_along_axis(idx, order, axis=1)
    valid = np.isfinite(np.take_along_axis(d2, idx, axis=1))
    feats = np.concatenate([
        np.take_along_axis(ue_xy, idx[..., None], axis=1),
        np.take_along_axis(backlog, idx, axis=1)[..., None],
        np.take_along_axis(rate, idx, axis=1)[..., None],
    ], axis=-1)
    feats = np.where(valid[..., None], feats, 0.0)
    if m < n_near:
        feats = np.concatenate([feats, np.zeros((u, n_near - m, 4))], axis=1)
    return feats, observed.sum(axis=1)
