"""The six skills of SHDRLN (paper section V-C) as rewards, local states and termination rules.

The paper names each skill's aim, local state and termination, not its
reward; the rewards here are the default readings of the design notes. Each
is computed per slot for the whole fleet at once from the observation parts
(through the layout, a name -> slice map) and the env's ``info``:

    skill               reward per slot (before the penalty)           local state
    cover_ues           UEs covered / UEs observed after the slot      ue_info, obstacles
    cover_backlog       backlog covered / backlog observed, read       ue_info, obstacles
                        before the slot's uploads
    save_energy         -(slot energy) / (one hover slot's energy)     energy, velocity, obstacles
    balance_dwell       change of the normalised entropy of the        dwell, processed, position,
                        dwell-time distribution over the 25 blocks     velocity, obstacles
    connect_uncovered   newly covered blocks - increase in the number  covered, position, velocity,
                        of 4-connected pieces of the uncovered blocks  obstacles
    cover_blocks        blocks newly covered in the slot               covered, position, velocity,
                                                                       obstacles
    serve (beyond the   eq. (20)'s reward of the slot: its coverage,   the whole observation
    paper's six)        efficiency and waiting terms

``serve`` is not one of the paper's strategies: it is the task itself as a
skill, so that an SPN can hand a few slots to a network trained on the
fleet's own reward; a skill set holds it only when asked (:func:`skill_set`).

Each skill ends after 5 slots; cover_ues also once the UEs covered exceed 75 %
of those observed, cover_backlog once the covered backlog reaches 75 % of the
observed backlog (both read before the slot's uploads: a covered UE empties in its
first slot, so after them the covered backlog is nearly always 0). Every
reward also carries eq. (20)'s violation penalty -phi_4 p. A ratio
with nothing observed reads 0 (and never ends a skill). ``steps_in_skill``
counts the slots flown in the skill, the one just flown included, so a
skill ends after at most ``max_slots`` slots. Termination uses each UAV's
own numbers (its coverage and observe radii are in the counts).

Numbers the observation does not carry (one hover slot's energy per UAV,
the penalty weight) come in a :class:`SkillContext`, built by the scripts
from the simulator; this package never imports it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

__all__ = ["SKILL_NAMES", "EXTRA_SKILL_NAMES", "ALL_SKILL_NAMES", "Skill", "SkillContext", "SkillSet", "ServeTask",
           "part_indices", "uncovered_pieces", "normalised_entropy", "default_skills", "chosen_skills",
           "skill_set"]

SKILL_NAMES = ("cover_ues", "cover_backlog", "save_energy", "balance_dwell", "connect_uncovered", "cover_blocks")
"""The six skills in the paper's order (strategies 1-6 of section V-C)."""
COVER_THRESHOLD = 0.75
"""Skills 1-2 end once this share of what the UAV observes is covered."""
DEFAULT_PENALTY = 1.2
"""phi_4 of eq. (20), Table II."""


def _slices(layout) -> Mapping[str, slice]:
    """The name -> slice map of a layout given as one, or as mjsim's ObservationLayout (its ``slices``):
    the one place a skill's layout argument is converted (learning never imports mjsim to name the type)."""
    return layout if isinstance(layout, Mapping) else layout.slices


def part_indices(layout, parts: Sequence[str]) -> np.ndarray:
    """Flat indices of the observation parts ``parts``, concatenated in the order given."""
    sl = _slices(layout)
    missing = [p for p in parts if p not in sl]
    if missing:
        raise KeyError(f"observation parts {missing} not in the layout; it has {', '.join(sl)}")
    return np.concatenate([np.arange(sl[p].start, sl[p].stop) for p in parts])


def _part(obs: np.ndarray, layout, name: str) -> np.ndarray:
    return np.asarray(obs[..., _slices(layout)[name]], np.float64)


def _ratio(num, den) -> np.ndarray:
    num, den = np.asarray(num, np.float64), np.asarray(den, np.float64)
    pos = den > 0
    return np.where(pos, num / np.where(pos, den, 1.0), 0.0)


def normalised_entropy(weights: np.ndarray) -> np.ndarray:
    """Entropy of each row's distribution ``weights / sum`` over ln(n); 0 for an all-zero row.

    ``weights`` (..., n) >= 0. 1 means spread evenly over the n entries, 0
    concentrated on one.
    """
    w = np.asarray(weights, np.float64)
    total = w.sum(-1, keepdims=True)
    p = w / np.where(total > 0, total, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        plogp = np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return 0.0 - plogp.sum(-1) / math.log(w.shape[-1])  # 0.0 - : no -0.0 for a point mass


@numba.njit(cache=True)
def _pieces_kernel(free, out):
    # Flood fill per grid; the grids are 5 x 5, so a fixed stack suffices.
    u, n, m = free.shape
    seen = np.zeros((n, m), np.bool_)
    stack = np.empty(n * m, np.int64)
    for j in range(u):
        seen[:, :] = False
        count = 0
        for r0 in range(n):
            for c0 in range(m):
                if not free[j, r0, c0] or seen[r0, c0]:
                    continue
                count += 1
                seen[r0, c0] = True
                stack[0] = r0 * m + c0
                top = 1
                while top > 0:
                    top -= 1
                    r, c = divmod(stack[top], m)
                    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                        rr, cc = r + dr, c + dc
                        if 0 <= rr < n and 0 <= cc < m and free[j, rr, cc] and not seen[rr, cc]:
                            seen[rr, cc] = True
                            stack[top] = rr * m + cc
                            top += 1
        out[j] = count
    return out


def uncovered_pieces(covered: np.ndarray, blocks: int = 5) -> np.ndarray:
    """(U,) number of 4-connected pieces of the uncovered blocks of each UAV.

    ``covered`` (U, blocks * blocks), row-major (the observation's ``covered``
    part): > 0.5 marks a covered block. An all-covered grid has 0 pieces.
    """
    c = np.asarray(covered)
    u = c.shape[0]
    free = np.ascontiguousarray(c.reshape(u, blocks, blocks) < 0.5)
    return _pieces_kernel(free, np.zeros(u, np.int64))


@dataclass(frozen=True, eq=False)
class SkillContext:
    """Per-UAV numbers from the simulator that the skill rewards need.

    Attributes:
        hover_energy_j: (U,) J one slot of hovering costs each UAV (skill 3's
            unit); None when skill 3's reward is not wanted.
        penalty_weight: phi_4 of eq. (20), the violation penalty every skill carries.
    """

    hover_energy_j: np.ndarray | None = None
    penalty_weight: float = DEFAULT_PENALTY

    def __post_init__(self) -> None:
        if self.hover_energy_j is not None:
            e = np.asarray(self.hover_energy_j, np.float64)
            if e.ndim != 1 or not np.all(np.isfinite(e)) or np.any(e <= 0):
                raise ValueError(f"hover_energy_j must be a (U,) array of positive finite numbers, got {e!r}")
            object.__setattr__(self, "hover_energy_j", e)
        w = self.penalty_weight
        if isinstance(w, bool) or not isinstance(w, (int, float, np.floating, np.integer)) \
                or not math.isfinite(w) or w < 0:
            raise ValueError(f"penalty_weight must be a finite number >= 0, got {w!r}")
        object.__setattr__(self, "penalty_weight", float(w))


@dataclass(frozen=True)
class Skill:
    """One skill: its local state (observation part names), reward and termination.

    Subclasses give :meth:`gain` (the reward before the violation penalty)
    and, where the skill can end early, :meth:`reached`.
    """

    name: str
    parts: tuple[str, ...]
    """Observation parts of the local state, in order."""
    max_slots: int = 5
    """The skill hands control back after at most this many slots."""
    _index_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        if isinstance(self.max_slots, bool) or not isinstance(self.max_slots, (int, np.integer)) \
                or self.max_slots < 1:
            raise ValueError(f"max_slots must be an integer >= 1, got {self.max_slots!r}")

    def indices(self, layout) -> np.ndarray:
        """Flat indices of the local state in the observation."""
        sl = _slices(layout)
        key = tuple((p, sl[p].start, sl[p].stop) for p in self.parts if p in sl)
        idx = self._index_cache.get(key)
        if idx is None:
            idx = self._index_cache[key] = part_indices(sl, self.parts)
        return idx

    def local_dim(self, layout) -> int:
        return len(self.indices(layout))

    def local_state(self, obs: np.ndarray, layout) -> np.ndarray:
        """(U, d_local): the parts of ``obs`` (U, D) this skill sees."""
        return np.asarray(obs)[..., self.indices(layout)]

    def gain(self, obs, next_obs, info, layout, context: SkillContext) -> np.ndarray:
        """(U,) the skill's reward for the slot before the violation penalty."""
        raise NotImplementedError

    def reached(self, next_obs, info, layout, context: SkillContext) -> np.ndarray:
        """(U,) bool: the skill's goal is met after the slot (ends it early)."""
        return np.zeros(len(next_obs), bool)

    def reward(self, obs, next_obs, info, layout, context: SkillContext) -> np.ndarray:
        """(U,) reward of the slot from ``obs`` to ``next_obs``, with -phi_4 * violated."""
        violated = np.asarray(info["slot_violated"], np.float64)
        return self.gain(obs, next_obs, info, layout, context) - context.penalty_weight * violated

    def done(self, steps_in_skill, next_obs, info, layout, context: SkillContext) -> np.ndarray:
        """(U,) bool: the skill ends after this slot (``steps_in_skill`` slots flown in it, this one included)."""
        steps = np.asarray(steps_in_skill)
        return (steps >= self.max_slots) | self.reached(next_obs, info, layout, context)


@dataclass(frozen=True)
class CoverUes(Skill):
    """Strategy 1: most UEs inside the coverage radius."""

    def gain(self, obs, next_obs, info, layout, context):
        return _ratio(info["slot_ues_covered"], info["slot_ues_observed"])

    def reached(self, next_obs, info, layout, context):
        covered = np.asarray(info["slot_ues_covered"], np.float64)
        return covered > COVER_THRESHOLD * np.asarray(info["slot_ues_observed"], np.float64)


@dataclass(frozen=True)
class CoverBacklog(Skill):
    """Strategy 2: most task backlog inside the coverage radius."""

    def gain(self, obs, next_obs, info, layout, context):
        return _ratio(info["slot_backlog_covered_bytes"], info["slot_backlog_observed_bytes"])

    def reached(self, next_obs, info, layout, context):
        covered = np.asarray(info["slot_backlog_covered_bytes"], np.float64)
        observed = np.asarray(info["slot_backlog_observed_bytes"], np.float64)
        # Nothing observed is no goal met (0 >= 0 would end the skill at once).
        return (observed > 0) & (covered >= COVER_THRESHOLD * observed)


@dataclass(frozen=True)
class SaveEnergy(Skill):
    """Strategy 3: the flight speed that costs least energy."""

    def gain(self, obs, next_obs, info, layout, context):
        if context.hover_energy_j is None:
            raise ValueError("skill save_energy needs SkillContext.hover_energy_j")
        return -np.asarray(info["slot_energy_j"], np.float64) / context.hover_energy_j


@dataclass(frozen=True)
class BalanceDwell(Skill):
    """Strategy 4: balanced dwell time over the blocks, not stuck in a few."""

    def gain(self, obs, next_obs, info, layout, context):
        return normalised_entropy(_part(next_obs, layout, "dwell")) - normalised_entropy(_part(obs, layout, "dwell"))


@dataclass(frozen=True)
class ConnectUncovered(Skill):
    """Strategy 5: keep the uncovered blocks connected."""

    def gain(self, obs, next_obs, info, layout, context):
        before, after = _part(obs, layout, "covered"), _part(next_obs, layout, "covered")
        new = (after > 0.5).sum(-1) - (before > 0.5).sum(-1)
        return (new - (uncovered_pieces(after) - uncovered_pieces(before))).astype(np.float64)


@dataclass(frozen=True)
class CoverBlocks(Skill):
    """Strategy 6: most blocks covered."""

    def gain(self, obs, next_obs, info, layout, context):
        before, after = _part(obs, layout, "covered"), _part(next_obs, layout, "covered")
        return ((after > 0.5).sum(-1) - (before > 0.5).sum(-1)).astype(np.float64)


@dataclass(frozen=True)
class ServeTask(Skill):
    """Beyond the paper's six: the task itself, eq. (20)'s reward of the slot (its coverage, efficiency and
    waiting terms as the env's info gives them; the violation penalty as every skill's)."""

    def gain(self, obs, next_obs, info, layout, context):
        return (np.asarray(info["reward_coverage"], np.float64) + np.asarray(info["reward_efficiency"], np.float64)
                + np.asarray(info["reward_waiting"], np.float64))


EXTRA_SKILL_NAMES = ("serve",)
"""Skills beyond the paper's six that a skill set may also hold (``serve``: :class:`ServeTask`)."""
ALL_SKILL_NAMES = SKILL_NAMES + EXTRA_SKILL_NAMES
#: Every part of the paper's observation, in its order: what ``serve`` sees (the flat learners' state).
_WHOLE_STATE = ("position", "velocity", "energy", "ue_info", "ue_count", "obstacles", "dwell", "covered", "processed")


def chosen_skills(names: Sequence[str] | None) -> list[str] | None:
    """``names`` as a list, or None when they are the paper's six in order (what no choice stands for)."""
    return None if names is None or tuple(names) == SKILL_NAMES else list(names)


def skill_set(names: Sequence[str] | None = None, max_slots: int = 5) -> SkillSet:
    """The skills ``names`` in the order given (default: the paper's six); ValueError listing the valid names."""
    if names is None:
        return SkillSet(default_skills(max_slots))
    known = {s.name: s for s in default_skills(max_slots)}
    known["serve"] = ServeTask("serve", _WHOLE_STATE, max_slots)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown skill {unknown[0]!r}; valid: {', '.join(ALL_SKILL_NAMES)}")
    return SkillSet([known[n] for n in names])


def default_skills(max_slots: int = 5) -> tuple[Skill, ...]:
    """The six skills of section V-C in order, with the design's default readings."""
    move = ("position", "velocity", "obstacles")
    return (
        CoverUes("cover_ues", ("ue_info", "obstacles"), max_slots),
        CoverBacklog("cover_backlog", ("ue_info", "obstacles"), max_slots),
        SaveEnergy("save_energy", ("energy", "velocity", "obstacles"), max_slots),
        BalanceDwell("balance_dwell", ("dwell", "processed") + move, max_slots),
        ConnectUncovered("connect_uncovered", ("covered",) + move, max_slots),
        CoverBlocks("cover_blocks", ("covered",) + move, max_slots),
    )


class SkillSet(Sequence):
    """The skills an SPN chooses among (default: the six, in the paper's order).

    Besides indexing, it evaluates per-UAV quantities where each UAV runs its
    own skill: ``skill_index`` (U,) picks, for each UAV, whose rule applies.
    """

    def __init__(self, skills: Sequence[Skill] | None = None):
        self.skills = tuple(default_skills() if skills is None else skills)
        if not self.skills:
            raise ValueError("a SkillSet needs at least one skill")
        self.names = tuple(s.name for s in self.skills)
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"skill names must be unique, got {self.names}")

    def __len__(self) -> int:
        return len(self.skills)

    def __getitem__(self, i):
        return self.skills[i]

    def __iter__(self) -> Iterator[Skill]:
        return iter(self.skills)

    def index(self, name: str) -> int:
        if name not in self.names:
            raise KeyError(f"unknown skill {name!r}; valid: {', '.join(self.names)}")
        return self.names.index(name)

    def local_dims(self, layout) -> tuple[int, ...]:
        """Local-state width of each skill."""
        return tuple(s.local_dim(layout) for s in self.skills)

    def _per_uav(self, skill_index, compute) -> np.ndarray:
        # Only the skills some UAV runs are evaluated, each for the whole fleet
        # (vectorised), then each UAV takes its own skill's entry.
        d = np.asarray(skill_index, np.int64)
        if d.ndim != 1 or np.any((d < 0) | (d >= len(self))):
            raise ValueError(f"skill_index must be a (U,) array of integers in [0, {len(self)}), got {d!r}")
        out = None
        for k in np.unique(d):
            values = np.asarray(compute(self.skills[k]))
            if out is None:
                out = np.zeros(len(d), values.dtype)
            mask = d == k
            out[mask] = values[mask]
        return out

    def done(self, skill_index, steps_in_skill, next_obs, info, layout, context: SkillContext) -> np.ndarray:
        """(U,) bool: each UAV's current skill ends after this slot."""
        return self._per_uav(skill_index, lambda s: s.done(steps_in_skill, next_obs, info, layout, context))

    def reward(self, skill_index, obs, next_obs, info, layout, context: SkillContext) -> np.ndarray:
        """(U,) each UAV's current skill's reward for this slot."""
        return self._per_uav(skill_index, lambda s: s.reward(obs, next_obs, info, layout, context))
