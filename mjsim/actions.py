"""The 17 atomic actions of eqs. (4)-(5).

Index 0 is "no acceleration". Indices 1..8 accelerate at 0.5 alpha_c and
9..16 at alpha_c, in direction k = (i - 1) % 8 at k * 45 degrees
counter-clockwise from +x: 1 and 9 point along +x, 3 and 11 along +y,
5 and 13 along -x, 7 and 15 along -y.
"""

from __future__ import annotations

import numpy as np

from mjsim.constants import RAY_DIRECTIONS

N_ACTIONS = 17
N_DIRECTIONS = 8
#: The action of no acceleration: a UAV that starts at rest and takes only it stays where it is.
NO_ACCELERATION = 0


def _table() -> np.ndarray:
    # The 8 directions are the rangefinders' (k * 45 degrees), with exact zeros.
    unit = np.where(np.abs(RAY_DIRECTIONS) < 1e-12, 0.0, RAY_DIRECTIONS)
    return np.concatenate([np.zeros((1, 2)), 0.5 * unit, unit])


#: (17, 2) acceleration per unit alpha_c for every action.
ACTION_TABLE = _table()
ACTION_TABLE.setflags(write=False)


def check_actions(actions, n_uavs: int) -> np.ndarray:
    """Validate an action array: integers in [0, 17), shape (n_uavs,)."""
    a = np.asarray(actions)
    if a.shape != (n_uavs,):
        raise ValueError(f"actions must have shape ({n_uavs},), got {a.shape}")
    if a.dtype.kind not in "iu":
        if a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
            a = a.astype(np.int64)
        else:
            raise ValueError(f"actions must be integers, got dtype {a.dtype}")
    if np.any(a < 0) or np.any(a >= N_ACTIONS):
        bad = a[(a < 0) | (a >= N_ACTIONS)]
        raise ValueError(f"actions must lie in [0, {N_ACTIONS}); got {bad.tolist()}")
    return a.astype(np.int64)


def accelerations(actions: np.ndarray, max_accel: np.ndarray) -> np.ndarray:
    """(U, 2) acceleration vectors of validated actions for UAVs with alpha_c ``max_accel``."""
    return ACTION_TABLE[actions] * max_accel[:, None]


def clip_speed(velocity: np.ndarray, max_speed: np.ndarray) -> np.ndarray:
    """Eq. (5): rescale velocities whose norm exceeds ``max_speed``."""
    speed = np.linalg.norm(velocity, axis=1)
    scale = np.where(speed > max_speed, max_speed / np.maximum(speed, 1e-300), 1.0)
    return velocity * scale[:, None]
