"""Federation strategies and the in-process runtime scripts/train.py runs after every episode.

One round (Algorithm 1, line 29; Algorithm 2) for a fleet of U UAVs:

1. The link (:class:`~federation.link.Link`) draws which UAVs exchange this
   round: by default one draw per UAV decides its upload and its download
   together (probability V); in the link's ``separate`` mode they are drawn
   independently.
2. Each UAV whose upload succeeds sends its actor's flat parameters (the
   SAC actor, or the SHDRLN SPN) and, optionally, its recent states. The
   server checks every upload (:func:`check_uav`: the id names one of the
   U UAVs; :func:`check_upload`: shape, dtype, finite values, norm bound;
   :func:`check_states`: the states' shape and type); a bad one is rejected
   with a logged reason and the round goes on with the others. For a bad
   vector or bad states the server also drops its stored copy of that UAV,
   so it is in no aggregate until it sends a good one (an id outside the
   fleet names no UAV, so no copy is touched). A good one replaces the server's copy; a
   failed upload leaves the server's latest copy (the paper's server "keeps
   the latest copies of SPN parameters for all UAVs").
3. The server evaluates every stored copy on M virtual states
   (:mod:`federation.virtual_states`) and computes the KL matrix of eq. (26)
   over the UAVs it holds copies of (NaN rows and columns for the others).
4. A UAV whose upload was accepted and whose download succeeds receives its
   target from the :class:`Strategy`; every other UAV keeps its parameters
   exactly (V = 0 is exactly no federation).

Strategies: :class:`NoSharing` (``none``: KL for logging only),
:class:`FedAvg` (theta_j <- the mean of the copies) and :class:`Dfrl`
(top-G by KL, eq. 27 per UAV, then the UAV-side eq. 28,
:mod:`federation.uav_update`). A new strategy subclasses :class:`Strategy`.

The runtime sees an agent only through :class:`FleetPolicy` (actor module,
critics' values, temperature, replay sampler); :func:`fleet_policy` builds
one from ``learning``'s agents.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import torch

from federation.aggregate import average, fedavg, kl_matrix, top_g
from federation.link import Link, generator_state, set_generator_state
from federation.uav_update import UavUpdateConfig, uav_update
from federation.virtual_states import DEFAULT_M, BoxSampler
from learning.protocols import SacDecisionAgent

__all__ = ["FleetPolicy", "fleet_policy", "check_uav", "check_upload", "check_states", "Strategy", "NoSharing",
           "FedAvg", "Dfrl", "make_strategy", "FederationRuntime"]

log = logging.getLogger("federation")


@dataclass
class FleetPolicy:
    """What federation needs of a fleet agent.

    actor: the federated network (a FleetMLP with vectors/load_vectors).
    q_values: obs (U, B, D) -> (q1, q2) (U, B, A), each UAV's own critics.
    alpha: () -> (U,) temperatures.
    sample: batch_size -> batch with ``obs`` (U, B, D), from each UAV's replay.
    sizes: () -> (U,) entries in each UAV's replay.
    """

    actor: torch.nn.Module
    q_values: Callable | None = None
    alpha: Callable | None = None
    sample: Callable | None = None
    sizes: Callable | None = None


def fleet_policy(agent) -> FleetPolicy:
    """The :class:`FleetPolicy` of a ShdrlnAgent (its SPN and S-ER), a SacAgent
    (its actor and replay), or a FleetPolicy (returned as is)."""
    if isinstance(agent, FleetPolicy):
        return agent
    if not isinstance(agent, SacDecisionAgent):
        raise TypeError(f"cannot federate {type(agent).__name__}: it is no learning.agents.SacDecisionAgent "
                        "(a discrete SAC deciding for the fleet, and its replay)")
    sac, replay = agent.decision_sac(), agent.decision_replay()
    return FleetPolicy(actor=sac.actor, q_values=sac.q_values, alpha=lambda: sac.alpha,
                       sample=on_actor_device(sac.actor, replay.sample), sizes=replay.sizes)


def on_actor_device(actor: torch.nn.Module, sample: Callable[..., Mapping[str, torch.Tensor]]):
    """``sample`` with its batch moved to where ``actor`` learns (the replay stays in CPU memory)."""
    device = next(actor.parameters()).device

    def moved(*args, **kwargs):
        return {k: v.to(device) for k, v in sample(*args, **kwargs).items()}

    return moved


def check_uav(j, n_agents: int) -> str | None:
    """Why an upload's UAV id is refused (not an integer in [0, n_agents)), or None."""
    # bool is an int subclass; True as a UAV id is a caller's mistake, not UAV 1.
    if isinstance(j, (bool, np.bool_)) or not isinstance(j, (int, np.integer)):
        return f"UAV id {j!r} is not an integer"
    if not 0 <= int(j) < int(n_agents):
        return f"UAV id {int(j)} is outside the fleet [0, {int(n_agents)})"
    return None


def check_states(states, obs_dim: int | None) -> str | None:
    """Why one UAV's uploaded states are refused (not a real (n, obs_dim) array), or None.

    None (no states sent) is acceptable; non-finite rows are the sampler's to drop.
    """
    if states is None:
        return None
    try:
        arr = states.detach().cpu().numpy() if hasattr(states, "detach") else np.asarray(states)
    except (TypeError, ValueError) as e:  # ragged nesting, unconvertible objects
        return f"states are not an array ({type(states).__name__}: {e})"
    if arr.dtype.kind not in "fiu":
        return f"states of dtype {arr.dtype}, expected real numbers"
    if arr.ndim != 2 or (obs_dim is not None and arr.shape[1] != int(obs_dim)):
        return f"states of shape {arr.shape}, expected (n, {obs_dim if obs_dim is not None else 'D'})"
    return None


def plain_upload(vec):
    """An upload as the plain ndarray its memory holds: a subclass (a masked array, a matrix) is seen
    through, so that what is checked is what would be stored (a masked NaN is still a NaN)."""
    return vec.view(np.ndarray) if isinstance(vec, np.ndarray) and type(vec) is not np.ndarray else vec


def check_upload(vec, n_params: int, dtype=np.float32, max_norm: float = 1e3) -> str | None:
    """Why an upload is refused, or None when it is acceptable (``vec`` as :func:`plain_upload` gives it)."""
    vec = plain_upload(vec)
    if not isinstance(vec, np.ndarray):
        return f"not an array ({type(vec).__name__})"
    if vec.shape != (n_params,):
        return f"shape {vec.shape}, expected ({n_params},)"
    if vec.dtype != np.dtype(dtype):
        return f"dtype {vec.dtype}, expected {np.dtype(dtype)}"
    if not np.isfinite(vec).all():
        return f"{int((~np.isfinite(vec)).sum())} non-finite values"
    norm = float(np.linalg.norm(vec.astype(np.float64)))
    if norm > max_norm:
        return f"norm {norm:.4g} above the bound {max_norm:.4g}"
    return None


def _id_order(key):
    # Integer ids in numeric order, anything else after them: a bad
    # key must not make the sort itself raise.
    if isinstance(key, (int, np.integer)) and not isinstance(key, (bool, np.bool_)):
        return (0, int(key), "")
    return (1, 0, repr(key))


def _states_of(states, j: int):
    """(UAV j's uploaded states or None, None) or (None, why they cannot be read)."""
    if states is None:
        return None, None
    if isinstance(states, Mapping):
        return states.get(j), None
    try:
        return states[j], None
    except (IndexError, KeyError, TypeError) as e:
        return None, f"no states for this UAV in the upload ({type(e).__name__})"


class Strategy:
    """Turns the server's copies into per-UAV targets and applies them on the UAVs.

    ``aggregate(copies, receivers, kl)``: copies maps UAV -> (P,) vector for
    every UAV the server holds; receivers are the UAVs that get a target;
    kl is the (U, U) eq. (26) matrix. Returns UAV -> (P,) target.
    ``apply(fleet, targets)`` writes them into the fleet.
    """

    name = "base"

    def aggregate(self, copies: Mapping[int, np.ndarray], receivers, kl: np.ndarray) -> dict[int, np.ndarray]:
        raise NotImplementedError

    def apply(self, fleet: FleetPolicy, targets: Mapping[int, np.ndarray]) -> dict[str, float]:
        """Default: replace each receiver's parameters by its target."""
        if targets:
            vecs = fleet.actor.vectors().clone()
            for j, t in targets.items():
                vecs[j] = torch.as_tensor(t)
            fleet.actor.load_vectors(vecs)
        return {}

    def config(self) -> dict:
        return {"strategy": self.name}


class NoSharing(Strategy):
    """Nothing goes down; the runtime still computes the KL matrix for logging."""

    name = "none"

    def aggregate(self, copies, receivers, kl):
        return {}


class FedAvg(Strategy):
    """theta_j <- the mean of the server's copies, for every receiver."""

    name = "fedavg"

    def aggregate(self, copies, receivers, kl):
        if not copies:
            return {}
        mean = fedavg(np.stack([copies[k] for k in sorted(copies)]))
        return {int(j): mean for j in receivers}


class Dfrl(Strategy):
    """DFRL: top-G by eq. (26) and eq. (27) on the server, eq. (28) on the UAV.

    Args:
        G: group size (at most the copies held; fewer copies use them all).
        update: eq. (28)'s settings.
    """

    name = "dfrl"

    def __init__(self, G: int = 10, update: UavUpdateConfig | None = None):
        if int(G) < 1:
            raise ValueError(f"G must be a positive integer, got {G!r}")
        self.G = int(G)
        self.update = update if update is not None else UavUpdateConfig()
        self._scratch = None

    def aggregate(self, copies, receivers, kl):
        if not copies:
            return {}
        keys = sorted(copies)
        pos = {k: i for i, k in enumerate(keys)}
        groups = top_g(kl[np.ix_(keys, keys)], min(self.G, len(keys)))
        rows = [pos[int(j)] for j in receivers]
        bars = average(np.stack([copies[k] for k in keys]), groups[rows])
        return {int(j): bars[i] for i, j in enumerate(receivers)}

    def apply(self, fleet, targets):
        if not targets:
            return {"uav_update_steps": 0}
        if fleet.sample is None or fleet.sizes is None or int(np.min(fleet.sizes())) == 0:
            # No batches to evaluate L_pi on (an empty replay): nothing is changed.
            log.info("dfrl: a replay is empty, eq. (28) skipped this round")
            return {"uav_update_steps": 0}
        if self._scratch is None:
            self._scratch = copy.deepcopy(fleet.actor)
        bar = fleet.actor.vectors().clone()
        mask = torch.zeros(bar.shape[0], dtype=torch.bool)
        for j, t in targets.items():
            bar[j], mask[j] = torch.as_tensor(t), True
        out = uav_update(fleet.actor, bar, fleet.q_values, fleet.alpha(), fleet.sample, self.update, mask,
                         scratch=self._scratch)
        return {"uav_update_steps": out["steps"], "policy_loss_at_bar": out["policy_loss_at_bar"]}

    def config(self):
        return {"strategy": self.name, "G": self.G, "epochs": self.update.epochs, "batches": self.update.batches,
                "batch_size": self.update.batch_size, "tau": self.update.tau}


def make_strategy(name: str, G: int = 10, update: UavUpdateConfig | None = None) -> Strategy:
    """``none``, ``fedavg`` or ``dfrl``."""
    table = {"none": NoSharing, "fedavg": FedAvg}
    if name == "dfrl":
        return Dfrl(G, update)
    if name in table:
        return table[name]()
    raise ValueError(f"federation strategy must be one of none, fedavg, dfrl; got {name!r}")


class FederationRuntime:
    """The server and the link, in process; one :meth:`round` per episode.

    Args:
        strategy: a :class:`Strategy`.
        link: a :class:`~federation.link.Link` (its U is the fleet's).
        sampler: virtual-state sampler (a :mod:`federation.virtual_states` BoxSampler or RecentSampler;
            its ``obs_dim`` is the length an uploaded state must have).
        n_states: M, virtual states per round.
        max_norm: the upload norm bound of :func:`check_upload`.
        seed: seeds the virtual-state draws.
    """

    def __init__(self, strategy: Strategy, link: Link, sampler: BoxSampler, n_states: int = DEFAULT_M,
                 max_norm: float = 1e3, seed: int = 0):
        if int(n_states) < 1 or not float(max_norm) > 0:
            raise ValueError(f"n_states and max_norm must be positive, got {n_states!r}, {max_norm!r}")
        self.strategy, self.link, self.sampler = strategy, link, sampler
        self.n_agents, self.n_states, self.max_norm = link.n_agents, int(n_states), float(max_norm)
        self.rng = np.random.default_rng(seed)
        self.rounds = 0
        self.copies: np.ndarray | None = None       # (U, P) the server's latest copies
        self.has = np.zeros(self.n_agents, bool)    # which rows hold a copy
        self.last_kl = np.full((self.n_agents, self.n_agents), np.nan)
        self.last_rejections: list[tuple[int, str]] = []
        self.last_accepted: list[int] = []
        self._net = None  # the server's evaluation copy of the actor
        self.clock = time.perf_counter  # benchmarks on a shared machine use time.process_time

    # ------------------------------------------------------------- server
    def receive(self, uploads: Mapping[int, np.ndarray], n_params: int, states=None) -> list[tuple[int, str]]:
        """Check and store uploads (UAV -> (P,) vector); returns the rejections (UAV id as sent, reason).

        ``states``: None, or per UAV (a mapping or an (U, n, D) array) its (n, D) states.
        The accepted UAVs, in order, are left in :attr:`last_accepted`.
        """
        if self.copies is None:
            self.copies = np.zeros((self.n_agents, n_params), np.float32)
        rejections, accepted = [], []
        for key in sorted(uploads, key=_id_order):
            reason = check_uav(key, self.n_agents)
            known = reason is None
            j = int(key) if known else key
            upload = plain_upload(uploads[key])
            if reason is None:
                reason = check_upload(upload, n_params, self.copies.dtype, self.max_norm)
            if reason is None:
                mine, reason = _states_of(states, j)
                reason = reason or check_states(mine, self.sampler.obs_dim)
            if reason is not None:
                log.warning("round %d: rejected the upload of UAV %s: %s", self.rounds, j, reason)
                rejections.append((j, reason))
                if known:  # a real UAV sent something bad: its stale copy goes too
                    self.has[j] = False
                continue
            self.copies[j], self.has[j] = upload, True
            accepted.append(j)
            if mine is not None:
                self.sampler.observe(j, mine)
        self.last_accepted = accepted
        return rejections

    def kl(self, actor: torch.nn.Module) -> np.ndarray:
        """(U, U) eq. (26) over the copies held (NaN rows/columns for UAVs without one)."""
        out = np.full((self.n_agents, self.n_agents), np.nan)
        idx = np.flatnonzero(self.has)
        if len(idx) == 0:
            return out
        if self._net is None:
            # The server compares policies on the CPU, wherever the UAVs learn.
            self._net = copy.deepcopy(actor).cpu().requires_grad_(False)
        self._net.load_vectors(torch.as_tensor(self.copies))
        states = torch.as_tensor(self.sampler.sample(self.n_states, self.rng))
        with torch.no_grad():
            probs = torch.softmax(self._net(states.unsqueeze(0).expand(self.n_agents, -1, -1)), dim=-1)
        out[np.ix_(idx, idx)] = kl_matrix(probs[idx])
        return out

    # -------------------------------------------------------------- round
    def exchange(self, agent, uploads: Mapping[int, np.ndarray], download, states=None) -> dict[str, float]:
        """One round from given uploads and download outcomes (U,) bool (tests inject uploads here)."""
        t0 = self.clock()
        fleet = fleet_policy(agent)
        n_params = int(fleet.actor.n_params)
        self.last_rejections = rejections = self.receive(uploads, n_params, states)
        t1 = self.clock()
        self.last_kl = kl = self.kl(fleet.actor)
        t2 = self.clock()
        receivers = [j for j in self.last_accepted if bool(download[j])]
        copies = {int(k): self.copies[k] for k in np.flatnonzero(self.has)}
        targets = self.strategy.aggregate(copies, receivers, kl)
        t3 = self.clock()
        extra = self.strategy.apply(fleet, targets)
        t4 = self.clock()
        self.rounds += 1
        off = kl[~np.eye(self.n_agents, dtype=bool)]
        off = off[np.isfinite(off)]
        return {"round": self.rounds, "mean_kl": float(off.mean()) if off.size else float("nan"),
                "uploads": len(uploads), "rejected": len(rejections), "copies": int(self.has.sum()),
                "exchanged": len(targets), "seconds": t4 - t0, "kl_seconds": t2 - t1,
                "aggregate_seconds": t3 - t2, "update_seconds": t4 - t3, **extra}

    def round(self, agent, states=None) -> dict[str, float]:
        """One round for a fleet agent (see the module docstring).

        Args:
            agent: a ShdrlnAgent, SacAgent or :class:`FleetPolicy`.
            states: optional (U, n, D) recent observations per UAV (e.g. the
                episode's), uploaded with the parameters for the ``recent``
                virtual-state sampler.
        """
        fleet = fleet_policy(agent)
        draw = self.link.draw()
        vecs = fleet.actor.vectors().cpu().numpy()
        uploads = {int(j): vecs[j].copy() for j in np.flatnonzero(draw.upload)}
        return self.exchange(fleet, uploads, draw.download, states)

    # ------------------------------------------------------------- resume
    def state_dict(self) -> dict:
        """The link, the virtual-state generator and sampler, the server's copies, the round count."""
        return {"strategy": self.strategy.name, "rounds": self.rounds, "link": self.link.state_dict(),
                "rng": generator_state(self.rng), "sampler": self.sampler.state_dict(),
                "has": self.has.copy(), "copies": None if self.copies is None else self.copies.copy(),
                "last_kl": self.last_kl.copy()}

    def load_state_dict(self, d: Mapping) -> None:
        if d["strategy"] != self.strategy.name:
            raise ValueError(f"federation state is for strategy {d['strategy']!r}, not {self.strategy.name!r}")
        self.link.load_state_dict(d["link"])
        set_generator_state(self.rng, d["rng"])
        self.sampler.load_state_dict(d["sampler"])
        self.rounds = int(d["rounds"])
        self.has = np.asarray(d["has"], bool).copy()
        self.copies = None if d["copies"] is None else np.asarray(d["copies"], np.float32).copy()
        self.last_kl = np.asarray(d["last_kl"], np.float64).copy()
