"""What a skill network (DSN) reads, and how one is rebuilt from its saved weights.

Two kinds of DSN, named by what they read (:data:`DSN_INPUTS`):

``local``, the paper's (section V-C): the skill's local state alone, through
an MLP with one output per atomic action. One such network flies every UAV,
but it cannot tell the airframes apart, and an action index means another
change of velocity on every airframe (5.25 m/s in a slot for Table II's
j = 1, 12.75 m/s for j = 31).

``fleet``: the UAV's velocity, its velocity step (alpha_c x slot / V_max)
and its airframe numbers, then the skill's local state,

    x = [v_x, v_y, step, airframe (F), local state]

through an outcome network (:mod:`learning.outcome`) that scores each action
by the velocity it leads to. It is the input and the network with which the
fleet's flat learner flies best (``--sharing shared-outcome``), given to a
skill: one DSN for every airframe, reading which airframe it flies.

A ``local`` DSN's weights are a plain ``nn.Sequential`` map or a one-agent
``FleetMLP.state_dict()``; a ``fleet`` DSN's are ``{"fleet": spec,
"weights": state_dict}``, the spec (:func:`fleet_dsn_spec`) holding what
rebuilds the network, since an outcome network does not save its action table.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from learning.batched import FleetMLP
from learning.outcome import OUTCOME_HEADS, outcome_network

__all__ = ["DSN_INPUTS", "FLEET_VELOCITY", "FLEET_STEP_COLUMN", "DsnFleet", "DsnInput", "fleet_dsn_spec",
           "build_fleet_dsn", "dsn_from_state", "dsn_state", "dsn_kind", "dsn_dims"]

DSN_INPUTS = ("local", "fleet")
"""What a DSN reads: the skill's local state (the paper's), or the fleet's input before it."""

FLEET_VELOCITY = slice(0, 2)
"""Where a ``fleet`` DSN's input holds the UAV's velocity (over V_max)."""
FLEET_STEP_COLUMN = 2
"""Where a ``fleet`` DSN's input holds the UAV's velocity step."""
_FLEET_HEAD = 3  # velocity (2) and step (1) before the airframe numbers


@dataclass(frozen=True, eq=False)
class DsnFleet:
    """What ``fleet`` DSNs read of the fleet besides the observation.

    Attributes:
        airframes: (U, F) each UAV's airframe numbers (``FleetSpec.airframes``).
        velocity_step: (U,) alpha_c x slot / V_max of each UAV.
        action_table: (A, 2) each action's acceleration per unit alpha_c.
    """

    airframes: np.ndarray
    velocity_step: np.ndarray
    action_table: np.ndarray

    def __post_init__(self) -> None:
        a = np.asarray(self.airframes, np.float32)
        s = np.asarray(self.velocity_step, np.float32)
        t = np.asarray(self.action_table, np.float32)
        if a.ndim != 2 or len(a) < 1 or not np.isfinite(a).all():
            raise ValueError(f"airframes must be a finite (U, F) array, got shape {a.shape}")
        if s.shape != (len(a),) or not np.isfinite(s).all() or np.any(s <= 0):
            raise ValueError(f"velocity_step must hold {len(a)} positive finite numbers, got {self.velocity_step!r}")
        if t.ndim != 2 or t.shape[1] != 2 or not np.isfinite(t).all():
            raise ValueError(f"action_table must be a finite (A, 2) array, got shape {t.shape}")
        for name, value in (("airframes", a), ("velocity_step", s), ("action_table", t)):
            object.__setattr__(self, name, value)


class DsnInput:
    """One skill's DSN input for a fleet: ``(U, D)`` observations -> ``(U, dim)``.

    Args:
        indices: the flat indices of the skill's local state in an observation row
            (:meth:`learning.skills.Skill.indices`).
        layout: the observation layout (name -> slice); ``fleet`` reads its ``velocity``.
        kind: one of :data:`DSN_INPUTS`.
        fleet: the airframes and velocity steps (``fleet`` only).
    """

    def __init__(self, indices, layout: Mapping[str, slice], kind: str = "local", fleet: DsnFleet | None = None):
        if kind not in DSN_INPUTS:
            raise ValueError(f"unknown DSN input {kind!r}; valid: {', '.join(DSN_INPUTS)}")
        self.kind, self.indices = kind, np.asarray(indices, np.int64)
        self.fleet = None
        if kind == "fleet":
            if fleet is None:
                raise ValueError("a fleet DSN reads each UAV's airframe and velocity step: give DsnFleet")
            velocity = layout.get("velocity")
            if velocity is None or len(range(velocity.stop)[velocity]) != 2:
                raise ValueError("a fleet DSN needs an observation whose 'velocity' part has two columns")
            self.fleet, self.velocity = fleet, velocity

    @property
    def dim(self) -> int:
        """Input features of the DSN."""
        extra = 0 if self.fleet is None else _FLEET_HEAD + self.fleet.airframes.shape[1]
        return len(self.indices) + extra

    def __call__(self, obs, rows=None) -> np.ndarray:
        """The DSN input of the observation rows ``obs`` (N, D), which are the fleet's ``rows`` (default all)."""
        obs = np.asarray(obs, np.float32)
        local = obs[..., self.indices]
        if self.fleet is None:
            return local
        pick = slice(None) if rows is None else rows
        step, airframes = self.fleet.velocity_step[pick], self.fleet.airframes[pick]
        if len(step) != len(obs):
            raise ValueError(f"{len(obs)} observations for {len(step)} UAVs' airframes")
        return np.concatenate([obs[:, self.velocity], step[:, None], airframes, local], axis=1)


def fleet_dsn_spec(in_dim: int, hidden: Sequence[int], outcome_head: str, action_table) -> dict:
    """What rebuilds a ``fleet`` DSN (JSON-able): its input width, hidden widths, outcome head and table."""
    if outcome_head not in OUTCOME_HEADS:
        raise ValueError(f"unknown outcome head {outcome_head!r}; valid: {', '.join(OUTCOME_HEADS)}")
    table = np.asarray(action_table, np.float64)
    return {"in_dim": int(in_dim), "hidden": [int(h) for h in hidden], "outcome_head": outcome_head,
            "action_table": table.tolist()}


def build_fleet_dsn(spec: Mapping, generator: torch.Generator | None = None) -> nn.Module:
    """A one-network ``fleet`` DSN of ``spec`` (:func:`fleet_dsn_spec`), with fresh weights."""
    table = torch.as_tensor(spec["action_table"], dtype=torch.float32)
    build = outcome_network(table, FLEET_VELOCITY, FLEET_STEP_COLUMN, head=spec["outcome_head"])
    net = build(1, int(spec["in_dim"]), len(table), tuple(spec["hidden"]), generator=generator)
    net.dsn_spec = dict(spec)
    return net


def dsn_from_state(state: Mapping) -> nn.Module:
    """A frozen one-network DSN rebuilt from its weights, its kind and shape read from them.

    ``state`` is a ``fleet`` DSN's ``{"fleet": spec, "weights": ...}``, a plain
    ``nn.Sequential`` map as ``FleetMLP.agent_state`` gives ("0.weight" (out,
    in), "0.bias", "2.weight", ...), or a one-agent ``FleetMLP.state_dict()``.
    """
    if "fleet" in state:
        net = build_fleet_dsn(state["fleet"])
        net.load_state_dict(state["weights"])
        return net.requires_grad_(False)
    if any(k.startswith("weights.") for k in state):
        n = sum(1 for k in state if k.startswith("weights."))
        shapes = [tuple(state[f"weights.{i}"].shape) for i in range(n)]
        if any(s[0] != 1 for s in shapes):
            raise ValueError(f"a DSN is one network; these weights hold {shapes[0][0]}")
        dims = [shapes[0][1]] + [s[2] for s in shapes]
        net = FleetMLP(1, dims[0], dims[-1], dims[1:-1])
        net.load_state_dict(state)
    else:
        n = sum(1 for k in state if k.endswith(".weight"))
        if n == 0:
            raise ValueError("DSN weights hold no layers")
        shapes = [tuple(state[f"{2 * i}.weight"].shape) for i in range(n)]
        dims = [shapes[0][1]] + [s[0] for s in shapes]
        net = FleetMLP(1, dims[0], dims[-1], dims[1:-1])
        net.load_agent_state(0, state)
    return net.requires_grad_(False)


def dsn_kind(net: nn.Module) -> str:
    """Which of :data:`DSN_INPUTS` a DSN reads."""
    return "fleet" if hasattr(net, "dsn_spec") else "local"


def dsn_state(net: nn.Module) -> dict:
    """A copy of a DSN's weights in the form :func:`dsn_from_state` takes."""
    weights = {k: v.detach().clone() for k, v in net.state_dict().items()}
    if dsn_kind(net) == "fleet":
        return {"fleet": dict(net.dsn_spec), "weights": weights}
    return weights


def dsn_dims(net: nn.Module) -> list[int]:
    """Input width, hidden widths and actions of a DSN."""
    if dsn_kind(net) == "fleet":
        spec = net.dsn_spec
        return [spec["in_dim"], *spec["hidden"], len(spec["action_table"])]
    return list(net.dims)
