"""Discrete SAC: the losses of eqs. 22-25 by hand, the fleet update against
separate plain agents, determinism, temperature behaviour."""

import dataclasses
import math

import bench_learn
import numpy as np
import pytest
import torch

from learning.sac import (
    FleetDiscreteSAC,
    SacConfig,
    actor_loss,
    alpha_loss,
    critic_loss,
    scheduled_target_entropy,
    soft_target,
)

T = torch.tensor
# One agent, a batch of two states, two actions.
PROBS = T([[0.5, 0.5], [0.25, 0.75]], dtype=torch.float64)
Q1 = T([[1.0, 2.0], [3.0, 0.0]], dtype=torch.float64)
Q2 = T([[2.0, 1.0], [1.0, 4.0]], dtype=torch.float64)  # min(Q1, Q2) = [[1, 1], [1, 0]]


def test_soft_target_by_hand():
    y = soft_target(PROBS, PROBS.log(), Q1, Q2, T([1.0, -1.0], dtype=torch.float64), T([0.0, 1.0], dtype=torch.float64),
                    alpha=T(0.1, dtype=torch.float64), discount=0.9)
    # row 0: V' = 0.5 (1 - 0.1 ln .5) + 0.5 (1 - 0.1 ln .5) = 1.0693147; y = 1 + 0.9 V'
    # row 1: terminal, y = r = -1
    torch.testing.assert_close(y, T([1.96238325, -1.0], dtype=torch.float64), rtol=0, atol=1e-8)


def test_soft_target_smdp_discount_and_per_agent_alpha():
    # two agents, alpha 0 and 0.1; agent 1's transitions lasted 1 and 3 slots
    probs, zeros = torch.stack([PROBS, PROBS]), torch.zeros(2, 2, dtype=torch.float64)
    y = soft_target(probs, probs.log(), torch.stack([Q1, Q1]), torch.stack([Q2, Q2]), zeros, zeros,
                    alpha=T([0.0, 0.1], dtype=torch.float64),
                    discount=T([[0.9, 0.9], [0.9, 0.9 ** 3]], dtype=torch.float64))
    # agent 0, alpha 0: V' = 1 and 0.25 * 1 + 0.75 * 0 = 0.25
    # agent 1 row 1: V' = 0.25 (1 - 0.1 ln .25) + 0.75 (0 - 0.1 ln .75) = 0.28465736 + 0.02157616 = 0.30623352
    expect = T([[0.9, 0.225], [0.9 * 1.0693147, 0.729 * 0.30623352]], dtype=torch.float64)
    torch.testing.assert_close(y, expect, rtol=0, atol=1e-7)


def test_critic_loss_by_hand():
    q1 = T([[1.0, 2.0], [3.0, 4.0]])
    q2 = T([[0.0, 1.0], [2.0, 2.0]])
    loss = critic_loss(q1, q2, T([1, 0]), T([1.5, 2.0]))
    # Q1(s,a) = [2, 3], Q2(s,a) = [1, 2]: ((.5^2 + 1^2) + (.5^2 + 0^2)) / 2 = 0.625 + 0.125
    assert loss.shape == ()
    assert loss.item() == pytest.approx(0.75, abs=1e-7)


def test_actor_loss_by_hand():
    loss = actor_loss(PROBS, PROBS.log(), Q1, Q2, alpha=T(0.1, dtype=torch.float64))
    # row 0: 0.1 ln .5 - 1 = -1.0693147; row 1: .25 (0.1 ln .25 - 1) + .75 (0.1 ln .75) = -0.30623352
    assert loss.item() == pytest.approx((-1.0693147 - 0.30623352) / 2, abs=1e-7)


def test_actor_loss_gradient_prefers_the_better_action():
    logits = torch.zeros(1, 2, requires_grad=True)
    lp = torch.log_softmax(logits, -1)
    actor_loss(lp.exp(), lp, T([[0.0, 1.0]]), T([[0.0, 1.0]]), alpha=T(0.01)).backward()
    assert logits.grad[0, 1] < 0 < logits.grad[0, 0]  # descent raises the logit of the action worth 1


def test_alpha_loss_by_hand_and_its_gradient():
    log_alpha = torch.tensor(math.log(0.1), dtype=torch.float64, requires_grad=True)
    loss = alpha_loss(log_alpha, PROBS, PROBS.log(), target_entropy=-1.0)
    # per state: -0.1 (sum p ln p + H0): row 0 -0.1 (ln .5 - 1) = 0.16931472,
    # row 1: sum p ln p = .25 ln .25 + .75 ln .75 = -0.56233514 -> 0.15623351
    assert loss.item() == pytest.approx(0.16277412, abs=1e-7)
    loss.backward()
    # d/d log_alpha of alpha (H - H0) is the loss itself: positive, so alpha falls (entropy above -1)
    assert log_alpha.grad.item() == pytest.approx(0.16277412, abs=1e-7)
    # with a target above the entropy the gradient turns negative: alpha rises
    log_alpha.grad = None
    alpha_loss(log_alpha, PROBS, PROBS.log(), target_entropy=math.log(2)).backward()
    assert log_alpha.grad.item() < 0


def _batch(U, D, A, B, seed, duration=False):
    g = torch.Generator().manual_seed(seed)
    b = {"obs": torch.randn(U, B, D, generator=g), "next_obs": torch.randn(U, B, D, generator=g),
         "action": torch.randint(0, A, (U, B), generator=g), "reward": torch.randn(U, B, generator=g),
         "done": (torch.rand(U, B, generator=g) < 0.2).float()}
    if duration:
        b["duration"] = torch.randint(1, 6, (U, B), generator=g)
    return b


def test_fleet_update_equals_separate_plain_agents():
    U, D, A = 3, 6, 4
    cfg = SacConfig(hidden=(16, 16))
    fleet = FleetDiscreteSAC(U, D, A, cfg, seed=0)
    separate = [bench_learn.SeparateSAC(fleet, j) for j in range(U)]
    for step in range(3):
        batch = _batch(U, D, A, 8, seed=step)
        fleet.update(batch)
        for j, agent in enumerate(separate):
            agent.update(batch["obs"][j], batch["action"][j], batch["reward"][j], batch["next_obs"][j],
                         batch["done"][j])
    for j, agent in enumerate(separate):
        for name, t in fleet.actor.agent_state(j).items():
            torch.testing.assert_close(t, agent.actor.state_dict()[name], rtol=1e-5, atol=1e-6)
        for name, t in fleet.critic.agent_state(U + j).items():
            torch.testing.assert_close(t, agent.q2.state_dict()[name], rtol=1e-5, atol=1e-6)
        for name, t in fleet.critic_target.agent_state(j).items():
            torch.testing.assert_close(t, agent.q1_target.state_dict()[name], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(fleet.log_alpha[j], agent.log_alpha.detach(), rtol=1e-6, atol=1e-7)


def test_update_is_deterministic_and_seeded():
    def run(seed):
        sac = FleetDiscreteSAC(2, 5, 3, SacConfig(hidden=(8,)), seed=seed)
        for step in range(4):
            sac.update(_batch(2, 5, 3, 16, seed=step, duration=True))
        return torch.cat([sac.actor.vectors().flatten(), sac.critic.vectors().flatten(), sac.log_alpha.detach()])
    torch.testing.assert_close(run(1), run(1), rtol=0, atol=0)
    assert not torch.equal(run(1), run(2))


def test_duration_changes_the_target_only_through_the_discount():
    sac = FleetDiscreteSAC(1, 4, 3, SacConfig(hidden=(8,), gamma=0.5), seed=0)
    b = _batch(1, 4, 3, 6, seed=0)
    b1 = dict(b, duration=torch.ones(1, 6, dtype=torch.int64))
    a, c = FleetDiscreteSAC(1, 4, 3, SacConfig(hidden=(8,), gamma=0.5), seed=0), sac
    a.update(b)
    c.update(b1)  # duration 1 everywhere is the plain one-slot update
    torch.testing.assert_close(a.critic.vectors(), c.critic.vectors(), rtol=0, atol=0)


def test_temperature_with_the_paper_target_only_falls():
    sac = FleetDiscreteSAC(2, 4, 5, SacConfig(hidden=(8,)), seed=0)
    alphas = [sac.alpha.clone()]
    for step in range(20):
        sac.update(_batch(2, 4, 5, 16, seed=step))
        alphas.append(sac.alpha.clone())
    a = torch.stack(alphas)
    assert (a[1:] < a[:-1]).all()
    assert a[0].tolist() == pytest.approx([0.01, 0.01])
    fixed = FleetDiscreteSAC(2, 4, 5, SacConfig(hidden=(8,), autotune=False), seed=0)
    fixed.update(_batch(2, 4, 5, 16, seed=0))
    assert fixed.alpha.tolist() == pytest.approx([0.01, 0.01])


def test_target_entropy_schedule_by_hand():
    paper = SacConfig()
    assert [scheduled_target_entropy(paper, n) for n in (0, 10**6)] == [-1.0, -1.0]
    cfg = SacConfig(target_entropy=0.5, target_entropy_start=2.5, target_entropy_updates=100)
    assert [scheduled_target_entropy(cfg, n) for n in (0, 25, 50, 100, 101, 10**6)] == \
        pytest.approx([2.5, 2.0, 1.5, 0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="target_entropy_updates >= 1"):
        SacConfig(target_entropy_start=2.0)
    with pytest.raises(ValueError, match="target_entropy_updates must be >= 0"):
        SacConfig(target_entropy_updates=-1)
    with pytest.raises(ValueError, match="actor_delay must be >= 0"):
        SacConfig(actor_delay=-1)


def test_update_uses_the_scheduled_target(monkeypatch):
    import learning.sac as sac_module

    seen = []
    real = sac_module.alpha_loss

    def recording(log_alpha, probs, log_probs, target_entropy):
        seen.append(target_entropy)
        return real(log_alpha, probs, log_probs, target_entropy)

    monkeypatch.setattr(sac_module, "alpha_loss", recording)
    cfg = SacConfig(hidden=(8,), target_entropy=-1.0, target_entropy_start=3.0, target_entropy_updates=4)
    sac = FleetDiscreteSAC(2, 4, 5, cfg, seed=0)
    for step in range(6):
        sac.update(_batch(2, 4, 5, 16, seed=step))
    assert seen == pytest.approx([3.0, 2.0, 1.0, 0.0, -1.0, -1.0])
    # With a delay the schedule starts at the actor's first update.
    seen.clear()
    delayed = FleetDiscreteSAC(2, 4, 5, dataclasses.replace(cfg, actor_delay=3), seed=0)
    for step in range(6):
        delayed.update(_batch(2, 4, 5, 16, seed=step))
    assert seen == pytest.approx([3.0, 2.0, 1.0])


def test_actor_delay_trains_the_critics_alone_then_all_three():
    sac = FleetDiscreteSAC(2, 4, 5, SacConfig(hidden=(8,), actor_delay=2), seed=0)

    def snapshot():
        return ([p.detach().clone() for p in sac.actor.parameters()],
                [p.detach().clone() for p in sac.critic.parameters()], sac.alpha.clone())

    def same(a, b):
        return all(torch.equal(x, y) for x, y in zip(a, b))

    before = snapshot()
    for step in range(2):
        sac.update(_batch(2, 4, 5, 16, seed=step))
    during = snapshot()
    assert same(during[0], before[0]) and torch.equal(during[2], before[2])
    assert not same(during[1], before[1])
    sac.update(_batch(2, 4, 5, 16, seed=2))
    after = snapshot()
    assert not same(after[0], during[0]) and not torch.equal(after[2], during[2])


def test_a_start_above_ln_a_raises_the_temperature_where_the_paper_target_lowers_it():
    # 5 actions: every entropy is below ln 5 = 1.61 < 3 and above -1. Adam's first step is the
    # gradient's sign, alpha (H - H0) per state.
    up = FleetDiscreteSAC(2, 4, 5, SacConfig(hidden=(8,), target_entropy_start=3.0, target_entropy_updates=10),
                          seed=0)
    down = FleetDiscreteSAC(2, 4, 5, SacConfig(hidden=(8,)), seed=0)
    for sac in (up, down):
        sac.update(_batch(2, 4, 5, 16, seed=0))
    assert (up.alpha > 0.01).all() and (down.alpha < 0.01).all()


def test_act_shapes_greedy_and_sampling():
    sac = FleetDiscreteSAC(3, 4, 5, SacConfig(hidden=(8,)), seed=0)
    obs = np.random.default_rng(0).normal(size=(3, 4)).astype(np.float32)
    greedy = sac.act(obs, greedy=True)
    probs = sac.probs(torch.as_tensor(obs).unsqueeze(1))[:, 0].detach()
    assert greedy.dtype == np.int64 and greedy.tolist() == probs.argmax(-1).tolist()
    torch.testing.assert_close(probs.sum(-1), torch.ones(3))
    draws = np.stack([sac.act(obs) for _ in range(400)])
    freq = (draws[:, 0, None] == np.arange(5)).mean(0)
    assert np.abs(freq - probs[0].numpy()).max() < 0.08


def test_bf16_update_stays_close_to_float32():
    a = FleetDiscreteSAC(2, 6, 4, SacConfig(hidden=(32, 32)), seed=0)
    b = FleetDiscreteSAC(2, 6, 4, SacConfig(hidden=(32, 32), bf16=True), seed=0)
    batch = _batch(2, 6, 4, 16, seed=0)
    la, lb = a.update(batch), b.update(batch)
    assert lb["critic_loss"] == pytest.approx(la["critic_loss"], rel=0.05)
    assert b.actor.vectors().dtype == torch.float32
    torch.testing.assert_close(b.critic.vectors(), a.critic.vectors(), rtol=0, atol=5e-3)


@pytest.mark.parametrize("native", [True, False])
def test_bf16_warns_only_where_the_cpu_emulates_it(monkeypatch, native):
    import warnings

    import learning.sac as sac_module
    monkeypatch.setattr(sac_module, "native_bf16", lambda: native)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        FleetDiscreteSAC(1, 3, 2, SacConfig(hidden=(4,), bf16=True), seed=0)
        FleetDiscreteSAC(1, 3, 2, SacConfig(hidden=(4,)), seed=0)
    emulated = [w for w in caught if "without AMX" in str(w.message)]
    assert len(emulated) == (0 if native else 1)
