"""The eq. (20) reward as a pure function of named per-slot quantities.

    r_j(t) = phi_1 dc_j(t) + phi_2 eta_j(t) - phi_3 w_j(t) - phi_4 p_j(t)

with, per UAV and slot (arrays ``(U,)``):

    coverage    dc   change over the slot of covered / observed UEs (0 while
                     none is observed); the first slot against the start
    efficiency  eta  eq. (19): KB processed in the slot / J spent in it (0
                     when no energy was spent)
    waiting     w    s of waiting added in the slot by the area's urgent UEs:
                     1 s for each UE whose backlog sits at the cap unserved
    penalty     p    1 on a constraint violation, else 0

The raw terms are the unweighted quantities above (all >= 0 except dc); the
weighted terms carry the weight and the sign, and the reward is their sum.

Where several UAVs fly one area, :func:`team_share` can move a share of each
UAV's :data:`TEAM_TERMS` to its area's mean (a team reward; not the paper's).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mjsim import checks

REWARD_TERMS = ("coverage", "efficiency", "waiting", "penalty")
"""Names of the eq. (20) terms, in summation order."""
SIGNS = {"coverage": 1.0, "efficiency": 1.0, "waiting": -1.0, "penalty": -1.0}
"""Sign of each term in eq. (20): waiting and violations are costs."""
TEAM_TERMS = ("coverage", "efficiency", "waiting")
"""The terms a team reward shares within an area: what its UAVs do for its users together. The penalty stays
each UAV's own, since a violation is the doing of the UAV that made it (shared, it told a UAV a quarter of
its own violations and its teammates' besides, and a four-UAV fleet learnt slower: docs/mec.md)."""


@dataclass(frozen=True)
class RewardWeights:
    """phi_1..phi_4 of eq. (20); defaults are Table II's. Each finite and >= 0
    (the signs belong to eq. 20, see :data:`SIGNS`)."""

    coverage: float = 0.003
    """phi_1: weight of the slot's change of covered / observed UEs."""
    efficiency: float = 3.7
    """phi_2: weight of the slot's KB processed per J (eq. 19)."""
    waiting: float = 0.001
    """phi_3: weight of the waiting (s) added by full, unserved UEs."""
    penalty: float = 1.2
    """phi_4: weight of a constraint violation (rolled-back slot)."""

    def __post_init__(self) -> None:
        for name in REWARD_TERMS:
            object.__setattr__(self, name, checks.non_negative(f"{name}_weight", getattr(self, name)))

    @classmethod
    def of(cls, weights: RewardWeights | Mapping[str, float] | None) -> RewardWeights:
        """``weights`` as RewardWeights: None gives the defaults; a mapping names some of them."""
        if weights is None:
            return cls()
        if isinstance(weights, cls):
            return weights
        if not isinstance(weights, Mapping):
            raise ValueError(f"weights must be a RewardWeights or a mapping of term -> weight, got {weights!r}")
        unknown = set(weights) - set(REWARD_TERMS)
        if unknown:
            raise ValueError(f"unknown reward weights {sorted(unknown)}; valid: {', '.join(REWARD_TERMS)}")
        return cls(**weights)

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in REWARD_TERMS}


@dataclass(frozen=True)
class RewardTerms:
    """One slot's eq. (20) reward, per UAV: raw and weighted terms by name, and the total."""

    raw: dict[str, np.ndarray]
    weighted: dict[str, np.ndarray]
    total: np.ndarray


def slot_efficiency(processed_kb, energy_j) -> np.ndarray:
    """Eq. (19): KB processed per J spent in the slot; 0 where nothing was spent."""
    kb, e = np.asarray(processed_kb, float), np.asarray(energy_j, float)
    spent = e > 0
    return np.where(spent, kb / np.where(spent, e, 1.0), 0.0)


def eq20_reward(
    weights: RewardWeights,
    *,
    coverage_ratio_change,
    processed_kb,
    energy_j,
    waiting_added_s,
    violated,
) -> RewardTerms:
    """The eq. (20) reward of one slot from its named quantities (arrays ``(U,)``).

    Args:
        weights: phi_1..phi_4.
        coverage_ratio_change: change over the slot of covered / observed UEs.
        processed_kb: KB of tasks completed in the slot.
        energy_j: J spent in the slot (flight and communication).
        waiting_added_s: s of waiting the slot added to UEs full and unserved.
        violated: True where the UAV violated a constraint in the slot.
    """
    raw = {
        "coverage": np.asarray(coverage_ratio_change, float),
        "efficiency": slot_efficiency(processed_kb, energy_j),
        "waiting": np.asarray(waiting_added_s, float),
        "penalty": np.asarray(violated).astype(float),
    }
    weighted = {k: SIGNS[k] * getattr(weights, k) * raw[k] for k in REWARD_TERMS}
    return RewardTerms(raw, weighted, sum(weighted[k] for k in REWARD_TERMS))


def team_share(total, uavs_per_area: int, share: float) -> np.ndarray:
    """What moves each UAV's reward ``total`` (U,) a ``share`` (0..1) of the way to its area's mean, the areas
    being consecutive groups of ``uavs_per_area`` UAVs: ``share * (area mean - own)``, (U,). Added to the
    reward it gives every UAV ``(1 - share) r_j + share * mean_area(r)``; it sums to zero over an area, and is
    exactly zero with one UAV per area."""
    r = np.asarray(total, float)
    k = checks.integer("uavs_per_area", uavs_per_area, minimum=1)
    share = checks.in_range("share", share, 0.0, 1.0)
    if r.ndim != 1 or len(r) % k:
        raise ValueError(f"total must be (U,) with U a multiple of uavs_per_area={k}, got shape {r.shape}")
    if k == 1:
        return np.zeros_like(r)
    mean = np.repeat(r.reshape(-1, k).mean(axis=1), k)
    return share * (mean - r)
