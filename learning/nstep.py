"""n-step returns for a fleet whose UAVs step, and end their episodes, together.

Slot by slot, each UAV's transition (s_t, a_t, r_t, s_{t+1}) becomes

    (s_t, a_t, R = r_t + gamma r_{t+1} + ... + gamma^(k-1) r_{t+k-1}, s_{t+k}, done, k)

with k = n, or fewer where the episode ended first (the last k slots of an
episode are stored with k = n-1, ..., 1 when it ends). The learners' targets
discount by gamma**k (the ``duration`` field the SMDP skills use), so
n = 1 is the one-step transition. Targets bootstrap through a truncation,
as the one-step transitions do.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = ["NStepReturns"]


class NStepReturns:
    """A window of the fleet's last n slots, turned into n-step transitions.

    Args:
        n: slots per return (>= 1).
        gamma: the discount per slot.
    """

    def __init__(self, n: int, gamma: float):
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n, self.gamma = int(n), float(gamma)
        self._obs: list[np.ndarray] = []
        self._action: list[np.ndarray] = []
        self._reward: list[np.ndarray] = []

    def push(self, obs, action, reward, next_obs, terminated, truncated) -> list[dict]:
        """Add one slot of the whole fleet (rows = UAVs); returns the transitions now complete, oldest first,
        each a dict of fleet arrays (obs, action, reward, next_obs, done, duration)."""
        terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
        ended = terminated | truncated
        if ended.any() and not ended.all():
            raise ValueError("n-step returns need the fleet's UAVs to end their episodes together")
        self._obs.append(np.asarray(obs, np.float32).copy())
        self._action.append(np.asarray(action, np.int64).copy())
        self._reward.append(np.asarray(reward, np.float64).copy())
        out = []
        if ended.any():
            while self._obs:
                out.append(self._pop(next_obs, terminated))
        elif len(self._obs) == self.n:
            out.append(self._pop(next_obs, terminated))
        return out

    def _pop(self, next_obs, terminated) -> dict:
        k = len(self._reward)
        ret = sum(self.gamma ** i * r for i, r in enumerate(self._reward))
        item = {"obs": self._obs.pop(0), "action": self._action.pop(0), "reward": ret,
                "next_obs": np.asarray(next_obs, np.float32), "done": terminated.astype(np.float32),
                "duration": np.full(len(ret), k, np.int64)}
        self._reward.pop(0)
        return item

    def state_dict(self) -> dict:
        return {"obs": [o.copy() for o in self._obs], "action": [a.copy() for a in self._action],
                "reward": [r.copy() for r in self._reward]}

    def load_state_dict(self, d: Mapping) -> None:
        self._obs = [np.asarray(o, np.float32).copy() for o in d["obs"]]
        self._action = [np.asarray(a, np.int64).copy() for a in d["action"]]
        self._reward = [np.asarray(r, np.float64).copy() for r in d["reward"]]
