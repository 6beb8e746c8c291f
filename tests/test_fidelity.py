"""Physics fidelity of the MuJoCo backend: the flight envelope, contacts at
every physics step, the acceleration limit, the airframe from its spec and an
energy account that closes."""

import numpy as np
import pytest

from mjsim import actions as act
from mjsim.city import City, random_cities
from mjsim.control import SlotProfile, _trapezoid, slot_reference
from mjsim.env import FleetEnv
from mjsim.envelope import AREA, BUILDING, ENVELOPE, NONE, VIOLATIONS, FlightEnvelope
from mjsim.fleet import UavSpec, paper_fleet
from mjsim.sim import FleetSim

TOL = FlightEnvelope().speed_tolerance


def box_clearance(xy, city):
    """2-D distance from a point to the nearest building of a city (0 inside)."""
    if not city.n_boxes:
        return np.inf
    half = city.boxes[:, 2:] / 2
    gap = np.maximum(np.abs(xy - city.boxes[:, :2]) - half, 0.0)
    return np.sqrt((gap**2).sum(axis=1)).min()


def assert_slot_invariants(sim, state):
    """Every UAV that was not rolled back ends the slot inside its envelope and
    clear of every building by its hull radius."""
    ok = state.violation == NONE
    np.testing.assert_array_equal(state.violated, ~ok)
    speed = np.linalg.norm(state.velocity, axis=1)
    assert np.all(speed[ok] <= sim.max_speed[ok] + TOL), speed[ok].max()
    ticks = np.linalg.norm(sim.tick_velocity()[..., :2], axis=-1).max(axis=0)
    assert np.all(ticks[ok] <= sim.max_speed[ok] + TOL)
    assert np.all(np.abs(state.altitude - 75.0) <= 10.0)
    for j in np.flatnonzero(ok):
        assert box_clearance(state.position[j], sim.cities[j]) >= sim.specs[j].airframe_radius


def test_constant_full_action_never_runs_away():
    """Regression: action 16 for every UAV once sent UAV index 8 to 41 m/s unflagged."""
    env = FleetEnv(backend="mujoco", seed=0, horizon=20)
    env.reset(seed=0)
    for _ in range(14):
        env.step(np.full(20, 16))
        assert_slot_invariants(env.sim, env.state)


def test_contact_between_control_ticks_is_flagged():
    """Regression: in this run UAV index 18 touched a building between two
    control ticks of slot 43, spun up and was reported valid for 5 slots."""
    sim = FleetSim(paper_fleet(20), random_cities(123, 20))
    sim.reset(0)
    rng = np.random.default_rng(7)
    causes = []
    for _ in range(48):
        state = sim.step(rng.integers(0, 17, 20))
        assert_slot_invariants(sim, state)
        causes.append(state.violation.copy())
    causes = np.array(causes)
    assert causes[42, 18] == BUILDING
    assert not np.any(causes == ENVELOPE)  # the controller itself never leaves the envelope here


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("mode", ["random", "constant"])
def test_envelope_invariant_in_random_cities(seed, mode):
    n = 20
    sim = FleetSim(paper_fleet(n), random_cities(100 + seed, n))
    sim.reset(0)
    rng = np.random.default_rng(seed)
    fixed = rng.integers(1, 17, n)
    for _ in range(20):
        a = rng.integers(0, 17, n) if mode == "random" else fixed
        assert_slot_invariants(sim, sim.step(a))


def test_violation_causes():
    specs = paper_fleet(3)
    boxes = np.array([[310.0, 250.0, 20.0, 40.0]])
    cities = [City(boxes=boxes), City(start=(15.0, 250.0)), City()]
    sim = FleetSim(specs, cities)
    sim.reset(0)
    seen = [set() for _ in range(3)]
    for _ in range(6):  # east into the building, west out of the area, hover
        s = sim.step(np.array([9, 13, 0]))
        for j in range(3):
            seen[j].add(VIOLATIONS[s.violation[j]])
    assert "building" in seen[0] and "area" in seen[1] and seen[2] == {"none"}
    # A tight envelope catches an ordinary manoeuvre as leaving it.
    tight = FleetSim(specs[:1], cities[2:], envelope=FlightEnvelope(max_body_rate=0.05))
    tight.reset(0)
    s = tight.step(np.array([9]))
    assert s.violation[0] == ENVELOPE and s.violated[0]
    np.testing.assert_allclose(s.position[0], [250.0, 250.0], atol=1e-9)
    np.testing.assert_allclose(s.velocity[0], 0.0, atol=1e-9)


def test_kinematic_causes_and_mean_velocity():
    sim = FleetSim(paper_fleet(2), [City(start=(15.0, 250.0)), City()], backend="kinematic")
    sim.reset(0)
    causes = []
    for _ in range(4):
        s = sim.step(np.array([13, 9]))
        causes.append(s.violation[0])
        assert s.violation[1] == NONE
    assert AREA in causes
    s = sim.step(np.array([0, 0]))
    np.testing.assert_allclose(s.mean_velocity[1], [20.0, 0.0])  # moved with V(t) = V_max, eq. (6)


def test_acceleration_limit_and_end_speed():
    """Open sky, random actions: the peak horizontal acceleration stays within
    1.3 alpha_c and the end-of-slot speed within 0.5 m/s of the target."""
    specs = [paper_fleet(20)[j] for j in (0, 9, 19)]
    sim = FleetSim(specs, [City(size=3000.0, start=(1500.0, 1500.0)) for _ in specs])
    state = sim.reset(0)
    rng = np.random.default_rng(3)
    for _ in range(25):
        a = rng.integers(0, 17, 3)
        target = act.clip_speed(state.velocity + act.accelerations(a, sim.max_accel), sim.max_speed)
        state = sim.step(a)
        assert not state.violated.any()
        assert np.all(state.peak_accel <= 1.3 * sim.max_accel)
        assert np.all(np.linalg.norm(state.velocity - target, axis=1) < 0.5)


def test_energy_account_closes_over_random_manoeuvres():
    """Thrust work = drag work + change of kinetic and potential energy, within
    1 J per UAV-slot, from the simulation's own quantities; and the reported
    power terms add up to the slot's energy."""
    sim = FleetSim(paper_fleet(20), random_cities(5, 20))
    sim.reset(0)
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(25):
        s = sim.step(rng.integers(0, 17, 20))
        ok = ~s.violated
        acc = s.energy_account
        closure = acc["thrust_work"] + acc["drag_work"] - acc["mechanical_change"]
        assert np.all(np.abs(closure[ok]) < 1.0), np.abs(closure[ok]).max()
        # Each step's drag work is the step-start fluid force times the step's mean velocity, so for
        # a UAV reversing near rest the product can come out just above 0 (6.9e-53 J seen on an
        # AVX2 CPU); a sign error would be of the order of joules.
        assert np.all(acc["drag_work"] <= 1e-9)
        np.testing.assert_allclose(sum(s.power_terms.values()) * 1.0, s.energy, rtol=1e-12)
        assert np.all(s.power_terms["unrecovered"] >= 0)
        np.testing.assert_allclose(s.power_terms["mechanical"][ok], acc["mechanical_change"][ok], rtol=1e-12)
        checked += ok.sum()
    assert checked > 300


def test_mechanical_energy_hand_value():
    """A UAV at rest, then moving at a known velocity and spin: 0.5 m v^2 +
    0.5 w.I.w + m g z with the compiled mass and inertia."""
    sim = FleetSim(paper_fleet(1), [City()])
    sim.reset(0)
    e0 = sim._mechanical_energy()[0]
    m = sim.model.body_subtreemass[sim.model.body_rootid[sim.layout.body[0]]]
    d = sim.data
    com_z = 75.0 + sim._com[0, 2]
    assert e0 == pytest.approx(m * 9.81 * com_z, rel=1e-12)
    d.qvel[sim._ix_dof[0]] = [3.0, -4.0, 0.0, 0.0, 0.0, 0.0]
    assert sim._mechanical_energy()[0] - e0 == pytest.approx(0.5 * m * 25.0, rel=1e-12)
    # Spin about body z: the centre of mass sits on the axis, so only 0.5 Izz w^2 adds.
    d.qvel[sim._ix_dof[0]] = [0.0, 0.0, 0.0, 0.0, 0.0, 2.0]
    assert sim._mechanical_energy()[0] - e0 == pytest.approx(0.5 * sim._inertia[0, 2, 2] * 4.0, rel=1e-9)


def test_non_default_airframe_reaches_the_compiled_model():
    spec = UavSpec(coverage_radius=50.0, observe_radius=75.0, max_accel=6.0, mass=3.0, disc_area=0.8,
                   max_thrust_to_weight=3.0)
    for actuation in ("wrench", "rotors"):
        sim = FleetSim([spec], [City()], actuation=actuation)
        model = sim.model
        root = model.body_rootid[sim.layout.body[0]]
        assert model.body_subtreemass[root] == pytest.approx(3.0, rel=1e-12)
        radii = [model.geom(f"uav0/rotor{k}").size[0] for k in range(4)]
        assert np.pi * np.sum(np.square(radii)) == pytest.approx(0.8, rel=1e-12)
        limits = model.actuator_ctrlrange[sim.layout.actuators[0]]
        if actuation == "wrench":
            assert limits[0, 1] == pytest.approx(3.0 * 3.0 * 9.81, rel=1e-12)
        else:
            np.testing.assert_allclose(limits[:, 1], 3.0 * 3.0 * 9.81 / 4, rtol=1e-12)
        # It hovers: the collective carries its own 3 kg.
        sim.reset(0)
        s = sim.step(np.zeros(1, int))
        assert abs(s.altitude[0] - 75.0) < 0.05
        assert sim.data.actuator_force[sim.layout.actuators[0]].sum() > 0


def test_slot_reference_ramp_and_integrator_gating():
    """The trapezoid by hand: rise 0.1 s, end 0.95 s, lag 0.1 s, area 0.85 s."""
    p = SlotProfile(rise=0.1, end=0.95, lag=0.1)
    assert p.peak_ratio == pytest.approx(1 / 0.85)
    assert _trapezoid(0.05, 0.1, 0.95) == pytest.approx((0.5, 0.5 * 0.05**2 / 0.1))
    assert _trapezoid(0.5, 0.1, 0.95) == pytest.approx((1.0, 0.05 + 0.4))
    assert _trapezoid(0.9, 0.1, 0.95) == pytest.approx((0.5, 0.85 - 0.5 * 0.05**2 / 0.1))
    assert _trapezoid(2.0, 0.1, 0.95) == pytest.approx((0.0, 0.85))
    peak = np.array([[10.0, -5.0]])
    v0 = np.array([[1.0, 2.0]])
    a_ff, v_ref = np.zeros((1, 2)), np.zeros((1, 2))
    # Hold [0.02, 0.04]: feed-forward at 0.03 s (0.3 of the peak); reference at 0.04 - 0.1 < 0: v0.
    assert not slot_reference(0.02, 0.02, p.as_array(), v0, peak, a_ff, v_ref)
    np.testing.assert_allclose(a_ff, 0.3 * peak)
    np.testing.assert_allclose(v_ref, v0)
    # Hold [0.5, 0.52]: plateau; reference at 0.42 s: S = 0.05 + 0.32.
    assert not slot_reference(0.5, 0.02, p.as_array(), v0, peak, a_ff, v_ref)
    np.testing.assert_allclose(a_ff, peak)
    np.testing.assert_allclose(v_ref, v0 + 0.37 * peak)
    # After end + lag the reference has settled on v0 + Delta v and the integrator runs.
    assert slot_reference(1.06, 0.02, p.as_array(), v0, peak, a_ff, v_ref)
    np.testing.assert_allclose(a_ff, 0.0)
    np.testing.assert_allclose(v_ref, v0 + 0.85 * peak)


def test_bad_profile_and_envelope_rejected():
    with pytest.raises(ValueError, match="rise"):
        SlotProfile(rise=0.6, end=0.9)
    with pytest.raises(ValueError, match="accel_cap"):
        SlotProfile(accel_cap=0.5)
    with pytest.raises(ValueError, match="max_tilt_deg"):
        FlightEnvelope(max_tilt_deg=120.0)
    with pytest.raises(ValueError, match="profile"):
        FleetSim(paper_fleet(1), [City()], profile=0.6)
