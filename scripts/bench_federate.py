"""Federation benchmark: one DFRL round of a 20-UAV fleet, and its cost against a training episode.

    python scripts/bench_federate.py [--quick] [--json] [--n-agents 20] [--threads 1] [--episode-seconds S]
    python scripts/bench_federate.py --virtual-states [--json]

Paper settings for SHDRLN's SPN: 3 x 256 actors over the 129-feature
observation with D = 6 skill outputs, twin critics of the same shape; the
DFRL defaults of :mod:`federation`: M = 128 virtual states, G = 10, eq. (28)
with E = 2 epochs of 4 S-ER batches of 128, tau = 0.1, every link up (V = 1,
the most work). ``dfrl_seconds`` is the median of the rounds, with its parts
``kl_seconds`` (server: the copies on the virtual states and eq. 26),
``aggregate_seconds`` (top-G and eq. 27), ``update_seconds`` (eq. 28 on the
UAVs) and ``check_seconds`` (upload checks and storing the copies);
``fedavg_seconds`` is a FedAvg round for comparison.

``overhead`` = dfrl_seconds / episode_seconds. Without ``--episode-seconds``
the episode is taken as 150 SPN updates (one per slot; the env step and
the DSNs' actions, a few ms per slot, are left out, so this overstates the
overhead slightly): the median of timed discrete-SAC updates of the same
fleet (learning/sac.py, 6 skills, batch 128), times 150.

``--virtual-states`` measures how well each virtual-state sampler separates
similar from dissimilar policies (the study behind the default in
federation/virtual_states.py) on states of kinematic episodes.

With one thread the times are this process's CPU time, immune to other
processes on a shared machine; with more, wall time.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from federation.aggregate import kl_matrix, top_g  # noqa: E402
from federation.link import Link  # noqa: E402
from federation.strategy import FedAvg, FederationRuntime, FleetPolicy, make_strategy  # noqa: E402
from federation.virtual_states import DEFAULT_M, BoxSampler, RecentSampler  # noqa: E402
from learning.batched import FleetMLP, keep_freed_memory  # noqa: E402
from learning.replay import SkillReplay  # noqa: E402
from learning.sac import FleetDiscreteSAC, SacConfig  # noqa: E402

OBS_DIM, N_SKILLS, BATCH, HORIZON, G = 129, 6, 128, 150, 10


def _fleet(n_agents: int, seed: int = 0):
    """An SPN fleet (discrete SAC over the 6 skills) with a filled S-ER."""
    sac = FleetDiscreteSAC(n_agents, OBS_DIM, N_SKILLS, SacConfig(), seed=seed)
    replay = SkillReplay(n_agents, 2_000, OBS_DIM, seed=seed)
    g = np.random.default_rng(seed)
    for _ in range(300):
        U = n_agents
        replay.add(g.random((U, OBS_DIM), np.float32), g.integers(0, N_SKILLS, U), g.random(U, np.float32),
                   g.random((U, OBS_DIM), np.float32), np.zeros(U, np.float32), duration=g.integers(1, 6, U))
    policy = FleetPolicy(actor=sac.actor, q_values=sac.q_values, alpha=lambda: sac.alpha,
                         sample=replay.sample, sizes=replay.sizes)
    return sac, replay, policy


def _runtime(strategy, n_agents: int) -> FederationRuntime:
    sampler = RecentSampler(np.zeros(OBS_DIM), np.ones(OBS_DIM))
    return FederationRuntime(strategy, Link(n_agents, 1.0, seed=0), sampler, n_states=DEFAULT_M, seed=0)


def federate(quick: bool = False, json_out: bool = False, n_agents: int = 20, threads: int = 1,
             episode_seconds: float | None = None) -> dict:
    """Time one DFRL round (and its parts) and a FedAvg round; the overhead against one episode.

    Returns (and prints, as JSON with ``json_out``) ``dfrl_seconds``,
    ``kl_seconds``, ``aggregate_seconds``, ``update_seconds``,
    ``check_seconds``, ``fedavg_seconds``, ``episode_seconds`` (and how it
    was obtained) and ``overhead``.
    """
    if int(n_agents) < 1 or int(threads) < 1:
        raise ValueError(f"n_agents and threads must be positive, got {n_agents!r}, {threads!r}")
    if episode_seconds is not None and not float(episode_seconds) > 0:
        raise ValueError(f"episode_seconds must be positive, got {episode_seconds!r}")
    torch.set_num_threads(int(threads))
    keep_freed_memory()
    clock = time.process_time if int(threads) == 1 else time.perf_counter
    rounds, updates = (3, 4) if quick else (7, 12)
    sac, replay, policy = _fleet(n_agents)
    g = np.random.default_rng(1)
    states = g.random((n_agents, HORIZON, OBS_DIM), dtype=np.float32)  # the episode's states, uploaded

    dfrl, avg = _runtime(make_strategy("dfrl", G=min(G, n_agents)), n_agents), _runtime(FedAvg(), n_agents)
    for rt in (dfrl, avg):
        rt.clock = clock
        rt.round(policy, states)  # warm-up: the server's and the scratch copies of the actor
    parts = {k: [] for k in ("seconds", "kl_seconds", "aggregate_seconds", "update_seconds")}
    fed = []
    for _ in range(rounds):
        s = dfrl.round(policy, states)
        for k in parts:
            parts[k].append(s[k])
        fed.append(avg.round(policy, states)["seconds"])
    med = {k: float(np.median(v)) for k, v in parts.items()}

    source = "given"
    update_ms = None
    if episode_seconds is None:
        batch = replay.sample(BATCH)
        sac.update(batch)
        ms = []
        for _ in range(updates):
            batch = replay.sample(BATCH)
            t0 = clock()
            sac.update(batch)
            ms.append((clock() - t0) * 1e3)
        update_ms = float(np.median(ms))
        episode_seconds = HORIZON * update_ms / 1e3
        source = f"{HORIZON} x the median of {updates} SPN updates (learning/sac.py, {n_agents} agents, batch {BATCH})"
    result = {
        "n_agents": int(n_agents), "threads": int(threads), "clock": "cpu" if int(threads) == 1 else "wall",
        "rounds": rounds, "obs_dim": OBS_DIM, "n_skills": N_SKILLS, "hidden": list(sac.config.hidden),
        "M": DEFAULT_M, "G": min(G, n_agents), "epochs": dfrl.strategy.update.epochs,
        "batches": dfrl.strategy.update.batches, "batch": dfrl.strategy.update.batch_size,
        "tau": dfrl.strategy.update.tau,
        "dfrl_seconds": med["seconds"], "kl_seconds": med["kl_seconds"],
        "aggregate_seconds": med["aggregate_seconds"], "update_seconds": med["update_seconds"],
        "check_seconds": med["seconds"] - med["kl_seconds"] - med["aggregate_seconds"] - med["update_seconds"],
        "fedavg_seconds": float(np.median(fed)), "spn_update_ms": update_ms,
        "episode_seconds": float(episode_seconds), "episode_seconds_source": source,
        "overhead": med["seconds"] / float(episode_seconds),
    }
    _print(result, json_out)
    return result


def _print(result: dict, json_out: bool) -> None:
    if json_out:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:26s} {v:.4f}" if isinstance(v, float) else f"{k:26s} {v}")


# ------------------------------------------------------------ virtual states
def _episode_states(n_agents: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(U, T, D) states of one kinematic episode of random actions, and the Box."""
    from learning.baselines import RandomPolicy
    from learning.loop import fly_episode
    from mjsim.env import FleetEnv
    from mjsim.fleet import paper_fleet

    env = FleetEnv(paper_fleet(n_agents), backend="kinematic", seed=seed)
    policy = RandomPolicy(n_agents, int(env.single_action_space.n), seed)
    traj = [s.obs for s in fly_episode(policy, env, seed, HORIZON)]
    space = env.single_observation_space
    return np.stack(traj, axis=1), space.low, space.high



def _probs(net: FleetMLP, states: np.ndarray) -> np.ndarray:
    x = torch.as_tensor(states).unsqueeze(0).expand(net.n_agents, -1, -1)
    with torch.no_grad():
        return torch.softmax(net(x), -1).numpy()


def _separation(net, sampler, same: np.ndarray, m: int, reps: int) -> dict:
    off = ~np.eye(len(same), dtype=bool)
    ratios, precision = [], []
    group = int(same[0].sum())
    for rep in range(reps):
        a = kl_matrix(_probs(net, sampler.sample(m, np.random.default_rng(rep))))
        ratios.append(a[~same].mean() / a[same & off].mean())
        groups = top_g(a, group)
        precision.append(np.mean([same[j, groups[j]].mean() for j in range(len(same))]))
    return {"ratio": float(np.mean(ratios)), "ratio_std": float(np.std(ratios)),
            "top_g_precision": float(np.mean(precision))}


def virtual_state_study(json_out: bool = False, n_agents: int = 20, m: int = DEFAULT_M, reps: int = 5) -> dict:
    """KL(dissimilar pairs) / KL(similar pairs) and top-G precision under each sampler.

    ``trained``: one initial SPN copied to all UAVs, each copy slightly
    perturbed, then fine-tuned for 60 Adam steps on its own UAV's states of
    one kinematic episode towards one of two state-dependent skill choices
    (argmax of a fixed random linear map): UAVs 0..U/2-1 towards the first,
    the rest towards the second. Similar pairs share the target.
    ``random``: independent initialisations, UAVs j and j + U/2 holding
    copies 5 % apart. ``recent`` holds another episode's states of every UAV.
    """
    torch.set_num_threads(1)
    half = n_agents // 2
    train_states, low, high = _episode_states(n_agents, seed=0)
    held_out, _, _ = _episode_states(n_agents, seed=1)
    samplers = [BoxSampler(low, high), RecentSampler(low, high)]
    for j in range(n_agents):
        samplers[1].observe(j, held_out[j])
    g = torch.Generator().manual_seed(0)
    net = FleetMLP(n_agents, OBS_DIM, N_SKILLS, generator=g)
    net.load_vectors(net.vectors()[:1].repeat(n_agents, 1))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.01 * p.abs().mean() * torch.randn(p.shape, generator=g))
    x = torch.as_tensor(train_states)
    maps = torch.randn(2, OBS_DIM, N_SKILLS, generator=g)
    y = torch.stack([(x[j] @ maps[int(j >= half)]).argmax(-1) for j in range(n_agents)])
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(60):
        loss = F.cross_entropy(net(x).reshape(-1, N_SKILLS), y.reshape(-1)) * n_agents
        opt.zero_grad()
        loss.backward()
        opt.step()
    idx = np.arange(n_agents)
    same_trained = (idx[:, None] >= half) == (idx[None, :] >= half)
    rand = FleetMLP(n_agents, OBS_DIM, N_SKILLS, generator=torch.Generator().manual_seed(5))
    v = rand.vectors()
    v[half:2 * half] = v[:half] + 0.05 * v[:half].abs().mean() * torch.randn(half, v.shape[1], generator=g)
    rand.load_vectors(v)
    same_random = (idx[:, None] % half) == (idx[None, :] % half)
    result = {"n_agents": n_agents, "M": m, "reps": reps}
    for s in samplers:
        result[f"trained_{s.name}"] = _separation(net, s, same_trained, m, reps)
        result[f"random_{s.name}"] = _separation(rand, s, same_random, m, reps)
    if json_out:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:16s} {v}")
    return result


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer rounds and updates")
    p.add_argument("--json", dest="json_out", action="store_true", help="print one JSON line")
    p.add_argument("--n-agents", type=int, default=20, help="fleet size U (default 20)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--episode-seconds", type=float, default=None,
                   help="seconds of one SHDRLN training episode (default: 150 timed SPN updates)")
    p.add_argument("--virtual-states", action="store_true", help="run the virtual-state sampler study instead")
    a = p.parse_args(argv)
    if a.n_agents < 2 or a.threads < 1:
        p.error("--n-agents must be at least 2 and --threads positive")
    if a.episode_seconds is not None and not a.episode_seconds > 0:
        p.error("--episode-seconds must be positive")
    if a.virtual_states:
        return virtual_state_study(json_out=a.json_out, n_agents=a.n_agents)
    return federate(quick=a.quick, json_out=a.json_out, n_agents=a.n_agents, threads=a.threads,
                    episode_seconds=a.episode_seconds)


if __name__ == "__main__":
    main()
