"""Several UAVs over one area: the layout, the starts, the shared tile and the shared users."""

import numpy as np
import pytest

from mjsim import areas
from mjsim.city import START_CLEARANCE, City, random_cities
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet


def test_a_lone_uav_starts_at_its_areas_start_and_a_shared_area_spreads_its_uavs_on_a_circle():
    cities = random_cities(3, 2)
    np.testing.assert_array_equal(areas.start_points(cities, 1), [c.start for c in cities])
    starts = areas.start_points(cities, 4).reshape(2, 4, 2)
    centre = np.array([c.start for c in cities])
    offsets = starts - centre[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(offsets, axis=-1), areas.START_SPREAD)
    np.testing.assert_allclose(offsets[0], [[6.0, 0.0], [0.0, 6.0], [-6.0, 0.0], [0.0, -6.0]], atol=1e-12)
    # Inside the square every city keeps free of buildings, so no start is blocked.
    assert np.abs(offsets).max() < START_CLEARANCE
    for a, city in enumerate(cities):
        assert not city.blocked(starts[a]).any()
    np.testing.assert_array_equal(areas.area_of(6, 3), [0, 0, 0, 1, 1, 1])


def test_a_layout_that_splits_an_area_or_lacks_a_city_is_refused():
    with pytest.raises(ValueError, match="must divide the fleet's 5 UAVs"):
        FleetEnv(paper_fleet(5), backend="kinematic", uavs_per_area=2)
    with pytest.raises(ValueError, match="need 4 / 2 cities"):
        FleetEnv(paper_fleet(4), backend="kinematic", uavs_per_area=2, cities=[City()] * 4)
    with pytest.raises(ValueError, match="give it or cities"):
        FleetEnv(paper_fleet(2), backend="kinematic", cities=[City()] * 2, area_size=800.0)
    with pytest.raises(ValueError, match="uavs_per_area must be"):
        FleetEnv(paper_fleet(2), backend="kinematic", uavs_per_area=0)


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_the_uavs_of_an_area_fly_its_city_from_distinct_starts(backend):
    env = FleetEnv(paper_fleet(4), backend=backend, seed=2, uavs_per_area=2, n_ues=20, horizon=3)
    assert len(env.area_cities) == 2 and env.cities == [env.area_cities[0]] * 2 + [env.area_cities[1]] * 2
    np.testing.assert_array_equal(env.area_of, [0, 0, 1, 1])
    np.testing.assert_array_equal(env.agent_spec()["area"], [0, 0, 1, 1])
    env.reset(seed=0)
    np.testing.assert_allclose(env.state.position, areas.start_points(env.area_cities, 2))
    if backend == "mujoco":
        # One tile per area, its buildings once, both UAVs in it.
        origins = env.sim.layout.origins
        np.testing.assert_array_equal(origins[0], origins[1])
        assert not np.array_equal(origins[1], origins[2])
        buildings = sum(env.sim.model.geom(g).name.startswith("area") for g in range(env.sim.model.ngeom))
        assert buildings == sum(c.n_boxes for c in env.area_cities)
    # The users are the area's: both UAVs of an area see one set of UEs.
    np.testing.assert_array_equal(env.mec.ue_xy[0], env.mec.ue_xy[1])
    assert not np.array_equal(env.mec.ue_xy[1], env.mec.ue_xy[2])


def test_a_ue_one_uav_served_shows_its_teammate_the_backlog_it_left():
    env = FleetEnv(paper_fleet(2), backend="kinematic", seed=0, uavs_per_area=2, n_ues=1, horizon=4,
                   cities=[City()])
    env.reset(seed=0)
    start = env.sim.start
    # One UE 20 m south of UAV 0's start, 21 m and more from UAV 1's: both observe it, UAV 0 serves it.
    env.mec.set_ue_state(xy=(start[0] + [0.0, -20.0])[None, None], backlog_bytes=np.array([[900e3]]))
    obs, _, _, _, info = env.step(np.array([0, 0]))
    assert info["slot_ues_observed"].tolist() == [1, 1] and info["slot_ues_covered"].tolist() == [1, 0]
    # At about 1.5 MB/s the UE sends its whole 910 KB (with the slot's 10 KB task) to UAV 0 alone.
    assert info["slot_backlog_covered_bytes"].tolist() == [910e3, 0.0]
    assert info["slot_backlog_observed_bytes"].tolist() == [910e3, 910e3]
    np.testing.assert_array_equal(env.mec.backlog_bytes, [[0.0], [0.0]])
    ue = obs[:, env.layout["ue_info"]].reshape(2, -1, 4)
    assert ue[1, 0, 3] > 0 and ue[1, 0, 2] == 0.0  # UAV 1 sees the UE, emptied by its teammate


def test_a_larger_area_draws_larger_cities_around_its_centre():
    env = FleetEnv(paper_fleet(4), backend="kinematic", seed=1, uavs_per_area=4, area_size=1000.0, n_ues=400)
    city = env.area_cities[0]
    assert city.size == 1000.0 and city.start == (500.0, 500.0)
    env.reset(seed=0)
    xy = env.mec.ue_xy[0]
    assert xy.max() > 750.0 and xy.min() < 250.0 and env.mec.ue_xy.shape == (4, 400, 2)
    # The paper's 500 m cities are drawn as before: their start is (250, 250).
    assert random_cities(1, 1)[0].start == (250.0, 250.0)


# ------------------------------------------------------------ UAV-UAV separation
from mjsim.envelope import UAV, VIOLATIONS  # noqa: E402
from mjsim.separation import closest_approach, separation_violations  # noqa: E402
from mjsim.sim import FleetSim  # noqa: E402


def test_the_closest_approach_over_a_slot_by_hand():
    start = np.array([[0.0, 0.0], [10.0, 1.0], [0.0, 0.0], [5.0, 0.0]])
    move = np.array([[10.0, 0.0], [-10.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    d = closest_approach(start, move, 2)
    # Area 0: head-on 1 m apart sideways, they pass at 1 m mid-slot (at the ends they are 10.05 m apart).
    assert d[0, 0, 1] == pytest.approx(1.0) and d[0, 1, 0] == pytest.approx(1.0)
    # Area 1: side by side at the same velocity, 5 m all slot.
    assert d[1, 0, 1] == pytest.approx(5.0)
    r = np.full(4, 0.6)
    np.testing.assert_array_equal(separation_violations(start, move, r, 2), [True, True, False, False])
    np.testing.assert_array_equal(separation_violations(start, move, np.full(4, 0.4), 2), [False] * 4)


def test_two_kinematic_uavs_that_would_pass_through_each_other_are_both_held():
    sim = FleetSim(paper_fleet(2), [City()], backend="kinematic", uavs_per_area=2)
    state = sim.reset(0)
    a, b = state.position
    sim.step_velocity(np.array([[-12.0, 0.0], [12.0, 0.0]]))  # the move of a slot uses V(t): none yet
    state = sim.step_velocity(np.array([[-12.0, 0.0], [12.0, 0.0]]))
    # 12 m apart, 12 m/s each way: they would cross mid-slot and end 12 m apart on the other side.
    assert state.violation.tolist() == [UAV, UAV] and VIOLATIONS[UAV] == "uav"
    np.testing.assert_array_equal(state.position, [a, b])
    np.testing.assert_array_equal(state.velocity, np.zeros((2, 2)))
    # Apart again they fly on; one UAV per area never meets another.
    assert not sim.step_velocity(np.array([[0.0, 5.0], [0.0, -5.0]])).violated.any()


def test_a_uav_flying_into_a_held_teammate_is_held_too():
    # UAV 1 hits a building and holds its place; UAV 0, heading into that place, is held for the teammate.
    city = City(boxes=np.array([[232.0, 250.0, 10.0, 10.0]]))
    sim = FleetSim(paper_fleet(2), [city], backend="kinematic", uavs_per_area=2)
    sim.reset(0)  # UAV 0 at (256, 250), UAV 1 at (244, 250)
    target = np.array([[-12.0, 0.0], [-12.0, 0.0]])
    sim.step_velocity(target)
    state = sim.step_velocity(target)
    assert state.violation.tolist() == [UAV, 2]  # 2: building
    np.testing.assert_array_equal(state.position, sim.start)


def test_two_mujoco_hulls_of_one_area_meet_and_are_rolled_back():
    sim = FleetSim(paper_fleet(2), [City()], backend="mujoco", uavs_per_area=2)
    sim.reset(0)
    codes = []
    for _ in range(4):
        state = sim.step_velocity(np.array([[-8.0, 0.0], [8.0, 0.0]]))
        codes.append(state.violation.tolist())
        assert np.linalg.norm(state.position[0] - state.position[1]) > sum(s.airframe_radius for s in sim.specs)
    assert [UAV, UAV] in codes and all(c in ([0, 0], [UAV, UAV]) for c in codes)
    # In the paper's layout the same flight meets nobody: each UAV has its own tile.
    alone = FleetSim(paper_fleet(2), [City(), City()], backend="mujoco")
    alone.reset(0)
    for _ in range(4):
        assert not alone.step_velocity(np.array([[-8.0, 0.0], [8.0, 0.0]])).violated.any()


def test_too_many_uavs_to_start_apart_are_refused():
    with pytest.raises(ValueError, match="within two"):
        FleetSim(paper_fleet(1) * 40, [City()], backend="kinematic", uavs_per_area=40)


# ------------------------------------------------------------ the teammates slice
from mjsim.observation import ObservationLayout, ObservationScale, nearest_teammates  # noqa: E402


def test_three_uavs_see_each_other_nearest_first_by_hand():
    xy = np.array([[100.0, 100.0], [130.0, 140.0], [100.0, 300.0]])
    v = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0]])
    mates = nearest_teammates(xy, v, 3, 3)
    np.testing.assert_allclose(mates[0], [[30, 40, -1, 2, 1], [0, 200, -4, 0, 1], [0, 0, 0, 0, 0]])
    np.testing.assert_allclose(mates[1], [[-30, -40, 1, -2, 1], [-30, 160, -3, -2, 1], [0, 0, 0, 0, 0]])
    np.testing.assert_allclose(mates[2], [[30, -160, 3, 2, 1], [0, -200, 4, 0, 1], [0, 0, 0, 0, 0]])
    # Two areas of three: nobody sees the other area's UAVs.
    both = nearest_teammates(np.concatenate([xy, xy + 1.0]), np.concatenate([v, v]), 3, 2)
    np.testing.assert_allclose(both[3:], mates[:, :2])
    # Normalised: offsets over L, velocities over V_max.
    lay = ObservationLayout(n_near=1, teammates=2)
    scale = ObservationScale(area_size=500.0, max_speed=np.full(3, 20.0), observe_radius=np.full(3, 75.0), n_ues=4,
                             horizon=10, backlog_cap=1e6, best_rate=1e7)
    raw = {"position": xy, "velocity": v, "energy": np.zeros(3), "ue_info": np.zeros((3, 1, 4)),
           "ue_count": np.zeros(3), "obstacles": np.full((3, 8), 75.0), "dwell": np.zeros((3, 25)),
           "covered": np.zeros((3, 25)), "processed": np.zeros((3, 25)), "teammates": mates[:, :2]}
    seen = lay.unflatten(lay.normalise(raw, scale))["teammates"]
    np.testing.assert_allclose(seen[0, 0], [0.06, 0.08, -0.05, 0.1, 1.0])
    assert list(lay.shapes)[-1] == "teammates" and lay.size == ObservationLayout(n_near=1).size + 10


def test_one_uav_per_area_adds_no_teammate_columns_and_a_shared_area_adds_every_teammate():
    paper = FleetEnv(paper_fleet(4), backend="kinematic", seed=0)
    assert "teammates" not in paper.layout.shapes and paper.layout.size == ObservationLayout().size
    shared = FleetEnv(paper_fleet(4), backend="kinematic", seed=0, uavs_per_area=4)
    assert shared.layout.shapes["teammates"] == (3, 5)
    obs, _ = shared.reset(seed=0)
    mates = shared.layout.unflatten(obs)["teammates"]
    assert (mates[..., 4] == 1.0).all()
    # UAV 0 starts 6 m east of the centre: its nearest teammates are 8.49 m off (UAVs 1 and 3), then UAV 2.
    np.testing.assert_allclose(np.linalg.norm(mates[0, :, :2] * 500.0, axis=1), [6 * 2**0.5] * 2 + [12.0],
                               rtol=1e-6)
    few = FleetEnv(paper_fleet(4), backend="kinematic", seed=0, uavs_per_area=4, teammates=1)
    assert few.layout.shapes["teammates"] == (1, 5)


# ------------------------------------------------------------ the split lawnmower
from learning.baselines import ManualPolicy, route_parts  # noqa: E402


def test_the_route_splits_into_consecutive_near_equal_parts():
    np.testing.assert_array_equal(route_parts(25, 4, 8), [[0, 6], [6, 12], [12, 18], [18, 25]] * 2)
    np.testing.assert_array_equal(route_parts(25, 2, 2), [[0, 12], [12, 25]])
    np.testing.assert_array_equal(route_parts(25, 1, 3), [[0, 25]] * 3)
    with pytest.raises(ValueError, match="must divide"):
        route_parts(25, 3, 4)


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_each_uav_of_a_shared_area_flies_its_part_and_none_meets_a_teammate(backend):
    env = FleetEnv(paper_fleet(2), backend=backend, seed=0, uavs_per_area=2, cities=[City()], n_ues=20)
    policy = ManualPolicy.from_env(env)
    obs, _ = env.reset(seed=0)
    causes = np.zeros(len(VIOLATIONS), int)
    for _ in range(env.horizon):
        obs, _, _, _, info = env.step(policy.act(obs))
        np.add.at(causes, info["slot_violation"], 1)
    assert causes[UAV] == 0
    reached = policy.waypoint_stats()["reached_per_uav"]
    assert reached[0, :12].sum() >= 6 and not reached[0, 12:].any()  # UAV 0: the first 12 waypoints only
    assert reached[1, 12:].sum() >= 6 and not reached[1, :12].any()
    # Together they cover more of the area's users than one UAV flying the whole route.
    alone = FleetEnv(paper_fleet(1), backend=backend, seed=0, cities=[City()], n_ues=20)
    lone = ManualPolicy.from_env(alone)
    obs, _ = alone.reset(seed=0)
    for _ in range(alone.horizon):
        obs, *_ = alone.step(lone.act(obs))
    assert env.metrics()["coverage"] > alone.metrics()["coverage"]


def test_the_compiled_separation_check_is_the_closest_approach_on_random_flights():
    rng = np.random.default_rng(7)
    for n in (2, 3, 5):
        start = rng.uniform(0.0, 12.0, size=(4 * n, 2))
        move = rng.uniform(-15.0, 15.0, size=(4 * n, 2))
        r = rng.uniform(0.5, 2.5, size=4 * n)
        d = closest_approach(start, move, n)
        rr = r.reshape(-1, n)
        want = ((d < rr[:, :, None] + rr[:, None, :]) & ~np.eye(n, dtype=bool)).any(axis=2).reshape(-1)
        np.testing.assert_array_equal(separation_violations(start, move, r, n), want)
        assert want.any() and not want.all()


def test_bad_layouts_exit_2_naming_the_flag_before_any_work(tmp_path, capsys):
    from skyfed.wiring import evaluation as evaluate
    from skyfed.wiring import training as train

    cases = [(dict(area_size=60.0), "--area-size 60: the drawn cities"),
             (dict(n_uavs=5, uavs_per_area=2), "--uavs-per-area 2 must divide --n-uavs 5"),
             (dict(n_uavs=26, uavs_per_area=26), "--uavs-per-area"),
             (dict(n_uavs=24, uavs_per_area=24), "within two")]
    for change, words in cases:
        for main, kind in ((evaluate.main, evaluate.Args), (train.main, train.Args)):
            out = tmp_path / "out"
            kw = dict(out=out) if kind is evaluate.Args else dict(run_dir=out, algo="sac")
            with pytest.raises(SystemExit) as e:
                main(kind(**kw, **change))
            err = capsys.readouterr().err
            assert e.value.code == 2 and words in err and err.count("\n") == 1, err
            assert not out.exists()
    with pytest.raises(ValueError, match="needs at least 120 m"):
        City.random(np.random.default_rng(0), size=100.0)


def test_a_shard_of_a_shared_area_is_refused():
    from mjsim.shard import FleetShard

    with pytest.raises(ValueError, match="share areas"):
        FleetShard(FleetEnv(paper_fleet(4), backend="kinematic", uavs_per_area=2), 0, 2)


# ------------------------------------------------------------------ the team reward
from mjsim.env import INFO_KEYS, OPTIONAL_INFO_KEYS  # noqa: E402
from mjsim.reward import team_share  # noqa: E402


def test_the_team_share_moves_each_reward_toward_its_areas_mean_by_hand():
    r = np.array([1.0, 3.0, -2.0, 6.0])                 # areas {0, 1} (mean 2) and {2, 3} (mean 2)
    np.testing.assert_allclose(team_share(r, 2, 1.0), [1.0, -1.0, 4.0, -4.0])
    np.testing.assert_allclose(r + team_share(r, 2, 0.25), [1.25, 2.75, -1.0, 5.0])
    assert not team_share(r, 1, 1.0).any() and not team_share(r, 2, 0.0).any()
    np.testing.assert_allclose(team_share(r, 4, 0.5).sum(), 0.0, atol=1e-12)  # reward moves, none is made
    with pytest.raises(ValueError, match="share"):
        team_share(r, 2, 1.5)
    with pytest.raises(ValueError, match="multiple"):
        team_share(r, 3, 0.5)


def test_a_team_reward_gives_an_areas_uavs_their_mean_but_each_its_own_penalty_and_logs_the_move():
    def rewards(team):
        env = FleetEnv(paper_fleet(4), backend="kinematic", seed=3, horizon=6, uavs_per_area=2, team_reward=team)
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        return [env.step(rng.integers(0, 17, 4)) for _ in range(6)]

    own, team = rewards(0.0), rewards(1.0)
    for (_, r0, *_, i0), (_, r1, *_, i1) in zip(own, team):
        assert "reward_team" not in i0
        own_penalty = i0["reward_penalty"]
        shared = r0 - own_penalty
        np.testing.assert_allclose(r1, np.repeat(shared.reshape(2, 2).mean(axis=1), 2) + own_penalty, rtol=1e-12)
        np.testing.assert_allclose(r0 + i1["reward_team"], r1, rtol=1e-12)
        for k in ("coverage", "efficiency", "waiting", "penalty"):     # the terms stay each UAV's own
            np.testing.assert_array_equal(i0[f"reward_{k}"], i1[f"reward_{k}"])
        assert set(i1) == set(INFO_KEYS) | {"reward_team"} and set(i1) - set(INFO_KEYS) <= set(OPTIONAL_INFO_KEYS)
    with pytest.raises(ValueError, match="no team"):
        FleetEnv(paper_fleet(2), backend="kinematic", team_reward=0.5)


def test_a_team_reward_without_a_team_exits_2_naming_the_flag(tmp_path, capsys):
    from skyfed.wiring import training as train

    with pytest.raises(SystemExit) as e:
        train.main(train.Args(run_dir=tmp_path / "r", algo="sac", n_uavs=4, team_reward=0.5))
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--team-reward 0.5" in err and "no team" in err
    assert not (tmp_path / "r").exists()
