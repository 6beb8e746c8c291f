"""The fleet as a PettingZoo ParallelEnv: PettingZoo's own API and seed tests, and agent j is sub-env j."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import mjsim
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet

TINY = {"backend": "kinematic", "horizon": 8, "n_ues": 10}


def _env(**kw):
    return mjsim.parallel_env(specs=paper_fleet(3), seed=2, **{**TINY, **kw})


def test_it_passes_pettingzoos_api_and_seed_tests():
    parallel_api_test(_env(), num_cycles=20)
    parallel_seed_test(_env, num_cycles=20)


def test_several_uavs_over_one_area_pass_them_too_on_both_backends():
    for backend in ("kinematic", "mujoco"):
        def make(backend=backend):
            return mjsim.parallel_env(specs=paper_fleet(4), seed=2, uavs_per_area=2,
                                      **{**TINY, "backend": backend})
        env = make()
        parallel_api_test(env, num_cycles=10)
        parallel_seed_test(make, num_cycles=10)
        # Each agent's space holds its teammate: one more row of five numbers.
        assert env.observation_space("uav_0").shape == (FleetEnv(paper_fleet(1), **TINY).layout.size + 5,)


def test_agent_j_is_sub_env_j_with_its_reward_terms_and_ends_with_the_horizon():
    env, fleet = _env(), FleetEnv(paper_fleet(3), seed=2, **TINY)
    obs, infos = env.reset(seed=5)
    want, _ = fleet.reset(seed=5)
    assert env.agents == ["uav_0", "uav_1", "uav_2"] and infos == {a: {} for a in env.agents}
    assert all(np.array_equal(obs[f"uav_{j}"], want[j]) for j in range(3))
    rng = np.random.default_rng(0)
    for t in range(8):
        actions = rng.integers(0, 17, 3)
        obs, rewards, terminations, truncations, infos = env.step({f"uav_{j}": a for j, a in enumerate(actions)})
        want, r, _, trunc, info = fleet.step(actions)
        for j in range(3):
            agent = f"uav_{j}"
            assert np.array_equal(obs[agent], want[j]) and rewards[agent] == r[j]
            assert infos[agent]["reward_efficiency"] == info["reward_efficiency"][j]
            assert {"reward_coverage", "raw_penalty", "slot_energy_j"} <= set(infos[agent])
            assert truncations[agent] == bool(trunc[j]) == (t == 7) and not terminations[agent]
    assert env.agents == []
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({})


def test_a_step_names_the_agents_it_lacks_or_does_not_know():
    env = _env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"missing \['uav_2'\], unknown \['uav_9'\]"):
        env.step({"uav_0": 0, "uav_1": 0, "uav_9": 0})
