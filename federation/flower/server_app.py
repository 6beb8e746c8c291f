"""The Flower ServerApp: the cloud server of DFRL (or FedAvg) on a SuperLink.

One federation round (one per local training phase of the nodes), one
message per node:

1. The link model draws which UAVs exchange this round: one draw per UAV
   for its upload and its download together, or two independent ones with
   ``link-mode = "separate"`` (:class:`~federation.link.Link`, the
   in-process runtime's stream).
2. ``train`` to every node: apply the targets it carries (the previous
   round's theta_bar of the node's UAVs that had one: DFRL is
   personalised; applied by the strategy's UAV side, eq. 28 for DFRL),
   then run the local episodes, then upload the vectors of the node's UAVs
   whose upload succeeds (and their recent states for the ``recent``
   virtual-state sampler).
3. :class:`~federation.flower.bridge.ServerCore`: the runtime's checks,
   KL matrix on the M virtual states, and the strategy's aggregate; each
   node's targets wait for its next message.

A node applies round r's targets before round r + 1's episodes, as the
in-process runtime does; carrying them in the next ``train`` (not a message
of their own) halves the messages, and a deployed SuperNode, which starts a
ClientApp per message and looks for the next one 3 s after finding none,
takes one such wait per round instead of two. A node that does not answer
in time (or that Flower no longer lists: a killed SuperNode) counts as a
failed link for all its UAVs: the round completes with the others and the
server keeps its latest copies.

No node's word about which UAVs it hosts is taken twice (:class:`Owners`):
at its first reply a node id (Flower's, authenticated by the node's key in a
deployment) is bound to the share of the fleet it claims, which must be one
of the :func:`~federation.flower.node.node_uavs` shares that no other node
holds; the binding never changes. An upload for a UAV the sender is not
bound to (another node's, or an id outside the fleet), one the link did not
grant this round, or a reply that cannot be read is refused with a logged
reason and left out; the round goes on with the rest (``rejected`` in the
round record counts these refusals and the runtime's own rejections).

After the last round a ``query`` carries the last round's targets and
collects every node's final vectors (:attr:`FlowerResult.final`). A
round's ``bytes`` are its ``train`` messages and their replies with its own
targets in place of the previous round's (the last round's in the query;
the query's config and final vectors are not counted).
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np
from flwr.app import Context, Message
from flwr.serverapp import Grid, ServerApp

from federation.flower.bridge import ServerCore
from federation.flower.node import node_uavs
from federation.flower.records import content_bytes, pack, unpack
from federation.link import DEFAULT_LINK_MODE
from federation.strategy import check_uav, make_strategy
from federation.uav_update import UavUpdateConfig
from federation.virtual_states import DEFAULT_M, DEFAULT_SAMPLER
from learning.checkpoint import atomic_file

__all__ = ["FlowerSettings", "FlowerResult", "Owners", "take_reply", "node_strategy", "run_federation",
           "make_server_app", "app"]

log = logging.getLogger("federation.flower")


@dataclass
class FlowerSettings:
    """A federation run's settings; Flower's run config carries them with ``-`` for ``_``."""

    n_uavs: int = 3
    """U, the UAVs of the whole fleet (the nodes split them, see :func:`~federation.flower.node.node_uavs`)."""
    n_nodes: int = 3
    """SuperNodes the server waits for before the first round."""
    rounds: int = 2
    """k, federation rounds."""
    strategy: str = "dfrl"
    """``dfrl``, ``fedavg`` or ``none``."""
    G: int | None = None
    """DFRL group size (capped at the copies the server holds); None: the whole fleet, G = U, as Fig. 7's
    server "aggregates all UAVs' SPN model parameters" (Table II gives no G; Fig. 8 sweeps it)."""
    M: int = DEFAULT_M
    """Virtual states per round (eq. 26)."""
    sampler: str = DEFAULT_SAMPLER
    """Virtual-state sampler: ``box`` (uniform in the observation box, the paper's) or ``recent`` (uploaded states)."""
    link_success: float = 1.0
    """V, the probability that a UAV's exchange happens in a round (with ``link-mode`` separate: each upload's
    and each download's)."""
    link_mode: str = DEFAULT_LINK_MODE
    """``exchange`` (one draw per UAV and round for its upload and download) or ``separate`` (two draws)."""
    link_seed: int = 0
    """Seeds the link model."""
    seed: int = 0
    """Seeds the virtual states, the nodes' agents and episodes."""
    max_norm: float = 1e3
    """Upload norm bound of the server's checks."""
    epochs: int = 2
    """Eq. (28) epochs E."""
    batches: int = 4
    """Eq. (28) batches per epoch."""
    batch_size: int = 128
    """Eq. (28) batch size Z."""
    tau: float = 0.1
    """Eq. (28) update rate."""
    policy_rate: float | None = None
    """Step size of eq. (28)'s policy-difference term; None: ``tau``, as printed (train.py's --policy-rate).
    A run config has no None: the key is left out, or given as ``""``."""
    episodes: int = 1
    """Local training episodes per node per round."""
    upload_states: bool = True
    """Send each UAV's last-episode states with its parameters (for ``recent``)."""
    round_timeout: float = 600.0
    """Seconds the server waits for a phase's replies before going on without the missing nodes."""
    join_timeout: float = 120.0
    """Seconds the server waits for ``n_nodes`` SuperNodes to connect."""
    out_dir: str = ""
    """Where the ServerApp writes ``flower_result.json`` and ``flower_params.npz`` (nothing when empty)."""

    @classmethod
    def from_run_config(cls, cfg) -> FlowerSettings:
        """Settings from a Flower run config (``link-success`` -> ``link_success``); missing keys keep defaults."""
        kw, default = {}, cls()
        for f in fields(cls):
            key = f.name.replace("_", "-")
            if key in cfg:
                kind, v = type(getattr(default, f.name)), cfg[key]
                if f.name in _OPTIONAL:  # "" or "none" is None
                    kw[f.name] = None if str(v).strip().lower() in ("", "none") else _OPTIONAL[f.name](v)
                else:
                    kw[f.name] = str(v).lower() in ("1", "true", "yes") if kind is bool else kind(v)
        return cls(**kw)

    def to_run_config(self) -> dict:
        """The run config (Flower's values cannot be None: a None setting is left out)."""
        return {k.replace("_", "-"): v for k, v in asdict(self).items() if v is not None}

    def update_config(self) -> UavUpdateConfig:
        """Eq. (28)'s settings, built as scripts/train.py builds them."""
        return UavUpdateConfig(tau=float(self.tau), epochs=int(self.epochs), batches=int(self.batches),
                               batch_size=int(self.batch_size), policy_rate=self.policy_rate)

    def make_strategy(self):
        """The run's strategy (:func:`~federation.strategy.make_strategy` with :meth:`update_config`)."""
        return make_strategy(self.strategy, self.group_size, self.update_config())

    @property
    def group_size(self) -> int:
        """G as the strategy uses it: :attr:`G`, or the whole fleet."""
        return self.n_uavs if self.G is None else int(self.G)

    def node_config(self) -> dict:
        """What every message tells the nodes (they need no run config of their own)."""
        cfg = {"n-uavs": self.n_uavs, "seed": self.seed, "strategy": self.strategy, "G": self.group_size,
               "epochs": self.epochs, "batches": self.batches, "batch-size": self.batch_size, "tau": self.tau,
               "episodes": self.episodes, "upload-states": self.upload_states}
        if self.policy_rate is not None:  # a ConfigRecord holds no None: absent means as printed
            cfg["policy-rate"] = float(self.policy_rate)
        return cfg


def node_strategy(cfg):
    """The strategy a node applies targets with, from a message's config (:meth:`FlowerSettings.node_config`)."""
    rate = cfg.get("policy-rate")
    update = UavUpdateConfig(tau=float(cfg["tau"]), epochs=int(cfg["epochs"]), batches=int(cfg["batches"]),
                             batch_size=int(cfg["batch-size"]), policy_rate=None if rate is None else float(rate))
    return make_strategy(str(cfg["strategy"]), int(cfg["G"]), update)


#: The settings that may be None, and their kind otherwise.
_OPTIONAL = {"policy_rate": float, "G": int}


@dataclass
class FlowerResult:
    """What a run produced: per-round records and every UAV's final vector."""

    rounds: list[dict] = field(default_factory=list)
    final: np.ndarray | None = None
    nodes: int = 0


class Owners:
    """Which node id hosts which UAVs: each node is bound at its first claim, for the whole run.

    Args:
        n_uavs, n_nodes: the fleet and the nodes it is split over; a claim must be one
            of the ``n_nodes`` shares of :func:`~federation.flower.node.node_uavs`.
    """

    def __init__(self, n_uavs: int, n_nodes: int):
        self.n_uavs = int(n_uavs)
        self.shares = {node_uavs(n_uavs, n_nodes, k) for k in range(int(n_nodes))}
        self.of: dict[int, tuple[int, ...]] = {}

    def claim(self, node: int, uavs) -> str | None:
        """Bind ``node`` to ``uavs`` (its first claim) or check it against its binding; why it is refused, or None."""
        try:
            ids = list(uavs)
        except TypeError:
            return f"node {node} sent no list of UAVs ({type(uavs).__name__})"
        bad = [r for r in (check_uav(u, self.n_uavs) for u in ids) if r is not None]
        if bad:
            return f"node {node} claims {bad[0]}"
        share = tuple(int(u) for u in ids)
        if node in self.of:
            if share != self.of[node]:
                return f"node {node} claims UAVs {list(share)}, bound to {list(self.of[node])}"
            return None
        if share not in self.shares:
            return f"node {node} claims UAVs {list(share)}, which are not one node's share of the fleet"
        holder = next((n for n, held in self.of.items() if held == share), None)
        if holder is not None:
            return f"node {node} claims UAVs {list(share)}, already bound to node {holder}"
        self.of[node] = share
        return None


def take_reply(node: int, config: dict, arrays: dict, owners: Owners, granted) -> tuple[dict, dict, list[str]]:
    """What the server keeps of node ``node``'s ``train`` reply.

    Args:
        config, arrays: the reply's (:func:`~federation.flower.records.unpack`).
        owners: the run's :class:`Owners` (the node is bound here at its first reply).
        granted: (U,) bool, the link's upload outcomes this round.

    Returns:
        (UAV -> vector, UAV -> states, the reasons of what was refused).
    """
    reason = owners.claim(node, config.get("uavs"))
    if reason is not None:
        return {}, {}, [reason]
    uploaded = np.asarray(arrays.get("uploaded", np.zeros(0, np.int64)))
    vectors, states = arrays.get("vectors"), arrays.get("states")
    if uploaded.ndim != 1 or (uploaded.size and uploaded.dtype.kind not in "iu"):
        return {}, {}, [f"node {node} sent uploaded ids of shape {uploaded.shape} and dtype {uploaded.dtype}"]
    n = len(uploaded)
    if n and (vectors is None or vectors.ndim != 2 or len(vectors) != n):
        return {}, {}, [f"node {node} sent {n} uploaded ids and vectors of shape "
                        f"{None if vectors is None else vectors.shape}"]
    if n and states is not None and (states.ndim < 1 or len(states) != n):
        return {}, {}, [f"node {node} sent {n} uploaded ids and states of shape {states.shape}"]
    mine, ups, sts, refused = set(owners.of[node]), {}, {}, []
    for i, u in enumerate(int(u) for u in uploaded):
        if u not in mine:
            refused.append(f"node {node} uploaded UAV {u}, which it does not host (its UAVs: {sorted(mine)})")
        elif not bool(granted[u]):
            refused.append(f"node {node} uploaded UAV {u}, whose upload the link did not grant this round")
        elif u in ups:
            refused.append(f"node {node} uploaded UAV {u} twice")
        else:
            ups[u] = vectors[i]
            if states is not None:
                sts[u] = states[i]
    return ups, sts, refused


def _exchange(grid: Grid, messages: list[Message], timeout: float) -> tuple[list[Message], int]:
    """Push ``messages``, pull their replies until all are in, ``timeout`` passes, or the
    remaining destinations are no longer connected. Returns (good replies, bytes both ways)."""
    if not messages:
        return [], 0
    sent = sum(map(_message_bytes, messages))
    ids = list(grid.push_messages(messages))
    dst = {i: m.metadata.dst_node_id for i, m in zip(ids, messages)}
    pending, replies = set(ids), []
    deadline = time.monotonic() + float(timeout)
    next_check = time.monotonic() + 2.0
    while pending and time.monotonic() < deadline:
        for m in grid.pull_messages(list(pending)):
            pending.discard(m.metadata.reply_to_message_id)
            if m.has_error():
                log.warning("node %d answered with an error: %s", m.metadata.src_node_id, m.error.reason)
            else:
                replies.append(m)
        if pending and time.monotonic() > next_check:
            alive = set(grid.get_node_ids())
            gone = {i for i in pending if dst[i] not in alive}
            for i in gone:
                log.warning("node %d is gone; its UAVs count as failed links this round", dst[i])
            pending -= gone
            next_check = time.monotonic() + 2.0
        if pending:
            time.sleep(0.02)
    for i in pending:
        log.warning("node %d did not answer within %.0f s; its UAVs count as failed links", dst[i], timeout)
    return replies, sent + sum(map(_message_bytes, replies))


def _message_bytes(m: Message) -> int:
    return content_bytes(m.content)


def _messages(nodes, cfg: dict, held: dict, kind: str) -> list[Message]:
    """One ``kind`` message per node, with the targets ``held`` for it (node id -> targets, uavs)."""
    return [Message(pack(cfg, held.get(n)), dst_node_id=n, message_type=kind) for n in nodes]


def _targets_bytes(held: dict) -> int:
    """What a node's targets add to a message (its arrays record)."""
    return sum(content_bytes(pack({}, t)) - content_bytes(pack({})) for t in held.values())


def _wait_for_nodes(grid: Grid, n: int, timeout: float) -> list[int]:
    deadline = time.monotonic() + float(timeout)
    while True:
        ids = sorted(grid.get_node_ids())
        if len(ids) >= n or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    if len(ids) < n:
        raise RuntimeError(f"only {len(ids)} of {n} SuperNodes connected within {timeout:.0f} s")
    return ids


def run_federation(grid: Grid, s: FlowerSettings, result: FlowerResult | None = None) -> FlowerResult:
    """The ServerApp's main loop (module docstring) on ``grid``."""
    result = result if result is not None else FlowerResult()
    core = ServerCore(s.make_strategy(), s.n_uavs, s.link_success, s.link_seed, s.sampler, s.M, s.max_norm, s.seed,
                      link_mode=s.link_mode)
    nodes = _wait_for_nodes(grid, s.n_nodes, s.join_timeout)
    result.nodes = len(nodes)
    owners = Owners(s.n_uavs, s.n_nodes)  # node id -> its UAVs, bound at its first reply
    meta: dict = {}                    # network dims and observation box (from the first reply)
    base = s.node_config()
    held: dict[int, dict[str, np.ndarray]] = {}  # node id -> its UAVs' targets, sent with its next message
    for r in range(s.rounds):
        t0 = time.perf_counter()
        draw = core.draw()
        cfg = {**base, "round": r, "apply-round": r - 1, "upload": [int(b) for b in draw.upload]}
        carried = _targets_bytes(held)  # the previous round's targets, counted in that round
        replies, nbytes = _exchange(grid, _messages(nodes, cfg, held, "train"), s.round_timeout)
        if r > 0:  # the previous round's targets were applied by the nodes that answered
            result.rounds[-1]["applied_nodes"] = sum(m.metadata.src_node_id in held for m in replies)
        t1 = time.perf_counter()
        uploads, states, refused = {}, {}, []
        for m in replies:
            node = m.metadata.src_node_id
            try:
                c, a = unpack(m.content)
                ups, sts, why = take_reply(node, c, a, owners, draw.upload)
                if node in owners.of and not meta:
                    meta.update(dims=list(c["dims"]), low=a["low"], high=a["high"])
            except (KeyError, TypeError, ValueError) as e:  # a reply that is not what a node sends
                ups, sts, why = {}, {}, [f"node {node} sent a reply that cannot be read ({type(e).__name__}: {e})"]
            for reason in why:
                log.warning("round %d: refused: %s", r + 1, reason)
            refused += why
            uploads.update(ups)
            states.update(sts)
        if meta:
            targets, stats = core.serve(uploads, draw.download, meta["dims"], meta["low"], meta["high"],
                                        states if s.upload_states else None)
        else:  # no node answered: nothing to aggregate
            targets, stats = {}, {}
        held = {}
        for n in sorted(owners.of):
            mine = [u for u in owners.of[n] if u in targets]
            if mine:
                held[n] = {"targets": np.stack([targets[u] for u in mine]), "uavs": np.asarray(mine, np.int64)}
        t2 = time.perf_counter()
        result.rounds.append({"round": r + 1, "replies": len(replies), "uploads": len(uploads),
                              "exchanged": len(targets), "applied_nodes": 0,
                              "bytes": nbytes - carried + _targets_bytes(held),
                              "seconds": t2 - t0, "train_seconds": t1 - t0, "server_seconds": t2 - t1,
                              "mean_kl": stats.get("mean_kl", float("nan")),
                              "rejected": stats.get("rejected", 0) + len(refused)})
        log.info("round %d: %s", r + 1, result.rounds[-1])
    final_replies, _ = _exchange(grid, _messages(nodes, {**base, "apply-round": s.rounds - 1}, held, "query"),
                                 s.round_timeout)
    if result.rounds:
        result.rounds[-1]["applied_nodes"] = sum(m.metadata.src_node_id in held for m in final_replies)
    for m in final_replies:
        node = m.metadata.src_node_id
        c, a = unpack(m.content)
        reason = owners.claim(node, c.get("uavs"))
        vectors = a.get("vectors")
        width = None if result.final is None else result.final.shape[1]
        if reason is None and (vectors is None or vectors.ndim != 2 or len(vectors) != len(owners.of[node])
                               or width not in (None, vectors.shape[1])):
            reason = f"node {node} sent final vectors of shape {None if vectors is None else vectors.shape}"
        if reason is not None:
            log.warning("final query: refused: %s", reason)
            continue
        if result.final is None:
            result.final = np.full((s.n_uavs, vectors.shape[1]), np.nan, np.float32)
        result.final[list(owners.of[node])] = vectors
    if s.out_dir:
        _write(s.out_dir, result)
    return result


def _write(out_dir: str, result: FlowerResult) -> None:
    os.makedirs(out_dir, exist_ok=True)
    # The parameters first: the demo waits for flower_result.json, then reads both.
    if result.final is not None:
        with atomic_file(os.path.join(out_dir, "flower_params.npz")) as f:
            np.savez(f, final=result.final)
    with atomic_file(os.path.join(out_dir, "flower_result.json")) as f:
        f.write(json.dumps({"rounds": result.rounds, "nodes": result.nodes}, indent=2).encode())


def make_server_app(settings: FlowerSettings | None = None, result: FlowerResult | None = None) -> ServerApp:
    """A ServerApp running :func:`run_federation`; without ``settings`` they come from the run config."""
    app = ServerApp()

    @app.main()
    def main(grid: Grid, context: Context) -> None:
        s = settings if settings is not None else FlowerSettings.from_run_config(context.run_config)
        run_federation(grid, s, result)

    return app


app = make_server_app()
"""The app's ``serverapp`` component: settings from the run config (scripts/flower_app/pyproject.toml)."""
