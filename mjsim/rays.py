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
        for r in range(k):
            best = cap[j]
            for b in range(boxes.shape[1]):
                if not valid[j, b]:
                    continue
                t_near, t_far = -np.inf, np.inf
                for ax in range(2):  # the x slab, then the y slab
                    o, d = origins[j, ax], directions[r, ax]
                    lo = boxes[j, b, ax] - 0.5 * boxes[j, b, 2 + ax]
                    hi = boxes[j, b, ax] + 0.5 * boxes[j, b, 2 + ax]
                    if d == 0.0:
                        if o < lo or o > hi:  # parallel to the slab, outside it: a miss
                            t_far = -np.inf
                    else:
                        t1, t2 = (lo - o) / d, (hi - o) / d
                        t_near, t_far = max(t_near, min(t1, t2)), min(t_far, max(t1, t2))
                if t_far < max(t_near, 0.0):
                    continue
                t = t_near if t_near >= 0.0 else t_far
                if t < best:
                    best = t
            out[j, r] = best
