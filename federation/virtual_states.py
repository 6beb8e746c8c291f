"""The M virtual states on which the server compares policies (eq. 26).

The paper says only that the server "randomly generates a set of M virtual
states". Two samplers are offered:

- :class:`BoxSampler` (``"box"``): uniform inside the observation Box
  (per-feature low/high, e.g. ``env.single_observation_space``).
- :class:`RecentSampler` (``"recent"``): uniform over the union of the states
  the UAVs uploaded with their parameters in recent rounds (each UAV's
  latest upload is kept), falling back to the Box while nothing has been
  uploaded.

Uniform Box states are mostly unlike any state a UAV visits (all 75 dwell,
covered and processed entries independent, UE offsets everywhere), so there
the networks' outputs are dominated by what the policies did not learn;
``recent`` separates dissimilar policies better (docs/federation.md,
"Virtual states"). The default (:data:`DEFAULT_SAMPLER`) is nevertheless
``box``, the paper's reading (states the server generates, not ones the UAVs
send), with :data:`DEFAULT_M` states. ``recent`` falls back to the Box until
the first states arrive.

Both draw from a numpy Generator handed in by the caller (the server's, so
a resumed run draws the same states).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from federation.aggregate import as_numpy

__all__ = ["BoxSampler", "RecentSampler", "make_sampler", "DEFAULT_SAMPLER", "DEFAULT_M"]

#: The paper's server generates its virtual states itself: uniform in the Box.
DEFAULT_SAMPLER = "box"
#: M: few enough states for a cheap forward pass of every policy, enough to keep
#: the KL ranking's noise below the gaps it has to resolve (docs/federation.md).
DEFAULT_M = 128


class BoxSampler:
    """Uniform states inside [low, high] per feature.

    Args:
        low, high: (D,) bounds of the observation Box (finite).
    """

    name = "box"

    def __init__(self, low, high):
        self.low = as_numpy(low, np.float64).reshape(-1)
        self.high = as_numpy(high, np.float64).reshape(-1)
        if self.low.shape != self.high.shape or not (np.isfinite(self.low).all() and np.isfinite(self.high).all()):
            raise ValueError("low and high must be finite arrays of the same length")
        if (self.high < self.low).any():
            raise ValueError("high must be >= low everywhere")
        self.obs_dim = self.low.size

    def observe(self, uav: int, states) -> None:
        """Uploaded states are not used."""

    def sample(self, m: int, rng: np.random.Generator) -> np.ndarray:
        """(m, D) float32 states."""
        return rng.uniform(self.low, self.high, size=(int(m), self.obs_dim)).astype(np.float32)

    def state_dict(self) -> dict:
        return {"name": self.name}

    def load_state_dict(self, d: Mapping) -> None:
        if d.get("name") != self.name:
            raise ValueError(f"sampler state is for {d.get('name')!r}, not {self.name!r}")


class RecentSampler(BoxSampler):
    """Uniform over the union of every UAV's latest uploaded states.

    Args:
        low, high: the Box, for the fallback before any upload and to clip
            uploaded states into (a state outside the Box is a faulty upload).
        per_uav: at most this many of each upload's states are kept (the
            last ones).
    """

    name = "recent"

    def __init__(self, low, high, per_uav: int = 150):
        super().__init__(low, high)
        if int(per_uav) < 1:
            raise ValueError(f"per_uav must be a positive integer, got {per_uav!r}")
        self.per_uav = int(per_uav)
        self.pool: dict[int, np.ndarray] = {}

    def observe(self, uav: int, states) -> None:
        """Keep UAV ``uav``'s latest states (n, D); non-finite rows are dropped."""
        s = as_numpy(states, np.float32)
        if s.ndim != 2 or s.shape[1] != self.obs_dim:
            raise ValueError(f"states must be (n, {self.obs_dim}), got shape {s.shape}")
        s = s[np.isfinite(s).all(axis=1)][-self.per_uav:]
        if len(s):
            self.pool[int(uav)] = np.clip(s, self.low, self.high).astype(np.float32)

    def sample(self, m: int, rng: np.random.Generator) -> np.ndarray:
        if not self.pool:
            return super().sample(m, rng)
        union = np.concatenate([self.pool[k] for k in sorted(self.pool)])
        return union[rng.integers(0, len(union), size=int(m))]

    def state_dict(self) -> dict:
        return {"name": self.name, "pool": {int(k): v.copy() for k, v in self.pool.items()}}

    def load_state_dict(self, d: Mapping) -> None:
        super().load_state_dict(d)
        self.pool = {int(k): as_numpy(v, np.float32).copy() for k, v in d["pool"].items()}


def make_sampler(kind: str, low, high) -> BoxSampler:
    """``"box"`` (:data:`DEFAULT_SAMPLER`) or ``"recent"`` on the Box [low, high]."""
    if kind == "box":
        return BoxSampler(low, high)
    if kind == "recent":
        return RecentSampler(low, high)
    raise ValueError(f"virtual-state sampler must be 'box' or 'recent', got {kind!r}")
