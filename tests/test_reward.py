import numpy as np
import pytest

from mjsim.reward import REWARD_TERMS, RewardWeights, eq20_reward, slot_efficiency


def test_eq20_hand_values_with_every_term_nonzero():
    """Two UAVs: A gains coverage, processes 110 KB for 171 J, lets 3 UEs wait
    and violates; B loses coverage, spends nothing and processes nothing."""
    r = eq20_reward(RewardWeights(), coverage_ratio_change=[0.25, -0.5], processed_kb=[110.0, 0.0],
                    energy_j=[171.0, 0.0], waiting_added_s=[3.0, 0.0], violated=[True, False])
    np.testing.assert_allclose(r.raw["coverage"], [0.25, -0.5])
    np.testing.assert_allclose(r.raw["efficiency"], [110.0 / 171.0, 0.0])  # 0 KB/J when nothing was spent
    np.testing.assert_allclose(r.raw["waiting"], [3.0, 0.0])
    np.testing.assert_array_equal(r.raw["penalty"], [1.0, 0.0])
    np.testing.assert_allclose(r.weighted["coverage"], [0.00075, -0.0015])
    np.testing.assert_allclose(r.weighted["efficiency"], [3.7 * 0.6432748538011696, 0.0])
    np.testing.assert_allclose(r.weighted["waiting"], [-0.003, 0.0])
    np.testing.assert_allclose(r.weighted["penalty"], [-1.2, 0.0])
    np.testing.assert_allclose(r.total, [0.00075 + 2.380116959064327 - 0.003 - 1.2, -0.0015])
    assert tuple(r.raw) == tuple(r.weighted) == REWARD_TERMS


def test_weights_scale_their_own_term_only():
    q = dict(coverage_ratio_change=[0.1], processed_kb=[50.0], energy_j=[100.0], waiting_added_s=[2.0],
             violated=[True])
    r = eq20_reward(RewardWeights(coverage=1.0, efficiency=0.0, waiting=0.0, penalty=0.0), **q)
    np.testing.assert_allclose(r.total, [0.1])
    r = eq20_reward(RewardWeights(coverage=0.0, efficiency=0.0, waiting=0.5, penalty=2.0), **q)
    np.testing.assert_allclose(r.total, [-0.5 * 2.0 - 2.0])


def test_slot_efficiency_is_kb_per_joule():
    np.testing.assert_allclose(slot_efficiency([30.0, 5.0, 7.0], [60.0, 0.0, 14.0]), [0.5, 0.0, 0.5])


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.1, "1", True])
def test_weights_must_be_finite_and_non_negative(bad):
    with pytest.raises(ValueError, match="penalty_weight"):
        RewardWeights(penalty=bad)


def test_weights_from_a_mapping():
    assert RewardWeights.of(None) == RewardWeights(0.003, 3.7, 0.001, 1.2)
    assert RewardWeights.of({"penalty": 2}) == RewardWeights(penalty=2.0)
    w = RewardWeights(waiting=0.5)
    assert RewardWeights.of(w) is w
    with pytest.raises(ValueError, match="unknown reward weights.*speed"):
        RewardWeights.of({"speed": 1.0})
    with pytest.raises(ValueError, match="mapping"):
        RewardWeights.of([1.0, 2.0])
