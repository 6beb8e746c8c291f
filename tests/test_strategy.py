"""Strategies and the runtime: FedAvg, DFRL targets, validated uploads, exact resume."""

import logging
from types import SimpleNamespace

import numpy as np
import pytest
import tiny_fleet
import torch

from federation.link import Link
from federation.strategy import Dfrl, FedAvg, FederationRuntime, check_upload, fleet_policy, make_strategy
from federation.virtual_states import DEFAULT_SAMPLER, BoxSampler, RecentSampler, make_sampler
from learning.sac import SacConfig

U, D, A = 5, 5, 3


def tiny_agent(seed=0):
    return tiny_fleet.tiny_agent(U, D, A, seed)


def runtime(strategy, success=1.0, sampler=None, seed=0, mode="exchange"):
    sampler = sampler if sampler is not None else BoxSampler(np.zeros(D), np.ones(D))
    return FederationRuntime(strategy, Link(U, success, seed=seed, mode=mode), sampler, n_states=16, seed=seed)


def test_fedavg_of_identical_agents_changes_nothing():
    agent = tiny_agent()
    actor = agent.learner.actor
    actor.load_vectors(actor.vectors()[:1].repeat(U, 1))
    before = actor.vectors().clone()
    stats = runtime(FedAvg()).round(agent)
    assert stats["exchanged"] == U and stats["mean_kl"] == 0.0
    assert torch.equal(actor.vectors(), before)


def test_fedavg_replaces_every_receiver_by_the_mean():
    agent = tiny_agent()
    actor = agent.learner.actor
    mean = actor.vectors().double().mean(0)
    runtime(FedAvg()).round(agent)
    np.testing.assert_allclose(actor.vectors().double(), mean.expand(U, -1), rtol=1e-6, atol=1e-7)


def test_dfrl_targets_are_the_means_of_the_top_g_copies():
    copies = {j: np.full(3, float(j), np.float32) for j in range(4)}
    kl = np.array([[0.0, 0.1, 0.9, 0.4],
                   [0.2, 0.0, 0.3, 0.5],
                   [0.6, 0.1, 0.0, 0.2],
                   [0.7, 0.8, 0.1, 0.0]])
    targets = Dfrl(G=2).aggregate(copies, [0, 2, 3], kl)
    # Column j: 0 -> {0, 1}; 2 -> {2, 3}; 3 -> {3, 2}.
    np.testing.assert_allclose(targets[0], 0.5)
    np.testing.assert_allclose(targets[2], 2.5)
    np.testing.assert_allclose(targets[3], 2.5)
    assert set(targets) == {0, 2, 3}


def test_dfrl_round_moves_only_receivers():
    agent = tiny_agent()
    actor = agent.learner.actor
    before = actor.vectors().clone()
    rt = runtime(Dfrl(G=3))
    download = np.array([True, False, True, True, False])
    uploads = {j: before[j].numpy().copy() for j in range(U)}
    stats = rt.exchange(agent, uploads, download)
    after = actor.vectors()
    assert stats["exchanged"] == 3 and stats["uav_update_steps"] == 8
    for j in range(U):
        assert torch.equal(after[j], before[j]) != bool(download[j])
    assert np.isfinite(rt.last_kl).all() and (np.diag(rt.last_kl) == 0).all()


def test_check_upload_reasons():
    good = np.zeros(4, np.float32)
    assert check_upload(good, 4) is None
    assert "shape" in check_upload(np.zeros(3, np.float32), 4)
    assert "dtype" in check_upload(np.zeros(4, np.float64), 4)
    assert "non-finite" in check_upload(np.array([0, np.inf, 0, 0], np.float32), 4)
    assert "norm" in check_upload(np.full(4, 10.0, np.float32), 4, max_norm=5.0)
    assert "not an array" in check_upload([0.0] * 4, 4)
    # A masked array hides its NaN from np.isfinite; the check sees the memory that would be stored.
    assert "1 non-finite" in check_upload(np.ma.masked_invalid(np.array([0, np.nan, 0, 0], np.float32)), 4)


@pytest.mark.parametrize("name", ["fedavg", "dfrl"])
def test_a_masked_nan_upload_is_rejected_and_the_next_round_is_clean(name):
    good = tiny_agent()
    vecs = good.learner.actor.vectors().numpy().copy()
    rt = runtime(make_strategy(name, G=2))
    bad = vecs[2].copy()
    bad[5] = np.nan
    uploads = {j: vecs[j].copy() for j in range(U)}
    uploads[2] = np.ma.masked_invalid(bad)
    stats = rt.exchange(good, uploads, np.ones(U, bool))
    assert stats["rejected"] == 1 and rt.last_rejections[0][0] == 2 and not rt.has[2]
    assert np.isfinite(rt.copies[rt.has]).all()
    # The next round, with every upload clean, runs (nothing stored made it raise).
    clean = {j: v.copy() for j, v in enumerate(good.learner.actor.vectors().numpy())}
    assert rt.exchange(good, clean, np.ones(U, bool))["rejected"] == 0
    assert np.isfinite(good.learner.actor.vectors().numpy()).all()


@pytest.mark.parametrize("name", ["fedavg", "dfrl"])
def test_bad_uploads_are_rejected_and_the_others_aggregates_are_unchanged(name, caplog):
    good = tiny_agent()
    vecs = good.learner.actor.vectors().numpy().copy()
    reference = tiny_agent()  # the same fleet; UAVs 3 and 4 simply do not upload
    rt_ref = runtime(make_strategy(name, G=2))
    rt_ref.exchange(reference, {j: vecs[j].copy() for j in range(3)}, np.ones(U, bool))

    nan = vecs[3].copy()
    nan[7] = np.nan
    uploads = {0: vecs[0].copy(), 1: vecs[1].copy(), 2: vecs[2].copy(), 3: nan, 4: vecs[4][:-1].copy()}
    rt = runtime(make_strategy(name, G=2))
    with caplog.at_level(logging.WARNING, logger="federation"):
        stats = rt.exchange(good, uploads, np.ones(U, bool))
    assert stats["rejected"] == 2 and [j for j, _ in rt.last_rejections] == [3, 4]
    assert "non-finite" in rt.last_rejections[0][1] and "shape" in rt.last_rejections[1][1]
    assert "UAV 3" in caplog.text and "UAV 4" in caplog.text
    after, ref = good.learner.actor.vectors(), reference.learner.actor.vectors()
    assert torch.equal(after[3:], torch.as_tensor(vecs[3:]))  # the senders keep their parameters
    assert torch.equal(after, ref)                           # and nobody else saw them
    assert np.isnan(rt.last_kl[3:]).all() and np.isnan(rt.last_kl[:, 3:]).all()


def _same_round(rt, rt_ref, agent, reference):
    """The two runtimes and fleets ended the round alike: parameters, copies held, KL, sampler pool."""
    assert torch.equal(agent.learner.actor.vectors(), reference.learner.actor.vectors())
    np.testing.assert_array_equal(rt.has, rt_ref.has)
    np.testing.assert_array_equal(rt.copies, rt_ref.copies)
    np.testing.assert_array_equal(rt.last_kl, rt_ref.last_kl)
    pool, ref_pool = getattr(rt.sampler, "pool", {}), getattr(rt_ref.sampler, "pool", {})
    assert sorted(pool) == sorted(ref_pool) and all(np.array_equal(pool[k], ref_pool[k]) for k in pool)


@pytest.mark.parametrize("name", ["fedavg", "dfrl"])
@pytest.mark.parametrize("bad", [-1, U, 10**6, np.int64(-1), 2.5, "1"])
def test_an_upload_for_an_id_outside_the_fleet_is_rejected_and_the_round_goes_on(name, bad, caplog):
    # UAV U-1 does not upload: a key of -1 must not become its copy (nor its target).
    good, reference = tiny_agent(), tiny_agent()
    vecs = good.learner.actor.vectors().numpy().copy()
    rt_ref = runtime(make_strategy(name, G=2))
    rt_ref.exchange(reference, {j: vecs[j].copy() for j in range(U - 1)}, np.ones(U, bool))

    uploads = {j: vecs[j].copy() for j in range(U - 1)}
    uploads[bad] = vecs[0] + 0.5  # a plausible vector: only its id is wrong
    rt = runtime(make_strategy(name, G=2))
    with caplog.at_level(logging.WARNING, logger="federation"):
        stats = rt.exchange(good, uploads, np.ones(U, bool))
    assert stats["rejected"] == 1 and stats["exchanged"] == U - 1
    [(key, reason)] = rt.last_rejections
    assert key is bad and ("outside the fleet" in reason or "not an integer" in reason)
    assert repr(bad) in caplog.text or str(int(bad)) in caplog.text
    assert not rt.has[U - 1] and rt.last_accepted == list(range(U - 1))
    _same_round(rt, rt_ref, good, reference)


BAD_STATES = {
    "one column too many": np.zeros((10, D + 1), np.float32),
    "one state, not a list of them": np.zeros(D, np.float32),
    "three dimensions": np.zeros((2, 10, D), np.float32),
    "strings": np.full((10, D), "0.5"),
    "objects": np.full((10, D), 0.5, dtype=object),
    "complex": np.zeros((10, D), np.complex64),
    "a string": "states",
    "ragged": [[0.5] * D, [0.5] * (D - 1)],
}


@pytest.mark.parametrize("sampler", ["box", "recent"])
@pytest.mark.parametrize("bad", sorted(BAD_STATES))
def test_malformed_states_reject_that_uav_only_and_the_round_goes_on(sampler, bad, caplog):
    good, reference = tiny_agent(), tiny_agent()
    vecs = good.learner.actor.vectors().numpy().copy()
    states = {j: np.random.default_rng(j).random((10, D)).astype(np.float32) for j in range(U)}
    kept = [0, 1, 2, 4]  # the run without UAV 3's upload
    rt_ref = runtime(make_strategy("dfrl", G=2), sampler=make_sampler(sampler, np.zeros(D), np.ones(D)))
    rt_ref.exchange(reference, {j: vecs[j].copy() for j in kept}, np.ones(U, bool), {j: states[j] for j in kept})

    rt = runtime(make_strategy("dfrl", G=2), sampler=make_sampler(sampler, np.zeros(D), np.ones(D)))
    with caplog.at_level(logging.WARNING, logger="federation"):
        stats = rt.exchange(good, {j: vecs[j].copy() for j in range(U)}, np.ones(U, bool),
                            {**states, 3: BAD_STATES[bad]})
    assert stats["rejected"] == 1 and stats["exchanged"] == U - 1
    [(key, reason)] = rt.last_rejections
    assert key == 3 and "states" in reason and "UAV 3" in caplog.text
    _same_round(rt, rt_ref, good, reference)
    assert torch.equal(good.learner.actor.vectors()[3], torch.as_tensor(vecs[3]))  # the sender keeps its own


def test_an_array_of_states_too_short_for_the_fleet_rejects_the_uavs_it_lacks():
    agent = tiny_agent()
    vecs = agent.learner.actor.vectors().numpy().copy()
    rt = runtime(FedAvg(), sampler=RecentSampler(np.zeros(D), np.ones(D)))
    stats = rt.exchange(agent, {j: vecs[j].copy() for j in range(U)}, np.ones(U, bool),
                        np.full((U - 2, 10, D), 0.5, np.float32))
    assert [j for j, _ in rt.last_rejections] == [U - 2, U - 1] and stats["exchanged"] == U - 2
    assert sorted(rt.sampler.pool) == list(range(U - 2))


def test_a_rejected_uav_also_loses_its_stale_copy():
    agent = tiny_agent()
    vecs = agent.learner.actor.vectors().numpy().copy()
    rt = runtime(FedAvg())
    rt.exchange(agent, {j: vecs[j].copy() for j in range(U)}, np.zeros(U, bool))
    assert rt.has.all()
    rt.exchange(agent, {0: np.full_like(vecs[0], np.nan)}, np.zeros(U, bool))
    assert not rt.has[0] and rt.has[1:].all()


def _run(agent, rt, rounds, states):
    out = []
    for r in range(rounds):
        stats = rt.round(agent, states=states[r])
        stats.pop("seconds"), stats.pop("kl_seconds"), stats.pop("aggregate_seconds"), stats.pop("update_seconds")
        out.append((stats, agent.learner.actor.vectors().clone(), rt.last_kl.copy()))
    return out


@pytest.mark.parametrize("mode", ["exchange", "separate"])
def test_state_dict_round_trip_reproduces_the_next_rounds_exactly(mode):
    g = np.random.default_rng(1)
    states = g.random((6, U, 10, D)).astype(np.float32)

    def fresh():
        return tiny_agent(), runtime(Dfrl(G=3), success=0.6, sampler=RecentSampler(np.zeros(D), np.ones(D)),
                                     seed=4, mode=mode)

    agent, rt = fresh()
    _run(agent, rt, 3, states[:3])
    saved_rt, saved_sac, saved_replay = rt.state_dict(), agent.learner.state_dict(), agent.replay.state_dict()
    want = _run(agent, rt, 3, states[3:])

    agent2, rt2 = fresh()
    agent2.learner.load_state_dict(saved_sac)
    agent2.replay.load_state_dict(saved_replay)
    rt2.load_state_dict(saved_rt)
    got = _run(agent2, rt2, 3, states[3:])
    assert any(w[0]["exchanged"] not in (0, U) for w in want)  # the link mattered
    for (ws, wv, wk), (gs, gv, gk) in zip(want, got):
        assert ws == pytest.approx(gs, nan_ok=True)
        assert torch.equal(wv, gv)
        np.testing.assert_array_equal(wk, gk)


def test_the_default_virtual_states_are_uniform_in_the_box():
    # The paper's server "randomly generates" its M virtual states: it needs nothing from the UAVs.
    assert DEFAULT_SAMPLER == "box"
    low, high = np.zeros(D), np.ones(D)
    sampler = make_sampler(DEFAULT_SAMPLER, low, high)
    assert type(sampler) is BoxSampler
    sampler.observe(0, np.full((4, D), 0.5, np.float32))  # uploaded states are not used
    states = sampler.sample(256, np.random.default_rng(0))
    assert states.shape == (256, D) and (states >= 0).all() and (states <= 1).all()
    assert len(np.unique(states[:, 0])) == 256


def test_fleet_policy_needs_a_sac_and_a_replay():
    with pytest.raises(TypeError):
        fleet_policy(SimpleNamespace(learner=None, replay=None))
    with pytest.raises(ValueError):
        make_strategy("fedprox")


def test_kl_outputs_round_trip_and_draw(tmp_path):
    from federation.plots import kl_heatmap, kl_npz, mean_kl, mean_kl_curve, read_kl_npz
    from mjsim.outputs import write_bytes, write_figure

    agent, rt = tiny_agent(), runtime(Dfrl(G=2), success=0.5, seed=2)
    mats = []
    for _ in range(3):
        rt.round(agent)
        mats.append(rt.last_kl.copy())
    write_bytes(tmp_path / "kl.npz", kl_npz([1, 2, 3], mats))
    ep, kl = read_kl_npz(tmp_path / "kl.npz")
    np.testing.assert_array_equal(ep, [1, 2, 3])
    np.testing.assert_array_equal(kl, np.stack(mats))  # NaN where the server held no copy
    assert mean_kl(np.array([[0.0, 1.0], [3.0, 0.0]])) == 2.0 and np.isnan(mean_kl(np.full((2, 2), np.nan)))
    for png in (write_figure(tmp_path / "kl.png", kl_heatmap(mats[-1])),
                write_figure(tmp_path / "curve.png", mean_kl_curve({"G = 2": ([1, 2, 3], mats)}))):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curve.png", "kl.npz", "kl.png"]  # no temporaries left


def test_runtime_drives_a_sac_agent_and_skips_eq28_on_an_empty_replay():
    from learning.agents import SacAgent

    agent = SacAgent(3, D, A, SacConfig(hidden=(8,)), seed=0)
    before = agent.learner.actor.vectors().clone()
    rt = FederationRuntime(Dfrl(G=2), Link(3, 1.0), BoxSampler(np.zeros(D), np.ones(D)), n_states=8)
    stats = rt.round(agent)
    assert stats["exchanged"] == 3 and stats["uav_update_steps"] == 0
    assert torch.equal(agent.learner.actor.vectors(), before)
    assert np.isfinite(rt.last_kl).all()
