"""The arm model's calibration on out-of-bag queries: which predictions count, and the residual bound."""

from __future__ import annotations

import math

import numpy as np

from rlqopt.optimizer.arms.calibration import out_of_bag, residual_bound


def test_out_of_bag_predictions_average_only_the_members_that_left_the_query_out() -> None:
    each = np.array([[1.0, 2.0, 3.0], [5.0, 6.0, 7.0], [9.0, 10.0, 11.0]])
    in_bag = np.array([[True, False, True], [False, False, True], [False, True, True]])
    seen, oob = out_of_bag(each, in_bag)
    assert seen.tolist() == [True, True, False]
    assert oob.tolist() == [7.0, 4.0]
    each[0, 0] = math.inf  # an in-bag member's prediction, however wild, is not averaged in
    in_bag[0, 0] = True
    assert out_of_bag(each, in_bag)[1].tolist() == [7.0, 4.0]


def test_the_residual_bound_is_a_conformal_quantile_and_infinite_on_too_few_queries() -> None:
    y = np.arange(20, dtype=float) / 10  # one tuple per query, predicted 0
    assert residual_bound(np.zeros(20), y, np.arange(20), risk=0.1) == 1.8  # the ceil(21 * 0.9) = 19th of 20
    two_arms = np.repeat(np.arange(20), 2)  # 20 queries of 2 tuples: the same share of the 40
    assert residual_bound(np.zeros(40), np.repeat(y, 2), two_arms, risk=0.1) == 1.8
    assert residual_bound(np.zeros(8), y[:8], np.arange(8), risk=0.1) == math.inf


def test_nine_queries_are_the_fewest_that_bound_at_ten_percent_and_then_the_largest_residual_is_the_bound() -> None:
    y = np.arange(9, dtype=float)
    assert residual_bound(np.zeros(9), y, np.arange(9), risk=0.1) == 8.0  # ceil(10 * 0.9) = 9th of 9


def test_queries_of_unequal_arm_counts_take_the_share_of_the_tuples() -> None:
    group = np.array([0] * 4 + list(range(1, 20)))  # 20 queries, 23 tuples: 19 / 20 of 23 is 21.85, the 22nd
    y = np.arange(23, dtype=float)
    assert residual_bound(np.zeros(23), y, group, risk=0.1) == 21.0


def test_a_residual_that_is_not_finite_gives_no_bound() -> None:
    y = np.array([0.1] * 19 + [math.nan])
    assert residual_bound(np.zeros(20), y, np.arange(20), risk=0.1) == math.inf
