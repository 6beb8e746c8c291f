"""The lossy link: reproducible draws, V = 0 is no federation, V = 1 always exchanges."""


import numpy as np
import pytest
import tiny_fleet
import torch

from federation.link import Link
from federation.strategy import FederationRuntime, make_strategy
from federation.virtual_states import BoxSampler

U, D, A = 4, 5, 3


def tiny_agent(seed=0):
    return tiny_fleet.tiny_agent(U, D, A, seed)


def runtime(name, success, seed=0):
    return FederationRuntime(make_strategy(name, G=2), Link(U, success, seed=seed),
                             BoxSampler(np.zeros(D), np.ones(D)), n_states=16, seed=seed)


def test_draws_are_reproducible_from_the_seed_and_the_state_dict():
    a, b = Link(6, 0.5, seed=7), Link(6, 0.5, seed=7)
    first = [a.draw() for _ in range(3)]
    assert all(np.array_equal(x.upload, b.draw().upload) for x in first)
    saved = a.state_dict()
    want = [a.draw() for _ in range(4)]
    c = Link(6, 0.5, seed=123)
    c.load_state_dict(saved)
    got = [c.draw() for _ in range(4)]
    for w, g in zip(want, got):
        assert np.array_equal(w.upload, g.upload) and np.array_equal(w.download, g.download)
    other = Link(6, 0.5, seed=8)
    assert not all(np.array_equal(w.upload, other.draw().upload) for w in want)


def test_success_rate_is_v_and_uploads_and_downloads_are_independent():
    link = Link(1000, 0.25, seed=0)
    draws = [link.draw() for _ in range(4)]
    up = np.stack([d.upload for d in draws])
    down = np.stack([d.download for d in draws])
    assert up.mean() == pytest.approx(0.25, abs=0.02) and down.mean() == pytest.approx(0.25, abs=0.02)
    assert (up & down).mean() == pytest.approx(0.0625, abs=0.01)
    with pytest.raises(ValueError):
        Link(3, 1.5)


@pytest.mark.parametrize("name", ["fedavg", "dfrl"])
def test_v_zero_is_exactly_no_federation(name):
    agent = tiny_agent()
    before = agent.learner.actor.vectors().clone()
    rng_before = agent.replay.state_dict()["rng"]
    rt = runtime(name, 0.0)
    for _ in range(5):
        stats = rt.round(agent)
        assert stats["uploads"] == 0 and stats["exchanged"] == 0
    assert torch.equal(agent.learner.actor.vectors(), before)
    assert torch.equal(agent.replay.state_dict()["rng"], rng_before)  # not even a batch drawn
    assert not rt.has.any() and np.isnan(rt.last_kl).all()


@pytest.mark.parametrize("name", ["fedavg", "dfrl"])
def test_v_one_always_exchanges(name):
    agent = tiny_agent()
    rt = runtime(name, 1.0)
    for r in range(5):
        before = agent.learner.actor.vectors().clone()
        stats = rt.round(agent)
        assert stats["uploads"] == U and stats["exchanged"] == U and stats["copies"] == U
        changed = not torch.equal(agent.learner.actor.vectors(), before)
        # DFRL steps every round; FedAvg changes the fleet once, then all UAVs already hold the mean.
        assert changed == (name == "dfrl" or r == 0)
    if name == "fedavg":  # after a FedAvg round every UAV holds the same policy
        v = agent.learner.actor.vectors()
        assert torch.allclose(v, v[:1].expand_as(v))
