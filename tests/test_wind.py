"""mjsim.wind: MIL-F-8785C's low-altitude Dryden turbulence over a mean wind, checked by hand and over long draws."""

import json
import math

import numpy as np
import pytest

from mjsim.wind import FT, DrydenScales, Wind, WindConfig, w20_of


def test_the_low_altitude_scales_at_75_m_by_hand():
    h = 75.0 / FT  # 246.06 ft
    base = 0.177 + 0.000823 * h  # 0.37951
    s = DrydenScales.low_altitude(10.0, 75.0)
    assert s.sigma_w == pytest.approx(1.0)  # 0.1 W20
    assert s.sigma_u == s.sigma_v == pytest.approx(1.0 / base**0.4) == pytest.approx(1.4733, rel=1e-4)
    assert s.length_w == pytest.approx(75.0)
    assert s.length_u == s.length_v == pytest.approx(h / base**1.2 * FT) == pytest.approx(239.9, rel=1e-3)
    with pytest.raises(ValueError, match="1000 ft"):
        DrydenScales.low_altitude(10.0, 400.0)


def test_w20_follows_the_logarithmic_profile():
    # ln(20 / 0.15) / ln(246.06 / 0.15) = 4.8929 / 7.4027
    assert w20_of(8.0, 75.0) == pytest.approx(8.0 * 4.89285 / 7.40268, rel=1e-4)
    assert w20_of(8.0, 20 * FT) == pytest.approx(8.0)


def test_the_mean_wind_blows_from_its_direction_with_its_shear():
    wind = Wind(WindConfig(speed=5.0, direction=90.0, turbulence=0.0, shear=0.02), n_uavs=2)
    np.testing.assert_allclose(wind.mean(), [[0.0, -5.0, 0.0]] * 2, atol=1e-12)  # from +y, towards -y
    np.testing.assert_allclose(wind.sample(0.02, np.zeros((2, 3))), wind.mean(), atol=0)
    np.testing.assert_allclose(wind.mean([75.0, 125.0])[:, 1], [-5.0, -6.0])
    assert WindConfig().still and not WindConfig(speed=1.0).still


def _draw(config, steps, dt, speed_through_air, seed=3, n=4):
    wind = Wind(config, n_uavs=n, seed=seed)
    vel = wind.mean() + np.array([speed_through_air, 0.0, 0.0])  # a UAV moving through the air mass
    out = np.stack([wind.sample(dt, vel) for _ in range(steps)])  # (T, U, 3)
    return wind, out - wind.mean()


def _acf(x, lag):
    x = x - x.mean(axis=0)
    return float((x[lag:] * x[:-lag]).mean() / (x * x).mean())


def test_the_sampled_turbulence_has_the_models_variances_and_autocorrelations():
    # A wind from +x (gusts u along -x, v along -y); 12 m/s through the air; 1e5 steps of 0.5 s per UAV.
    dt, v_air = 0.5, 12.0
    wind, g = _draw(WindConfig(speed=8.0, direction=0.0), 100_000, dt, v_air)
    s = wind.scales
    u, v, w = -g[..., 0], -g[..., 1], g[..., 2]
    speed = np.hypot(v_air, 0.0)
    for x, sigma in ((u, s.sigma_u), (v, s.sigma_v), (w, s.sigma_w)):
        assert x.std() == pytest.approx(sigma, rel=0.06)
    # Lags of one scale length flown: u's correlation exp(-1), v's and w's (1 - 1/2) exp(-1).
    for x, length, want in ((u, s.length_u, math.exp(-1)), (v, s.length_v, 0.5 * math.exp(-1)),
                            (w, s.length_w, 0.5 * math.exp(-1))):
        lag = int(round(length / (speed * dt)))
        got = np.mean([_acf(x[:, j], lag) for j in range(x.shape[1])])
        assert got == pytest.approx(want, abs=0.05)
    # The lateral and vertical correlations cross zero at two scale lengths, as (1 - x / 2) e^-x does.
    lag2 = int(round(2 * s.length_w / (speed * dt)))
    assert abs(np.mean([_acf(w[:, j], lag2) for j in range(4)])) < 0.04


def test_a_stream_is_its_seeds_and_each_uav_has_its_own():
    a = _draw(WindConfig(speed=6.0, direction=30.0), 50, 0.1, 5.0, seed=7)[1]
    b = _draw(WindConfig(speed=6.0, direction=30.0), 50, 0.1, 5.0, seed=7)[1]
    c = _draw(WindConfig(speed=6.0, direction=30.0), 50, 0.1, 5.0, seed=8)[1]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c) and not np.allclose(a[:, 0], a[:, 1])


def test_no_wind_is_still_air_and_bad_settings_are_refused():
    wind = Wind(WindConfig(), n_uavs=3)
    assert np.all(wind.sample(0.02) == 0.0)
    for bad in (dict(speed=-1.0), dict(turbulence=-0.5), dict(direction=720.0), dict(speed=float("nan"))):
        with pytest.raises(ValueError):
            WindConfig(**bad)


# ------------------------------------------------------------------ the kinematic backend in wind
from mjsim import power  # noqa: E402
from mjsim.city import City  # noqa: E402
from mjsim.env import FleetEnv  # noqa: E402
from mjsim.fleet import paper_fleet  # noqa: E402
from mjsim.sim import FleetSim  # noqa: E402


def _sim(wind, start=(250.0, 250.0), n=2):
    return FleetSim(paper_fleet(n), [City(start=start)] * n, backend="kinematic", wind=wind)


def test_a_uav_moves_at_its_airspeed_plus_the_wind_and_pays_eq7_at_its_airspeed():
    sim = _sim(WindConfig(speed=5.0, direction=0.0, turbulence=0.0))  # from +x: blowing towards -x
    sim.reset(seed=0)
    air = np.array([[10.0, 0.0], [0.0, 4.0]])  # UAV 0 flies into the wind, UAV 1 across it
    first = sim.step_velocity(air)  # this slot moves with V(t) = 0: it drifts with the air
    np.testing.assert_allclose(first.position - np.array([250.0, 250.0]), [[-5.0, 0.0], [-5.0, 0.0]])
    np.testing.assert_allclose(first.wind, [[-5.0, 0.0], [-5.0, 0.0]], atol=1e-12)
    hover = power.propulsion_power(np.zeros(2), params=sim.power_params)
    np.testing.assert_allclose(first.energy, hover + sim.comm_power)
    second = sim.step_velocity(air)
    np.testing.assert_allclose(second.position - first.position, [[5.0, 0.0], [-5.0, 4.0]])
    np.testing.assert_allclose(second.mean_velocity, [[5.0, 0.0], [-5.0, 4.0]])
    np.testing.assert_allclose(second.velocity, air)  # the state is the velocity through the air
    flight = power.propulsion_power(np.array([10.0, 4.0]), params=sim.power_params)
    np.testing.assert_allclose(second.energy, flight + sim.comm_power)


def test_a_uav_rolled_back_in_wind_holds_its_place():
    # 3 m from the -x edge in a 5 m/s wind towards -x: the first slot's drift leaves the area.
    sim = _sim(WindConfig(speed=5.0, direction=0.0, turbulence=0.0), start=(3.0, 250.0), n=1)
    sim.reset(seed=0)
    s = sim.step_velocity(np.zeros((1, 2)))
    assert s.violated[0] and np.allclose(s.position, [[3.0, 250.0]])
    np.testing.assert_allclose(s.velocity, [[5.0, 0.0]])  # heading into the wind at its speed
    s = sim.step_velocity(s.velocity)
    assert not s.violated[0] and np.allclose(s.position, [[3.0, 250.0]])


def test_a_wind_beyond_vmax_still_drifts_a_rolled_back_uav():
    sim = _sim(WindConfig(speed=40.0, direction=0.0, turbulence=0.0), start=(30.0, 250.0), n=1)
    sim.reset(seed=0)
    s = sim.step_velocity(np.zeros((1, 2)))
    assert s.violated[0]
    assert np.linalg.norm(s.velocity[0]) == pytest.approx(sim.max_speed[0])


def test_still_air_is_todays_env_bit_for_bit():
    def fly(**kw):
        env = FleetEnv(paper_fleet(3), backend="kinematic", seed=4, horizon=12, **kw)
        obs, _ = env.reset(seed=7)
        rng, out = np.random.default_rng(0), [obs]
        for _ in range(12):
            obs, r, _, _, info = env.step(rng.integers(0, 17, 3))
            out += [obs, r, info["slot_energy_j"]]
            assert "slot_wind" not in info
        return out

    for a, b in zip(fly(), fly(wind=WindConfig())):
        np.testing.assert_array_equal(a, b)


def test_turbulence_repeats_with_the_episode_seed_and_differs_across_seeds():
    def winds(seed):
        env = FleetEnv(paper_fleet(2), backend="kinematic", seed=1, horizon=10,
                       wind=WindConfig(speed=8.0, direction=30.0, turbulence=1.0))
        env.reset(seed=seed)
        return np.array([env.step(np.zeros(2, int))[4]["slot_wind"] for _ in range(10)])

    a, b, c = winds(3), winds(3), winds(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    mean = 8.0 * -np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    assert np.all(np.abs(a - mean).max(axis=(0, 1)) < 6 * 1.47 * 8.0 / 10)  # gusts a few sigma at most
    assert not np.allclose(a[0], a[-1])  # the gusts change from slot to slot


def test_a_wind_that_is_not_a_windconfig_is_refused():
    with pytest.raises(ValueError, match="WindConfig"):
        FleetEnv(paper_fleet(1), backend="kinematic", wind={"speed": 5.0})


def test_evaluate_flies_in_the_wind_it_is_given(tmp_path, capsys):
    from skyfed.wiring import evaluation

    def eta(wind):
        out = tmp_path / f"k{wind.speed:g}"
        evaluation.main(evaluation.Args(policy=["manual"], backend="kinematic", n_uavs=2, episodes=1, horizon=30,
                                        out=out, wind=wind))
        return json.loads((out / "summary.json").read_text())["manual"]

    still, windy = eta(WindConfig()), eta(WindConfig(speed=12.0, turbulence=0.0))
    assert "wind 12 m/s from 0 deg" in capsys.readouterr().out
    assert still["eta"] != windy["eta"]  # the same route flown in a 12 m/s wind is another flight


# ------------------------------------------------------------------ the MuJoCo backend in wind
import mujoco  # noqa: E402


def _mujoco(wind, n=2, start=(250.0, 250.0)):
    return FleetSim(paper_fleet(n), [City(start=start)] * n, backend="mujoco", wind=wind)


def test_the_backends_drag_is_mujocos_own_fluid_drag_at_the_velocity_through_the_air():
    # One steady wind for the whole model is what MuJoCo's fluid model can take (opt.wind): there the
    # backend's own force and MuJoCo's must agree.
    still = _mujoco(None)
    still.reset()
    m, d = still.model, still.data
    v = np.array([[6.0, -2.0, 0.5], [-3.0, 4.0, 0.0]])
    w = np.array([4.0, 3.0, 0.0])
    d.qvel[still._ix_lin] = v
    m.opt.wind[:] = w
    mujoco.mj_forward(m, d)
    theirs = d.qfrc_fluid[still._ix_lin].copy()
    windy = _mujoco(WindConfig(speed=5.0, direction=180.0 + math.degrees(math.atan2(3.0, 4.0)), turbulence=0.0))
    windy.reset()
    windy.data.qvel[windy._ix_lin] = v
    windy._wind_now[:] = windy.wind.sample(0.01)
    np.testing.assert_allclose(windy._wind_now, np.tile(w, (2, 1)), atol=1e-12)
    windy._apply_drag()
    np.testing.assert_allclose(windy.data.qfrc_applied[windy._ix_lin], theirs, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("airspeed", [5.0, 10.0])
def test_the_drag_at_an_airspeed_is_eq7s_parasite_force(airspeed):
    sim = _mujoco(WindConfig(speed=airspeed, turbulence=0.0))
    sim.reset()
    sim._wind_now[:] = sim.wind.sample(0.01)
    sim._apply_drag()  # at rest in the wind: the air passes at the wind's speed
    force = np.linalg.norm(sim.data.qfrc_applied[sim._ix_lin], axis=1)
    p = sim.power_params
    parasite = 0.5 * p.drag_ratio * p.air_density * p.solidity * np.asarray(p.disc_area) * airspeed**3
    np.testing.assert_allclose(force, parasite / airspeed, rtol=0.05)


def test_holding_position_in_a_steady_wind_draws_eq7s_power_at_that_airspeed():
    sim = _mujoco(WindConfig(speed=5.0, direction=30.0, turbulence=0.0))
    sim.reset(seed=0)
    for _ in range(6):
        s = sim.step_velocity(np.zeros((2, 2)))
    assert not s.violated.any()
    assert np.abs(s.position - 250.0).max() < 0.05  # held against the wind
    flight = sum(v for k, v in s.power_terms.items() if k != "comm")
    np.testing.assert_allclose(flight, power.propulsion_power(np.full(2, 5.0), params=sim.power_params), rtol=0.02)
    assert s.power_terms["parasite"] == pytest.approx(
        0.5 * sim.power_params.drag_ratio * 1.225 * sim.power_params.solidity * np.asarray(sim.power_params.disc_area)
        * 125.0, rel=0.05)
    np.testing.assert_allclose(s.wind, np.tile(-5.0 * np.array([math.cos(math.radians(30)),
                                                                 math.sin(math.radians(30))]), (2, 1)), atol=1e-12)


def test_mujoco_turbulence_repeats_with_the_seed_and_the_controller_holds_the_ground_velocity():
    def fly(seed, turbulence=1.0):
        sim = _mujoco(WindConfig(speed=8.0, direction=60.0, turbulence=turbulence))
        sim.reset(seed=seed)
        states = [sim.step_velocity(np.full((2, 2), 3.0)) for _ in range(4)]
        return np.array([s.position for s in states]), np.array([s.energy for s in states])

    (a, ea), (b, eb), (c, ec), (steady, es) = fly(1), fly(1), fly(2), fly(1, turbulence=0.0)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ea, eb)
    assert not np.array_equal(a, c) and not np.array_equal(ea, ec) and not np.array_equal(ea, es)
    # The gusts cost energy but hardly move the UAVs off the commanded 3 m/s over the ground.
    assert np.abs(a - steady).max() < 0.05
    np.testing.assert_allclose(np.diff(steady, axis=0), 3.0, atol=0.05)


def test_a_wind_beyond_what_the_airframe_can_hold_is_a_violation_of_its_own():
    sim = _mujoco(WindConfig(speed=50.0, turbulence=0.0), n=20)
    hold = sim.hold_airspeed  # by hand for j = 1: tan 60 deg x m g against 0.5 rho (d s A) V^2
    assert hold[0] == pytest.approx(math.sqrt(math.sqrt(3) * 2.04 * 9.81 / sim.controller.drag_k[0]), rel=1e-9)
    sim.reset(seed=0)
    s = sim.step_velocity(np.zeros((20, 2)))
    blown = hold < 50.0
    assert blown.any() and not blown.all()
    from mjsim.envelope import VIOLATIONS
    np.testing.assert_array_equal(s.violation == VIOLATIONS.index("wind"), blown)
    assert not s.violated[~blown].any()


# ------------------------------------------------------------------ the manual route in wind
from learning.baselines import ManualPolicy  # noqa: E402


def test_the_route_spec_gives_the_forecast_wind_and_the_cruise_for_every_track():
    still = FleetEnv(paper_fleet(2), backend="kinematic", seed=0)
    assert not {"wind", "command_wind", "cruise_by_heading"} & set(still.route_spec())
    env = FleetEnv(paper_fleet(2), backend="kinematic", seed=0, wind=WindConfig(speed=6.0, direction=0.0))
    d = env.route_spec()
    np.testing.assert_allclose(d["wind"], [[-6.0, 0.0]] * 2, atol=1e-12)
    np.testing.assert_array_equal(d["command_wind"], d["wind"])  # kinematic: the actions set the airspeed
    cruise, h = d["cruise_by_heading"], d["cruise_by_heading"].shape[1]
    head, tail, still_speed = cruise[:, 0], cruise[:, h // 2], still.route_spec()["least_energy_speed"]
    assert np.all(head < still_speed) and np.all(tail > still_speed)  # +x flies into it, -x with it
    want = power.least_energy_ground_speed(env.sim.power_params, [[-6.0, 6.0]] * 2, [[0.0, 0.0]] * 2,
                                           comm_power=env.sim.comm_power, max_speed=env.sim.max_speed, step=0.05)
    np.testing.assert_allclose(np.stack([head, tail], 1), want)
    mujoco_env = FleetEnv(paper_fleet(2), backend="mujoco", seed=0, wind=WindConfig(speed=6.0))
    np.testing.assert_array_equal(mujoco_env.route_spec()["command_wind"], 0.0)  # MuJoCo holds ground velocity


def test_the_manual_route_that_knows_the_wind_flies_it_and_one_that_does_not_drifts():
    env = FleetEnv(paper_fleet(3), backend="kinematic", seed=2, horizon=40,
                   wind=WindConfig(speed=8.0, direction=45.0, turbulence=0.0))

    def fly(policy):
        obs, _ = env.reset(seed=5)
        policy.reset()
        violations = 0
        for _ in range(40):
            obs, _, _, _, info = env.step(policy.act(obs))
            violations += int(info["slot_violated"].sum())
        return float(info["episode_eta_kb_per_j"].mean()), violations

    aware = ManualPolicy.from_env(env)
    blind = ManualPolicy.from_env(env, cruise_speed=env.route_spec()["least_energy_speed"])
    blind.command_wind = None  # as if it took its commands for ground velocities
    (eta_aware, v_aware), (eta_blind, v_blind) = fly(aware), fly(blind)
    assert eta_aware > eta_blind and v_aware < v_blind


def test_fly_flies_both_backends_in_the_wind_it_is_given(tmp_path):
    from skyfed.commands import fly

    still = fly.main(fly.Args(out=tmp_path / "s", n_uavs=2, slots=5))
    windy = fly.main(fly.Args(out=tmp_path / "w", n_uavs=2, slots=5, wind=WindConfig(speed=10.0)))
    # Kinematic: the same commands through the air cost the same, and carry the UAVs elsewhere; MuJoCo: the
    # controller holds the same ground velocities through other air, at another cost.
    assert windy["kinematic"]["energy_kj_mean"] == still["kinematic"]["energy_kj_mean"]
    assert windy["kinematic"]["distance_m_mean"] != still["kinematic"]["distance_m_mean"]
    assert windy["mujoco"]["energy_kj_mean"] != still["mujoco"]["energy_kj_mean"]


def test_the_shear_sets_the_mean_wind_at_each_uavs_altitude():
    wind = Wind(WindConfig(speed=5.0, direction=0.0, turbulence=0.0, shear=0.1), n_uavs=2)
    w = wind.sample(0.01, altitude=np.array([80.0, 70.0]))
    np.testing.assert_allclose(w[:, 0], [-5.5, -4.5])
    np.testing.assert_allclose(wind.sample(0.01)[:, 0], [-5.0, -5.0])  # at the flight altitude


def test_on_mujoco_the_routes_cruise_is_bounded_over_the_ground():
    env = FleetEnv(paper_fleet(2), backend="mujoco", seed=0, wind=WindConfig(speed=12.0, direction=0.0))
    cruise = env.route_spec()["cruise_by_heading"]
    assert np.all(cruise <= env.sim.max_speed[:, None] + 1e-9)
    # Drag only, a tail wind of 8 under a ground-speed bound of 5: the bound, not the wind's 8.
    p = power.PowerParams(induced_power=1e-12, profile_power=1e-12, induced_velocity=4.0, disc_area=0.5,
                          tip_speed=1e9)
    s = power.least_energy_ground_speed(p, along=[[8.0]], across=[[0.0]], max_speed=5.0, limit="ground")
    assert s[0, 0] == pytest.approx(5.0, abs=0.011)


# ------------------------------------------------------------ the wind estimate in the observation
from mjsim.observation import ObservationLayout  # noqa: E402


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_the_wind_estimate_is_the_last_slots_mean_wind_after_the_papers_state_unchanged(backend):
    windy = WindConfig(speed=6.0, direction=120.0, turbulence=1.0)

    def fly(observe):
        env = FleetEnv(paper_fleet(2), backend=backend, seed=3, horizon=5, wind=windy, observe_wind=observe)
        obs, _ = env.reset(seed=2)
        out = [(obs, np.zeros((2, 2)))]
        for a in ([3, 5], [8, 0], [16, 2]):
            obs, _, _, _, info = env.step(np.array(a))
            out.append((obs, info["slot_wind"]))
        return env, out

    env, seen = fly(True)
    _, paper = fly(False)
    paper_size = ObservationLayout().size
    assert env.layout.size == paper_size + 2 and env.layout["wind"] == slice(paper_size, paper_size + 2)
    assert env.single_observation_space.shape == (paper_size + 2,)
    for (obs, wind), (plain, _) in zip(seen, paper):
        np.testing.assert_array_equal(obs[:, :paper_size], plain)  # every paper part as it was, to the bit
        np.testing.assert_allclose(obs[:, env.layout["wind"]], wind / env.scale.max_speed[:, None], rtol=1e-6)
    assert np.abs(seen[-1][1]).max() > 3.0  # it did meet the wind


def test_on_the_kinematic_backend_the_estimate_is_the_gps_track_less_the_airspeed():
    # What the UAV itself can compute: its displacement over the slot less the velocity through the air it flew.
    env = FleetEnv(paper_fleet(2), backend="kinematic", seed=3, horizon=6, observe_wind=True,
                   wind=WindConfig(speed=5.0, direction=200.0, turbulence=0.5))
    lay, L, vmax = env.layout, env.size, env.scale.max_speed[:, None]
    obs, _ = env.reset(seed=1)
    for a in ([1, 2], [4, 9], [0, 16], [12, 7]):
        new, _, _, _, info = env.step(np.array(a))
        assert not info["slot_violated"].any()
        track = (new[:, lay["position"]] - obs[:, lay["position"]]) * L / 1.0  # 1 s slots
        np.testing.assert_allclose(new[:, lay["wind"]] * vmax, track - obs[:, lay["velocity"]] * vmax, atol=2e-3)
        obs = new


def test_in_still_air_the_estimate_is_zero_and_a_bad_flag_is_refused():
    env = FleetEnv(paper_fleet(2), backend="kinematic", seed=0, horizon=3, observe_wind=True)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        assert not obs[:, env.layout["wind"]].any()
        obs, *_ = env.step(np.array([4, 6]))
    with pytest.raises(ValueError, match="observe_wind must be True or False"):
        FleetEnv(paper_fleet(1), backend="kinematic", observe_wind="yes")
