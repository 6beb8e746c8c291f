"""Box-obstacle cities: one square task area with axis-aligned buildings."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mjsim.rays import cast_rays

#: The paper's start cell for every UAV, in area-local metres.
START_XY = (250.0, 250.0)
#: Half-width of the square around the start point kept free of buildings.
START_CLEARANCE = 10.0


@dataclass(frozen=True)
class City:
    """A square area of side ``size`` with box buildings.

    ``boxes`` is ``(N, 4)``: centre x, centre y, width along x, depth along y
    (area-local metres, origin at one corner). ``heights`` gives each
    building's height in metres (default: 120 m, taller than the 75 m flight
    altitude, so every box blocks flight).
    """

    size: float = 500.0
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    heights: np.ndarray | None = None
    start: tuple[float, float] = START_XY

    def __post_init__(self) -> None:
        size = float(self.size)
        if not np.isfinite(size) or size <= 0:
            raise ValueError(f"size must be a positive number of metres, got {self.size!r}")
        boxes = np.asarray(self.boxes, dtype=float)
        if boxes.size == 0:
            boxes = np.zeros((0, 4))
        if boxes.ndim != 2 or boxes.shape[1] != 4:
            raise ValueError(f"boxes must have shape (N, 4) of cx, cy, w, h; got {boxes.shape}")
        if not np.all(np.isfinite(boxes)):
            raise ValueError("boxes must be finite")
        if np.any(boxes[:, 2:] <= 0):
            raise ValueError("box widths and depths (columns w, h) must be positive")
        heights = np.full(len(boxes), 120.0) if self.heights is None else np.asarray(self.heights, float)
        if heights.shape != (len(boxes),):
            raise ValueError(f"heights must have shape ({len(boxes)},), got {heights.shape}")
        bad = ~(np.isfinite(heights) & (heights > 0))
        if np.any(bad):
            raise ValueError(f"building heights must be positive and finite, got {heights[bad].tolist()}")
        lo, hi = boxes[:, :2] - boxes[:, 2:] / 2, boxes[:, :2] + boxes[:, 2:] / 2
        outside = np.any(lo < 0, axis=1) | np.any(hi > size, axis=1)
        if np.any(outside):
            raise ValueError(f"boxes {np.flatnonzero(outside).tolist()} are not inside the {size:g} m area "
                             "(each box must lie within [0, size] in x and y)")
        start = (float(self.start[0]), float(self.start[1]))
        if not (0 <= start[0] <= size and 0 <= start[1] <= size):
            raise ValueError(f"start {start} lies outside the {size} m area")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "heights", heights)
        object.__setattr__(self, "start", start)
        boxes.setflags(write=False)
        heights.setflags(write=False)
        if self.blocked(np.array(start), margin=START_CLEARANCE):
            raise ValueError(
                f"the start cell {start} (+-{START_CLEARANCE} m) is blocked by a building"
            )

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        size: float = 500.0,
        n_range: tuple[int, int] = (10, 20),
        side_range: tuple[float, float] = (30.0, 50.0),
        height_range: tuple[float, float] = (90.0, 150.0),
    ) -> City:
        """Draw a city as in the paper: 10-20 boxes with 30-50 m sides.

        Boxes lie fully inside the area and never cover the start cell, the
        area's centre ((250, 250) in the paper's 500 m area); overlapping boxes
        are allowed (they merge into larger blocks).
        """
        least = min_random_size(side_range)
        if not size >= least:
            raise ValueError(f"a {size:g} m area cannot hold {side_range[1]:g} m buildings beside its start's "
                             f"+-{START_CLEARANCE:g} m clearance; it needs at least {least:g} m")
        start = (size / 2, size / 2)
        n = int(rng.integers(n_range[0], n_range[1] + 1))
        boxes = np.zeros((n, 4))
        k = 0
        while k < n:
            w, h = rng.uniform(*side_range, size=2)
            cx = rng.uniform(w / 2, size - w / 2)
            cy = rng.uniform(h / 2, size - h / 2)
            gap_x = abs(cx - start[0]) - w / 2
            gap_y = abs(cy - start[1]) - h / 2
            if gap_x < START_CLEARANCE and gap_y < START_CLEARANCE:
                continue  # would cover the start cell: redraw
            boxes[k] = (cx, cy, w, h)
            k += 1
        heights = rng.uniform(*height_range, size=n)
        return cls(size=size, boxes=boxes, heights=heights, start=start)

    @property
    def n_boxes(self) -> int:
        return len(self.boxes)

    def blocked(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where a point ``(..., 2)`` lies in (or on) a building grown by ``margin``."""
        p = np.asarray(points, dtype=float)
        if p.shape[-1] != 2:
            raise ValueError(f"points must have a last axis of 2, got shape {p.shape}")
        if self.n_boxes == 0:
            return np.zeros(p.shape[:-1], dtype=bool)
        return in_boxes(p, self.boxes, margin=margin)

    def outside(self, points: np.ndarray) -> np.ndarray:
        """True where a point ``(..., 2)`` is outside the ``[0, size]^2`` area."""
        return outside_area(np.asarray(points, dtype=float), self.size)


def min_random_size(side_range: tuple[float, float] = (30.0, 50.0)) -> float:
    """m: the least area :meth:`City.random` draws in: its largest building fits on one side of the centred start's
    clearance (without it, no draw would ever leave the start free)."""
    return 2.0 * (float(side_range[1]) + START_CLEARANCE)


def outside_area(points: np.ndarray, size) -> np.ndarray:
    """True where points ``(..., 2)`` lie outside the square ``[0, size]^2`` (its border is
    inside); an array ``size`` must broadcast against ``points``, e.g. ``(U, 1, 1)``."""
    return np.any((points < 0) | (points > size), axis=-1)


def in_boxes(points: np.ndarray, boxes: np.ndarray, valid: np.ndarray | None = None,
             margin: float = 0.0) -> np.ndarray:
    """True where points ``(..., 2)`` lie in (or on) one of ``boxes`` ``(..., N, 4)``
    grown by ``margin``; ``valid`` ``(..., N)`` masks padding."""
    inside = np.all(np.abs(points[..., None, :] - boxes[..., :2]) <= boxes[..., 2:] / 2 + margin, axis=-1)
    if valid is not None:
        inside &= valid
    return np.any(inside, axis=-1)


def random_cities(seed, n: int, **kwargs) -> list[City]:
    """``n`` cities drawn one after another from ``numpy.random.default_rng(seed)``
    (the cities of a fleet: area j gets the j-th)."""
    rng = np.random.default_rng(seed)
    return [City.random(rng, **kwargs) for _ in range(n)]


def pad_boxes(cities) -> tuple[np.ndarray, np.ndarray]:
    """Stack the boxes of several cities: ``(U, Nmax, 4)`` and a validity mask ``(U, Nmax)``."""
    nmax = max(1, max(c.n_boxes for c in cities))
    boxes = np.zeros((len(cities), nmax, 4))
    valid = np.zeros((len(cities), nmax), dtype=bool)
    for j, c in enumerate(cities):
        boxes[j, : c.n_boxes] = c.boxes
        valid[j, : c.n_boxes] = True
    return boxes, valid


def ray_box_distances(
    origins: np.ndarray, directions: np.ndarray, boxes: np.ndarray, valid: np.ndarray | None = None
) -> np.ndarray:
    """Distance along 2-D rays to the nearest box surface (inf on a miss).

    ``origins`` (U, 2), ``directions`` (K, 2) unit vectors, ``boxes`` (U, N, 4)
    padded per area with ``valid`` (U, N) marking real boxes. A ray starting
    inside a box reports the distance to that box's far wall, as MuJoCo's
    rangefinder does (see :func:`mjsim.rays.cast_rays`).
    """
    o = np.ascontiguousarray(origins, dtype=float)
    b = np.ascontiguousarray(boxes, dtype=float)
    v = np.ones(b.shape[:2], bool) if valid is None else np.ascontiguousarray(valid, dtype=bool)
    out = np.empty((len(o), len(directions)))
    cast_rays(o, np.ascontiguousarray(directions, dtype=float), b, v, np.full(len(o), np.inf), out)
    return out
