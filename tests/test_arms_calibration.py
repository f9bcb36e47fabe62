"""The arm model's calibration on out-of-bag queries: the residual bound and the acceptance threshold."""

from __future__ import annotations

import math

import numpy as np

from rlqopt.optimizer.arms.calibration import acceptance, out_of_bag, residual_bound


def _queries(best: list[tuple[float, float]], arms: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per query, its fastest-predicted arm (prediction, measured) and `arms - 1` others predicted no faster."""
    predicted, measured, group = [], [], []
    for g, (guess, got) in enumerate(best):
        predicted += [guess] + [guess + 0.5 + k for k in range(arms - 1)]
        measured += [got] + [0.7] * (arms - 1)
        group += [g] * arms
    return np.array(predicted), np.array(measured), np.array(group)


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


def test_a_rule_that_paid_off_on_unseen_queries_is_accepted_below_the_margin() -> None:
    # 12 queries predicted 2x faster that ran ~2x faster, then 8 predicted about native
    best = [(-0.7 + 0.01 * k, -0.6) for k in range(12)] + [(-0.02 * k, 0.3) for k in range(8)]
    accept = acceptance(*_queries(best), risk=0.1, margin=0.1)
    assert -0.59 < accept <= math.log(0.9)  # every fast query is in, none predicted above the margin


def test_a_rule_whose_choices_ran_slower_is_never_accepted() -> None:
    slow = [(-0.7 + 0.01 * k, 0.4 if k % 3 == 0 else -0.6) for k in range(30)]  # a third ran 1.5x slower
    assert acceptance(*_queries(slow), risk=0.1, margin=0.1) == -math.inf


def test_the_threshold_stops_before_the_queries_where_the_model_went_wrong() -> None:
    best = [(-1.0 + 0.01 * k, -0.8) for k in range(15)] + [(-0.5 + 0.01 * k, 0.5) for k in range(10)]
    accept = acceptance(*_queries(best), risk=0.1, margin=0.1)
    assert -0.86 < accept < -0.5  # the 15 good ones, none of the bad


def test_fewer_queries_than_the_risk_can_vouch_for_accept_nothing() -> None:
    good = [(-1.0, -1.0)] * 8  # 8 perfect choices: (0 + 1) / 9 > 0.1
    assert acceptance(*_queries(good), risk=0.1, margin=0.1) == -math.inf
    nine = acceptance(*_queries([(-1.0, -1.0)] * 9), risk=0.1, margin=0.1)
    assert -1.0 < nine < math.log(0.9)  # halfway to the margin: the last proven prediction is -1
