"""The server half of :class:`~federation.strategy.FederationRuntime`, for UAVs on other machines.

In process, :meth:`FederationRuntime.exchange` checks the uploads, computes
the KL matrix on the M virtual states, lets the strategy aggregate and then
applies the targets to the fleet. On Flower the fleet is on the SuperNodes,
so the server must stop before the last step and send each node its UAVs'
targets. :class:`ServerCore` runs the runtime's own ``exchange`` with a
strategy wrapper (:class:`Deferred`) whose ``apply`` keeps the targets
instead of applying them: the checks, the KL, top-G and eq. (27) are the
runtime's code, unchanged, and the UAV side (eq. 28) runs on the nodes with
the same strategy's ``apply``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from federation.link import DEFAULT_LINK_MODE, Link, LinkDraw
from federation.strategy import FederationRuntime, FleetPolicy, Strategy
from federation.virtual_states import DEFAULT_M, DEFAULT_SAMPLER, make_sampler
from learning.batched import FleetMLP

__all__ = ["Deferred", "ServerCore"]


class Deferred(Strategy):
    """A strategy whose aggregate is ``inner``'s and whose apply only records the targets."""

    def __init__(self, inner: Strategy):
        self.inner = inner
        self.name = inner.name
        self.targets: dict[int, np.ndarray] = {}

    def aggregate(self, copies, receivers, kl):
        return self.inner.aggregate(copies, receivers, kl)

    def apply(self, fleet, targets):
        self.targets = {int(j): np.asarray(t, np.float32).copy() for j, t in targets.items()}
        return {}

    def config(self) -> dict:
        return self.inner.config()


class ServerCore:
    """The federation server of U UAVs whose parameters arrive as uploads.

    Args:
        strategy: the strategy (FedAvg, DFRL, ...); only its aggregate runs here.
        n_uavs: U.
        link_success: V, the link model's success probability (section V-F).
        link_seed: seeds the link's outcomes.
        sampler: virtual-state sampler name (``box``, the default, or ``recent``).
        n_states: M.
        max_norm: the upload norm bound.
        seed: seeds the virtual states.
        link_mode: ``exchange`` (one draw per UAV and round for its upload and
            download) or ``separate`` (:class:`~federation.link.Link`).

    The runtime (and its sampler, which needs the observation box) is built
    at the first :meth:`serve`, when the nodes have said what they hold.
    """

    def __init__(self, strategy: Strategy, n_uavs: int, link_success: float = 1.0, link_seed: int = 0,
                 sampler: str = DEFAULT_SAMPLER, n_states: int = DEFAULT_M, max_norm: float = 1e3, seed: int = 0,
                 link_mode: str = DEFAULT_LINK_MODE):
        self.deferred = Deferred(strategy)
        self.link = Link(n_uavs, link_success, link_seed, mode=link_mode)
        self.sampler_name, self.n_states, self.max_norm, self.seed = sampler, int(n_states), float(max_norm), seed
        self.n_uavs = int(n_uavs)
        self.runtime: FederationRuntime | None = None
        self.template: FleetMLP | None = None

    def draw(self) -> LinkDraw:
        """This round's link outcomes (the same stream the in-process runtime draws)."""
        return self.link.draw()

    def _build(self, dims, low, high) -> None:
        sampler = make_sampler(self.sampler_name, low, high)
        self.runtime = FederationRuntime(self.deferred, self.link, sampler, self.n_states, self.max_norm, self.seed)
        self.template = FleetMLP(self.n_uavs, dims[0], dims[-1], dims[1:-1], generator=torch.Generator())

    def serve(self, uploads: Mapping[int, np.ndarray], download: np.ndarray, dims, low, high,
              states=None) -> tuple[dict[int, np.ndarray], dict]:
        """One round's server work.

        Args:
            uploads: UAV -> (P,) vector for every upload that arrived.
            download: (U,) bool, the link's download outcomes (in ``exchange`` mode
                the upload outcomes themselves).
            dims: the federated network's layer sizes (in, hidden..., out).
            low, high: the observation box (virtual states).
            states: optional UAV -> (n, D) uploaded states.

        Returns:
            (targets UAV -> (P,), the runtime's round statistics).
        """
        if self.runtime is None:
            self._build(tuple(int(d) for d in dims), low, high)
        self.deferred.targets = {}
        stats = self.runtime.exchange(FleetPolicy(actor=self.template), dict(uploads), np.asarray(download, bool),
                                      states)
        return dict(self.deferred.targets), stats

    @property
    def last_kl(self) -> np.ndarray:
        return self.runtime.last_kl if self.runtime is not None else np.full((self.n_uavs, self.n_uavs), np.nan)
