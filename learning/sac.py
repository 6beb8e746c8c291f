"""Discrete soft actor-critic for a fleet, in expectation form (eqs. 21-25).

With a categorical policy the expectations over the next action, the policy
loss and the temperature loss are exact sums over the A action
probabilities instead of one-sample estimates (Christodoulou 2019; CleanRL's
``sac_atari``). For agent j with policy pi, twin critics Q1, Q2, their
targets Q1', Q2' and temperature alpha:

    V'(s')  = sum_a pi(a|s') [min_f Qf'(s', a) - alpha log pi(a|s')]      (23)
    y       = r + discount (1 - done) V'(s')
    L_Q     = mean_batch (Q1(s, a) - y)^2 + (Q2(s, a) - y)^2               (24)
    L_pi    = mean_batch sum_a pi(a|s) [alpha log pi(a|s) - min_f Qf(s, a)]  (25)
    L_alpha = mean_batch sum_a pi(a|s) [-alpha (log pi(a|s) + H0)]          (22)

``discount`` is gamma, or gamma**duration for skill (SMDP) transitions that
lasted ``duration`` slots. The four loss functions below are pure tensor
functions of any leading shape (..., B, A) and return one loss per leading
index, (...), averaged over the batch B: the fleet sums them over its U
agents, so each agent's gradient is exactly its own.

:class:`FleetDiscreteSAC` holds U agents as batched modules: the actor is a
:class:`~learning.batched.FleetMLP` of U nets; the twin critics are one
FleetMLP of 2U nets (critic 1 of UAV j is net j, critic 2 is net U + j), so
both run in one call, and so do their targets.
"""

from __future__ import annotations

import contextlib
import copy
import warnings
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from learning.batched import FleetMLP, FleetRows, native_bf16, polyak_update, resolve_device, rows_as_batch
from learning.outcome import DEFAULT_OUTCOME_HEAD, OUTCOME_HEADS

__all__ = ["SacConfig", "SKILL_RETURNS", "soft_target", "critic_loss", "actor_loss", "alpha_loss",
           "scheduled_target_entropy", "FleetDiscreteSAC"]


#: SHDRLN's S-ER returns (:attr:`SacConfig.skill_return`).
SKILL_RETURNS = ("discounted", "sum")


@dataclass
class SacConfig:
    """Hyperparameters of discrete SAC (the paper's values are the defaults)."""

    actor_lr: float = 1e-4
    """Adam learning rate of the policy network."""
    critic_lr: float = 1e-3
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log alpha (not given in the paper; SAC's usual value)."""
    gamma: float = 0.98
    """Discount per slot; a skill transition of k slots is discounted by gamma**k."""
    tau: float = 0.05
    """Soft target update rate: target <- (1 - tau) target + tau online, after every update."""
    batch_size: int = 128
    """Transitions sampled per agent per update."""
    buffer_size: int = 30_000
    """Replay capacity per agent."""
    warmup: int = 1_000
    """Entries every agent's buffer must hold before updates start. Algorithm 1
    waits for a "full" buffer (3e4 slots of untrained flight); 1,000 already
    gives batches drawn from enough distinct transitions (docs/learning.md)."""
    init_alpha: float = 0.01
    """Initial temperature."""
    target_entropy: float = -1.0
    """H0 of eq. (22), in nats. The gradient of the temperature loss with
    respect to log alpha is alpha (H(pi) - H0): alpha shrinks while the policy's
    entropy exceeds H0 and grows while it is below. A categorical's entropy lies
    in [0, ln A], so the paper's -1 is never reached: alpha decays towards 0
    throughout (under Adam about alpha_lr per update in log alpha) and the
    policy ends reward-greedy. A positive target (e.g. 0.5 ln A) keeps a floor
    of exploration."""
    target_entropy_start: float | None = None
    """H0 at the actor's first update, moving linearly to ``target_entropy`` over
    ``target_entropy_updates`` updates and staying there (None: ``target_entropy``
    from the first update, the paper's setting). A start near ln A holds the
    first policies near uniform, and so near the random flight the critics
    learnt from, while they learn which actions differ."""
    target_entropy_updates: int = 0
    """Updates over which H0 moves from ``target_entropy_start`` to ``target_entropy``,
    counted from the actor's first update."""
    actor_delay: int = 0
    """Updates during which only the critics learn: the actor and the temperature stay as
    initialised (a policy within 0.01 nats of uniform, like the warm-up's flight), so that
    the policy's first steps follow critics that have settled on the returns' scale
    rather than ones still rising towards it (0: the paper's joint updates from the start)."""
    autotune: bool = True
    """Learn alpha by eq. (22); False keeps init_alpha fixed."""
    hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden widths of the actor and of each critic (ReLU after each)."""
    outcome_head: str = DEFAULT_OUTCOME_HEAD
    """How ``--sharing shared-outcome``'s networks read each action's next velocity (learning/outcome.py):
    'mlp', a layer of 64 reading it with the state, or 'legendre', the state's weights on Legendre
    polynomials of it. Any other sharing mode refuses 'legendre'."""
    skill_return: str = "discounted"
    """SHDRLN only: the return R_* an S-ER entry stores for a skill of k slots. 'discounted':
    r_t + gamma r_(t+1) + ... + gamma^(k-1) r_(t+k-1), the SMDP paragraph's, consistent with the
    target's gamma^k bootstrap; 'sum': r_t + ... + r_(t+k-1), Algorithm 1 line 19's R_* <- R_* + r_t
    (docs/learning.md)."""
    shardable: bool = False
    """SHDRLN only: each UAV's draws and warm-up depend on its own flight alone, so that it learns
    exactly as in a fleet of any size and a fleet can run as UAV shards. The SPN draws for every UAV
    every slot (not only in slots where some UAV picks a skill), and updates start at the slot by
    which every UAV's S-ER surely holds ``warmup`` entries (warmup x the longest skill) instead of
    when the fleet's emptiest S-ER first does. False: as earlier runs drew and warmed up."""
    bf16: bool = False
    """Run the networks' matrix multiplies under bfloat16 autocast (losses,
    targets and parameters stay float32): faster on CPUs with AMX-BF16
    (docs/performance.md), with ~3 significant digits in the Q values and logits."""

    def __post_init__(self):
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        for name in ("batch_size", "buffer_size", "warmup"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.target_entropy_start is not None and int(self.target_entropy_updates) < 1:
            raise ValueError("target_entropy_start needs target_entropy_updates >= 1 (the updates it takes to reach "
                             f"target_entropy), got {self.target_entropy_updates!r}")
        for name in ("target_entropy_updates", "actor_delay"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.skill_return not in SKILL_RETURNS:
            raise ValueError(f"skill_return must be one of {', '.join(SKILL_RETURNS)}, got {self.skill_return!r}")
        if self.outcome_head not in OUTCOME_HEADS:
            raise ValueError(f"outcome_head must be one of {', '.join(OUTCOME_HEADS)}, got {self.outcome_head!r}")
        self.hidden = tuple(int(h) for h in self.hidden)
        if not self.hidden or min(self.hidden) < 1:  # a zero width gives a network that cannot learn
            raise ValueError(f"hidden must hold positive widths, one layer at least; got {self.hidden!r}")


# --------------------------------------------------------------- the losses
def _per_agent(x: Tensor) -> Tensor:
    """Scalars per agent (...) as (..., 1, 1), to broadcast over (..., B, A)."""
    return torch.as_tensor(x)[..., None, None]


def soft_target(next_probs: Tensor, next_log_probs: Tensor, q1_next: Tensor, q2_next: Tensor,
                reward: Tensor, done: Tensor, alpha, discount) -> Tensor:
    """Eq. (23) in expectation form: y = r + discount (1 - done) V'(s') with
    V'(s') = sum_a pi(a|s') [min(Q1', Q2')(s', a) - alpha log pi(a|s')].

    next_probs, next_log_probs, q1_next, q2_next: (..., B, A); reward, done:
    (..., B); alpha: a scalar or one per agent (...); discount: a scalar or
    (..., B) (gamma**duration). Returns y (..., B).
    """
    soft_q = torch.minimum(q1_next, q2_next) - _per_agent(alpha) * next_log_probs
    v_next = (next_probs * soft_q).sum(-1)
    return reward + discount * (1.0 - done) * v_next


def critic_loss(q1: Tensor, q2: Tensor, action: Tensor, target: Tensor) -> Tensor:
    """Eq. (24) for both critics: mean over the batch of (Q1(s,a) - y)^2 + (Q2(s,a) - y)^2.

    q1, q2: (..., B, A) all actions' values; action: (..., B) long; target:
    (..., B). Returns (...).
    """
    a = action.unsqueeze(-1)
    q1a = q1.gather(-1, a).squeeze(-1)
    q2a = q2.gather(-1, a).squeeze(-1)
    return ((q1a - target) ** 2).mean(-1) + ((q2a - target) ** 2).mean(-1)


def actor_loss(probs: Tensor, log_probs: Tensor, q1: Tensor, q2: Tensor, alpha) -> Tensor:
    """Eq. (25) in expectation form: mean over the batch of
    sum_a pi(a|s) [alpha log pi(a|s) - min(Q1, Q2)(s, a)].

    The critics' values are constants here (pass them detached). Shapes as
    in :func:`soft_target`; returns (...).
    """
    inside = _per_agent(alpha) * log_probs - torch.minimum(q1, q2)
    return (probs * inside).sum(-1).mean(-1)


def alpha_loss(log_alpha: Tensor, probs: Tensor, log_probs: Tensor, target_entropy: float) -> Tensor:
    """Eq. (22) in expectation form: mean over the batch of
    sum_a pi(a|s) [-alpha (log pi(a|s) + H0)], alpha = exp(log_alpha).

    Equals alpha (H(pi) - H0) per state; the policy terms are constants here
    (pass them detached). log_alpha: scalar or (...); returns (...).
    """
    alpha = _per_agent(log_alpha.exp())
    return (probs * (-alpha * (log_probs + target_entropy))).sum(-1).mean(-1)


def scheduled_target_entropy(config: SacConfig, updates: int) -> float:
    """H0 for the actor's update after ``updates`` earlier ones: ``target_entropy_start`` moving
    linearly to ``target_entropy`` over ``target_entropy_updates`` updates, then ``target_entropy``."""
    if config.target_entropy_start is None:
        return float(config.target_entropy)
    done = min(1.0, updates / config.target_entropy_updates)
    return float(config.target_entropy_start + done * (config.target_entropy - config.target_entropy_start))


# --------------------------------------------------------------- the fleet
def _clone(tree):
    """A deep copy of a nested state dict, so later updates cannot change it."""
    return copy.deepcopy(tree)


class FleetDiscreteSAC:
    """U independent discrete-SAC agents, batched.

    Args:
        n_agents: U.
        obs_dim: input features of each agent's state.
        n_actions: A, discrete actions (17 atomic actions, or the 6 skills).
        config: hyperparameters.
        seed: seeds the initial weights and the action sampling.
        network: builds the actor and the critics, ``network(n_nets, obs_dim, n_actions, hidden, generator)``
            -> a module (n_nets, B, obs_dim) -> (n_nets, B, n_actions) (default: :class:`FleetMLP`), with
            ``features(x)`` (what it reads of each action's outcome, or None) that its forward takes.
        rows: the agents are these rows of a larger fleet (:class:`FleetRows`, ``count`` = U): the
            initial weights and the action draws are the whole fleet's, the shard's rows kept
            (default: the agents are the whole fleet). Only with the default network.
        device: where the networks, optimiser and updates run (:func:`~learning.batched.resolve_device`);
            the weights are drawn on the CPU first, so a seed starts from the same ones on any device.
    """

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, config: SacConfig | None = None,
                 seed: int = 0, network: Callable[..., torch.nn.Module] = FleetMLP, rows: FleetRows | None = None,
                 device: str = "cpu"):
        self.config = cfg = config if config is not None else SacConfig()
        self.device = resolve_device(device)
        if cfg.bf16 and self.device.type == "cpu" and not native_bf16():
            warnings.warn("bf16 autocast on a CPU without AMX or AVX512-BF16 is emulated and runs far slower "
                          "than float32 here; leave bf16 off on this machine", RuntimeWarning, stacklevel=2)
        self.n_agents, self.obs_dim, self.n_actions = int(n_agents), int(obs_dim), int(n_actions)
        init_seed, act_seed = np.random.SeedSequence(seed).generate_state(2)
        g = torch.Generator().manual_seed(int(init_seed))
        U = self.n_agents
        if rows is not None and (rows.count != U or network is not FleetMLP):
            raise ValueError(f"rows {rows} must count the {U} agents, with the default network")
        self.fleet_rows = rows
        if rows is None:
            self.actor = network(U, obs_dim, n_actions, cfg.hidden, generator=g)
            self.critic = network(2 * U, obs_dim, n_actions, cfg.hidden, generator=g)
        else:  # the whole fleet's draws, then this shard's agents (critics: q1 rows, then q2 rows)
            n, mine = rows.total, range(rows.first, rows.first + U)
            self.actor = network(n, obs_dim, n_actions, cfg.hidden, generator=g).take(mine)
            self.critic = network(2 * n, obs_dim, n_actions, cfg.hidden, generator=g).take(
                [*mine, *(n + j for j in mine)])
        self.actor, self.critic = self.actor.to(self.device), self.critic.to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.full((U,), float(np.log(cfg.init_alpha)), requires_grad=cfg.autotune,
                                    device=self.device)
        groups = [{"params": list(self.actor.parameters()), "lr": cfg.actor_lr},
                  {"params": list(self.critic.parameters()), "lr": cfg.critic_lr}]
        if cfg.autotune:
            groups.append({"params": [self.log_alpha], "lr": cfg.alpha_lr})
        # One Adam for the three parameter sets (Adam is elementwise, so each
        # agent's and each network's step is exactly its own).
        self.optimizer = torch.optim.Adam(groups, fused=True)
        self.rng = torch.Generator().manual_seed(int(act_seed))
        self.updates = 0

    def _autocast(self):
        if self.config.bf16:
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    @property
    def alpha(self) -> Tensor:
        """(U,) current temperatures."""
        return self.log_alpha.detach().exp()

    def policy(self, obs: Tensor, features: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """(probs, log_probs), each (U, B, A), of the actor on obs (U, B, D) (``features``: the networks'
        ``features(obs)``, when computed already)."""
        with self._autocast():
            logits = self.actor(obs, features)
        log_probs = F.log_softmax(logits.float(), dim=-1)
        return log_probs.exp(), log_probs

    def probs(self, obs: Tensor) -> Tensor:
        """(U, B, D) -> (U, B, A) action probabilities."""
        return self.policy(torch.as_tensor(obs, dtype=torch.float32, device=self.device))[0]

    def q_values(self, obs: Tensor, target: bool = False, features: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Both critics' values (U, B, A) on obs (U, B, D), in one batched call (``features`` as in
        :meth:`policy`)."""
        net = self.critic_target if target else self.critic
        if features is not None:
            features = features.repeat(2, *(1,) * (features.dim() - 1))
        with self._autocast():
            q = net(obs.repeat(2, 1, 1), features)
        q = q.float().view(2, self.n_agents, *q.shape[1:])
        return q[0], q[1]

    @torch.no_grad()
    def act(self, obs: np.ndarray, greedy: bool = False) -> np.ndarray:
        """One action per row of obs, sampled from pi or its argmax: row j is agent j's state (U, D),
        or, with a single agent (one network flying a whole fleet), any number of rows (N, D)."""
        probs = self.probs(rows_as_batch(obs, self.n_agents))
        # The draws stay on the CPU generator: the same streams on any device.
        probs = (probs[0] if self.n_agents == 1 else probs[:, 0]).cpu()
        if greedy:
            return probs.argmax(-1).numpy()
        if self.fleet_rows is not None:
            return self.fleet_rows.multinomial(probs, self.rng).numpy()
        return torch.multinomial(probs, 1, generator=self.rng).squeeze(-1).numpy()

    def update(self, batch: Mapping[str, Tensor]) -> dict[str, float]:
        """One gradient step of every agent's critics, actor and temperature on
        its own batch (obs (U, B, D), action, reward, done (U, B), next_obs;
        ``duration`` (U, B) for skill transitions), then the soft target update.

        The actor and temperature use this step's critic values Q(s, .)
        (computed once for the critic loss, detached), so the critics, actor
        and alpha step together from one evaluation; the next state's actor
        and target critics are evaluated once, without gradients.
        """
        cfg = self.config
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        obs, next_obs = batch["obs"], batch["next_obs"]
        action, reward, done = batch["action"], batch["reward"], batch["done"]
        discount = cfg.gamma
        if "duration" in batch:
            discount = cfg.gamma ** batch["duration"].to(torch.float32)
        alpha = self.alpha

        # One autocast region (when bf16) so each weight is cast to bf16 once per update. What the
        # networks read of the actions' outcomes (outcome networks; None for an MLP) depends on the
        # states alone: computed once per batch for the actor and the critics, one factory's networks.
        with self._autocast():
            with torch.no_grad():
                next_features = self.actor.features(next_obs)
                next_probs, next_log_probs = self.policy(next_obs, next_features)
                q1_next, q2_next = self.q_values(next_obs, target=True, features=next_features)
                y = soft_target(next_probs, next_log_probs, q1_next, q2_next, reward, done, alpha, discount)
                features = self.actor.features(obs)

            q1, q2 = self.q_values(obs, features=features)
            loss_q = critic_loss(q1, q2, action, y)

            probs, log_probs = self.policy(obs, features)
            loss_pi = actor_loss(probs, log_probs, q1.detach(), q2.detach(), alpha)

        actor_updates = self.updates - cfg.actor_delay
        total = loss_q.sum()
        if actor_updates >= 0:
            total = total + loss_pi.sum()
            if cfg.autotune:
                total = total + alpha_loss(self.log_alpha, probs.detach(), log_probs.detach(),
                                           scheduled_target_entropy(cfg, actor_updates)).sum()
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        polyak_update(self.critic_target, self.critic, cfg.tau)
        self.updates += 1

        with torch.no_grad():
            entropy = -(probs * log_probs).sum(-1).mean()
        return {"critic_loss": float(loss_q.detach().mean()) / 2, "actor_loss": float(loss_pi.detach().mean()),
                "alpha": float(self.alpha.mean()), "entropy": float(entropy),
                "q": float(torch.minimum(q1, q2).detach().gather(-1, action.unsqueeze(-1)).mean())}

    # ------------------------------------------------------------ resume
    def state_dict(self) -> dict:
        """Copies of the networks, targets, log alpha, optimiser and sampling RNG."""
        return _clone({
            "config": asdict(self.config), "updates": self.updates,
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(), "log_alpha": self.log_alpha.detach(),
            "optimizer": self.optimizer.state_dict(), "rng": self.rng.get_state(),
        })

    def policy_state(self) -> dict:
        """What acting needs, no more: the actor's weights (for shipping a trained fleet)."""
        return {"actor": _clone(self.actor.state_dict())}

    def load_policy_state(self, d: Mapping) -> None:
        """Load :meth:`policy_state` (critics, optimiser and temperature stay as built)."""
        self.actor.load_state_dict(d["actor"])

    def load_state_dict(self, d: Mapping) -> None:
        """Restore what :meth:`state_dict` saved (same sizes)."""
        self.actor.load_state_dict(d["actor"])
        self.critic.load_state_dict(d["critic"])
        self.critic_target.load_state_dict(d["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(d["log_alpha"])
        self.optimizer.load_state_dict(_clone(d["optimizer"]))
        self.rng.set_state(d["rng"])
        self.updates = int(d["updates"])
