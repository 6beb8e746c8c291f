import numpy as np
import pytest

from mjsim.observation import ENERGY_SCALE, PROCESSED_SCALE_KB, ObservationLayout, ObservationScale, nearest_ues


def test_parts_have_shapes_and_flat_indices():
    lay = ObservationLayout(n_near=3)
    assert lay.shapes == {"position": (2,), "velocity": (2,), "energy": (1,), "ue_info": (3, 4), "ue_count": (1,),
                          "obstacles": (8,), "dwell": (5, 5), "covered": (5, 5), "processed": (5, 5)}
    assert lay.size == 2 + 2 + 1 + 12 + 1 + 8 + 75
    # ue_info starts after position, velocity, energy; obstacles after ue_count.
    np.testing.assert_array_equal(lay.indices(["ue_info", "obstacles"]),
                                  list(range(5, 17)) + list(range(18, 26)))
    np.testing.assert_array_equal(lay.indices(["obstacles", "position"]), list(range(18, 26)) + [0, 1])
    np.testing.assert_array_equal(lay.indices("energy"), [4])
    with pytest.raises(KeyError, match="speed"):
        lay.indices(["speed"])
    with pytest.raises(ValueError, match="repeat"):
        lay.indices(["dwell", "dwell"])
    with pytest.raises(ValueError, match="at least one"):
        lay.indices([])


def test_the_wind_estimate_comes_after_every_part_of_the_papers_state():
    paper, windy = ObservationLayout(n_near=3), ObservationLayout(n_near=3, wind=True)
    assert list(windy.shapes) == [*paper.shapes, "wind"] and windy.size == paper.size + 2
    assert all(windy[name] == paper[name] for name in paper.shapes)
    low, high = windy.bounds()
    np.testing.assert_array_equal(low[windy["wind"]], [-3.0, -3.0])
    np.testing.assert_array_equal(high[windy["wind"]], [3.0, 3.0])
    np.testing.assert_array_equal(low[: paper.size], paper.bounds()[0])
    with pytest.raises(ValueError, match="wind must be True or False"):
        ObservationLayout(wind=1)


def test_unflatten_gives_each_part_its_shape():
    lay = ObservationLayout(n_near=2)
    obs = np.arange(2 * lay.size, dtype=float).reshape(2, lay.size)
    parts = lay.unflatten(obs)
    assert parts["ue_info"].shape == (2, 2, 4) and parts["dwell"].shape == (2, 5, 5)
    # UE 1's rate is its fourth feature; block 7 is row 1, column 2.
    assert parts["ue_info"][1, 1, 3] == obs[1, lay["ue_info"].start + 7]
    assert parts["dwell"][0, 1, 2] == obs[0, lay["dwell"].start + 7]
    np.testing.assert_array_equal(obs[:, lay.indices("covered")].reshape(2, 5, 5), parts["covered"])


def test_bounds_allow_relative_ue_offsets_in_both_directions():
    lay = ObservationLayout(n_near=2)
    low, high = lay.bounds()
    ue_low = low[lay["ue_info"]].reshape(2, 4)
    np.testing.assert_array_equal(ue_low, [[-1, -1, 0, 0], [-1, -1, 0, 0]])
    np.testing.assert_array_equal(high[lay["ue_info"]], 1.0)
    np.testing.assert_array_equal(low[lay["velocity"]], -1.25)
    assert high[lay["energy"]][0] == 10.0 and high[lay["processed"]].min() == 10.0
    low[0] = 5.0  # a copy: the layout's bounds stay put
    assert lay.bounds()[0][0] == 0.0


def _scale():
    return ObservationScale(area_size=500.0, max_speed=np.array([20.0, 10.0]), observe_radius=np.array([75.0, 50.0]),
                            n_ues=100, horizon=150, backlog_cap=1e6, best_rate=1.25e7)


def test_normalise_scales_each_part_by_hand():
    lay = ObservationLayout(n_near=2)
    ue = np.zeros((2, 2, 4))
    ue[0, 0] = [-30.0, 15.0, 250e3, 1e7]  # UAV 0's nearest UE: 30 m west, 15 m north
    ue[1, 0] = [10.0, -50.0 + 1e-9, 1e6, 1.25e7]
    dwell = np.zeros((2, 25))
    dwell[0, 12] = 30.0
    raw = {"position": np.array([[250.0, 100.0], [0.0, 500.0]]), "velocity": np.array([[10.0, -20.0], [12.0, 0.0]]),
           "energy": np.array([4500.0, 0.0]), "ue_info": ue, "ue_count": np.array([1, 1]),
           "obstacles": np.array([np.full(8, 75.0), np.full(8, 25.0)]), "dwell": dwell,
           "covered": np.eye(2, 25), "processed": np.full((2, 25), 500.0)}
    p = lay.unflatten(lay.normalise(raw, _scale()))
    np.testing.assert_allclose(p["position"], [[0.5, 0.2], [0.0, 1.0]])
    np.testing.assert_allclose(p["velocity"], [[0.5, -1.0], [1.2, 0.0]])
    np.testing.assert_allclose(p["energy"][:, 0], [4500.0 / ENERGY_SCALE, 0.0])
    np.testing.assert_allclose(p["ue_info"][0], [[-0.4, 0.2, 0.25, 0.8], [0, 0, 0, 0]], rtol=1e-6)
    np.testing.assert_allclose(p["ue_info"][1, 0], [0.2, -1.0, 1.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(p["ue_count"][:, 0], 0.01)
    np.testing.assert_allclose(p["obstacles"], [np.ones(8), np.full(8, 0.5)])
    assert p["dwell"][0, 2, 2] == pytest.approx(0.2) and p["dwell"].sum() == pytest.approx(0.2)
    np.testing.assert_array_equal(p["covered"].reshape(2, 25), np.eye(2, 25))
    np.testing.assert_allclose(p["processed"], 500.0 / PROCESSED_SCALE_KB)
    # observe() clips only what lies outside the Box (UAV 1's 1.2 V_max overshoot is inside).
    raw["velocity"] = np.array([[30.0, 0.0], [0.0, 0.0]])
    assert lay.observe(raw, _scale())[0, lay["velocity"]][0] == pytest.approx(1.25)
    with pytest.raises(ValueError, match="missing: dwell"):
        lay.normalise({k: v for k, v in raw.items() if k != "dwell"}, _scale())
    # The wind estimate over each UAV's V_max (20 and 10 m/s): 8 m/s from the east, 35 m/s clipped at 3 V_max.
    windy = ObservationLayout(n_near=2, wind=True)
    raw["wind"] = np.array([[-8.0, 0.0], [0.0, 35.0]])
    np.testing.assert_allclose(windy.normalise(raw, _scale())[:, windy["wind"]], [[-0.4, 0.0], [0.0, 3.5]])
    np.testing.assert_allclose(windy.observe(raw, _scale())[:, windy["wind"]], [[-0.4, 0.0], [0.0, 3.0]])
    with pytest.raises(ValueError, match="missing: wind"):
        windy.normalise({k: v for k, v in raw.items() if k != "wind"}, _scale())


def test_nearest_ues_are_relative_to_the_uav_nearest_first():
    ue_xy = np.array([[[120.0, 100.0], [100.0, 90.0], [300.0, 300.0], [95.0, 95.0]]])
    backlog = np.array([[1.0, 2.0, 3.0, 4.0]])
    rate = np.array([[10.0, 20.0, 30.0, 40.0]])
    observed = np.array([[True, True, False, True]])  # the UE at (300, 300) is out of sight
    feats, count = nearest_ues(ue_xy, backlog, rate, observed, np.array([[100.0, 100.0]]), n_near=4)
    np.testing.assert_allclose(feats[0], [[-5, -5, 4, 40], [0, -10, 2, 20], [20, 0, 1, 10], [0, 0, 0, 0]])
    assert count.tolist() == [3]


def test_scale_rejects_bad_normalisers():
    with pytest.raises(ValueError, match="area_size"):
        ObservationScale(0.0, np.ones(1), np.ones(1), 1, 1, 1.0, 1.0)
    with pytest.raises(ValueError, match="observe_radius"):
        ObservationScale(1.0, np.ones(1), np.array([np.nan]), 1, 1, 1.0, 1.0)
    with pytest.raises(ValueError, match="horizon"):
        ObservationScale(1.0, np.ones(1), np.ones(1), 1, 0, 1.0, 1.0)


def test_nearest_ues_keep_index_order_on_ties_and_pad():
    # Four UEs 10 m away in four directions, one 5 m away; room for 6.
    ue_xy = np.array([[[110.0, 100.0], [100.0, 110.0], [90.0, 100.0], [100.0, 90.0], [105.0, 100.0]]])
    observed = np.ones((1, 5), bool)
    feats, count = nearest_ues(ue_xy, np.arange(5.0)[None], np.ones((1, 5)), observed, np.array([[100.0, 100.0]]),
                               n_near=6)
    np.testing.assert_array_equal(feats[0, :, 2], [4, 0, 1, 2, 3, 0])
    np.testing.assert_array_equal(feats[0, 5], 0.0)
    assert count.tolist() == [5]
    # None observed: all padding.
    feats, count = nearest_ues(ue_xy, np.ones((1, 5)), np.ones((1, 5)), ~observed, np.array([[0.0, 0.0]]), n_near=2)
    assert count.tolist() == [0] and not feats.any()
