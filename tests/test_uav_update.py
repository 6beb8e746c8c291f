"""Eq. (28) on a tiny fleet against an independent autograd computation."""

import numpy as np
import pytest
import torch
from torch import nn

from federation.uav_update import UavUpdateConfig, eq28_step, uav_update
from learning.batched import FleetMLP

U, IN, OUT, HID, B = 3, 4, 5, (6,), 7


def tiny(seed):
    return FleetMLP(U, IN, OUT, HID, generator=torch.Generator().manual_seed(seed))


def plain(net: FleetMLP, j: int) -> nn.Sequential:
    seq = nn.Sequential(nn.Linear(IN, HID[0]), nn.ReLU(), nn.Linear(HID[0], OUT)).double()
    seq.load_state_dict({k: v.double() for k, v in net.agent_state(j).items()})
    return seq


def expected_step(theta: FleetMLP, bar: FleetMLP, obs, q1, q2, alpha, tau, j, rate=None):
    """theta_j - tau 2 (theta_j - bar_j) - rate grad L_pi(bar_j) (rate: tau unless given), L_pi written out
    here in float64."""
    net = plain(bar, j)
    logits = net(obs[j].double())
    p = torch.softmax(logits, -1)
    q = torch.minimum(q1[j], q2[j]).double()
    loss = (p * (alpha[j] * torch.log(p) - q)).sum(-1).mean()
    grads = torch.autograd.grad(loss, list(net.parameters()))
    g = torch.cat([x.reshape(-1) for x in grads])  # Linear order: weight (out, in), bias: agent_vector's order
    th, tb = theta.agent_vector(j).double(), bar.agent_vector(j).double()
    rate = tau if rate is None else rate
    return th - tau * 2 * (th - tb) - rate * g, float(loss.detach())


def test_one_step_equals_the_hand_computed_step():
    theta, bar = tiny(0), tiny(1)
    gen = torch.Generator().manual_seed(2)
    obs = torch.randn(U, B, IN, generator=gen)
    q1, q2 = torch.randn(U, B, OUT, generator=gen), torch.randn(U, B, OUT, generator=gen)
    alpha = torch.tensor([0.01, 0.2, 1.0])
    want = [expected_step(theta, bar, obs, q1, q2, alpha, 0.1, j) for j in range(U)]
    loss = eq28_step(theta, bar, obs, q1, q2, alpha, 0.1)
    for j in range(U):
        np.testing.assert_allclose(theta.agent_vector(j).double(), want[j][0], rtol=1e-5, atol=1e-6)
        assert float(loss[j]) == pytest.approx(want[j][1], rel=1e-5)


@pytest.mark.parametrize("rate", [0.0, 1e-4, 0.5])
def test_policy_rate_scales_only_the_policy_difference_term(rate):
    theta, bar = tiny(0), tiny(1)
    gen = torch.Generator().manual_seed(3)
    obs = torch.randn(U, B, IN, generator=gen)
    q1, q2 = 50 * torch.randn(U, B, OUT, generator=gen), 50 * torch.randn(U, B, OUT, generator=gen)
    alpha = torch.tensor([0.01, 0.2, 1.0])
    want = [expected_step(theta, bar, obs, q1, q2, alpha, 0.1, j, rate)[0] for j in range(U)]
    eq28_step(theta, bar, obs, q1, q2, alpha, 0.1, policy_rate=rate)
    for j in range(U):
        np.testing.assert_allclose(theta.agent_vector(j).double(), want[j], rtol=1e-5, atol=1e-6)
    if rate == 0.0:  # the pull alone: theta - bar shrinks by exactly 1 - 2 tau
        np.testing.assert_allclose(theta.vectors() - bar.vectors(), 0.8 * (tiny(0).vectors() - bar.vectors()),
                                   rtol=1e-5, atol=1e-6)


def test_policy_rate_must_not_be_negative():
    with pytest.raises(ValueError, match="policy_rate"):
        UavUpdateConfig(policy_rate=-1e-4)


def test_mask_leaves_other_uavs_untouched_and_bar_unchanged():
    theta, bar = tiny(0), tiny(1)
    before, bar_before = theta.vectors().clone(), bar.vectors().clone()
    gen = torch.Generator().manual_seed(5)
    obs = torch.randn(U, B, IN, generator=gen)
    q = torch.randn(U, B, OUT, generator=gen)
    alpha = torch.full((U,), 0.1)
    want1, _ = expected_step(theta, bar, obs, q, q, alpha, 0.1, 1)
    eq28_step(theta, bar, obs, q, q, alpha, 0.1, mask=torch.tensor([False, True, False]))
    after = theta.vectors()
    assert torch.equal(after[0], before[0]) and torch.equal(after[2], before[2])
    np.testing.assert_allclose(after[1].double(), want1, rtol=1e-5, atol=1e-6)
    assert torch.equal(bar.vectors(), bar_before)


def test_zero_policy_gradient_pulls_by_two_tau_per_step():
    # Equal Q for every action and alpha 0: L_pi is constant in theta_bar, so
    # only the proximal term acts: theta - bar shrinks by (1 - 2 tau) per step.
    theta, target = tiny(0), tiny(1).vectors()
    batch = {"obs": torch.randn(U, B, IN, generator=torch.Generator().manual_seed(0))}
    gap = theta.vectors() - target

    def q_values(obs):
        return torch.ones(U, obs.shape[1], OUT), torch.ones(U, obs.shape[1], OUT)

    cfg = UavUpdateConfig(tau=0.1, epochs=2, batches=3, batch_size=B)
    out = uav_update(theta, target, q_values, torch.zeros(U), lambda n: batch, cfg)
    assert out["steps"] == 6
    np.testing.assert_allclose(theta.vectors() - target, gap * 0.8 ** 6, rtol=1e-4, atol=1e-6)


def test_no_receivers_is_a_no_op():
    theta = tiny(0)
    before = theta.vectors().clone()
    out = uav_update(theta, tiny(1).vectors(), None, torch.zeros(U), None, mask=np.zeros(U, bool))
    assert out["steps"] == 0 and torch.equal(theta.vectors(), before)
