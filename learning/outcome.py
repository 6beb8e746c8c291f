"""Networks that score each atomic action by the velocity it leads to.

An atomic action is an acceleration in units of the UAV's alpha_c (eq. (4)),
so the same action index means a change of 5.25 m/s in one slot for Table
II's j = 1 and 12.75 m/s for j = 31. A network with one output per action
index must learn, airframe by airframe, what each index does, and on an
airframe it never flew it has to extrapolate that. The manual route does not:
it takes the action whose next velocity (eqs. (4)-(5)) is closest to the one
it wants. :class:`FleetOutcomeMLP` gives a learner the same view: the state
goes through the hidden layers once, and one more layer, narrower, reads
with it, action by action, the next velocity that action gives:

    h(s)      = relu(MLP(s))                              (the usual hidden layers)
    v'_a      = clip(v + table[a] * step, |v'| <= 1)      (eqs. (4)-(5), in units of V_max)
    z_a       = relu(W_s h(s) + W_v f(v'_a) + b),  f(v') = (v'_x, v'_y, |v'|)
    out(s, a) = w . z_a + c

``step`` is alpha_c x slot / V_max, the velocity one full-thrust slot adds,
read from an input column; v is the observed velocity (over V_max). The
action index enters only through v'_a, so two airframes with the same
reachable velocities are scored alike. Everything else about the airframe
(its power curve) still comes from the airframe numbers in the input.

:class:`FleetLegendreOutcomeMLP` is the same idea with the action's outcome
entering linearly: the hidden layers end in K weights, and an action's score
is their sum against K fixed functions of its next velocity,

    out(s, a) = sum_k w_k(s) phi_k(v'_a),   phi = P_m(v'_x) P_n(v'_y), m + n <= degree

(Legendre polynomials, orthogonal on [-1, 1]^2, which holds the unit disc).
For one airframe this is the index network's last layer seen through a fixed
(A, K) matrix, so it learns like that network; across airframes the matrix
follows alpha_c, and a larger airframe's next velocities are points of the
disc the fleet has already flown through.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from learning.batched import FleetMLP

__all__ = ["OUTCOME_FEATURES", "OUTCOME_WIDTH", "DEFAULT_OUTCOME_HEAD", "OUTCOME_HEADS", "LEGENDRE_DEGREE",
           "next_velocity_features",
           "legendre_features", "FleetOutcomeMLP", "FleetLegendreOutcomeMLP", "outcome_network"]

OUTCOME_FEATURES = 3
"""f(v'): the next velocity's two components and its norm."""

OUTCOME_WIDTH = 64
"""Width of the layer that reads the state with each action's next velocity. It is evaluated once per
action (17 times a state), so it is kept narrower than the hidden layers."""

DEFAULT_OUTCOME_HEAD = "mlp"
"""The outcome head of a config that names none, and the only one modes other than shared-outcome take."""

OUTCOME_HEADS = (DEFAULT_OUTCOME_HEAD, "legendre")
"""How an outcome network reads each action's next velocity: :class:`FleetOutcomeMLP` or
:class:`FleetLegendreOutcomeMLP`."""

LEGENDRE_DEGREE = 5
"""Highest total degree m + n of :class:`FleetLegendreOutcomeMLP`'s basis: 21 functions, more than the
17 actions, so that on one airframe it can tell every pair of distinct next velocities apart."""


def next_velocity_features(velocity: Tensor, step: Tensor, table: Tensor) -> Tensor:
    """f(v'_a) for every action: (..., 2) velocities over V_max, (...,) steps, (A, 2) table -> (..., A, 3).

    v'_a = v + table[a] * step, scaled back onto the unit disc when longer than 1 (eq. (5) with V_max = 1).
    """
    return torch.cat(_next_velocities(velocity, step, table), dim=-1)


def _next_velocities(velocity: Tensor, step: Tensor, table: Tensor) -> tuple[Tensor, Tensor]:
    """(v'_a (..., A, 2), |v'_a| (..., A, 1)) of :func:`next_velocity_features`, apart."""
    v_next = velocity.unsqueeze(-2) + table * step[..., None, None]
    norm = v_next.norm(dim=-1, keepdim=True)
    scale = torch.where(norm > 1.0, 1.0 / norm.clamp_min(1e-12), torch.ones_like(norm))
    return v_next * scale, norm * scale


def legendre_features(points: Tensor, degree: int = LEGENDRE_DEGREE) -> Tensor:
    """(..., 2) points of [-1, 1]^2 -> (..., K) the products P_m(x) P_n(y), m + n <= ``degree``, ordered by m
    then n; K = (degree + 1)(degree + 2) / 2."""
    def legendre(t: Tensor) -> list[Tensor]:
        p = [torch.ones_like(t), t]
        for n in range(1, degree):  # Bonnet: (n + 1) P_{n+1} = (2n + 1) t P_n - n P_{n-1}
            p.append(((2 * n + 1) * t * p[n] - n * p[n - 1]) / (n + 1))
        return p[:degree + 1]

    px, py = legendre(points[..., 0]), legendre(points[..., 1])
    return torch.stack([px[m] * py[n] for m in range(degree + 1) for n in range(degree + 1 - m)], dim=-1)


class _OutcomeNetwork(nn.Module):
    """What both outcome networks share: their checked arguments, the action table, and each action's
    next velocity read from an input row."""

    def __init__(self, n_agents: int, in_dim: int, action_table, velocity: slice, step_column: int, hidden):
        super().__init__()
        hidden = tuple(int(h) for h in hidden)
        table = torch.as_tensor(action_table, dtype=torch.float32)
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden must hold positive widths, one layer at least; got {hidden!r}")
        if table.ndim != 2 or table.shape[1] != 2 or table.shape[0] < 1:
            raise ValueError(f"action_table must be (A, 2), got {tuple(table.shape)}")
        cols = range(int(in_dim))
        if not isinstance(velocity, slice) or len(cols[velocity]) != 2 or int(step_column) not in cols \
                or int(step_column) in cols[velocity]:
            raise ValueError(f"velocity must be a slice of two input columns and step_column another column "
                             f"of the {in_dim} inputs; got {velocity!r} and {step_column!r}")
        self.n_agents, self.in_dim, self.n_actions = int(n_agents), int(in_dim), int(table.shape[0])
        self.velocity, self.step_column, self.hidden = velocity, int(step_column), hidden
        # Not saved with the weights: the env gives it exactly, and a float16 export would round it.
        self.register_buffer("table", table, persistent=False)

    def features(self, x: Tensor) -> Tensor:
        """What the network reads of each action's outcome for the rows of x (N, B, in_dim): a function of
        the rows' velocity and step alone, so that a caller scoring the same rows with several networks
        of one action table (an actor and its critics) computes it once and passes it to each forward."""
        raise NotImplementedError

    def _features_of(self, x: Tensor, features: Tensor | None) -> Tensor:
        if features is None:
            return self.features(x)
        if features.shape[:2] != x.shape[:2]:
            raise ValueError(f"features {tuple(features.shape)} are not those of rows {tuple(x.shape)}")
        return features

    def next_velocities(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Every action's v'_a (N, B, A, 2) and |v'_a| (N, B, A, 1) for the rows of x (N, B, in_dim)."""
        if x.dim() != 3 or x.shape[0] != self.n_agents or x.shape[2] != self.in_dim:
            raise ValueError(f"input must be (n_agents={self.n_agents}, B, {self.in_dim}), got {tuple(x.shape)}")
        return _next_velocities(x[..., self.velocity].float(), x[..., self.step_column].float(), self.table)


class FleetOutcomeMLP(_OutcomeNetwork):
    """N networks (U, B, in_dim) -> (U, B, A), each action scored through the velocity it leads to.

    Args:
        n_agents: N, networks stacked on the leading axis (as :class:`~learning.batched.FleetMLP`).
        in_dim: input features per row; the row holds the velocity at ``velocity`` and the step
            (alpha_c x slot / V_max) at column ``step_column``.
        action_table: (A, 2) acceleration of each action per unit alpha_c.
        velocity: the slice of an input row holding the velocity over V_max.
        step_column: the input column holding the step.
        hidden: the hidden widths the state goes through (at least one), before the outcome layer.
        generator: seeds the initial weights (drawn like ``torch.nn.Linear``).
    """

    def __init__(self, n_agents: int, in_dim: int, action_table, velocity: slice, step_column: int,
                 hidden: Sequence[int] = (256, 256), generator: torch.Generator | None = None):
        super().__init__(n_agents, in_dim, action_table, velocity, step_column, hidden)
        hidden = self.hidden
        self.trunk = FleetMLP(n_agents, in_dim, hidden[-1], hidden[:-1], generator)
        self.fuse = FleetMLP(n_agents, hidden[-1], OUTCOME_WIDTH, (), generator)
        bound = 1.0 / math.sqrt(hidden[-1] + OUTCOME_FEATURES)
        self.outcome_weight = nn.Parameter(
            torch.empty(n_agents, OUTCOME_FEATURES, OUTCOME_WIDTH).uniform_(-bound, bound, generator=generator))
        self.head = FleetMLP(n_agents, OUTCOME_WIDTH, 1, (), generator)

    def features(self, x: Tensor) -> Tensor:
        """f(v'_a) of every action, (N, B, A, 3), for the rows of x (N, B, in_dim)."""
        return torch.cat(self.next_velocities(x), dim=-1)

    def forward(self, x: Tensor, features: Tensor | None = None) -> Tensor:
        """(N, B, in_dim) -> (N, B, A): network n's rows through network n, one score per action
        (``features``: :meth:`features` of x, when the caller has them)."""
        f = self._features_of(x, features)                                 # f(v'_a), (N, B, A, 3)
        n, b = x.shape[:2]
        s = self.fuse(self.trunk(x).relu())                                  # (N, B, K): W_s h(s) + b
        v = torch.bmm(f.reshape(n, -1, OUTCOME_FEATURES).to(s.dtype), self.outcome_weight.to(s.dtype))
        z = (s.unsqueeze(2) + v.view(n, b, self.n_actions, OUTCOME_WIDTH)).relu()
        return self.head(z.view(n, b * self.n_actions, OUTCOME_WIDTH)).view(n, b, self.n_actions)


class FleetLegendreOutcomeMLP(_OutcomeNetwork):
    """N networks (U, B, in_dim) -> (U, B, A), each action's score linear in Legendre polynomials of the
    velocity it leads to, weighted by the state (the module docstring's second form).

    Args: those of :class:`FleetOutcomeMLP`; ``hidden`` are all the hidden layers, the last one followed by
    the linear layer to the K weights.
    """

    def __init__(self, n_agents: int, in_dim: int, action_table, velocity: slice, step_column: int,
                 hidden: Sequence[int] = (256, 256), generator: torch.Generator | None = None):
        super().__init__(n_agents, in_dim, action_table, velocity, step_column, hidden)
        self.n_basis = (LEGENDRE_DEGREE + 1) * (LEGENDRE_DEGREE + 2) // 2
        self.trunk = FleetMLP(n_agents, in_dim, self.n_basis, self.hidden, generator)

    def features(self, x: Tensor) -> Tensor:
        """phi(v'_a) of every action, (N, B, A, K), for the rows of x (N, B, in_dim)."""
        return legendre_features(self.next_velocities(x)[0])

    def forward(self, x: Tensor, features: Tensor | None = None) -> Tensor:
        """(N, B, in_dim) -> (N, B, A): network n's rows through network n, one score per action
        (``features``: :meth:`features` of x, when the caller has them)."""
        phi = self._features_of(x, features)                                 # (N, B, A, K)
        w = self.trunk(x)                                                    # (N, B, K)
        return torch.matmul(phi.to(w.dtype), w.unsqueeze(-1)).squeeze(-1)


def outcome_network(table, velocity: slice, step_column: int, head: str = DEFAULT_OUTCOME_HEAD):
    """A ``network`` factory for :class:`~learning.sac.FleetDiscreteSAC`: its actor and critics as
    outcome networks over ``table`` (``head``: one of :data:`OUTCOME_HEADS`), reading the velocity at
    ``velocity`` and the step at ``step_column``."""
    if head not in OUTCOME_HEADS:
        raise ValueError(f"unknown outcome head {head!r}; valid: {', '.join(OUTCOME_HEADS)}")
    kind = {"mlp": FleetOutcomeMLP, "legendre": FleetLegendreOutcomeMLP}[head]

    def build(n_nets: int, in_dim: int, n_actions: int, hidden, generator=None) -> nn.Module:
        net = kind(n_nets, in_dim, table, velocity, step_column, hidden, generator)
        if net.n_actions != n_actions:
            raise ValueError(f"the action table has {net.n_actions} actions, the agent {n_actions}")
        return net
    return build
