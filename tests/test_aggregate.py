"""Eqs. (26)-(27) and FedAvg against hand values."""

import math

import numpy as np
import pytest
import torch

from federation.aggregate import PROB_FLOOR, average, fedavg, kl_matrix, top_g


def softmax(logits):
    z = np.exp(logits - logits.max(-1, keepdims=True))
    return z / z.sum(-1, keepdims=True)


def test_kl_matrix_matches_hand_values_on_two_states():
    # State 0: pi_0 = (0.5, 0.5), pi_1 = (0.9, 0.1); state 1: both (0.2, 0.8).
    probs = np.array([[[0.5, 0.5], [0.2, 0.8]],
                      [[0.9, 0.1], [0.2, 0.8]]])
    a = kl_matrix(probs)
    kl_01 = 0.5 * math.log(0.5 / 0.9) + 0.5 * math.log(0.5 / 0.1)   # ln(5/3)
    kl_10 = 0.9 * math.log(0.9 / 0.5) + 0.1 * math.log(0.1 / 0.5)
    np.testing.assert_allclose(a, [[0.0, kl_01 / 2], [kl_10 / 2, 0.0]], rtol=1e-12)
    assert a.dtype == np.float64


def test_kl_matrix_equals_a_pairwise_loop_on_softmax_policies():
    rng = np.random.default_rng(3)
    probs = softmax(rng.normal(size=(5, 7, 6)) * 2)
    a = kl_matrix(torch.as_tensor(probs))  # tensors accepted
    for p in range(5):
        for j in range(5):
            want = np.mean(np.sum(probs[p] * np.log(probs[p] / probs[j]), axis=-1))
            assert a[p, j] == pytest.approx(want, rel=1e-10, abs=1e-12)
    assert (np.diag(a) == 0).all() and (a > 0)[~np.eye(5, dtype=bool)].all()


def test_kl_matrix_is_finite_when_probabilities_underflow():
    probs = np.array([[[1.0, 0.0]], [[0.0, 1.0]], [[1.0, 0.0]]])
    a = kl_matrix(probs)
    assert np.isfinite(a).all()
    assert a[0, 1] == pytest.approx(-math.log(PROB_FLOOR))  # 1 * log(1 / 1e-12)
    assert a[0, 2] == 0.0 and a[2, 0] == 0.0  # identical policies; 0 log 0 counts 0


def test_kl_matrix_rejects_bad_input():
    with pytest.raises(ValueError):
        kl_matrix(np.ones((2, 3)))
    with pytest.raises(ValueError):
        kl_matrix(np.full((2, 1, 2), np.nan))


def test_top_g_picks_the_smallest_divergences_to_each_uav_and_itself_first():
    # Column j holds A[., j]; hand-made so the order is known.
    A = np.array([[0.0, 0.3, 2.0, 0.1],
                  [0.5, 0.0, 0.2, 0.9],
                  [0.4, 0.1, 0.0, 0.8],
                  [0.2, 0.7, 0.6, 0.0]])
    g = top_g(A, 3)
    assert g.dtype == np.int64 and g.shape == (4, 3)
    np.testing.assert_array_equal(g, [[0, 3, 2], [1, 2, 0], [2, 1, 3], [3, 0, 2]])


def test_top_g_puts_self_first_even_against_zero_and_breaks_ties_by_index():
    A = np.zeros((4, 4))  # four identical policies
    np.testing.assert_array_equal(top_g(A, 2), [[0, 1], [1, 0], [2, 0], [3, 0]])


def test_top_g_skips_invalid_uavs():
    A = np.array([[0.0, 0.1, 0.1], [0.1, 0.0, 0.5], [0.2, 0.3, 0.0]])
    valid = np.array([True, False, True])
    g = top_g(A, 2, valid=valid)
    np.testing.assert_array_equal(g[[0, 2]], [[0, 2], [2, 0]])
    assert 1 not in g
    with pytest.raises(ValueError):
        top_g(A, 3, valid=valid)  # only two valid uploads


def test_average_is_the_mean_of_each_group():
    params = np.arange(12, dtype=np.float32).reshape(4, 3)
    groups = np.array([[0, 1], [1, 3], [2, 2], [3, 0]])
    out = average(params, groups)
    assert out.dtype == np.float32
    want = np.stack([params[g].mean(0) for g in groups])
    np.testing.assert_allclose(out, want, rtol=1e-6)


def test_fedavg_of_identical_agents_changes_nothing_and_masks_drop_uavs():
    theta = np.random.default_rng(0).normal(size=7).astype(np.float32)
    params = np.tile(theta, (5, 1))
    np.testing.assert_array_equal(fedavg(params), theta)
    np.testing.assert_array_equal(average(params, top_g(np.zeros((5, 5)), 5)), params)
    mixed = np.stack([np.zeros(3), np.ones(3), np.full(3, np.nan)])
    np.testing.assert_array_equal(fedavg(mixed, valid=[True, True, False]), [0.5, 0.5, 0.5])
    with pytest.raises(ValueError):
        fedavg(mixed, valid=[False, False, False])
