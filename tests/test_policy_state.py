"""A shipped model holds only what greedy acting needs; loaded into a fresh
agent it acts exactly as the trained one."""

import numpy as np
import pytest
import test_agents as ta
import test_shdrln as ts

from learning.agents import D3qnAgent, SacAgent
from learning.d3qn import D3qnConfig
from learning.sac import SacConfig


@pytest.mark.parametrize("make", [
    lambda seed: SacAgent(3, 2, 3, SacConfig(**ta.SMALL_SAC), seed=seed),
    lambda seed: D3qnAgent(3, 2, 3, D3qnConfig(**ta.SMALL_D3QN), seed=seed),
])
def test_flat_agents_policy_state_acts_like_the_trained_agent(make):
    trained = make(0)
    ta.run(trained, 200)
    fresh = make(7)
    state = trained.policy_state()
    assert "replay" not in state and "optimizer" not in str(state.keys())
    fresh.load_policy_state(state)
    obs = np.random.default_rng(0).random((3, 2), dtype=np.float32)
    np.testing.assert_array_equal(fresh.act(obs, greedy=True), trained.act(obs, greedy=True))
    np.testing.assert_array_equal(ta.greedy_table(fresh), ta.greedy_table(trained))
    with pytest.raises(ValueError, match="policy is for agent"):
        (SacAgent if isinstance(fresh, D3qnAgent) else D3qnAgent)(3, 2, 3, seed=0).load_policy_state(state)


def test_shdrln_policy_state_has_no_replay_and_acts_like_the_trained_agent():
    obs, reward = ts.scripted_env()
    a = ts.make_agent(seed=3)
    a.reset(obs[0])
    ts.run(a, obs, reward, 8)
    state = a.policy_state()
    assert set(state) == {"spn", "dsns"} and set(state["spn"]) == {"actor"}
    b = ts.make_agent(seed=11)
    b.load_policy_state(state)
    for x in obs[:4]:
        a.reset(x)
        b.reset(x)
        np.testing.assert_array_equal(a.act(x, greedy=True), b.act(x, greedy=True))
