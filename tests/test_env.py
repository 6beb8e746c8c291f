import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mjsim  # noqa: F401  (registers skyfed/UavMec-v0)
from learning.baselines import ManualPolicy, RandomPolicy, lawnmower_route
from mjsim.city import City
from mjsim.constants import RAY_DIRECTIONS
from mjsim.env import REWARD_TERMS, FleetEnv
from mjsim.fleet import paper_fleet
from mjsim.observation import ObservationLayout


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_single_uav_env_passes_the_gymnasium_checker(backend):
    env = gym.make("skyfed/UavMec-v0", backend=backend, uav_index=19, n_ues=30)
    check_env(env.unwrapped, skip_render_check=True)


def test_layout_names_and_sizes():
    lay = ObservationLayout(n_near=10)
    sizes = {name: sl.stop - sl.start for name, sl in lay.slices.items()}
    assert sizes == {"position": 2, "velocity": 2, "energy": 1, "ue_info": 40, "ue_count": 1,
                     "obstacles": 8, "dwell": 25, "covered": 25, "processed": 25}
    assert lay.size == 129
    starts = [sl.start for sl in lay.slices.values()]
    assert starts == sorted(starts) and lay["position"].start == 0
    with pytest.raises(KeyError, match="valid: position"):
        lay["speed"]


@pytest.fixture(scope="module")
def small_env():
    return FleetEnv(paper_fleet(3), backend="kinematic", seed=1, n_ues=40, horizon=20)


def test_reward_terms_hand_computed():
    """One UAV hovering (kinematic, paper constants: 168 W + 3 W), one UE right
    under it with 100 KB and one far outside its observe radius at the cap."""
    env = FleetEnv(paper_fleet(1), backend="kinematic", seed=0, cities=[City()], n_ues=2, horizon=5)
    env.reset(seed=0)
    env.mec.set_ue_state(xy=np.array([[[250.0, 250.0], [10.0, 10.0]]]),
                         backlog_bytes=np.array([[100e3, 1e6]]))
    _, r, _, _, info = env.step(np.array([0]))
    # Slot start: +10 KB -> 110 KB, uploaded at ~1.56 MB/s (0.07 s) and computed
    # at 5 GHz (1.1e8 cycles, 0.022 s) within the slot: 110 KB for 171 J.
    assert info["processed_kb"][0] == pytest.approx(110.0)
    assert info["energy"][0] == pytest.approx(171.0)
    assert info["reward_efficiency"][0] == pytest.approx(3.7 * 110.0 / 171.0)
    # The only observed UE was covered before and after: no change of coverage.
    assert info["reward_coverage"][0] == pytest.approx(0.0, abs=1e-12)
    # The far UE sat full and unserved for the whole 1 s slot.
    assert info["reward_waiting"][0] == pytest.approx(-0.001 * 1.0)
    assert info["reward_penalty"][0] == 0.0
    assert r[0] == pytest.approx(3.7 * 110.0 / 171.0 - 0.001)


def test_raw_observations_lie_in_the_box_on_the_mujoco_backend():
    env = FleetEnv(paper_fleet(20)[18:], backend="mujoco", seed=2, n_ues=30, horizon=40)
    env.reset(seed=1)
    low, high = env.single_observation_space.low, env.single_observation_space.high
    rng = np.random.default_rng(0)
    for _ in range(40):
        env.step(rng.integers(0, 17, 2))
        raw = env._raw_observation()
        assert np.all(raw >= low) and np.all(raw <= high), (raw.min(), raw.max())


def test_single_uav_env_flies_the_fleet_city():
    fleet_env = FleetEnv(paper_fleet(4), backend="kinematic", seed=11, n_ues=5)
    single = gym.make("skyfed/UavMec-v0", backend="kinematic", uav_index=3, seed=11, n_ues=5).unwrapped
    np.testing.assert_array_equal(single.fleet_env.cities[0].boxes, fleet_env.cities[3].boxes)
    single.reset(seed=0)
    with pytest.raises(ValueError, match="integers"):
        single.step(3.7)


def test_mujoco_fleet_env_is_deterministic():
    def run():
        env = FleetEnv(paper_fleet(2), backend="mujoco", seed=4, n_ues=20, horizon=8)
        obs, _ = env.reset(seed=6)
        out = [obs.ravel()]
        for a in np.random.default_rng(3).integers(0, 17, size=(8, 2)):
            obs, r, *_ = env.step(a)
            out += [obs.ravel(), r.astype(np.float32)]
        return np.concatenate(out)

    np.testing.assert_array_equal(run(), run())


def test_vector_env_spaces_rewards_and_terms(small_env):
    env = small_env
    assert isinstance(env, gym.vector.VectorEnv) and env.num_envs == 3
    obs, _ = env.reset(seed=3)
    assert obs.shape == (3, env.layout.size) and env.observation_space.contains(obs)
    lay = env.layout.split(obs)
    np.testing.assert_allclose(lay["position"], 0.5)  # the start cell (250, 250) of a 500 m area
    np.testing.assert_allclose(lay["velocity"], 0.0)
    rng = np.random.default_rng(0)
    for t in range(env.horizon):
        obs, r, term, trunc, info = env.step(rng.integers(0, 17, 3))
        terms = sum(info[f"reward_{k}"] for k in REWARD_TERMS)
        np.testing.assert_allclose(r, terms)
        np.testing.assert_allclose(info["reward_penalty"], -1.2 * info["violated"])
        assert env.observation_space.contains(obs)
        assert not term.any()
        assert trunc.all() == (t == env.horizon - 1)
    assert "episode_eta" in info
    # Next-step autoreset: the call after the last slot starts a new episode.
    obs, r, term, trunc, _ = env.step(np.zeros(3, int))
    np.testing.assert_allclose(env.layout.split(obs)["dwell"], 0.0)
    assert not trunc.any() and np.all(r == 0)


def test_ue_info_lists_nearest_observed_ues_first(small_env):
    env = small_env
    obs, _ = env.reset(seed=4)
    lay = env.layout
    ue = obs[:, lay["ue_info"]].reshape(3, lay.n_near, 4)
    count = np.round(obs[:, lay["ue_count"]][:, 0] * env.mec.n_ues).astype(int)
    np.testing.assert_array_equal(count, env.mec.observed.sum(axis=1))
    d = np.linalg.norm(ue[..., :2] * env.size - 250.0, axis=-1)
    for j in range(3):
        n = min(count[j], lay.n_near)
        assert np.all(np.diff(d[j, :n]) >= -1e-3)
        assert np.all(d[j, :n] < env.sim.observe[j] + 1e-3)
        np.testing.assert_array_equal(ue[j, n:], 0.0)


def test_same_seed_same_episode():
    def run(seed):
        env = FleetEnv(paper_fleet(2), backend="kinematic", seed=5, n_ues=30, horizon=15)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        acts = np.random.default_rng(9).integers(0, 17, size=(15, 2))
        for a in acts:
            obs, r, *_ = env.step(a)
            out += [obs, r[None].astype(np.float32)]
        return np.concatenate([o.ravel() for o in out])

    np.testing.assert_array_equal(run(2), run(2))
    assert not np.array_equal(run(2), run(3))


def test_env_rejects_bad_arguments():
    with pytest.raises(ValueError, match="backend"):
        FleetEnv(paper_fleet(1), backend="ode")
    with pytest.raises(ValueError, match="uav_index"):
        gym.make("skyfed/UavMec-v0", uav_index=20)
    with pytest.raises(ValueError, match="weight"):
        FleetEnv(paper_fleet(1), backend="kinematic", penalty_weight=float("nan"))
    with pytest.raises(ValueError, match="n_near"):
        FleetEnv(paper_fleet(1), backend="kinematic", n_near=0)
    with pytest.raises(ValueError, match="n_near"):
        FleetEnv(paper_fleet(1), backend="kinematic", n_near=2.5)
    env = FleetEnv(paper_fleet(2), backend="kinematic", n_ues=10, horizon=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, int))


def test_lawnmower_route_order():
    r = lawnmower_route(500.0)
    assert r.shape == (25, 2)
    np.testing.assert_allclose(r[:6], [[50, 50], [150, 50], [250, 50], [350, 50], [450, 50], [450, 150]])
    np.testing.assert_allclose(r[-1], [450, 450])
    assert np.all(np.linalg.norm(np.diff(r, axis=0), axis=1) == pytest.approx(100.0))


def test_random_policy_is_seeded_and_in_range():
    a = [RandomPolicy(4, seed=1).act(None) for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])
    many = RandomPolicy(4, seed=2)
    acts = np.stack([many.act(None) for _ in range(200)])
    assert acts.min() == 0 and acts.max() == 16


def test_manual_policy_flies_its_route_past_a_wall():
    # A long wall across the way from the start to the route's first block.
    walls = np.array([[150.0, 150.0, 200.0, 40.0]])
    env = FleetEnv(paper_fleet(2), backend="kinematic", seed=0, n_ues=20, horizon=150,
                   cities=[City(boxes=walls), City()])
    pol = ManualPolicy(env.layout.slices, env.action_table, RAY_DIRECTIONS, env.size, env.sim.max_speed,
                       env.sim.max_accel, env.sim.observe)
    obs, _ = env.reset(seed=0)
    pol.reset()
    violations, blocks = 0, set()
    for _ in range(150):
        obs, _, _, _, info = env.step(pol.act(obs))
        violations += int(info["violated"][0])
        blocks.add(int(env.blocks.block_of(env.state.position[:1])[0]))
    assert violations == 0
    assert len(blocks) >= 8  # it went around the wall and on along the route
    assert pol.index[0] >= 5


@pytest.mark.slow
def test_manual_beats_random_on_the_paper_fleet():
    """Table III's ordering on the kinematic backend (one episode, 20 UAVs)."""
    import policies

    res = {}
    for name in ("random", "manual"):
        env = FleetEnv(backend="kinematic", seed=0)
        pol = policies.make_policy(name, env, 0)
        obs, _ = env.reset(seed=0)
        for _ in range(env.horizon):
            obs, *_ = env.step(pol.act(obs))
        res[name] = env.metrics()
    assert res["manual"]["eta"] > res["random"]["eta"]
    assert res["manual"]["coverage"] > res["random"]["coverage"]
