"""The six skills: local states, rewards and termination against hand-computed values."""

import math

import numpy as np
import pytest

from learning.skills import (
    SKILL_NAMES,
    SkillContext,
    SkillSet,
    normalised_entropy,
    part_indices,
    uncovered_pieces,
)
from mjsim.observation import ObservationLayout

LAYOUT = ObservationLayout(n_near=10).slices
SKILLS = SkillSet()
CTX = SkillContext(hover_energy_j=np.array([168.0, 168.0, 120.0]), penalty_weight=1.2)


def obs_with(u=3, **parts):
    """Observations (U, 129) of zeros with the named parts set (each (U, n))."""
    obs = np.zeros((u, 129), np.float32)
    for name, value in parts.items():
        obs[:, LAYOUT[name]] = value
    return obs


def info_with(u=3, violated=None, **values):
    info = {"slot_violated": np.zeros(u, bool) if violated is None else np.asarray(violated)}
    info.update({k: np.asarray(v) for k, v in values.items()})
    return info


def grid(*blocks):
    """A (25,) covered vector with the given row-major blocks covered."""
    g = np.zeros(25)
    g[list(blocks)] = 1.0
    return g


def test_the_six_skills_in_the_papers_order_with_their_local_states():
    assert SKILLS.names == SKILL_NAMES
    assert [s.parts for s in SKILLS] == [
        ("ue_info", "obstacles"), ("ue_info", "obstacles"), ("energy", "velocity", "obstacles"),
        ("dwell", "processed", "position", "velocity", "obstacles"),
        ("covered", "position", "velocity", "obstacles"), ("covered", "position", "velocity", "obstacles")]
    assert SKILLS.local_dims(LAYOUT) == (48, 48, 11, 62, 37, 37)
    assert all(s.max_slots == 5 for s in SKILLS)


def test_local_state_takes_the_named_parts_in_order():
    obs = np.arange(2 * 129, dtype=np.float32).reshape(2, 129)
    local = SKILLS[2].local_state(obs, LAYOUT)  # energy (index 4), velocity (2, 3), obstacles (46..53)
    np.testing.assert_array_equal(local[0], [4, 2, 3, 46, 47, 48, 49, 50, 51, 52, 53])
    np.testing.assert_array_equal(local[1], local[0] + 129)
    # The object form of the layout gives the same indices.
    np.testing.assert_array_equal(SKILLS[3].indices(ObservationLayout(n_near=10)), SKILLS[3].indices(LAYOUT))
    with pytest.raises(KeyError, match="not in the layout"):
        part_indices(LAYOUT, ["speed"])


def test_cover_ues_reward_is_the_covered_share_minus_the_penalty_and_ends_above_75_percent():
    skill = SKILLS[0]
    info = info_with(slot_ues_covered=[3, 0, 4], slot_ues_observed=[4, 0, 5], violated=[False, False, True])
    obs = obs_with()
    np.testing.assert_allclose(skill.reward(obs, obs, info, LAYOUT, CTX), [0.75, 0.0, 0.8 - 1.2])
    # 3 of 4 is exactly 75 %: not above it; none observed never ends it.
    np.testing.assert_array_equal(skill.done(np.array([1, 1, 1]), obs, info, LAYOUT, CTX), [False, False, True])
    np.testing.assert_array_equal(skill.done(np.array([4, 5, 1]), obs, info, LAYOUT, CTX), [False, True, True])


def test_cover_backlog_reward_and_its_at_least_75_percent_end():
    skill = SKILLS[1]
    info = info_with(slot_backlog_covered_bytes=[3e5, 0.0, 1e5], slot_backlog_observed_bytes=[4e5, 0.0, 5e5])
    obs = obs_with()
    np.testing.assert_allclose(skill.reward(obs, obs, info, LAYOUT, CTX), [0.75, 0.0, 0.2])
    np.testing.assert_array_equal(skill.done(np.array([1, 1, 1]), obs, info, LAYOUT, CTX), [True, False, False])


def test_save_energy_reward_is_minus_the_slot_energy_in_hover_slots():
    skill = SKILLS[2]
    info = info_with(slot_energy_j=[168.0, 84.0, 180.0], violated=[False, True, False])
    obs = obs_with()
    np.testing.assert_allclose(skill.reward(obs, obs, info, LAYOUT, CTX), [-1.0, -0.5 - 1.2, -1.5])
    with pytest.raises(ValueError, match="hover_energy_j"):
        skill.reward(obs, obs, info, LAYOUT, SkillContext())
    np.testing.assert_array_equal(skill.done(np.array([4, 5, 6]), obs, info, LAYOUT, CTX), [False, True, True])


def test_balance_dwell_reward_is_the_change_of_the_normalised_dwell_entropy():
    skill = SKILLS[3]
    horizon = 150.0
    before = np.zeros((3, 25))
    before[0, [0, 1]] = 2.0  # 2 s in each of two blocks: entropy ln 2
    before[1, 7] = 1.0  # the first slot: one block
    after = before.copy()
    after[0, 2] = 1.0  # (2, 2, 1) s: p = (0.4, 0.4, 0.2)
    after[1, 7] = 2.0  # still one block
    after[2, 12] = 1.0  # from the reset (no dwell yet) to one block
    info = info_with(violated=[False, False, True])
    r = skill.reward(obs_with(dwell=before / horizon), obs_with(dwell=after / horizon), info, LAYOUT, CTX)
    h_after = -(2 * 0.4 * math.log(0.4) + 0.2 * math.log(0.2)) / math.log(25)
    np.testing.assert_allclose(r, [h_after - math.log(2) / math.log(25), 0.0, -1.2], atol=1e-6)


def test_normalised_entropy_is_one_when_even_and_zero_when_concentrated_or_empty():
    w = np.zeros((3, 25))
    w[0] = 3.0
    w[1, 4] = 7.0
    np.testing.assert_allclose(normalised_entropy(w), [1.0, 0.0, 0.0], atol=1e-12)
    assert not np.signbit(normalised_entropy(w)[1:]).any()


def test_uncovered_pieces_on_hand_grids():
    ring = [6, 7, 8, 11, 13, 16, 17, 18]  # around the centre: centre + outer ring
    column = [2, 7, 12, 17, 22]  # splits the grid in two
    corner = [1, 5]  # cuts block 0 off
    checker = [b for b in range(25) if (b // 5 + b % 5) % 2 == 0]  # the 12 odd cells stay, all apart
    covered = np.stack([grid(), grid(*range(25)), grid(*ring), grid(*column), grid(*corner), grid(*checker)])
    np.testing.assert_array_equal(uncovered_pieces(covered), [1, 0, 2, 2, 2, 12])


def test_connect_uncovered_rewards_new_blocks_minus_new_pieces():
    skill = SKILLS[4]
    before = np.stack([grid(2, 7, 12, 17), grid(1, 5), grid(3)])
    after = np.stack([grid(2, 7, 12, 17, 22),  # +1 block, the column now cuts: 1 -> 2 pieces
                      grid(0, 1, 5),  # +1 block, the cut-off corner gone: 2 -> 1 piece
                      grid(3, 4)])  # +1 block along the edge: 1 -> 1 piece
    info = info_with(violated=[False, False, True])
    r = skill.reward(obs_with(covered=before), obs_with(covered=after), info, LAYOUT, CTX)
    np.testing.assert_allclose(r, [1 - 1, 1 + 1, 1 - 1.2])


def test_cover_blocks_rewards_blocks_newly_covered():
    skill = SKILLS[5]
    before = np.stack([grid(), grid(12), grid(12, 13)])
    after = np.stack([grid(12), grid(12), grid(12, 13, 14, 8)])
    info = info_with(violated=[False, True, False])
    r = skill.reward(obs_with(covered=before), obs_with(covered=after), info, LAYOUT, CTX)
    np.testing.assert_allclose(r, [1.0, -1.2, 2.0])
    np.testing.assert_array_equal(skill.done(np.array([1, 4, 5]), obs_with(), info, LAYOUT, CTX),
                                  [False, False, True])


def test_skill_set_applies_each_uavs_own_skill():
    info = info_with(slot_ues_covered=[4, 4, 4], slot_ues_observed=[5, 5, 5],
                     slot_energy_j=[168.0, 168.0, 120.0])
    obs = obs_with()
    d = np.array([0, 2, 0])
    # UAVs 0 and 2 run cover_ues (goal met), UAV 1 save_energy (2 of 5 slots).
    np.testing.assert_array_equal(SKILLS.done(d, np.array([1, 2, 1]), obs, info, LAYOUT, CTX), [True, False, True])
    np.testing.assert_allclose(SKILLS.reward(d, obs, obs, info, LAYOUT, CTX), [0.8, -1.0, 0.8])
    with pytest.raises(ValueError, match="skill_index"):
        SKILLS.done(np.array([0, 6, 0]), np.ones(3), obs, info, LAYOUT, CTX)
    assert SKILLS.index("cover_blocks") == 5


def test_context_checks():
    with pytest.raises(ValueError, match="hover_energy_j"):
        SkillContext(hover_energy_j=np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="penalty_weight"):
        SkillContext(penalty_weight=-1.0)


def test_skill_rewards_on_a_real_episode_add_up_to_the_envs_block_counts():
    """cover_blocks summed over an episode is the env's count of covered blocks;
    every skill's reward is finite on real observations."""
    from mjsim.env import FleetEnv
    from mjsim.fleet import paper_fleet

    env = FleetEnv(paper_fleet(3), backend="kinematic", seed=2, n_ues=30, horizon=25)
    obs, _ = env.reset(seed=0)
    ctx = SkillContext(hover_energy_j=np.full(3, 168.0))
    rng = np.random.default_rng(0)
    total = np.zeros(3)
    for _ in range(25):
        nxt, _, _, _, info = env.step(rng.integers(0, 17, size=3))
        for k, skill in enumerate(SKILLS):
            r = skill.reward(obs, nxt, info, env.layout.slices, ctx)
            assert r.shape == (3,) and np.all(np.isfinite(r))
            if k == 5:
                total += r + ctx.penalty_weight * info["slot_violated"]
        obs = nxt
    np.testing.assert_array_equal(total, info["episode_blocks_covered"])


def test_cover_backlog_on_the_env_reads_the_backlog_before_the_slots_uploads():
    """A hovering UAV covers one UE holding 400 KB and observes another, 65 m away, holding
    200 KB. The covered UE uploads all 410 KB (with the slot's 10 KB) in the slot; the reward
    is what both held before the uploads: 410 / (410 + 210)."""
    from mjsim.env import FleetEnv
    from mjsim.fleet import paper_fleet

    env = FleetEnv(paper_fleet(1), backend="kinematic", seed=0, n_ues=3, horizon=5)
    env.reset(seed=0)
    uav = env.state.position[0].copy()
    xy = np.stack([uav, uav + [65.0, 0.0], [5.0, 5.0]])  # R*_1 = 50.5 m, R_1 = 75.75 m
    env.mec.set_ue_state(xy=xy[None], backlog_bytes=np.array([[400e3, 200e3, 0.0]]))
    obs = env._observe()
    next_obs, _, _, _, info = env.step(np.array([0]))
    assert info["slot_ues_covered"][0] == 1 and info["slot_ues_observed"][0] == 2
    assert env.mec.backlog_bytes[0, 0] == 0.0  # emptied by its upload
    ctx = SkillContext(hover_energy_j=np.array([171.0]))
    np.testing.assert_allclose(SKILLS[1].reward(obs, next_obs, info, LAYOUT, ctx), [410.0 / 620.0])
    assert not SKILLS[1].done(np.array([1]), next_obs, info, LAYOUT, ctx)[0]  # 66 % < 75 %


def test_serve_skill_reward_is_the_envs_eq_20_reward_and_it_sees_the_whole_state():
    from learning.skills import skill_set
    from mjsim.env import FleetEnv
    from mjsim.fleet import paper_fleet

    env = FleetEnv(paper_fleet(3), seed=2)
    obs, _ = env.reset(seed=2)
    serve = skill_set(["serve"])[0]
    ctx = SkillContext(penalty_weight=env.agent_spec()["penalty_weight"])
    rng = np.random.default_rng(0)
    for _ in range(12):
        nxt, reward, _, _, info = env.step(rng.integers(0, 17, 3))
        np.testing.assert_allclose(serve.reward(obs, nxt, info, env.layout.slices, ctx), reward, rtol=1e-12)
        obs = nxt
    assert serve.local_dim(env.layout.slices) == env.layout.size
    assert serve.done(np.array([4, 5, 1]), obs, info, env.layout.slices, ctx).tolist() == [False, True, False]


def test_skill_set_by_names_keeps_their_order_and_lists_the_valid_ones():
    from learning.skills import ALL_SKILL_NAMES, skill_set

    assert skill_set().names == SKILL_NAMES
    assert skill_set(["serve", "cover_blocks"]).names == ("serve", "cover_blocks")
    with pytest.raises(ValueError, match="unknown skill 'hover'; valid: " + ", ".join(ALL_SKILL_NAMES)):
        skill_set(["cover_ues", "hover"])
