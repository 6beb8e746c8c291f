"""What the training loop, the federation and the experiments need of an agent, as protocols.

:class:`FleetAgent` is every agent's; the others are roles an agent declares by
subclassing them (``class SacAgent(_FlatAgent, SacDecisionAgent)``), so that
the loop and the federation ask ``isinstance`` instead of probing attributes.
:class:`MeasuredEnv` is what an env offers besides Gymnasium's API.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from learning.replay import FleetReplay
    from learning.sac import FleetDiscreteSAC


@runtime_checkable
class FleetAgent(Protocol):
    """What scripts/train.py drives: one object acting and learning for the whole fleet."""

    name: str

    def reset(self, obs: np.ndarray) -> None:
        """Episode start, with the first observations (U, D)."""

    def act(self, obs: np.ndarray, greedy: bool = False) -> np.ndarray:
        """(U,) atomic actions for observations (U, D)."""

    def observe(self, obs, action, reward, next_obs, terminated, truncated, info) -> dict[str, float]:
        """Store the slot's transitions and learn; returns the update's losses (empty before warm-up)."""

    def state_dict(self) -> dict:
        """Everything an exact resume needs: nets, optimisers, replay, RNGs."""

    def load_state_dict(self, d: Mapping) -> None: ...

    def policy_state(self) -> dict:
        """Only what greedy acting needs (a shipped model): no replay, optimiser or critics."""

    def load_policy_state(self, d: Mapping) -> None: ...

    def config(self) -> dict:
        """JSON-able resolved hyperparameters, with what rebuilding it from a checkpoint reads: ``sharing``
        (how its networks are shared, ``shared`` for one policy of the fleet; absent: a network set per UAV)
        and, where it learns from n-step returns, ``n_step``."""


# The roles an agent may take besides FleetAgent's, each declared by subclassing (so that the loop,
# the federation and the experiments ask isinstance, never whether an attribute happens to exist).
@runtime_checkable
class SacDecisionAgent(FleetAgent, Protocol):
    """An agent that decides with one discrete SAC over the fleet (SHDRLN's SPN over skills, flat SAC over
    atomic actions): what federation shares and what the experiments' KL and policy swaps read."""

    def decision_sac(self) -> FleetDiscreteSAC:
        """The discrete SAC whose actor picks the fleet's decisions."""

    def decision_replay(self) -> FleetReplay:
        """The replay its updates sample (the virtual states of DFRL come from it)."""

    def replace_decision_sac(self, sac) -> None:
        """Decide with ``sac`` from now on (an object with the same ``act``/``probs``: a swapped actor)."""


@runtime_checkable
class SelfCollectingAgent(FleetAgent, Protocol):
    """An agent that trains an episode through its own collection loop (Stable-Baselines3's), reporting each
    slot back, instead of being driven slot by slot through act and observe."""

    def run_episode(self, env, seed: int, on_slot=None) -> tuple[dict | None, dict[str, float]]:
        """Train one episode from reset(seed); the env's metrics (None: the caller reads them) and the
        episode's update statistics."""


@runtime_checkable
class SteppedAgent(FleetAgent, Protocol):
    """An agent that must see every slot even to act (SHDRLN advances its skills in observe): a
    greedy evaluation feeds it with ``training`` off, so that it stores and learns nothing."""

    training: bool


@runtime_checkable
class SkillAgent(SteppedAgent, Protocol):
    """An agent whose decisions start skills that run for several slots (SHDRLN): its decision network
    chooses only for the UAVs without a running skill (what the experiments' KL states keep)."""

    active: np.ndarray
    """(U,) bool: the UAVs whose skill runs on (they do not choose at the next ``act``)."""


# What the agents need of an env besides Gymnasium's vector API.
@runtime_checkable
class MeasuredEnv(Protocol):
    """A fleet env that reports its episode's figures (mjsim's FleetEnv; learning never imports mjsim to
    name it, so it is matched by this method)."""

    def metrics(self) -> dict:
        """The episode so far: the fleet's eta, W_T and c_T and the per-UAV figures."""
