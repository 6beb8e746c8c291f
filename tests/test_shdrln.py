"""SHDRLN: S-ER bookkeeping by hand on a scripted environment, DSN execution, the SMDP
target, exact resume, and skill pretraining."""

import copy
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from learning.replay import SkillReplay
from learning.sac import FleetDiscreteSAC, SacConfig, critic_loss, soft_target
from learning.shdrln import N_ATOMIC, ShdrlnAgent, SkillLearner, dsn_from_state
from learning.skills import Skill, SkillContext, SkillSet
from mjsim.observation import ObservationLayout

LAYOUT = ObservationLayout(n_near=10).slices
U, T = 3, 10
GAMMA = 0.5


@dataclass(frozen=True)
class EndsOnCue(Skill):
    """A test skill: no reward of its own; ends on info["end"] or after max_slots."""

    def gain(self, obs, next_obs, info, layout, context):
        return np.zeros(len(obs))

    def reached(self, next_obs, info, layout, context):
        return np.asarray(info["end"], bool)


def cue_skills():
    return SkillSet([EndsOnCue(f"s{d}", ("position", "velocity"), max_slots=4) for d in range(6)])


# Scripted termination cues: UAV 0 ends its skill after slots 1 and 3 (then its
# 4-slot limit after slot 7), UAV 1 never (4-slot runs), UAV 2 after every slot.
END = np.zeros((T, U), bool)
END[[1, 3], 0] = True
END[:, 2] = True
# Skill runs (first slot, last slot) per UAV; the episode ends after slot 9.
RUNS = {0: [(0, 1), (2, 3), (4, 7), (8, 9)], 1: [(0, 3), (4, 7), (8, 9)], 2: [(t, t) for t in range(T)]}


def scripted_env():
    """Per slot t: observations obs[t] (T + 1, U, 129), rewards r[t, j] = t + 1 + 10 j, cues, truncation."""
    rng = np.random.default_rng(7)
    obs = rng.random((T + 1, U, 129)).astype(np.float32)
    reward = np.arange(1, T + 1)[:, None] + 10.0 * np.arange(U)[None]
    return obs, reward


def tiny_config(**kw):
    return SacConfig(**{"hidden": (8,), "batch_size": 4, "warmup": 2, "buffer_size": 64, "gamma": GAMMA, **kw})


def run(agent, obs, reward, slots, start=0):
    """Drive the agent over slots [start, start + slots); returns actions, skills and losses per slot."""
    actions, skills, losses = [], [], []
    for t in range(start, start + slots):
        a = agent.act(obs[t])
        skills.append(agent.skill.copy())
        info = {"end": END[t], "slot_violated": np.zeros(U, bool)}
        trunc = np.full(U, t == T - 1)
        losses.append(agent.observe(obs[t], a, reward[t], obs[t + 1], np.zeros(U, bool), trunc, info))
        actions.append(a)
    return np.array(actions), np.array(skills), losses


def constant_dsn(in_dim, action):
    """DSN weights (plain Sequential map) that always pick ``action``."""
    return {"0.weight": torch.zeros(8, in_dim), "0.bias": torch.zeros(8),
            "2.weight": torch.zeros(N_ATOMIC, 8), "2.bias": 50.0 * torch.nn.functional.one_hot(
                torch.tensor(action), N_ATOMIC).float()}


def make_agent(seed=0, **kw):
    agent = ShdrlnAgent(U, LAYOUT, tiny_config(**kw), skills=cue_skills(), dsn_hidden=(8,), seed=seed)
    agent.load_skills([constant_dsn(4, d + 1) for d in range(6)])  # skill d -> atomic action d + 1
    return agent


def stored(agent, j):
    """UAV j's S-ER entries in the order stored (the ring has not wrapped)."""
    data, n = agent.replay.state_dict()["data"], int(agent.replay.sizes()[j])
    return {k: v[j, :n].numpy() for k, v in data.items()}


def test_ser_holds_discounted_sums_durations_and_start_states_by_hand():
    obs, reward = scripted_env()
    agent = make_agent(warmup=1000)  # no updates: only the bookkeeping
    agent.reset(obs[0])
    _, skills, _ = run(agent, obs, reward, T)
    for j, runs in RUNS.items():
        entries = stored(agent, j)
        assert len(entries["duration"]) == len(runs)
        for n, (first, last) in enumerate(runs):
            k = last - first + 1
            expected = sum(GAMMA ** i * reward[first + i, j] for i in range(k))
            assert entries["duration"][n] == k
            assert entries["reward"][n] == pytest.approx(expected, rel=1e-6)
            np.testing.assert_array_equal(entries["obs"][n], obs[first, j])
            np.testing.assert_array_equal(entries["next_obs"][n], obs[last + 1, j])
            assert entries["action"][n] == skills[first, j]
            assert entries["done"][n] == 0.0  # the horizon is a time limit: bootstrap
    # Two hand values: UAV 0's first run (slots 0-1: r = 1, 2) and UAV 1's first (slots 0-3: 11..14).
    assert stored(agent, 0)["reward"][0] == pytest.approx(1 + 0.5 * 2)
    assert stored(agent, 1)["reward"][0] == pytest.approx(11 + 0.5 * 12 + 0.25 * 13 + 0.125 * 14)
    np.testing.assert_array_equal(agent.usage.sum(1), [4, 3, 10])


def test_a_uavs_skill_changes_only_when_its_skill_ended_and_its_dsn_acts():
    obs, reward = scripted_env()
    agent = make_agent()
    agent.reset(obs[0])
    actions, skills, _ = run(agent, obs, reward, T)
    np.testing.assert_array_equal(actions, skills + 1)  # each UAV is flown by its own skill's DSN
    starts = {j: {first for first, _ in runs} for j, runs in RUNS.items()}
    for j in range(U):
        for t in range(1, T):
            if t not in starts[j]:
                assert skills[t, j] == skills[t - 1, j], (j, t)
    # The choices are not all the same (the SPN samples), so the test above can fail.
    assert len(np.unique(skills[:, 2])) > 1


def test_spn_target_discounts_by_gamma_to_the_duration():
    """The first update's critic loss equals the hand target with gamma**duration, not gamma."""
    obs, reward = scripted_env()
    agent = make_agent(warmup=3)
    agent.reset(obs[0])
    losses = []
    for t in range(T):
        before_spn, before_ser = agent.spn.state_dict(), agent.replay.state_dict()
        _, _, out = run(agent, obs, reward, 1, start=t)
        if "critic_loss" in out[0]:
            losses = out[0]
            break
    assert losses, "no update within the episode"
    # UAV 1 is the last to hold 3 entries (after slot 9).
    # The update sampled the contents after the slot with the generator as it was before it.
    replay = SkillReplay(U, 64, 129)
    replay.load_state_dict({**agent.replay.state_dict(), "rng": before_ser["rng"]})
    batch = replay.sample(4)
    assert set(batch["duration"].flatten().tolist()) - {1}  # some multi-slot skills in the batch
    spn = FleetDiscreteSAC(U, 129, 6, tiny_config(), seed=0)
    spn.load_state_dict(before_spn)

    def loss(discount):
        with torch.no_grad():
            p, lp = spn.policy(batch["next_obs"])
            q1n, q2n = spn.q_values(batch["next_obs"], target=True)
            y = soft_target(p, lp, q1n, q2n, batch["reward"], batch["done"], spn.alpha, discount)
            q1, q2 = spn.q_values(batch["obs"])
            return float(critic_loss(q1, q2, batch["action"], y).mean()) / 2

    smdp = loss(GAMMA ** batch["duration"].float())
    assert losses["critic_loss"] == pytest.approx(smdp, rel=1e-5)
    assert losses["critic_loss"] != pytest.approx(loss(GAMMA), rel=1e-5)  # the two differ by ~1e-3


def test_state_dict_round_trip_resumes_bit_identically():
    obs, reward = scripted_env()
    a = make_agent(seed=3)
    a.reset(obs[0])
    run(a, obs, reward, 6)
    saved = copy.deepcopy(a.state_dict())
    act_a, sk_a, loss_a = run(a, obs, reward, T - 6, start=6)

    b = ShdrlnAgent(U, LAYOUT, tiny_config(), skills=cue_skills(), dsn_hidden=(8,), seed=99)
    b.load_state_dict(saved)
    act_b, sk_b, loss_b = run(b, obs, reward, T - 6, start=6)
    np.testing.assert_array_equal(act_a, act_b)
    np.testing.assert_array_equal(sk_a, sk_b)
    assert loss_a == loss_b and any("critic_loss" in x for x in loss_a)
    sa, sb = a.state_dict(), b.state_dict()
    for k in ("actor", "critic", "critic_target"):
        for name, t in sa["spn"][k].items():
            assert torch.equal(t, sb["spn"][k][name]), (k, name)
    for k, t in sa["replay"]["data"].items():
        assert torch.equal(t, sb["replay"]["data"][k]), k


def test_observe_without_act_and_mismatched_dsns_are_refused():
    agent = make_agent()
    obs = np.zeros((U, 129), np.float32)
    with pytest.raises(RuntimeError, match="act"):
        agent.observe(obs, np.zeros(U, int), np.zeros(U), obs, np.zeros(U, bool), np.zeros(U, bool), {})
    with pytest.raises(ValueError, match="local state"):
        agent.load_skill(0, constant_dsn(5, 0))


def test_evaluation_mode_advances_skills_but_stores_nothing():
    obs, reward = scripted_env()
    agent = make_agent()
    agent.training = False
    agent.reset(obs[0])
    _, skills, losses = run(agent, obs, reward, T)
    assert agent.replay.sizes().sum() == 0 and not any("critic_loss" in x for x in losses)
    np.testing.assert_array_equal(agent.usage.sum(1), [4, 3, 10])


def test_skill_learner_feeds_every_uavs_experience_to_one_network():
    """Skill 6 (cover_blocks): all U transitions stored with the skill's reward, runs of 5 slots,
    updates on one batch of U * ceil(B / U), and the DSN loads into the agent unchanged."""
    skills = SkillSet()
    learner = SkillLearner(skills[5], LAYOUT, U, tiny_config(batch_size=5, warmup=6), seed=1)
    ctx = SkillContext()
    rng = np.random.default_rng(0)
    cov = np.zeros((U, 25), np.float32)
    obs = np.zeros((U, 129), np.float32)
    learner.reset(obs)
    rewards = []
    for _ in range(5):
        a = learner.act(obs)
        assert a.shape == (U,) and a.min() >= 0 and a.max() < N_ATOMIC
        cov = np.maximum(cov, rng.random((U, 25)) < 0.2).astype(np.float32)
        nxt = obs.copy()
        nxt[:, LAYOUT["covered"]] = cov
        out = learner.observe(obs, a, nxt, {"slot_violated": np.zeros(U, bool)}, ctx)
        rewards.append(nxt[:, LAYOUT["covered"]].sum(1) - obs[:, LAYOUT["covered"]].sum(1))
        obs = nxt
    np.testing.assert_array_equal(learner.replay.sizes(), [5, 5, 5])
    stored_r = learner.replay.state_dict()["data"]["reward"].numpy()
    np.testing.assert_allclose(stored_r, np.array(rewards).T)
    assert "critic_loss" in out and out["runs_ended"] == U  # 5 slots: every UAV's run ended
    assert learner.runs == U and learner.mean_run_slots() == 5.0
    assert learner.per_uav_batch == 2  # ceil(5 / 3)

    agent = ShdrlnAgent(U, LAYOUT, tiny_config(), dsn_hidden=(16,), seed=0)
    agent.load_skill("cover_blocks", learner.dsn_state())
    local = torch.as_tensor(skills[5].local_state(obs, LAYOUT)).unsqueeze(0)
    assert torch.equal(agent.dsns[5](local), learner.network()(local))
    assert agent.dsns[5].dims == (37, 8, N_ATOMIC)
    assert torch.equal(dsn_from_state(learner.network().state_dict())(local), learner.network()(local))


def test_fused_dsns_give_each_skills_own_network_output():
    """All DSNs run as one padded batched call; each UAV's logits match its skill's network alone."""
    agent = ShdrlnAgent(U + 3, LAYOUT, tiny_config(), dsn_hidden=(8, 8), seed=4)
    obs = np.random.default_rng(1).random((U + 3, 129)).astype(np.float32)
    agent.skill[:] = [0, 1, 2, 3, 4, 5]
    net, index = agent._fused_dsns()
    padded = torch.cat([torch.as_tensor(obs), torch.zeros(U + 3, 1)], dim=1)
    fused = net(padded[:, index].transpose(0, 1))
    for j, d in enumerate(agent.skill):
        local = torch.as_tensor(agent.skills[d].local_state(obs[j:j + 1], LAYOUT)).unsqueeze(0)
        torch.testing.assert_close(fused[d, j], agent.dsns[d](local)[0, 0], rtol=1e-5, atol=1e-6)
    greedy = agent._dsn_actions(obs, greedy=True)
    agent.load_skill(0, constant_dsn(48, 16))  # other widths: the per-skill path
    assert agent._fused_dsns() is None
    looped = agent._dsn_actions(obs, greedy=True)
    assert looped[0] == 16 and np.array_equal(looped[1:], greedy[1:])


def test_skill_return_sum_is_algorithm_1s_plain_sum_by_hand():
    obs, reward = scripted_env()
    agent = make_agent(warmup=1000, skill_return="sum")
    agent.reset(obs[0])
    run(agent, obs, reward, T)
    for j, runs in RUNS.items():
        for n, (first, last) in enumerate(runs):
            assert stored(agent, j)["reward"][n] == pytest.approx(reward[first:last + 1, j].sum(), rel=1e-6)
    # UAV 1's first run, slots 0-3: 11 + 12 + 13 + 14 (discounted it was 11 + 6 + 3.25 + 1.75).
    assert stored(agent, 1)["reward"][0] == 50.0
    with pytest.raises(ValueError, match="skill_return must be one of discounted, sum"):
        tiny_config(skill_return="mean")


def test_shardable_warm_up_starts_at_warmup_times_the_longest_skill(monkeypatch):
    # Every UAV ends its skill every slot: with warmup 2 every S-ER holds 2 entries after slot 1, where
    # the earlier rule starts; the shardable one waits for warmup x 4 (the skills' limit) = 8 slots,
    # the slot by which any fleet's UAVs surely hold 2, so no UAV's start depends on the others.
    monkeypatch.setitem(globals(), "END", np.ones((T, U), bool))
    obs, reward = scripted_env()
    for shardable, first_update in ((True, 7), (False, 1)):
        agent = make_agent(shardable=shardable)
        agent.reset(obs[0])
        _, _, losses = run(agent, obs, reward, T)
        assert ["critic_loss" in x for x in losses].index(True) == first_update, shardable
        assert agent.slots_seen == T


def test_shardable_spn_draws_every_slot_so_a_uavs_stream_ignores_the_others(monkeypatch):
    # No cue ends a skill: every UAV's 4-slot runs end together after slots 3 and 7 (and the episode
    # after 9), so the earlier agent draws only where they all pick (slots 0, 4, 8); a shardable one
    # draws every slot, so its generator's position never depends on when the other UAVs pick.
    monkeypatch.setitem(globals(), "END", np.zeros((T, U), bool))
    obs, reward = scripted_env()
    draws = {}
    for shardable in (True, False):
        agent = make_agent(shardable=shardable, warmup=1000)
        agent.reset(obs[0])
        calls = []
        real = agent.spn.act
        agent.spn.act = lambda x, greedy=False, real=real, calls=calls: calls.append(1) or real(x, greedy=greedy)
        run(agent, obs, reward, T)
        draws[shardable] = len(calls)
    assert draws == {True: T, False: 3}
