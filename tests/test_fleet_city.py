import numpy as np
import pytest

from mjsim.city import City, ray_box_distances
from mjsim.fleet import UavSpec, paper_fleet


def test_paper_fleet_table_ii_values():
    fleet = paper_fleet(20)
    assert len(fleet) == 20
    first, last = fleet[0], fleet[-1]
    assert (first.coverage_radius, first.observe_radius, first.max_accel) == (50.5, 75.75, 5.25)
    assert first.disc_area == pytest.approx(0.53)
    assert (last.coverage_radius, last.observe_radius, last.max_accel) == (60.0, 90.0, 10.0)
    assert last.disc_area == pytest.approx(1.10)
    for s in fleet:
        assert (s.max_speed, s.cpu_hz, s.parallel_tasks) == (20.0, 5e9, 10)
        assert s.weight == pytest.approx(20.0, abs=0.05)


@pytest.mark.parametrize("field", ["coverage_radius", "observe_radius", "max_accel", "disc_area", "cpu_hz"])
def test_spec_rejects_non_positive_values_naming_the_field(field):
    kwargs = dict(coverage_radius=50.0, observe_radius=75.0, max_accel=5.0)
    kwargs[field] = -1.0
    with pytest.raises(ValueError, match=field):
        UavSpec(**kwargs)


def test_spec_rejects_coverage_beyond_observation_and_weak_rotors():
    with pytest.raises(ValueError, match="coverage_radius"):
        UavSpec(coverage_radius=80.0, observe_radius=75.0, max_accel=5.0)
    with pytest.raises(ValueError, match="max_thrust_to_weight"):
        UavSpec(coverage_radius=50.0, observe_radius=75.0, max_accel=5.0, max_thrust_to_weight=1.2)
    with pytest.raises(ValueError):
        paper_fleet(0)


def test_manoeuvre_demand_hand_value():
    # UAV 20: 1.25 x 10 m/s^2 across the drag at 20 m/s, 0.5 rho (0.6 x 0.05 x 1.1) 400 = 8.085 N.
    s = paper_fleet(20)[19]
    h = np.hypot(2.04 * 12.5, 0.5 * 1.225 * 0.6 * 0.05 * 1.1 * 400.0) / (2.04 * 9.81)
    tilt, thrust = s.manoeuvre_demand()
    assert tilt == pytest.approx(np.degrees(np.arctan(h)))
    assert thrust == pytest.approx(np.hypot(1.0, h))


@pytest.mark.parametrize("kwargs, match", [
    (dict(max_accel=20.0), "tilt"),  # 25 m/s^2 needs about 70 degrees
    (dict(mass=1e-6), "disc loading"),
    (dict(disc_area=1e-4), "disc loading"),
    (dict(disc_area=5.0, mass=20.0), "airframe radius"),  # 2.6 x 0.63 m > the 1 m sensor head
    (dict(max_speed=float("nan")), "max_speed"),
])
def test_spec_refuses_airframes_that_cannot_fly(kwargs, match):
    base = dict(coverage_radius=50.0, observe_radius=75.0, max_accel=5.0)
    with pytest.raises(ValueError, match=match):
        UavSpec(**{**base, **kwargs})


def test_paper_fleet_stops_where_the_airframe_cannot_give_alpha_c():
    assert len(paper_fleet(31)) == 31  # alpha_c = 12.75 m/s^2 needs a 59.6 degree tilt
    with pytest.raises(ValueError, match="tilt"):
        paper_fleet(32)  # 13 m/s^2: 60.1 degrees, beyond the controller's 60


def test_fleet_refuses_radii_beyond_the_area():
    from mjsim.fleet import check_fleet
    spec = UavSpec(coverage_radius=50.0, observe_radius=120.0, max_accel=5.0)
    with pytest.raises(ValueError, match="larger than"):
        check_fleet([spec], [City(size=100.0, start=(50.0, 50.0))])


def test_random_city_follows_the_paper():
    rng = np.random.default_rng(3)
    for _ in range(50):
        c = City.random(rng)
        assert 10 <= c.n_boxes <= 20
        assert np.all((c.boxes[:, 2:] >= 30) & (c.boxes[:, 2:] <= 50))
        lo = c.boxes[:, :2] - c.boxes[:, 2:] / 2
        hi = c.boxes[:, :2] + c.boxes[:, 2:] / 2
        assert np.all(lo >= 0) and np.all(hi <= c.size)
        assert np.all(c.heights > 75.0)
        assert not c.blocked(np.array([250.0, 250.0]), margin=5.0)


def test_point_queries():
    c = City(boxes=np.array([[100.0, 100.0, 40.0, 20.0]]))
    pts = np.array([[100.0, 100.0], [119.9, 109.9], [120.1, 100.0], [100.0, 110.5], [250.0, 250.0]])
    np.testing.assert_array_equal(c.blocked(pts), [True, True, False, False, False])
    np.testing.assert_array_equal(c.outside(np.array([[-1.0, 5.0], [0.0, 500.0], [250.0, 501.0]])),
                                  [True, False, True])


def test_city_rejects_bad_input():
    with pytest.raises(ValueError, match="blocked"):
        City(boxes=np.array([[250.0, 250.0, 40.0, 40.0]]))
    with pytest.raises(ValueError, match="shape"):
        City(boxes=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="positive"):
        City(boxes=np.array([[100.0, 100.0, -5.0, 10.0]]))
    with pytest.raises(ValueError, match="size"):
        City(size=-10.0)
    with pytest.raises(ValueError, match="not inside"):
        City(boxes=np.array([[490.0, 100.0, 40.0, 20.0]]))  # reaches x = 510
    with pytest.raises(ValueError, match="not inside"):
        City(boxes=np.array([[100.0, 5.0, 40.0, 20.0]]))  # reaches y = -5
    for h in (np.nan, np.inf, 0.0):
        with pytest.raises(ValueError, match="heights"):
            City(boxes=np.array([[100.0, 100.0, 40.0, 20.0]]), heights=np.array([h]))


def test_ray_box_distances_hand_values():
    boxes = np.array([[[300.0, 250.0, 20.0, 20.0], [300.0, 300.0, 20.0, 20.0], [0.0, 0.0, 1.0, 1.0]]])
    valid = np.array([[True, True, False]])
    ang = np.deg2rad(45.0 * np.arange(8))
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    d = ray_box_distances(np.array([[250.0, 250.0]]), dirs, boxes, valid)[0]
    assert d[0] == pytest.approx(40.0)  # +x: near face at x = 290
    assert d[1] == pytest.approx(40.0 * np.sqrt(2))  # 45 deg: corner (290, 290)
    assert np.all(np.isinf(d[2:]))
    # From inside a box the ray reports the far wall, as MuJoCo does.
    inside = ray_box_distances(np.array([[300.0, 250.0]]), dirs[:1], boxes, valid)[0]
    assert inside[0] == pytest.approx(10.0)
