"""One SuperNode's share of the fleet: its UAVs, their areas and their agent.

A node hosts a group of the U UAVs (:func:`node_uavs` splits them in order)
with one fleet env over the group's areas and one fleet agent (a SacAgent
or ShdrlnAgent of ``len(uavs)`` agents). Each federation round it runs its
training episodes (:meth:`NodeTrainer.train_round`), uploads its federated
network's vectors (:meth:`NodeTrainer.vectors`) and applies the targets it
receives with the strategy's UAV side (:meth:`NodeTrainer.apply`: eq. 28
for DFRL, replacement for FedAvg), exactly the code the in-process runtime
runs on a whole fleet.

The env and the agent come from factories handed in by the caller
(``federation`` never imports ``mjsim``); scripts/flower_demo.py passes
``mjsim.env.FleetEnv``.

:func:`run_inprocess` is the reference a Flower run is compared with: the
same nodes trained in one process and federated by
:class:`~federation.strategy.FederationRuntime` over one fleet-wide
:class:`~federation.strategy.FleetPolicy` stitched from the nodes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch

from federation.strategy import FederationRuntime, FleetPolicy, Strategy, fleet_policy
from learning.batched import FleetMLP
from learning.loop import seed_of, slots
from learning.protocols import SacDecisionAgent

__all__ = ["node_uavs", "episode_seed", "NodeTrainer", "stitch", "run_inprocess"]


def node_uavs(n_uavs: int, n_nodes: int, node: int) -> tuple[int, ...]:
    """The UAVs of node ``node`` of ``n_nodes``: contiguous groups in order, sizes differing by at most one."""
    if not 1 <= int(n_nodes) <= int(n_uavs):
        raise ValueError(f"n_nodes must be in [1, {n_uavs}] (one UAV at least per node), got {n_nodes!r}")
    if not 0 <= int(node) < int(n_nodes):
        raise ValueError(f"node must be in [0, {n_nodes}), got {node!r}")
    return tuple(int(u) for u in np.array_split(np.arange(int(n_uavs)), int(n_nodes))[int(node)])


def episode_seed(seed: int, node: int, round_: int, episode: int) -> int:
    """The reset seed of one local episode: an independent stream per (run, node, round, episode)."""
    return seed_of(seed, node, round_, episode)


def _round_generator(seed: int, node: int, round_: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed_of(seed, node, round_, 28))


class NodeTrainer:
    """A node's env, agent and local training.

    Args:
        env: a fleet env over the node's UAVs (``num_envs`` = len(uavs),
            ``horizon``, gymnasium reset/step).
        agent: a fleet agent of len(uavs) agents deciding with one discrete SAC
            (a :class:`~learning.protocols.SacDecisionAgent`: its actor is federated, eq. (28)'s
            batches come from its decision replay).
        uavs: the node's UAVs, indices into the whole fleet.
        node: this node's index (seeds its episodes).
        seed: the run's seed.
        episodes: local training episodes per round.
    """

    def __init__(self, env, agent, uavs: Sequence[int], node: int, seed: int = 0, episodes: int = 1):
        if env.num_envs != len(uavs):
            raise ValueError(f"the env has {env.num_envs} UAVs, the node {len(uavs)}")
        if int(episodes) < 1:
            raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
        self.env, self.agent, self.uavs = env, agent, tuple(int(u) for u in uavs)
        self.node, self.seed, self.episodes = int(node), int(seed), int(episodes)
        self.rounds_trained = 0
        self.recent: np.ndarray | None = None  # (n, horizon, D) the last episode's states
        self._gen: torch.Generator | None = None
        self.fleet = self._fleet()

    def _fleet(self) -> FleetPolicy:
        if not isinstance(self.agent, SacDecisionAgent):
            raise TypeError(f"a node trains and federates a learning.protocols.SacDecisionAgent, not "
                            f"{type(self.agent).__name__}")
        base = fleet_policy(self.agent)
        replay = self.agent.decision_replay()

        def sample(batch_size: int):
            # Eq. (28)'s batches come from a generator of the round alone, not
            # from the replay's own (which the SAC updates draw from): a node
            # that gets no target this round then draws the same later
            # batches as in a run where the whole fleet is stepped together.
            return replay.sample(batch_size, generator=self._gen)

        return FleetPolicy(actor=base.actor, q_values=base.q_values, alpha=base.alpha, sample=sample,
                           sizes=base.sizes)

    @property
    def actor(self) -> FleetMLP:
        return self.fleet.actor

    def train_round(self, round_: int) -> dict[str, float]:
        """The node's local episodes of round ``round_`` (0-based); keeps the last episode's states."""
        ret = np.zeros(self.env.num_envs)
        for e in range(self.episodes):
            states = []
            for s in slots(self.env, self.agent, episode_seed(self.seed, self.node, round_, e)):
                ret += s.reward
                states.append(s.obs)
            self.recent = np.stack(states, axis=1).astype(np.float32)
        self.rounds_trained = int(round_) + 1
        return {"episode_return": float(ret.mean() / self.episodes)}

    def vectors(self) -> np.ndarray:
        """(n, P) float32 flat parameters of the node's federated network."""
        return self.actor.vectors().detach().cpu().numpy().astype(np.float32, copy=True)

    def begin_apply(self, round_: int) -> None:
        """Seeds the eq. (28) batches of round ``round_``."""
        self._gen = _round_generator(self.seed, self.node, round_)

    def apply(self, strategy: Strategy, targets: Mapping[int, np.ndarray], round_: int) -> dict[str, float]:
        """The strategy's UAV side for the targets of this node's UAVs (fleet index -> (P,) vector)."""
        pos = {u: i for i, u in enumerate(self.uavs)}
        local = {pos[int(u)]: np.asarray(t, np.float32) for u, t in targets.items()}
        self.begin_apply(round_)
        return strategy.apply(self.fleet, local)


def stitch(nodes: Sequence[NodeTrainer], n_uavs: int) -> tuple[FleetPolicy, Callable[[], None]]:
    """One fleet-wide FleetPolicy over the nodes, for the in-process runtime.

    Returns the policy (its actor a FleetMLP of all U agents holding the
    nodes' current vectors) and a function that writes the actor's rows back
    into the nodes.
    """
    rows = [list(n.uavs) for n in nodes]
    order = [u for r in rows for u in r]
    if sorted(order) != list(range(int(n_uavs))):
        raise ValueError(f"the nodes must hold each of the {n_uavs} UAVs once, they hold {sorted(order)}")
    dims = nodes[0].actor.dims
    big = FleetMLP(int(n_uavs), dims[0], dims[-1], dims[1:-1], generator=torch.Generator())
    vecs = torch.zeros(int(n_uavs), nodes[0].actor.n_params)
    for n in nodes:
        vecs[list(n.uavs)] = n.actor.vectors().detach()
    big.load_vectors(vecs)

    def by_node(obs, fn):
        return [fn(n, obs[list(n.uavs)]) for n in nodes]

    def gather(parts):
        out = torch.empty((int(n_uavs), *parts[0].shape[1:]), dtype=parts[0].dtype)
        for n, p in zip(nodes, parts):
            out[list(n.uavs)] = p
        return out

    def q_values(obs):
        pairs = by_node(obs, lambda n, o: n.fleet.q_values(o))
        return gather([p[0] for p in pairs]), gather([p[1] for p in pairs])

    def alpha():
        return gather([torch.as_tensor(n.fleet.alpha()).reshape(-1) for n in nodes])

    def sample(batch_size):
        parts = [n.fleet.sample(batch_size) for n in nodes]
        return {k: gather([p[k] for p in parts]) for k in parts[0]}

    def sizes():
        out = np.zeros(int(n_uavs), np.int64)
        for n in nodes:
            out[list(n.uavs)] = n.fleet.sizes()
        return out

    def write_back():
        v = big.vectors().detach()
        for n in nodes:
            n.actor.load_vectors(v[list(n.uavs)])

    return FleetPolicy(actor=big, q_values=q_values, alpha=alpha, sample=sample, sizes=sizes), write_back


def run_inprocess(nodes: Sequence[NodeTrainer], runtime: FederationRuntime, rounds: int,
                  upload_states: bool = False, dead: Mapping[int, int] | None = None) -> list[dict]:
    """``rounds`` rounds of local training and in-process federation: the reference of a Flower run.

    Args:
        nodes: the node trainers (together the whole fleet).
        runtime: the in-process runtime (its link draws every round's outcomes).
        rounds: k.
        upload_states: send each UAV's last-episode states with its parameters.
        dead: node index -> the round from which that node is gone (it
            trains no more and none of its exchanges succeed), as a node
            killed in that round of a deployment.

    Returns:
        The runtime's per-round statistics.
    """
    dead = dict(dead or {})
    U = runtime.n_agents
    out = []
    for r in range(int(rounds)):
        alive = [n for n in nodes if dead.get(n.node, rounds + 1) > r]
        for n in alive:
            n.train_round(r)
        for n in nodes:
            n.begin_apply(r)
        draw = runtime.link.draw()
        up_ok, down_ok = draw.upload.copy(), draw.download.copy()
        for n in nodes:
            if n not in alive:
                up_ok[list(n.uavs)] = down_ok[list(n.uavs)] = False
        fleet, write_back = stitch(nodes, U)
        vecs = fleet.actor.vectors().detach().cpu().numpy()
        uploads = {int(j): vecs[j].copy() for j in np.flatnonzero(up_ok)}
        states = None
        if upload_states:
            states = {u: n.recent[i] for n in alive for i, u in enumerate(n.uavs) if n.recent is not None}
        out.append(runtime.exchange(fleet, uploads, down_ok, states))
        write_back()
    return out
