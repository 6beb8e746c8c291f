"""When a fleet agent learns: every ``train_freq`` slots, ``gradient_steps`` updates (Stable-Baselines3's names).

The paper's schedule is one update per slot (1, 1). Slots are counted once
the replay is warm, so the first update comes at the first warm slot
whatever ``train_freq`` is.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["UpdateSchedule"]


@dataclass(frozen=True)
class UpdateSchedule:
    """Updates every ``train_freq`` warm slots, ``gradient_steps`` at a time."""

    train_freq: int = 1
    """Warm slots between two rounds of updates."""
    gradient_steps: int = 1
    """Gradient steps per round (each on a fresh batch)."""

    def __post_init__(self):
        for name in ("train_freq", "gradient_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")

    def updates_at(self, warm_slot: int) -> int:
        """Gradient steps due at warm slot ``warm_slot`` (0 for the first warm slot)."""
        return self.gradient_steps if warm_slot % self.train_freq == 0 else 0

    def round(self, warm_slot: int, step) -> dict[str, float]:
        """The gradient steps due at ``warm_slot``, each ``step()`` (one update returning its statistics);
        returns their mean statistics (empty when none is due)."""
        return mean_stats([step() for _ in range(self.updates_at(warm_slot))])

    @property
    def is_default(self) -> bool:
        return self.train_freq == 1 and self.gradient_steps == 1

    def as_dict(self) -> dict:
        return {"train_freq": int(self.train_freq), "gradient_steps": int(self.gradient_steps)}


def mean_stats(steps: list[dict[str, float]]) -> dict[str, float]:
    """The mean of each statistic over a round's gradient steps (empty for none)."""
    if not steps:
        return {}
    return {k: sum(s[k] for s in steps) / len(steps) for k in steps[0]}
