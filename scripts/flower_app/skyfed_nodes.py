"""The nodes of SkyFed's Flower app: each SuperNode's UAVs, their areas and their agent.

This is the one module of the app that meets ``mjsim`` (the env) and
``learning`` (the agent), through skyfed's Python API (``skyfed.make_agent``:
the agent from the env's plain-data description, as train.py builds
it); the ClientApp (:mod:`federation.flower.client_app`)
names it in the run config (``node-factory = "skyfed_nodes:from_run_config"``)
and builds its node through it, so ``federation`` never imports ``mjsim``.
It travels in the app's FAB; the flower_demo command loads it from the app's folder as ``skyfed_nodes``, the
tests and bench_flower import it as ``flower_app.skyfed_nodes``.

A node of ``n_nodes`` hosts :func:`~federation.flower.node.node_uavs`'s share
of the ``n-uavs`` UAVs of the paper fleet, in a ``FleetEnv`` over their areas,
with a SAC fleet agent. The defaults are small: the demo shows the plumbing,
not learning.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields

from federation.flower.node import NodeTrainer, node_uavs
from learning.sac import SacConfig
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet
from skyfed.api import make_agent

__all__ = ["NodeSpec", "make_factory", "from_run_config", "warm_up"]

NodeFactory = Callable[[int, int, Mapping], NodeTrainer]


@dataclass(frozen=True)
class NodeSpec:
    """Each node's env and agent; run config keys ``node-<field>`` (``_`` as ``-``)."""

    backend: str = "kinematic"
    """``kinematic`` or ``mujoco``."""
    horizon: int = 10
    """Slots per local episode."""
    n_ues: int = 20
    """UEs per area."""
    hidden: tuple[int, ...] = (32,)
    """SAC hidden layer sizes (run config: ``"32"`` or ``"64,64"``)."""
    buffer_size: int = 256
    """Replay capacity per UAV."""
    warmup: int = 8
    """Replay entries before SAC updates start."""
    batch_size: int = 16
    """SAC batch size."""

    @classmethod
    def from_run_config(cls, cfg: Mapping) -> NodeSpec:
        """The spec of a Flower run config; missing ``node-*`` keys keep the defaults."""
        kw, default = {}, cls()
        for f in fields(cls):
            key = "node-" + f.name.replace("_", "-")
            if key not in cfg:
                continue
            v = cfg[key]
            if f.name == "hidden":
                kw[f.name] = tuple(int(h) for h in str(v).replace(" ", "").split(",") if h)
            else:
                kw[f.name] = type(getattr(default, f.name))(v)
        return cls(**kw)

    def to_run_config(self) -> dict:
        """The ``node-*`` keys of a run config (Flower's values are scalars: ``hidden`` as ``"64,64"``)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out["node-" + f.name.replace("_", "-")] = ",".join(str(h) for h in v) if f.name == "hidden" else v
        return out


def make_factory(spec: NodeSpec) -> NodeFactory:
    """``factory(node, n_nodes, config) -> NodeTrainer``: the node's env and agent from ``spec`` and the
    message config's ``n-uavs``, ``seed`` and ``episodes``."""
    sac = SacConfig(hidden=tuple(spec.hidden), batch_size=spec.batch_size, buffer_size=spec.buffer_size,
                    warmup=spec.warmup)

    def factory(node: int, n_nodes: int, cfg: Mapping) -> NodeTrainer:
        n_uavs, seed = int(cfg["n-uavs"]), int(cfg["seed"])
        uavs = node_uavs(n_uavs, n_nodes, node)
        fleet = paper_fleet(max(20, n_uavs))
        env = FleetEnv([fleet[u] for u in uavs], backend=spec.backend, seed=seed * 1000 + node,
                       horizon=spec.horizon, n_ues=spec.n_ues)
        agent = make_agent("sac", env, sac, seed * 1000 + node)
        return NodeTrainer(env, agent, uavs, node, seed, int(cfg["episodes"]))

    return factory


def from_run_config(run_config: Mapping) -> NodeFactory:
    """The ClientApp's node factory (run config ``node-factory``): :func:`make_factory` of its ``node-*`` keys."""
    return make_factory(NodeSpec.from_run_config(run_config))


def warm_up() -> None:
    """One small node's episode and eq. (28) step: what a warm SuperExec runs before its first
    ClientApp (:mod:`federation.flower.warm`), so that every ClientApp it forks finds torch's
    optimiser machinery and the env's compiled kernels loaded. Uses its own seeds only."""
    from federation.strategy import make_strategy

    node = make_factory(NodeSpec())(0, 1, {"n-uavs": 1, "seed": 0, "episodes": 1})
    node.train_round(0)
    node.apply(make_strategy("dfrl", 2), {0: node.vectors()[0]}, 0)
