"""Flat fleet agents: learning a toy MDP with a known optimum, determinism,
and an exact resume from state_dict."""

import numpy as np
import pytest
import torch

from learning.agents import D3qnAgent, FleetAgent, SacAgent
from learning.d3qn import D3qnConfig
from learning.sac import SacConfig


class ToyChain:
    """Two states, three actions, U UAVs. In state 0 action BEST[j][0] pays 1,
    in state 1 action BEST[j][1] pays 1 and every other action pays 0; action
    2 moves to the other state, the rest stay. With gamma < 1 the optimal
    greedy action in each state is the paying one, and it differs between
    UAVs, so each must learn its own."""

    BEST = np.array([[2, 0], [1, 2], [0, 1]])

    def __init__(self, n_agents, seed):
        self.U = n_agents
        self.rng = np.random.default_rng(seed)
        self.state = np.zeros(self.U, dtype=int)

    def obs(self, state=None):
        s = self.state if state is None else state
        return np.eye(2, dtype=np.float32)[s]

    def step(self, action):
        best = self.BEST[np.arange(self.U) % 3, self.state]
        reward = (action == best).astype(np.float32)
        self.state = np.where(action == 2, 1 - self.state, self.state)
        # occasional random restarts keep both states visited
        restart = self.rng.random(self.U) < 0.3
        self.state = np.where(restart, self.rng.integers(0, 2, self.U), self.state)
        return self.obs(), reward


def run(agent, slots, seed=0):
    env = ToyChain(agent.n_agents, seed)
    obs = env.obs()
    agent.reset(obs)
    losses = {}
    for _ in range(slots):
        action = agent.act(obs)
        next_obs, reward = env.step(action)
        zeros = np.zeros(agent.n_agents, bool)
        losses = agent.observe(obs, action, reward, next_obs, zeros, zeros, {}) or losses
        obs = next_obs
    return losses


def greedy_table(agent):
    return np.stack([agent.act(np.repeat(np.eye(2, dtype=np.float32)[[s]], agent.n_agents, 0), greedy=True)
                     for s in (0, 1)], axis=1)


SMALL_SAC = dict(hidden=(32, 32), batch_size=32, warmup=64, buffer_size=2_000, actor_lr=1e-3, gamma=0.5)
SMALL_D3QN = dict(hidden=(32, 32), batch_size=32, warmup=64, buffer_size=2_000, lr=1e-3, gamma=0.5,
                  target_sync=50, eps_decay_slots=300)


def test_sac_learns_each_uavs_optimal_action_on_the_toy_chain():
    agent = SacAgent(3, 2, 3, SacConfig(**SMALL_SAC), seed=0)
    losses = run(agent, 400)
    assert set(losses) >= {"critic_loss", "actor_loss", "alpha", "entropy"}
    assert greedy_table(agent).tolist() == ToyChain.BEST.tolist()


def test_d3qn_learns_each_uavs_optimal_action_on_the_toy_chain():
    agent = D3qnAgent(3, 2, 3, D3qnConfig(**SMALL_D3QN), seed=0)
    losses = run(agent, 600)
    assert "q_loss" in losses
    assert greedy_table(agent).tolist() == ToyChain.BEST.tolist()


def test_no_update_before_warmup():
    agent = SacAgent(2, 2, 3, SacConfig(**SMALL_SAC), seed=0)
    before = agent.learner.actor.vectors().clone()
    assert run(agent, 63) == {}
    torch.testing.assert_close(agent.learner.actor.vectors(), before, rtol=0, atol=0)
    assert run(agent, 1) != {}  # the 64th transition completes the warm-up


def _tensors(tree):
    if isinstance(tree, torch.Tensor):
        yield tree
    elif isinstance(tree, dict):
        for k in sorted(tree, key=str):
            yield from _tensors(tree[k])
    elif isinstance(tree, (list, tuple)):
        for v in tree:
            yield from _tensors(v)


@pytest.mark.parametrize("make", [lambda: SacAgent(3, 2, 3, SacConfig(**SMALL_SAC), seed=5),
                                  lambda: D3qnAgent(3, 2, 3, D3qnConfig(**SMALL_D3QN), seed=5)],
                         ids=["sac", "d3qn"])
def test_same_seed_gives_identical_parameters(make):
    a, b = make(), make()
    run(a, 120)
    run(b, 120)
    for x, y in zip(_tensors(a.state_dict()), _tensors(b.state_dict())):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


@pytest.mark.parametrize("make", [lambda seed: SacAgent(3, 2, 3, SacConfig(**SMALL_SAC), seed=seed),
                                  lambda seed: D3qnAgent(3, 2, 3, D3qnConfig(**SMALL_D3QN), seed=seed)],
                         ids=["sac", "d3qn"])
def test_state_dict_resume_is_bit_identical(make):
    # run k slots, save, load into a fresh agent, run k more == run 2k straight
    k = 90
    straight = make(0)
    run(straight, k, seed=1)
    state = straight.state_dict()
    resumed = make(99)  # another seed: everything must come from the state
    resumed.load_state_dict(state)
    run(straight, k, seed=2)
    run(resumed, k, seed=2)
    for x, y in zip(_tensors(straight.state_dict()), _tensors(resumed.state_dict())):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    obs = np.eye(2, dtype=np.float32)[[0, 1, 0]]
    assert straight.act(obs).tolist() == resumed.act(obs).tolist()


def test_protocol_config_and_wrong_state():
    sac, dqn = SacAgent(2, 4, seed=0), D3qnAgent(2, 4, seed=0)
    assert isinstance(sac, FleetAgent) and isinstance(dqn, FleetAgent)
    cfg = sac.config()
    assert cfg["algo"] == "sac" and cfg["n_actions"] == 17 and cfg["gamma"] == 0.98 and cfg["hidden"] == [256] * 3
    assert cfg["warmup"] == 1_000 and cfg["init_alpha"] == 0.01 and cfg["target_entropy"] == -1.0
    assert dqn.config()["algo"] == "d3qn"
    with pytest.raises(ValueError, match="d3qn"):
        sac.load_state_dict(dqn.state_dict())
