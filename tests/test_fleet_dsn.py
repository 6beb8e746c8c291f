"""Fleet DSNs (learning/dsn.py): their input by hand, an airframe that changes what a DSN does, their
pretraining and resume, and SHDRLN flying them."""

import copy

import numpy as np
import pytest
import torch

from learning.dsn import DsnFleet, DsnInput, build_fleet_dsn, dsn_from_state, dsn_kind, dsn_state, fleet_dsn_spec
from learning.outcome import LEGENDRE_DEGREE
from learning.sac import SacConfig
from learning.shdrln import N_ATOMIC, ShdrlnAgent, SkillAlonePolicy, SkillLearner
from learning.skills import SkillContext, SkillSet
from mjsim.observation import ObservationLayout

LAYOUT = ObservationLayout(n_near=10).slices
U = 3


def table():
    """The paper's 17 atomic actions per unit alpha_c: zero, then 8 directions at 1/2 and 1."""
    angles = np.arange(8) * np.pi / 4
    dirs = np.stack([np.cos(angles), np.sin(angles)], 1)
    return np.concatenate([np.zeros((1, 2)), 0.5 * dirs, dirs]).astype(np.float32)


def fleet(steps=(0.25, 0.5, 1.0)):
    airframes = np.arange(U * 5, dtype=np.float32).reshape(U, 5) / 10
    return DsnFleet(airframes, np.asarray(steps, np.float32), table())


def config(**kw):
    return SacConfig(**{"hidden": (8,), "batch_size": 6, "warmup": 6, "buffer_size": 60, "gamma": 0.5,
                        "outcome_head": "legendre", **kw})


def test_fleet_input_is_velocity_step_airframe_then_the_local_state_by_hand():
    skill = SkillSet()[0]  # cover_ues: ue_info, obstacles
    obs = np.random.default_rng(0).random((U, 129)).astype(np.float32)
    f = fleet()
    x = DsnInput(skill.indices(LAYOUT), LAYOUT, "fleet", f)(obs)
    assert x.shape == (U, 3 + 5 + skill.local_dim(LAYOUT))
    np.testing.assert_array_equal(x[:, 0:2], obs[:, 2:4])                 # velocity (its layout slice)
    np.testing.assert_array_equal(x[:, 2], [0.25, 0.5, 1.0])              # velocity step
    np.testing.assert_array_equal(x[:, 3:8], f.airframes)
    np.testing.assert_array_equal(x[:, 8:], skill.local_state(obs, LAYOUT))
    # Rows of the fleet: UAVs 2 and 0 read their own airframes and steps.
    x20 = DsnInput(skill.indices(LAYOUT), LAYOUT, "fleet", f)(obs[[2, 0]], np.array([2, 0]))
    np.testing.assert_array_equal(x20, x[[2, 0]])
    local = DsnInput(skill.indices(LAYOUT), LAYOUT)(obs)
    np.testing.assert_array_equal(local, skill.local_state(obs, LAYOUT))
    with pytest.raises(ValueError, match="DsnFleet"):
        DsnInput(skill.indices(LAYOUT), LAYOUT, "fleet")
    with pytest.raises(ValueError, match="unknown DSN input"):
        DsnInput(skill.indices(LAYOUT), LAYOUT, "global")


def peaked_dsn(in_dim):
    """A Legendre fleet DSN whose every state scores an action by 2 v'_x - 2 v'_x^2 (largest at v'_x = 1/2):
    in Legendre terms 2 P1(x) - 4/3 P2(x) - 2/3 P0, put in the last layer's biases."""
    net = build_fleet_dsn(fleet_dsn_spec(in_dim, (8,), "legendre", table()))
    basis = [(m, n) for m in range(LEGENDRE_DEGREE + 1) for n in range(LEGENDRE_DEGREE + 1 - m)]
    coeff = torch.zeros(len(basis))
    coeff[basis.index((0, 0))], coeff[basis.index((1, 0))], coeff[basis.index((2, 0))] = -2 / 3, 2.0, -4 / 3
    with torch.no_grad():
        net.trunk.weights[-1].zero_()
        net.trunk.biases[-1].copy_(coeff.unsqueeze(0))
    return net.requires_grad_(False)


def test_the_velocity_step_an_airframe_gives_changes_the_fleet_dsns_action():
    """At rest, in the same local state: the UAV whose full-thrust step is 1/4 takes the full +x action
    (v'_x = 1/4 is the closest it gets to 1/2), the one of step 1/2 also full +x (exactly 1/2), the one
    of step 1 the half +x action (1/2 again); a local DSN cannot tell the three apart."""
    skill = SkillSet()[0]
    f = fleet((0.25, 0.5, 1.0))
    inputs = DsnInput(skill.indices(LAYOUT), LAYOUT, "fleet", f)
    net = peaked_dsn(inputs.dim)
    obs = np.zeros((U, 129), np.float32)
    logits = net(torch.as_tensor(inputs(obs)).unsqueeze(0))[0]
    full_x, half_x = 9, 1  # table(): index 1 + k is direction k at 1/2, 9 + k at 1
    assert logits.argmax(-1).tolist() == [full_x, full_x, half_x]
    alone = SkillAlonePolicy(skill, LAYOUT, dsn_state(net), f)
    assert alone.act(obs).tolist() == [full_x, full_x, half_x]


def test_dsn_state_round_trips_both_kinds():
    net = peaked_dsn(56)
    again = dsn_from_state(copy.deepcopy(dsn_state(net)))
    assert dsn_kind(again) == "fleet" and dsn_kind(net) == "fleet"
    x = torch.randn(1, 4, 56)
    assert torch.equal(again(x), net(x))
    learner = SkillLearner(SkillSet()[5], LAYOUT, U, config(outcome_head="mlp"), seed=0)
    local = dsn_from_state(learner.dsn_state())
    assert dsn_kind(local) == "local" and local.dims == (37, 8, N_ATOMIC)


def drive(learner, obs, slots, rng):
    ctx = SkillContext()
    out = []
    for _ in range(slots):
        a = learner.act(obs)
        nxt = obs.copy()
        nxt[:, LAYOUT["covered"]] = np.maximum(obs[:, LAYOUT["covered"]], rng.random((U, 25)) < 0.2)
        nxt[:, LAYOUT["velocity"]] = rng.uniform(-0.5, 0.5, (U, 2))
        out.append((a, learner.observe(obs, a, nxt, {"slot_violated": np.zeros(U, bool)}, ctx)))
        obs = nxt
    return obs, out


def test_fleet_skill_learner_resumes_exactly_and_its_dsn_flies_in_shdrln():
    from learning.schedule import UpdateSchedule

    skills = SkillSet()
    f = fleet()
    a = SkillLearner(skills[5], LAYOUT, U, config(), seed=4, fleet=f, schedule=UpdateSchedule(1, 2))
    obs = np.zeros((U, 129), np.float32)
    a.reset(obs)
    obs, _ = drive(a, obs, 4, np.random.default_rng(1))
    saved = copy.deepcopy(a.state_dict())
    end_a, out_a = drive(a, obs, 4, np.random.default_rng(2))
    b = SkillLearner(skills[5], LAYOUT, U, config(), seed=77, fleet=f, schedule=UpdateSchedule(1, 2))
    b.load_state_dict(saved)
    end_b, out_b = drive(b, obs, 4, np.random.default_rng(2))
    assert [x[1] for x in out_a] == [x[1] for x in out_b] and "critic_loss" in out_a[-1][1]
    for (xa, _), (xb, _) in zip(out_a, out_b):
        np.testing.assert_array_equal(xa, xb)
    assert a.warm_slots == b.warm_slots == 7  # warm (6 transitions) from the second of 8 slots
    assert a.config()["dsn_input"] == "fleet" and a.config()["gradient_steps"] == 2

    # The DSN in an SHDRLN agent: the same logits for the UAVs that run it, through its fleet input.
    agent = ShdrlnAgent(U, LAYOUT, SacConfig(hidden=(8,), warmup=2, batch_size=4), dsn_hidden=(8,), seed=0,
                        dsn_fleet=f)
    agent.load_skill("cover_blocks", a.dsn_state())
    x = torch.as_tensor(a.inputs(end_a)).unsqueeze(0)
    assert torch.equal(agent.dsns[5](x), a.network()(x))
    agent.skill[:] = 5
    agent.active[:] = True
    np.testing.assert_array_equal(agent._dsn_actions(end_a, greedy=True), a.act(end_a, greedy=True))
    assert agent.config()["dsn_inputs"] == ["local"] * 5 + ["fleet"]
    # A fleet DSN needs the fleet's numbers, and its own action table.
    bare = ShdrlnAgent(U, LAYOUT, SacConfig(hidden=(8,)), dsn_hidden=(8,), seed=0)
    with pytest.raises(ValueError, match="airframes and velocity steps"):
        bare.load_skill("cover_blocks", a.dsn_state())
    other = DsnFleet(f.airframes, f.velocity_step, 2 * f.action_table)
    with pytest.raises(ValueError, match="another action table"):
        ShdrlnAgent(U, LAYOUT, SacConfig(hidden=(8,)), dsn_hidden=(8,), dsn_fleet=other).load_skill(
            "cover_blocks", a.dsn_state())
    with pytest.raises(ValueError, match="fleet DSN"):
        SkillLearner(skills[5], LAYOUT, U, config(), seed=0)


def test_shdrln_with_fleet_dsns_resumes_bit_identically():
    """Every DSN a fleet one: state_dict -> a fresh agent -> the same skills, actions and losses."""
    skills = SkillSet()
    f = fleet()
    rng = np.random.default_rng(3)
    states = [dsn_state(build_fleet_dsn(fleet_dsn_spec(3 + 5 + s.local_dim(LAYOUT), (8,), "legendre", table()),
                                        torch.Generator().manual_seed(d))) for d, s in enumerate(skills)]
    obs = rng.random((12, U, 129)).astype(np.float32)
    info = {"slot_violated": np.zeros(U, bool), "slot_ues_covered": np.ones(U), "slot_ues_observed": np.ones(U) * 4,
            "slot_backlog_covered_bytes": np.ones(U), "slot_backlog_observed_bytes": np.ones(U) * 4,
            "slot_energy_j": np.ones(U)}
    cfg = SacConfig(hidden=(8,), warmup=1, batch_size=4, buffer_size=40)

    def make(seed):
        agent = ShdrlnAgent(U, LAYOUT, cfg, skills, dsn_hidden=(8,), seed=seed, dsn_fleet=f,
                            context=SkillContext(hover_energy_j=np.ones(U)))
        agent.load_skills(states)
        return agent

    def drive_agent(agent, start, stop):
        out = []
        for t in range(start, stop):
            act = agent.act(obs[t])
            stats = agent.observe(obs[t], act, rng_r[t], obs[t + 1], np.zeros(U, bool), np.zeros(U, bool), info)
            out.append((act.tolist(), agent.skill.tolist(), stats))
        return out

    rng_r = np.random.default_rng(5).random((12, U))
    a = make(1)
    a.reset(obs[0])
    drive_agent(a, 0, 6)
    saved = copy.deepcopy(a.state_dict())
    rest_a = drive_agent(a, 6, 11)
    b = make(50)
    b.load_state_dict(saved)
    assert drive_agent(b, 6, 11) == rest_a
    assert any("critic_loss" in s for _, _, s in rest_a)


def test_a_shard_refuses_fleet_dsns_and_the_fleet_must_match_the_uavs():
    from learning.batched import FleetRows

    f = fleet()
    state = dsn_state(build_fleet_dsn(fleet_dsn_spec(3 + 5 + 37, (8,), "legendre", table())))
    shard = ShdrlnAgent(U, LAYOUT, SacConfig(hidden=(8,), shardable=True), dsn_hidden=(8,), dsn_fleet=f,
                        rows=FleetRows(first=0, count=U, total=2 * U))
    with pytest.raises(ValueError, match="shard of a fleet flies local DSNs only"):
        shard.load_skill("cover_blocks", state)
    with pytest.raises(ValueError, match="2 airframes for 3 UAVs"):
        ShdrlnAgent(U, LAYOUT, SacConfig(hidden=(8,)), dsn_hidden=(8,),
                    dsn_fleet=DsnFleet(f.airframes[:2], f.velocity_step[:2], f.action_table))
