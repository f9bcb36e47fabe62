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


def test_the_residual_bound_is_a_conformal_quantile_and_infinite_on_too_few_queries() -> None:
    y = np.arange(20, dtype=float) / 10  # one tuple per query, predicted 0
    assert residual_bound(np.zeros(20), y, np.arange(20), risk=0.1) == 1.8  # the ceil(21 * 0.9) = 19th of 20
    two_arms = np.repeat(np.arange(20), 2)  # 20 queries of 2 tuples: the same share of the 40
    assert residual_bound(np.zeros(40), np.repeat(y, 2), two_arms, risk=0.1) == 1.8
    assert residual_bound(np.zeros(8), y[:8], np.arange(8), risk=0.1) == math.inf
