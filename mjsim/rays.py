"""Horizontal rangefinder rays against one area's boxes, compiled.

Each UAV's rays are cast only against the buildings of its own area, so the
cost grows with the fleet, not with its square (MuJoCo's rangefinder sensors
test every ray against every geom of every area). For box cities the result
is what the model's MuJoCo rangefinders read; a test compares the two.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def cast_rays(origins, directions, boxes, valid, cap, out):
    """Distance along 2-D rays to the nearest box surface, capped.

    ``origins`` (U, 2), ``directions`` (K, 2) unit vectors, ``boxes``
    (U, N, 4) of centre x, centre y, width, depth padded per area with
    ``valid`` (U, N), ``cap`` (U,) the reading of a miss (inf allowed).
    A ray starting inside a box reports that box's far wall, as MuJoCo's
    rangefinder does. Slab method; writes ``out`` (U, K).
    """
    u, k = out.shape
    for j in range(u):
        ox, oy = origins[j, 0], origins[j, 1]
        for r in range(k):
            dx, dy = directions[r, 0], directions[r, 1]
            best = cap[j]
            for b in range(boxes.shape[1]):
                if not valid[j, b]:
                    continue
                lo_x = boxes[j, b, 0] - 0.5 * boxes[j, b, 2]
                hi_x = boxes[j, b, 0] + 0.5 * boxes[j, b, 2]
                lo_y = boxes[j, b, 1] - 0.5 * boxes[j, b, 3]
                hi_y = boxes[j, b, 1] + 0.5 * boxes[j, b, 3]
                t_near, t_far = -np.inf, np.inf
                if dx == 0.0:
                    if ox < lo_x or ox > hi_x:
                        continue
                else:
                    t1, t2 = (lo_x - ox) / dx, (hi_x - ox) / dx
                    t_near, t_far = max(t_near, min(t1, t2)), min(t_far, max(t1, t2))
                if dy == 0.0:
                    if oy < lo_y or oy > hi_y:
                        continue
                else:
                    t1, t2 = (lo_y - oy) / dy, (hi_y - oy) / dy
                    t_near, t_far = max(t_near, min(t1, t2)), min(t_far, max(t1, t2))
                if t_far < max(t_near, 0.0):
                    continue
                t = t_near if t_near >= 0.0 else t_far
                if t < best:
                    best = t
            out[j, r] = best
