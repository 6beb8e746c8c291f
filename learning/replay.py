"""Per-UAV experience replay, stored batched.

Each of the U agents owns a ring buffer of ``capacity`` transitions; the U
rings live in one set of tensors shaped (U, capacity, ...). Agents fill at
their own pace (``add``'s mask says which agents store this call) and each
agent samples its own batch, uniformly from its own entries, with its own
indices: one agent's sample never depends on another agent's contents.

:class:`SkillReplay` is the skill experience replay (S-ER) of Algorithm 1:
the same rings plus an integer ``duration`` per entry (the slots the skill
ran), so entries are (s, d, R, s', duration) and targets can discount by
gamma**duration.

A shared buffer (``shared_by=U``) is one ring fed by U UAVs: ``add`` takes
the fleet's (U, ...) rows as before and appends the stored ones in UAV
order, and ``sample`` draws one batch (1, B, ...) from every UAV's entries
together; this is the replay of one network flying the whole fleet.

``state_dict`` holds the contents, the write positions and the sampling
generator, so a loaded buffer draws exactly the samples the saved one would
have drawn.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor

__all__ = ["FleetReplay", "SkillReplay"]

_CORE = ("obs", "action", "reward", "next_obs", "done")


def _torch_dtype(dtype) -> torch.dtype:
    if isinstance(dtype, torch.dtype):
        return dtype
    return torch.from_numpy(np.zeros(0, dtype=np.dtype(dtype))).dtype


class FleetReplay:
    """Per-agent ring buffers stored batched (U, capacity, ...); each agent samples independently.

    Args:
        n_agents: U.
        capacity: entries per agent; the oldest entry is overwritten once full.
        obs_dim: D, the length of one observation.
        seed: seeds the sampling generator (a ``torch.Generator``).
        extra: additional per-entry scalar fields, name -> dtype (numpy or
            torch), e.g. ``{"duration": torch.int64}``.
        shared_by: None (one ring per agent), or the number of UAVs feeding one
            ring (``n_agents`` must then be 1, and ``capacity`` at least this).
        rows: the agents are these rows of a larger fleet (``learning.batched.FleetRows``, ``count`` =
            ``n_agents``): each sample's indices are the shard's rows of the whole fleet's draw.
    """

    def __init__(self, n_agents: int, capacity: int, obs_dim: int, seed: int | None = None,
                 extra: Mapping[str, object] | None = None, shared_by: int | None = None, rows=None):
        if int(n_agents) < 1 or int(capacity) < 1 or int(obs_dim) < 1:
            raise ValueError(f"n_agents, capacity and obs_dim must be positive, got "
                             f"{n_agents!r}, {capacity!r}, {obs_dim!r}")
        if shared_by is not None and (int(n_agents) != 1 or not 1 <= int(shared_by) <= int(capacity)):
            raise ValueError(f"a shared ring has n_agents 1 and 1 <= shared_by <= capacity, got n_agents "
                             f"{n_agents!r}, shared_by {shared_by!r}, capacity {capacity!r}")
        self.shared_by = None if shared_by is None else int(shared_by)
        if rows is not None and (rows.count != int(n_agents) or shared_by is not None):
            raise ValueError(f"rows {rows} must count the {n_agents} agents of per-agent rings")
        self.fleet_rows = rows
        extra = dict(extra or {})
        clash = set(extra) & set(_CORE)
        if clash:
            raise ValueError(f"extra fields must not reuse the core names {sorted(clash)}")
        self.n_agents, self.capacity, self.obs_dim = int(n_agents), int(capacity), int(obs_dim)
        U, C = self.n_agents, self.capacity
        self._dtypes = {"obs": torch.float32, "action": torch.int64, "reward": torch.float32,
                        "next_obs": torch.float32, "done": torch.float32}
        self._dtypes.update({k: _torch_dtype(v) for k, v in extra.items()})
        self._data = {k: torch.zeros((U, C, self.obs_dim) if k in ("obs", "next_obs") else (U, C), dtype=dt)
                      for k, dt in self._dtypes.items()}
        self._pos = torch.zeros(U, dtype=torch.int64)   # next write index per agent
        self._size = torch.zeros(U, dtype=torch.int64)  # entries stored per agent
        self._rng = torch.Generator()
        if seed is None:
            self._rng.seed()
        else:
            self._rng.manual_seed(int(seed))

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self._data)

    def sizes(self) -> np.ndarray:
        """(U,) entries stored per agent."""
        return self._size.numpy().copy()

    def add(self, obs, action, reward, next_obs, done, mask=None, **extra) -> None:
        """Store one transition for every agent whose ``mask`` entry is true
        (all agents when ``mask`` is None). Each argument is (U, ...) for the
        whole fleet; rows of agents that do not store are ignored."""
        missing = set(self._data) - set(_CORE) - set(extra)
        unknown = set(extra) - set(self._data)
        if missing or unknown:
            raise ValueError(f"extra fields: missing {sorted(missing)}, unknown {sorted(unknown)}")
        values = dict(obs=obs, action=action, reward=reward, next_obs=next_obs, done=done, **extra)
        if self.shared_by is not None:
            self._append(values, mask)
            return
        U = self.n_agents
        if mask is None:
            rows = torch.arange(U)
        else:
            m = torch.as_tensor(self._check_mask(mask, U))
            rows = torch.nonzero(m).flatten()
            if rows.numel() == 0:
                return
        cols = self._pos[rows]
        for k, t in self._fleet_tensors(values, U).items():
            self._data[k][rows, cols] = t[rows]
        self._pos[rows] = (cols + 1) % self.capacity
        self._size[rows] = torch.clamp(self._size[rows] + 1, max=self.capacity)

    def _append(self, values: dict, mask) -> None:
        """A shared ring: the stored rows of the fleet's (U, ...) arrays, in UAV order, after the newest entry."""
        U = self.shared_by
        rows = np.arange(U) if mask is None else np.flatnonzero(self._check_mask(mask, U))
        n = len(rows)
        if n == 0:
            return
        cols = (int(self._pos[0]) + torch.arange(n)) % self.capacity
        for k, t in self._fleet_tensors(values, U).items():
            self._data[k][0, cols] = t[torch.as_tensor(rows)]
        self._pos[0] = (int(self._pos[0]) + n) % self.capacity
        self._size[0] = min(int(self._size[0]) + n, self.capacity)

    def _fleet_tensors(self, values: dict, n: int) -> dict[str, Tensor]:
        """Each field of an add as a tensor of its stored dtype, checked to be ``n`` rows of its entry shape."""
        out = {}
        for k, v in values.items():
            t = torch.as_tensor(np.asarray(v)).to(self._dtypes[k])
            want = self._data[k].shape[2:]
            if t.shape != (n, *want):
                raise ValueError(f"{k} must be {(n, *want)}, got {tuple(t.shape)}")
            out[k] = t
        return out

    @staticmethod
    def _check_mask(mask, n: int) -> np.ndarray:
        m = np.asarray(mask, dtype=bool)
        if m.shape != (n,):
            raise ValueError(f"mask must be ({n},), got {m.shape}")
        return m

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Independent uniform samples (with replacement) of ``batch_size``
        entries per agent: obs (U, B, D), action (U, B) long, reward (U, B),
        next_obs (U, B, D), done (U, B) float, and every extra field (U, B).

        ``generator`` draws the indices instead of the buffer's own (which then
        stays where it was): a caller with a stream of its own, e.g. federation."""
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size!r}")
        if bool((self._size == 0).any()):
            empty = torch.nonzero(self._size == 0).flatten().tolist()
            raise ValueError(f"cannot sample: agents {empty} have no entries")
        g = self._rng if generator is None else generator
        if self.fleet_rows is None:
            u = torch.rand((self.n_agents, int(batch_size)), generator=g, dtype=torch.float64)
        else:
            u = self.fleet_rows.rand(int(batch_size), g, torch.float64)
        idx = (u * self._size.unsqueeze(1).to(torch.float64)).long()
        idx = torch.minimum(idx, (self._size - 1).unsqueeze(1))
        rows = torch.arange(self.n_agents).unsqueeze(1)
        return {k: v[rows, idx] for k, v in self._data.items()}

    # ------------------------------------------------------------ resume
    def state_dict(self) -> dict:
        """A copy of the filled part of every ring, the write positions, the
        sizes and the sampling generator's state (tensors only)."""
        used = int(self._size.max())
        return {
            "n_agents": self.n_agents, "capacity": self.capacity, "obs_dim": self.obs_dim,
            "data": {k: v[:, :used].clone() for k, v in self._data.items()},
            "pos": self._pos.clone(), "size": self._size.clone(), "rng": self._rng.get_state(),
        }

    def load_state_dict(self, d: Mapping) -> None:
        """Restore what :meth:`state_dict` saved; the shapes and fields must match."""
        shape = (int(d["n_agents"]), int(d["capacity"]), int(d["obs_dim"]))
        if shape != (self.n_agents, self.capacity, self.obs_dim) or set(d["data"]) != set(self._data):
            raise ValueError(f"replay state is for (n_agents, capacity, obs_dim) = {shape} with fields "
                             f"{sorted(d['data'])}; this buffer is {(self.n_agents, self.capacity, self.obs_dim)} "
                             f"with {sorted(self._data)}")
        for k, v in d["data"].items():
            used = v.shape[1]
            self._data[k].zero_()
            self._data[k][:, :used] = v.to(self._dtypes[k])
        self._pos.copy_(d["pos"])
        self._size.copy_(d["size"])
        self._rng.set_state(d["rng"])


class SkillReplay(FleetReplay):
    """Skill experience replay (S-ER): entries (s, d, R, s', duration).

    ``action`` holds the skill index d, ``reward`` the reward accumulated
    while the skill ran (discounted within the skill by whoever adds it),
    and ``duration`` the number of slots it ran (>= 1).
    """

    def __init__(self, n_agents: int, capacity: int, obs_dim: int, seed: int | None = None,
                 extra: Mapping[str, object] | None = None, shared_by: int | None = None, rows=None):
        super().__init__(n_agents, capacity, obs_dim, seed=seed, extra={"duration": torch.int64, **(extra or {})},
                         shared_by=shared_by, rows=rows)

    def add(self, obs, action, reward, next_obs, done, mask=None, **extra) -> None:
        if "duration" in extra:
            dur = np.asarray(extra["duration"])
            rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
            if dur.shape == (self.shared_by or self.n_agents,) and (dur[rows] < 1).any():
                raise ValueError("duration must be >= 1 slot for every stored entry")
        super().add(obs, action, reward, next_obs, done, mask=mask, **extra)
