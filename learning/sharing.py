"""How a fleet's UAVs share networks: one network per UAV (the paper's), or one for the whole fleet.

``independent``: UAV j has its own networks and its own replay ring; this is
Algorithm 1 and what federation (FedAvg, DFRL) averages between.

``shared``: one network flies every UAV and one replay ring holds every
UAV's transitions, so each update learns from the whole fleet's experience.
The UAVs differ in their airframes (Table II), so the shared network's
input is the UAV's observation followed by its airframe numbers
(:class:`AirframeInput`), normalised by the environment; a network that
reads the airframe rather than a UAV index can fly an airframe it never
trained with.

``shared-blind``: ``shared`` with the airframe numbers held at zero, so the
same network, with the same initial weights, cannot tell the airframes apart:
the ablation that says what reading the airframe is worth.

``shared-speed``: ``shared`` with one more input, the UAV's speed over its own
least-energy speed V_me (eq. (7)'s minimum of energy per metre). Flying at
V_max costs 1.01 x the least energy per metre for Table II's j = 1 and
1.22 x for j = 31, so the speed a UAV should fly at falls with j; read in
units of V_me, one behaviour ("cruise near V_me") is the same input for
every airframe, including airframes the network never flew.

``shared-outcome``: ``shared`` with one more input, the velocity one
full-thrust slot adds (alpha_c x slot / V_max), which the SAC networks
(:class:`~learning.outcome.FleetOutcomeMLP`) use to score each action by the
velocity it leads to rather than by its index: an action's index means a
different change of velocity on every airframe, its outcome does not.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SHARING", "SPEED_SHARING", "OUTCOME_SHARING", "FIXED_COLUMN_SHARING", "FIXED_COLUMN_REASON",
           "DEFAULT_SHARING", "check_sharing", "is_shared", "AirframeInput"]

#: The mode whose input also holds the speed over the least-energy speed.
SPEED_SHARING = "shared-speed"
#: The mode whose networks score actions by the velocity they lead to.
OUTCOME_SHARING = "shared-outcome"
SHARING = ("independent", "shared", "shared-blind", SPEED_SHARING, OUTCOME_SHARING)
#: The modes whose extra input column is fixed per UAV when the agent is built (no new airframes).
FIXED_COLUMN_SHARING = (SPEED_SHARING, OUTCOME_SHARING)
FIXED_COLUMN_REASON = ("its extra input (each UAV's least-energy speed, or its velocity step) is fixed per UAV "
                       "when the agent is built")
"""Why a :data:`FIXED_COLUMN_SHARING` network takes no new airframes."""
DEFAULT_SHARING = "independent"


def check_sharing(mode: str) -> str:
    """``mode`` if it is one of :data:`SHARING`; ValueError listing them otherwise."""
    if mode not in SHARING:
        raise ValueError(f"unknown sharing {mode!r}; valid: {', '.join(SHARING)}")
    return mode


def is_shared(mode: str) -> bool:
    """Whether ``mode`` flies the fleet with one network (every mode but ``independent``)."""
    return check_sharing(mode) != "independent"


class AirframeInput:
    """A fleet's network input: observations (U, D), with each UAV's airframe row appended when shared.

    Args:
        sharing: ``independent`` (the input is the observation), ``shared``, ``shared-blind``
            (the airframe columns appended as zeros), ``shared-speed`` (one more column:
            |velocity| x ``speed_scale``) or ``shared-outcome`` (one more column: ``velocity_step``).
        airframes: (U, F) airframe numbers, one row per UAV; needed when shared.
        n_uavs: U, checked against the airframes' rows when given.
        velocity: the observation's velocity part (a slice of a row); needed by ``shared-speed``.
        speed_scale: (U,) V_max / V_me, which turns the observed velocity (over V_max) into units of
            the UAV's least-energy speed; needed by ``shared-speed``.
        velocity_step: (U,) alpha_c x slot / V_max, the velocity (over V_max) one full-thrust slot adds;
            needed by ``shared-outcome``.
    """

    def __init__(self, sharing: str, airframes=None, n_uavs: int | None = None, velocity: slice | None = None,
                 speed_scale=None, velocity_step=None):
        self.airframes = None
        self.sharing = sharing
        self.velocity, self.speed_scale, self.velocity_step = None, None, None
        if is_shared(sharing):
            if airframes is None:
                raise ValueError("a shared network needs the UAVs' airframe numbers (airframes (U, F))")
            self.airframes = self._checked(airframes, n_uavs)
        if sharing == SPEED_SHARING:
            if not isinstance(velocity, slice) or speed_scale is None:
                raise ValueError("shared-speed needs the observation's velocity slice and each UAV's "
                                 "speed_scale (V_max / V_me)")
            self.velocity = velocity
            self.speed_scale = self._per_uav(speed_scale, "speed_scale must be")
        if sharing == OUTCOME_SHARING:
            self.velocity_step = self._per_uav(
                velocity_step, "shared-outcome needs each UAV's velocity step (alpha_c x slot / V_max):")

    def _per_uav(self, values, problem: str) -> np.ndarray:
        """``values`` as (U,) float32 positive finite numbers, one per airframe row; ValueError opening with
        ``problem`` otherwise."""
        a = np.asarray(np.nan if values is None else values, np.float32)
        if a.shape != (len(self.airframes),) or not np.isfinite(a).all() or np.any(a <= 0):
            raise ValueError(f"{problem} {len(self.airframes)} positive finite numbers, got {values!r}")
        return a

    def _checked(self, airframes, n_uavs) -> np.ndarray:
        a = np.asarray(airframes, np.float32)
        if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1 or not np.isfinite(a).all():
            raise ValueError(f"airframes must be a finite (U, F) array, got shape {a.shape}")
        if n_uavs is not None and len(a) != int(n_uavs):
            raise ValueError(f"airframes has {len(a)} rows for {n_uavs} UAVs")
        return np.zeros_like(a) if self.sharing == "shared-blind" else a

    def set_airframes(self, airframes) -> None:
        """Fly the next slots with other airframes of the same shape (U, F): a fleet whose airframes
        change between episodes. Refused when independent (each network is its own UAV's)."""
        if self.airframes is None:
            raise ValueError("independent networks belong to their UAVs; only a shared network takes new airframes")
        if self.sharing in FIXED_COLUMN_SHARING:
            raise ValueError(f"{self.sharing} takes no new airframes: {FIXED_COLUMN_REASON}")
        a = np.asarray(airframes)
        if a.shape != self.airframes.shape:
            raise ValueError(f"airframes must keep the shape {self.airframes.shape}, got {a.shape}")
        self.airframes = self._checked(a, None)

    @property
    def shared(self) -> bool:
        return self.airframes is not None

    @property
    def extra_dim(self) -> int:
        """F, the features appended to every observation (0 when independent; F + 1 with the speed or the
        velocity step)."""
        if self.airframes is None:
            return 0
        return int(self.airframes.shape[1]) + (self.sharing in FIXED_COLUMN_SHARING)

    def n_networks(self, n_uavs: int) -> int:
        """Networks the fleet holds: one per UAV, or one."""
        return 1 if self.shared else int(n_uavs)

    def __call__(self, obs) -> np.ndarray:
        """(U, D) -> (U, D + F)."""
        obs = np.asarray(obs, np.float32)
        if self.airframes is None:
            return obs
        if obs.shape[0] != self.airframes.shape[0]:
            raise ValueError(f"{obs.shape[0]} observations for a fleet of {self.airframes.shape[0]} airframes")
        parts = [obs, self.airframes]
        if self.speed_scale is not None:
            parts.append((np.linalg.norm(obs[:, self.velocity], axis=1) * self.speed_scale)[:, None])
        if self.velocity_step is not None:
            parts.append(self.velocity_step[:, None])
        return np.concatenate(parts, axis=1)
