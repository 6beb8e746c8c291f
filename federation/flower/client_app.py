"""The Flower ClientApp: one SuperNode's UAVs (a :class:`~federation.flower.node.NodeTrainer`).

Message types (see :mod:`federation.flower.server_app`):

- ``train``: first apply the targets it carries, if any (the previous
  round's, ``apply-round``, for some of the node's UAVs; the strategy's UAV
  side, eq. 28 for DFRL), then run the round's local episodes; reply with
  the node's UAVs (``uavs``), the network's layer sizes, the observation
  box, and the vectors (and recent states) of the UAVs whose upload
  succeeds.
- ``query``: apply the targets it carries (the last round's), then reply
  with every UAV's current vector (the end-of-run check).

The node is built by ``node_factory(node, n_nodes, config)`` on the first
message (``node`` = the SuperNode's ``partition-id``); ``federation`` never
builds an env itself. :data:`app`, the app's ``clientapp`` component
(scripts/flower_app/pyproject.toml), takes the factory from the run config:
``node-factory = "module:attribute"`` names a callable that turns the run
config into a node factory (``skyfed_nodes:from_run_config``, in the app's
folder); :func:`make_client_app` takes one directly (the simulation engine,
tests).

Flower runs a deployment's ClientApp in a fresh process per message, so a
node's state (agent, replay, optimisers, RNGs) is kept in a checkpoint in
the SuperNode's ``state-dir`` (node config) between messages; without one
(the simulation engine, one process) it stays in memory.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Mapping

import numpy as np
from flwr.app import Context, Message
from flwr.clientapp import ClientApp

from federation.flower.node import NodeTrainer
from federation.flower.records import pack, unpack
from federation.flower.server_app import node_strategy
from learning.checkpoint import CONTENT_VERSION, CheckpointError, load_checkpoint, save_checkpoint

__all__ = ["NodeStore", "load_ref", "load_factory", "make_client_app", "app"]

NodeFactory = Callable[[int, int, dict], NodeTrainer]


def load_ref(ref: str):
    """The object ``"module:attribute"`` names (the module imported), as Flower reads its components."""
    module, _, attribute = str(ref).partition(":")
    if not module or not attribute:
        raise ValueError(f'expected "module:attribute", got {ref!r}')
    target = importlib.import_module(module)
    for name in attribute.split("."):
        target = getattr(target, name)
    return target


def load_factory(run_config: Mapping) -> NodeFactory:
    """The node factory a run config names: ``node-factory = "module:attribute"``, a callable
    of the run config that returns ``factory(node, n_nodes, config) -> NodeTrainer``."""
    return load_ref(run_config.get("node-factory", ""))(run_config)


class NodeStore:
    """Where a node lives between messages: in memory, and in ``state-dir`` when the node config names one.
    Without a factory, each run's comes from its run config (:func:`load_factory`)."""

    def __init__(self, factory: NodeFactory | None = None):
        self.factory = factory
        self.factories: dict[int, NodeFactory] = {}
        self.live: dict[tuple[int, int], NodeTrainer] = {}

    def _factory(self, context: Context) -> NodeFactory:
        if self.factory is not None:
            return self.factory
        run = int(context.run_id)
        if run not in self.factories:
            self.factories[run] = load_factory(context.run_config)
        return self.factories[run]

    @staticmethod
    def _where(context: Context) -> tuple[int, int]:
        return int(context.node_config.get("partition-id", 0)), int(context.node_config.get("num-partitions", 1))

    def _path(self, context: Context) -> str | None:
        d = context.node_config.get("state-dir")
        return None if not d else os.path.join(str(d), f"node{self._where(context)[0]}_run{context.run_id}.pt")

    def get(self, context: Context, cfg: dict) -> NodeTrainer:
        key = (int(context.run_id), self._where(context)[0])
        if key in self.live:
            return self.live[key]
        node = self._factory(context)(*self._where(context), cfg)
        path = self._path(context)
        if path and os.path.exists(path):
            state, meta = load_checkpoint(path)
            # A node's file is its state between two messages of one run, so this code wrote it. The
            # migrations of older checkpoints (skyfed.migrations) sit above federation: one written by
            # another version is refused rather than read as this version's.
            if meta.get("content_version") != CONTENT_VERSION:
                raise CheckpointError(f"checkpoint {path}: content version {meta.get('content_version')!r}, this "
                                      f"node reads {CONTENT_VERSION} (remove it to start the node afresh)")
            node.agent.load_state_dict(state["agent"])
            node.rounds_trained = int(state["rounds_trained"])
            node.recent = None if state["recent"] is None else np.asarray(state["recent"], np.float32)
        self.live[key] = node
        return node

    def put(self, context: Context, node: NodeTrainer) -> None:
        path = self._path(context)
        if path:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            save_checkpoint(path, {"agent": node.agent.state_dict(), "rounds_trained": node.rounds_trained,
                                   "recent": node.recent}, {"node": node.node, "uavs": list(node.uavs)})


def _describe(node: NodeTrainer) -> tuple[dict, dict]:
    box = node.env.single_observation_space
    return ({"uavs": list(node.uavs), "dims": [int(d) for d in node.actor.dims]},
            {"low": np.asarray(box.low, np.float32), "high": np.asarray(box.high, np.float32)})


def _mark(context: Context, node: NodeTrainer, round_: int) -> None:
    # A marker per started round in the node config's progress-dir, for
    # tools that watch a deployment (scripts/flower_demo.py --kill-node).
    d = context.node_config.get("progress-dir")
    if d:
        with open(os.path.join(str(d), f"node{node.node}_round{round_}.started"), "w") as f:
            f.write(str(os.getpid()))


def make_client_app(node_factory: NodeFactory | None = None, mods: list | None = None) -> ClientApp:
    """A ClientApp whose nodes come from ``node_factory(node, n_nodes, config)`` (None: the one the
    run config names, :func:`load_factory`); ``mods``: Flower client mods wrapped around every
    message handler (e.g. a test's misbehaving node)."""
    app = ClientApp(mods=mods)
    store = NodeStore(node_factory)

    def take_targets(context: Context, node: NodeTrainer, cfg: dict, arrays: dict) -> int:
        """Apply the targets a message carries; saved before anything else happens, so that a node
        killed during the episodes that follow leaves its parameters as the in-process reference has them."""
        if "targets" not in arrays:
            return 0
        targets = {int(u): t for u, t in zip(arrays["uavs"], arrays["targets"])}
        node.apply(node_strategy(cfg), targets, int(cfg["apply-round"]))
        store.put(context, node)
        return len(targets)

    @app.train()
    def train(msg: Message, context: Context) -> Message:
        cfg, a = unpack(msg.content)
        node = store.get(context, cfg)
        applied = take_targets(context, node, cfg, a)
        r = int(cfg["round"])
        _mark(context, node, r)
        stats = node.train_round(r)
        up = [i for i, u in enumerate(node.uavs) if bool(cfg["upload"][u])]
        info, arrays = _describe(node)
        arrays["uploaded"] = np.asarray([node.uavs[i] for i in up], np.int64)
        if up:
            arrays["vectors"] = node.vectors()[up]
            if bool(cfg.get("upload-states", False)) and node.recent is not None:
                arrays["states"] = node.recent[up]
        store.put(context, node)
        return Message(pack({**info, **stats, "applied": applied}, arrays), reply_to=msg)

    @app.query()
    def query(msg: Message, context: Context) -> Message:
        cfg, a = unpack(msg.content)
        node = store.get(context, cfg)
        applied = take_targets(context, node, cfg, a)
        return Message(pack({"uavs": list(node.uavs), "applied": applied}, {"vectors": node.vectors()}),
                       reply_to=msg)

    return app


app = make_client_app()
"""The app's ``clientapp`` component: nodes from the run config's ``node-factory``."""
