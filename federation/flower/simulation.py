"""Flower's simulation engine with its clients run in this process.

:func:`flwr.simulation.run_simulation` drives the ServerApp and the virtual
SuperNodes through Flower's own LinkState, Grid and message routing, and
hands each message to a backend that runs the ClientApp. Flower 1.42 ships
only a Ray backend (``flwr[simulation]``, Ray 2.55: some 200 MB, and seconds
of start-up per run). :class:`InlineBackend` implements Flower's
``Backend`` interface in this process instead; :func:`simulate` installs
it for one run. Everything else is Flower's engine unchanged: the messages
still go through its LinkState and object store, so what a ClientApp
receives is rebuilt from Flower's serialised bytes, as on a SuperNode.

flwr 1.42 loads its backend from a fixed module path; :func:`simulate`
puts a stand-in module there for the duration of the run (the flwr pin in
pyproject.toml keeps that path valid; tests/test_flower.py fails if it moves).
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import types

from flwr.clientapp import ClientApp
from flwr.server.superlink.fleet.vce.backend import Backend
from flwr.serverapp import ServerApp
from flwr.simulation import run_simulation

__all__ = ["InlineBackend", "simulate"]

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
