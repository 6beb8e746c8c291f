"""Runs in this process: Flower's simulation engine, and the in-process reference a Flower run must equal.

:func:`flwr.simulation.run_simulation` drives the ServerApp and the virtual
SuperNodes through Flower's own LinkState, Grid and message routing, and
hands each message to a backend that runs the ClientApp. Flower 1.42 ships
only a Ray backend (``flwr[simulation]``, heavy to install and to start;
docs/flower.md). :class:`InlineBackend` implements Flower's
``Backend`` interface in this process instead; :func:`simulate` installs
it for one run. Everything else is Flower's engine unchanged: the messages
still go through its LinkState and object store, so what a ClientApp
receives is rebuilt from Flower's serialised bytes, as on a SuperNode.

flwr 1.42 loads its backend from a fixed module path; :func:`simulate`
puts a stand-in module there for the duration of the run (the flwr pin in
pyproject.toml keeps that path valid; tests/test_flower.py fails if it moves).

:func:`simulate_run` runs a :class:`~federation.flower.server_app.FlowerSettings`
run on the engine, :func:`inprocess_reference` the same nodes and rounds on
:class:`~federation.strategy.FederationRuntime`
(:func:`~federation.flower.node.run_inprocess`); both take the node factory
(``factory(node, n_nodes, config) -> NodeTrainer``) from the caller.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
import types
from collections.abc import Mapping

import numpy as np
from flwr.clientapp import ClientApp
from flwr.server.superlink.fleet.vce.backend import Backend
from flwr.serverapp import ServerApp
from flwr.simulation import run_simulation

from federation.flower.client_app import NodeFactory, make_client_app
from federation.flower.node import run_inprocess
from federation.flower.server_app import FlowerResult, FlowerSettings, make_server_app
from federation.link import Link
from federation.strategy import FederationRuntime
from federation.virtual_states import make_sampler

__all__ = ["InlineBackend", "simulate", "simulate_run", "inprocess_reference"]

_RAY_BACKEND = "flwr.server.superlink.fleet.vce.backend.raybackend"
_LOCK = threading.Lock()


class InlineBackend(Backend):
    """Runs the ClientApp in the calling process, one message at a time."""

    def __init__(self, backend_config=None):
        super().__init__(backend_config or {})
        self.app_fn = None

    def build(self, app_fn) -> None:
        self.app_fn = app_fn

    @property
    def num_workers(self) -> int:
        return 1

    def is_worker_idle(self) -> bool:
        return True

    def terminate(self) -> None:
        pass

    def process_message(self, message, context):
        return self.app_fn()(message=message, context=context), context


@contextlib.contextmanager
def _inline_backend():
    stand_in = types.ModuleType(_RAY_BACKEND)
    stand_in.RayBackend = InlineBackend
    with _LOCK:
        saved = sys.modules.get(_RAY_BACKEND)
        sys.modules[_RAY_BACKEND] = stand_in
        try:
            yield
        finally:
            if saved is None:
                sys.modules.pop(_RAY_BACKEND, None)
            else:
                sys.modules[_RAY_BACKEND] = saved


def simulate(server_app: ServerApp, client_app: ClientApp, n_nodes: int, verbose: bool = False) -> None:
    """Run ``server_app`` against ``n_nodes`` virtual SuperNodes of ``client_app`` on Flower's simulation engine."""
    if not verbose:
        logging.getLogger("flwr").setLevel(logging.WARNING)
    with _inline_backend():
        run_simulation(server_app=server_app, client_app=client_app, num_supernodes=int(n_nodes),
                       backend_name="inline", verbose_logging=verbose)


def simulate_run(s: FlowerSettings, factory: NodeFactory, mods: list | None = None) -> tuple[FlowerResult, float]:
    """The run ``s`` on Flower's simulation engine with nodes from ``factory`` (``mods``: client mods
    around every message of every node): (result, seconds)."""
    result = FlowerResult()
    t0 = time.perf_counter()
    simulate(make_server_app(s, result), make_client_app(factory, mods=mods), s.n_nodes)
    return result, time.perf_counter() - t0


def inprocess_reference(s: FlowerSettings, factory: NodeFactory,
                        dead: Mapping[int, int] | None = None) -> tuple[np.ndarray, list[dict], float]:
    """The nodes and rounds of ``s`` on the in-process runtime (``dead``: node -> the round it is gone
    from, :func:`~federation.flower.node.run_inprocess`): (final (U, P), per-round stats, seconds)."""
    nodes = [factory(k, s.n_nodes, s.node_config()) for k in range(s.n_nodes)]
    box = nodes[0].env.single_observation_space
    runtime = FederationRuntime(s.make_strategy(), Link(s.n_uavs, s.link_success, s.link_seed, mode=s.link_mode),
                                make_sampler(s.sampler, box.low, box.high), s.M, s.max_norm, s.seed)
    t0 = time.perf_counter()
    stats = run_inprocess(nodes, runtime, s.rounds, upload_states=s.upload_states, dead=dead)
    seconds = time.perf_counter() - t0
    final = np.zeros((s.n_uavs, nodes[0].actor.n_params), np.float32)
    for n in nodes:
        final[list(n.uavs)] = n.vectors()
    return final, stats, seconds
