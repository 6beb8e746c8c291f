"""UAV-UAV separation on the kinematic backend.

Two UAVs of one area violate their separation when, moving straight over the
slot from where they were to where they end, they come closer than the sum of
their hull radii (``UavSpec.airframe_radius``, the spheres the MuJoCo backend
collides): the point-mass counterpart of the MuJoCo hulls' contact. The check
is on the closest approach within the slot, not only at its end, so two UAVs
cannot pass through each other in one second.
"""

from __future__ import annotations

import math

import numba
import numpy as np


def closest_approach(start: np.ndarray, move: np.ndarray, uavs_per_area: int) -> np.ndarray:
    """(A, n, n) the least distance between every two UAVs of each area over a slot in which UAV j moves
    from ``start[j]`` by ``move[j]`` in a straight line (both ``(U, 2)``, m; n = ``uavs_per_area``)."""
    n = int(uavs_per_area)
    p, m = start.reshape(-1, n, 1, 2), move.reshape(-1, n, 1, 2)
    rel, rel_move = p - p.swapaxes(1, 2), m - m.swapaxes(1, 2)  # (A, n, n, 2): UAV i less UAV j
    speed2 = (rel_move**2).sum(axis=-1)
    tau = np.clip(-(rel * rel_move).sum(axis=-1) / np.where(speed2 > 0, speed2, 1.0), 0.0, 1.0)
    return np.linalg.norm(rel + tau[..., None] * rel_move, axis=-1)


def separation_violations(start: np.ndarray, move: np.ndarray, radius: np.ndarray, uavs_per_area: int) -> np.ndarray:
    """(U,) True for each UAV that comes closer to a teammate than their two hull radii ``radius`` (U,) allow
    (:func:`closest_approach`'s least distances, one compiled pass over the pairs of each area)."""
    out = np.zeros(len(start), np.bool_)
    _violations_kernel(np.ascontiguousarray(start, float), np.ascontiguousarray(move, float),
                       np.ascontiguousarray(radius, float), int(uavs_per_area), out)
    return out


@numba.njit(cache=True)
def _violations_kernel(start, move, radius, n, out):
    for a0 in range(0, start.shape[0], n):
        for i in range(a0, a0 + n):
            for j in range(i + 1, a0 + n):
                rx, ry = start[i, 0] - start[j, 0], start[i, 1] - start[j, 1]
                mx, my = move[i, 0] - move[j, 0], move[i, 1] - move[j, 1]
                m2 = mx * mx + my * my
                tau = 0.0 if m2 == 0.0 else min(max(-(rx * mx + ry * my) / m2, 0.0), 1.0)
                dx, dy = rx + tau * mx, ry + tau * my
                if math.sqrt(dx * dx + dy * dy) < radius[i] + radius[j]:
                    out[i] = out[j] = True
