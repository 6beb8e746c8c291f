"""Learning-update benchmark: one discrete-SAC update of a 20-agent fleet.

    python scripts/bench_learn.py [--quick] [--json] [--n-agents 20] [--threads 1]

Paper sizes: batch 128 per agent, 3 x 256 MLPs, 129 inputs, 17 actions,
twin critics with targets, learned temperature. Three ways of doing the same
math are timed in one run, in interleaved rounds (the order rotates every
round, so all see the same machine load):

- ``fleet``: :class:`learning.sac.FleetDiscreteSAC`, all agents in batched
  modules (float32);
- ``fleet_bf16``: the same with the networks under bfloat16 autocast;
- ``separate``: U independent agents, each with its own plain
  ``torch.nn.Sequential`` actor, two critics, two target critics and Adam
  optimisers, looped in Python, using the same loss functions.

``fleet_update_ms`` and ``separate_update_ms`` are medians over the rounds
of the mean update time; ``batched_speedup`` is the median of the per-round
ratios separate / fleet (``*_bf16`` for the bf16 fleet).

Two floors under any fleet update of this math, timed in the same rounds:

- ``matmul_floor_ms`` (``matmul_bf16_floor_ms``): only the update's matrix
  products, forward and backward, on preallocated float32 (bf16) tensors:
  no bias, activation, softmax, loss, cast or allocation;
- ``optimizer_floor_ms``: only the fused Adam step over the fleet's actor,
  critics and temperatures plus the soft target update, on fixed gradients.

``batched_speedup_ceiling`` (``_bf16``) is the median of the per-round ratios
separate / (matmul floor + optimizer floor): no fleet update of this math
can beat the separate agents by more on this machine. ``floor_ratio``
(``_bf16``) is the median of the per-round ratios fleet / (matmul floor +
optimizer floor): how far the fleet update is above its own floor.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from torch import nn  # noqa: E402

from learning.batched import cpu_numerics, keep_freed_memory, polyak_update  # noqa: E402
from learning.sac import FleetDiscreteSAC, SacConfig, actor_loss, alpha_loss, critic_loss, soft_target  # noqa: E402
from mjsim import actions as mjsim_actions  # noqa: E402
from mjsim.observation import ObservationLayout  # noqa: E402

#: The paper fleet's observation and action sizes, and the paper's batch.
OBS_DIM, N_ACTIONS, BATCH = ObservationLayout().size, mjsim_actions.N_ACTIONS, 128


def _plain(dims) -> nn.Sequential:
    layers = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers += [nn.Linear(a, b)] + ([nn.ReLU()] if i < len(dims) - 2 else [])
    return nn.Sequential(*layers)


class SeparateSAC:
    """One plain discrete-SAC agent (the loop baseline): the update of
    :class:`FleetDiscreteSAC` for a single agent with ordinary torch modules."""

    def __init__(self, fleet: FleetDiscreteSAC, j: int):
        cfg = self.config = fleet.config
        dims = fleet.actor.dims
        self.actor, self.q1, self.q2 = _plain(dims), _plain(dims), _plain(dims)
        self.actor.load_state_dict(fleet.actor.agent_state(j))
        self.q1.load_state_dict(fleet.critic.agent_state(j))
        self.q2.load_state_dict(fleet.critic.agent_state(fleet.n_agents + j))
        self.q1_target = copy.deepcopy(self.q1).requires_grad_(False)
        self.q2_target = copy.deepcopy(self.q2).requires_grad_(False)
        self.log_alpha = torch.tensor(float(np.log(cfg.init_alpha)), requires_grad=True)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.opt_critic = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=cfg.critic_lr,
                                           fused=True)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr, fused=True)

    def update(self, obs, action, reward, next_obs, done) -> None:
        cfg = self.config
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            next_log_probs = F.log_softmax(self.actor(next_obs), -1)
            y = soft_target(next_log_probs.exp(), next_log_probs, self.q1_target(next_obs),
                            self.q2_target(next_obs), reward, done, alpha, cfg.gamma)
        q1, q2 = self.q1(obs), self.q2(obs)
        loss_q = critic_loss(q1, q2, action, y)
        log_probs = F.log_softmax(self.actor(obs), -1)
        probs = log_probs.exp()
        loss_pi = actor_loss(probs, log_probs, q1.detach(), q2.detach(), alpha)
        loss_alpha = alpha_loss(self.log_alpha, probs.detach(), log_probs.detach(), cfg.target_entropy)
        for opt in (self.opt_actor, self.opt_critic, self.opt_alpha):
            opt.zero_grad(set_to_none=True)
        (loss_q + loss_pi + loss_alpha).backward()
        for opt in (self.opt_actor, self.opt_critic, self.opt_alpha):
            opt.step()
        with torch.no_grad():
            for tgt, src in ((self.q1_target, self.q1), (self.q2_target, self.q2)):
                torch._foreach_lerp_(list(tgt.parameters()), list(src.parameters()), cfg.tau)


class MatmulFloor:
    """The matrix products of one fleet update, and nothing else, on preallocated tensors.

    Forward: the actor on s and s' (U nets each), the critics on s and the
    target critics on s' (2U nets each). Backward, for the actor and the
    critics: every layer's weight gradient, and the input gradient of every
    layer but the first (the states need none).
    """

    def __init__(self, fleet: FleetDiscreteSAC, dtype: torch.dtype):
        U, B, dims = fleet.n_agents, fleet.config.batch_size, fleet.actor.dims
        g = torch.Generator().manual_seed(0)

        def rand(*shape):
            return torch.randn(*shape, generator=g).to(dtype)

        self.forward = []  # (x, w, out): out = x @ w
        self.backward = []
        for n, trained in ((U, True), (U, False), (2 * U, True), (2 * U, False)):
            for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
                x, w, y = rand(n, B, a), rand(n, a, b), rand(n, B, b)
                self.forward.append((x, w, y))
                if trained:
                    self.backward.append((x.transpose(1, 2), y, rand(n, a, b)))  # dW = x^T dy
                    if i > 0:
                        self.backward.append((y, w.transpose(1, 2), rand(n, B, a)))  # dx = dy W^T

    def run(self) -> None:
        for a, b, out in self.forward + self.backward:
            torch.bmm(a, b, out=out)


class OptimizerFloor:
    """The fleet's fused Adam step and soft target update, on fixed gradients."""

    def __init__(self, fleet: FleetDiscreteSAC, batch: dict[str, torch.Tensor]):
        fleet.update(batch)  # creates the optimiser state
        fleet.optimizer.zero_grad(set_to_none=False)
        g = torch.Generator().manual_seed(0)
        for group in fleet.optimizer.param_groups:
            for p in group["params"]:
                p.grad = torch.randn(p.shape, generator=g) * 1e-3
        self.fleet = fleet

    def run(self) -> None:
        self.fleet.optimizer.step()
        polyak_update(self.fleet.critic_target, self.fleet.critic, self.fleet.config.tau)


def _batch(n_agents: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    U, B = n_agents, BATCH
    return {"obs": torch.randn(U, B, OBS_DIM, generator=g), "next_obs": torch.randn(U, B, OBS_DIM, generator=g),
            "action": torch.randint(0, N_ACTIONS, (U, B), generator=g), "reward": torch.randn(U, B, generator=g),
            "done": torch.zeros(U, B)}


def learn(quick: bool = False, json_out: bool = False, n_agents: int = 20, threads: int = 1) -> dict:
    """Time one fleet update (float32 and bf16) against U separate agents' updates.

    Returns (and prints, as JSON with ``json_out``) ``fleet_update_ms``,
    ``fleet_bf16_update_ms``, ``separate_update_ms``, ``batched_speedup``,
    ``batched_speedup_bf16`` (medians of per-round ratios) and their spread.
    """
    if int(n_agents) < 1 or int(threads) < 1:
        raise ValueError(f"n_agents and threads must be positive, got {n_agents!r}, {threads!r}")
    torch.set_num_threads(int(threads))
    keep_freed_memory()
    # One thread: this process's CPU time, immune to time lost to other processes on a shared machine.
    # More threads: wall time, since waiting OpenMP threads spin and would count as work.
    clock = time.process_time if int(threads) == 1 else time.perf_counter
    rounds, per_round = (5, 2) if quick else (9, 4)
    fleet = FleetDiscreteSAC(n_agents, OBS_DIM, N_ACTIONS, SacConfig(), seed=0)
    fleet_bf16 = FleetDiscreteSAC(n_agents, OBS_DIM, N_ACTIONS, SacConfig(bf16=True), seed=0)
    separate = [SeparateSAC(fleet, j) for j in range(n_agents)]
    batch = _batch(n_agents, seed=1)
    rows = [{k: v[j] for k, v in batch.items()} for j in range(n_agents)]

    def run_separate():
        for agent, row in zip(separate, rows):
            agent.update(row["obs"], row["action"], row["reward"], row["next_obs"], row["done"])

    matmul = MatmulFloor(fleet, torch.float32)
    matmul_bf16 = MatmulFloor(fleet, torch.bfloat16)
    optimizer = OptimizerFloor(FleetDiscreteSAC(n_agents, OBS_DIM, N_ACTIONS, SacConfig(), seed=0), batch)
    candidates = {"fleet": lambda: fleet.update(batch), "fleet_bf16": lambda: fleet_bf16.update(batch),
                  "separate": run_separate, "matmul": matmul.run, "matmul_bf16": matmul_bf16.run,
                  "optimizer": optimizer.run}
    for f in candidates.values():  # warm-up: allocator, optimiser states, kernels
        f()
        f()
    names = list(candidates)
    ms = {k: [] for k in names}
    for r in range(rounds):
        for k in names[r % len(names):] + names[:r % len(names)]:
            t0 = clock()
            for _ in range(per_round):
                candidates[k]()
            ms[k].append((clock() - t0) / per_round * 1e3)
    med = {k: float(np.median(v)) for k, v in ms.items()}
    ratio = np.asarray(ms["separate"]) / np.asarray(ms["fleet"])
    ratio_bf16 = np.asarray(ms["separate"]) / np.asarray(ms["fleet_bf16"])
    ceiling = np.asarray(ms["separate"]) / (np.asarray(ms["matmul"]) + np.asarray(ms["optimizer"]))
    ceiling_bf16 = np.asarray(ms["separate"]) / (np.asarray(ms["matmul_bf16"]) + np.asarray(ms["optimizer"]))
    result = {
        "n_agents": int(n_agents), "threads": int(threads), "batch": BATCH, "hidden": list(fleet.config.hidden),
        "obs_dim": OBS_DIM, "n_actions": N_ACTIONS, "clock": "cpu" if int(threads) == 1 else "wall",
        **cpu_numerics(),
        "rounds": rounds, "updates_per_round": per_round,
        "fleet_update_ms": med["fleet"], "fleet_bf16_update_ms": med["fleet_bf16"],
        "separate_update_ms": med["separate"],
        "batched_speedup": float(np.median(ratio)), "batched_speedup_min": float(ratio.min()),
        "batched_speedup_max": float(ratio.max()),
        "batched_speedup_bf16": float(np.median(ratio_bf16)), "batched_speedup_bf16_min": float(ratio_bf16.min()),
        "batched_speedup_bf16_max": float(ratio_bf16.max()),
        "matmul_floor_ms": med["matmul"], "matmul_bf16_floor_ms": med["matmul_bf16"],
        "optimizer_floor_ms": med["optimizer"],
        "batched_speedup_ceiling": float(np.median(ceiling)),
        "batched_speedup_ceiling_bf16": float(np.median(ceiling_bf16)),
        # How far the fleet update is above the floors of its own math: 1 would be casts, biases,
        # activations, losses and allocation for free.
        "floor_ratio": float(np.median(np.asarray(ms["fleet"]) / (np.asarray(ms["matmul"])
                                                                   + np.asarray(ms["optimizer"])))),
        "floor_ratio_bf16": float(np.median(np.asarray(ms["fleet_bf16"]) / (np.asarray(ms["matmul_bf16"])
                                                                             + np.asarray(ms["optimizer"])))),
    }
    if json_out:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:28s} {v:.3f}" if isinstance(v, float) else f"{k:28s} {v}")
    return result


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer, shorter rounds")
    p.add_argument("--json", dest="json_out", action="store_true", help="print one JSON line")
    p.add_argument("--n-agents", type=int, default=20, help="fleet size U (default 20)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    a = p.parse_args(argv)
    if a.n_agents < 1 or a.threads < 1:
        p.error("--n-agents and --threads must be positive")
    return learn(quick=a.quick, json_out=a.json_out, n_agents=a.n_agents, threads=a.threads)


if __name__ == "__main__":
    main()
