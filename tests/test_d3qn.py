"""D3QN: the double-Q target by hand, the dueling head, epsilon, target sync."""

import numpy as np
import pytest
import torch

from learning.d3qn import D3qnConfig, DuelingFleetQ, FleetD3QN, double_q_target

T = torch.tensor


def test_double_q_target_by_hand():
    online = T([[1.0, 3.0, 2.0], [5.0, 0.0, 4.0]])
    target = T([[10.0, 20.0, 30.0], [7.0, 8.0, 9.0]])
    y = double_q_target(online, target, T([1.0, 2.0]), T([0.0, 0.0]), 0.5)
    # online picks a* = 1 and 0; target values them 20 and 7 (not the target's own max 30 and 9)
    torch.testing.assert_close(y, T([1.0 + 0.5 * 20.0, 2.0 + 0.5 * 7.0]))
    y = double_q_target(online, target, T([1.0, 2.0]), T([1.0, 0.0]), T([0.5, 0.25]))
    torch.testing.assert_close(y, T([1.0, 2.0 + 0.25 * 7.0]))


def test_dueling_head_is_value_plus_centred_advantage():
    g = torch.Generator().manual_seed(0)
    net = DuelingFleetQ(2, 3, 4, hidden=(8, 6), generator=g)
    x = torch.randn(2, 5, 3, generator=g)
    h = torch.relu(net.trunk(x))
    v, a = net.value(h), net.advantage(h)
    q = net(x)
    torch.testing.assert_close(q.mean(-1, keepdim=True), v)  # advantages average to zero
    torch.testing.assert_close(q - q.mean(-1, keepdim=True), a - a.mean(-1, keepdim=True))


def test_epsilon_schedule_is_linear_then_flat():
    cfg = D3qnConfig(eps_start=1.0, eps_end=0.1, eps_decay_slots=10)
    assert [cfg.epsilon(s) for s in (0, 5, 10, 50)] == pytest.approx([1.0, 0.55, 0.1, 0.1])
    agent = FleetD3QN(3, 2, 4, D3qnConfig(hidden=(8,), eps_start=1.0, eps_end=0.0, eps_decay_slots=4), seed=0)
    obs = np.zeros((3, 2), np.float32)
    greedy = agent.act(obs, greedy=True)
    assert agent.slots == 0  # greedy acting does not advance the schedule
    draws = [agent.act(obs) for _ in range(6)]
    assert agent.slots == 6
    for d in draws[4:]:  # epsilon reached 0: greedy actions
        assert d.tolist() == greedy.tolist()
    assert any(not np.array_equal(d, greedy) for d in draws[:4])  # while epsilon > 0 some actions explore


def _batch(U, D, A, B, seed):
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(U, B, D, generator=g), "next_obs": torch.randn(U, B, D, generator=g),
            "action": torch.randint(0, A, (U, B), generator=g), "reward": torch.randn(U, B, generator=g),
            "done": torch.zeros(U, B)}


def test_target_syncs_every_k_updates():
    agent = FleetD3QN(2, 3, 4, D3qnConfig(hidden=(8,), target_sync=3), seed=0)
    start = [p.clone() for p in agent.q_target.parameters()]
    for step in range(2):
        agent.update(_batch(2, 3, 4, 8, step))
    for p, s in zip(agent.q_target.parameters(), start):
        torch.testing.assert_close(p, s, rtol=0, atol=0)
    agent.update(_batch(2, 3, 4, 8, 2))
    for p, q in zip(agent.q_target.parameters(), agent.q.parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=0)


def test_agents_learn_independently():
    # changing agent 0's rewards must not move agent 1's parameters
    a = FleetD3QN(2, 3, 4, D3qnConfig(hidden=(8,)), seed=0)
    b = FleetD3QN(2, 3, 4, D3qnConfig(hidden=(8,)), seed=0)
    batch = _batch(2, 3, 4, 8, 0)
    other = dict(batch)
    other["reward"] = batch["reward"].clone()
    other["reward"][0] += 5.0  # changes only agent 0's data
    a.update(batch)
    b.update(other)
    torch.testing.assert_close(a.q.value.vectors()[1], b.q.value.vectors()[1], rtol=0, atol=0)
    assert not torch.equal(a.q.value.vectors()[0], b.q.value.vectors()[0])
