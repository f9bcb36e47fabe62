"""The guard replay's bookkeeping in `bench.latency_workload`: which side runs first, client timeouts, the last
pass split by what the proxy ran, the committed parts a partial rerun keeps, and the planning rows' costs."""

from __future__ import annotations

import json
import random
from functools import partial
from pathlib import Path
from typing import Any

import psycopg
import pytest

from rlqopt.bench.latency_workload import (
    NATIVE_ONLY,
    UNRECORDED,
    VARIANT,
    Results,
    _timed,
    learning_lines,
    merge_parts,
    planning_lines,
    planning_row,
    proxied_first,
    read_parts,
    replay_summary,
    results_of,
    served_group,
    side_order,
)
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import COST_MODELS, plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.featurize import Schema
from rlqopt.optimizer.learned import LearnedModel, LearnedPlanner, TrainConfig, featurizer_for
from rlqopt.optimizer.synthetic import random_problem
from rlqopt.rl import MLPConfig, QNetworkSpec, QPolicy


def _ran(*arms: str, explore: bool = False) -> list[dict[str, Any]]:
    return [{"arm": a, "explore": explore, "reason": "", "timed_out": False} for a in arms]


def _row(k: int, query: str, native: float, proxied: float, ran: list[dict[str, Any]] | None, **extra: Any) -> dict:
    row = {"pass": k, "query": query, "native_s": native, "proxied_s": proxied, **extra}
    if ran is not None:
        row["ran"] = ran
    return row


def test_proxied_first_alternates_by_query_pass_and_sample() -> None:
    orders = [proxied_first(0, j, 0) for j in range(6)]
    assert orders == [False, True, False, True, False, True]
    assert proxied_first(1, 0, 0) != proxied_first(0, 0, 0)
    # a last pass of three samples puts each side first at least once for every query
    for j in range(4):
        firsts = {proxied_first(4, j, i) for i in range(3)}
        assert firsts == {True, False}


def test_side_order_puts_the_control_at_every_place_and_keeps_the_pairs_alternation() -> None:
    assert side_order(0, 0, 0, control=False) == ["native", "proxied"]
    orders = [side_order(4, j, i, control=True) for j in range(3) for i in range(3)]
    assert all(sorted(o) == ["control", "native", "proxied"] for o in orders)
    assert {o.index("control") for o in orders} == {0, 1, 2}
    pairs = [[x for x in o if x != "control"] for o in orders]
    assert [p[0] == "proxied" for p in pairs] == [proxied_first(4, j, i) for j in range(3) for i in range(3)]


def test_replay_summary_reports_the_noise_floor_where_a_control_ran() -> None:
    rows = [
        {**_row(1, "a", 1.0, 1.0, _ran("native")), "control_s": 1.3},
        {**_row(1, "b", 2.0, 2.0, _ran("native")), "control_s": 1.9},
    ]
    s = replay_summary("w", rows)
    assert s["control_over_1_1_last"] == 1 and s["control_worst_last"] == pytest.approx(1.3)
    assert replay_summary("w", [_row(0, "a", 1.0, 1.0, _ran("native"))])["control_over_1_1_last"] is None


def test_served_group_tells_the_guards_choices_from_the_proxys_hop() -> None:
    assert served_group(_row(0, "a", 1, 1, _ran("native", "native"))) == NATIVE_ONLY
    assert served_group(_row(0, "a", 1, 1, _ran("native", "relayed"))) == NATIVE_ONLY
    assert served_group(_row(0, "a", 1, 1, _ran("native", "learned"))) == VARIANT
    assert served_group(_row(0, "a", 1, 1, _ran("no_nestloop", explore=True))) == VARIANT
    assert served_group(_row(0, "a", 1, 1, None)) == UNRECORDED


def test_replay_summary_cumulative_targets_and_groups() -> None:
    rows = [
        _row(0, "a", 1.0, 1.5, _ran("native")),
        _row(0, "b", 2.0, 2.0, _ran("native")),
        _row(1, "a", 1.0, 0.4, _ran("learned")),
        _row(1, "b", 2.0, 2.2, _ran("native")),
        _row(2, "a", 1.0, 0.5, _ran("learned", "learned", "native"), native_samples=[1, 1, 1], native_timeouts=1),
        _row(2, "b", 2.0, 2.4, _ran("native", "native", "relayed"), native_samples=[2, 2, 2], proxied_timeouts=2),
    ]
    s = replay_summary("w", rows)
    assert [(k, round(n, 6), round(p, 6)) for k, n, p in s["by_pass"]] == [(0, 3.0, 3.5), (1, 6.0, 6.1), (2, 9.0, 9.0)]
    assert s["at_or_below_by_pass_2"] is False  # 6.1 > 6.0
    assert s["over_1_1_last"] == 1 and s["slower"][0][0] == "b" and s["slower"][0][3] == NATIVE_ONLY
    assert s["worst_last"] == pytest.approx(1.2)
    assert s["samples_last"] == 3
    assert set(s["groups"]) == {VARIANT, NATIVE_ONLY}
    assert s["groups"][VARIANT]["templates"] == 1 and s["groups"][VARIANT]["worst"] == pytest.approx(0.5)
    assert s["groups"][NATIVE_ONLY]["over_1_1"] == 1
    last = s["breakdown"][-1]
    assert (last["native_client_timeouts"], last["proxied_client_timeouts"]) == (1, 2)
    assert (last["variant"], last["native"], last["relayed"]) == (2, 3, 1)


def test_replay_summary_pass_two_met_when_proxied_at_or_below() -> None:
    rows = [_row(0, "a", 1.0, 1.2, _ran("native")), _row(1, "a", 1.0, 0.8, _ran("learned"))]
    assert replay_summary("w", rows)["at_or_below_by_pass_2"] is True


def test_merge_parts_keeps_committed_sections_and_takes_the_later_saved() -> None:
    committed = {"job-planning": {"saved": 5.0, "stamp": "old", "data": []},
                 "job-guard": {"saved": 5.0, "stamp": "old", "data": {}}}  # fmt: skip
    measured = {"job-guard": {"saved": 9.0, "stamp": "new", "data": {}},
                "job-cv": {"saved": 1.0, "stamp": "new", "data": {}}}  # fmt: skip
    merged = merge_parts(committed, measured)
    assert {p: v["stamp"] for p, v in merged.items()} == {"job-planning": "old", "job-guard": "new", "job-cv": "new"}
    assert (
        merge_parts({"x-cv": {"saved": 9.0, "stamp": "c"}}, {"x-cv": {"saved": 1.0, "stamp": "m"}})["x-cv"]["stamp"]
        == "c"
    )


def test_a_rerun_of_one_part_keeps_the_committed_others(tmp_path: Path) -> None:
    committed = tmp_path / "parts.json"
    committed.write_text(json.dumps({"job-planning": {"saved": 1.0, "stamp": "s1", "data": [{"relations": 4}]}}))
    cache = tmp_path / "cache"
    cache.mkdir()
    guard = {"rows": [_row(0, "a", 1.0, 1.0, _ran("native"))], "learning": {"executions": 3, "learning_wall_s": 2}}
    (cache / "part-generated-guard.json").write_text(json.dumps({"saved": 2.0, "stamp": "s2", "data": guard}))
    results = results_of(read_parts(cache, committed))
    assert results.planning == [{"relations": 4}]
    assert list(results.guard) == ["generated"] and results.guard_learning["generated"]["executions"] == 3
    assert results.stamps == {"job-planning": "s1", "generated-guard": "s2"}


def test_timed_counts_a_client_timeout_at_the_limit_and_the_connection_goes_on(pg_dsn: str) -> None:
    with psycopg.connect(pg_dsn, autocommit=True, options="-c statement_timeout=50") as conn:
        timed = _timed(conn, "SELECT pg_sleep(5)", 0.05)
        assert timed.timed_out and timed.seconds == 0.05
        conn.execute("SET statement_timeout = 0")  # the connection goes on: a busy machine must not cancel SELECT 1
        again = _timed(conn, "SELECT 1", 60.0)
        assert not again.timed_out


def test_planning_rows_carry_the_cost_over_dpccp_and_the_table_shows_it() -> None:
    """Each planning row holds the hybrid's and left-deep DP's cost over DPccp's; the table takes their geomean per
    relation count, and rows measured before the bench kept costs leave those cells empty."""
    graph, est = random_problem(12, random.Random(4), extra_edges=3)
    schema = Schema.from_catalog(est.catalog.tables, est.catalog)
    featurizer = featurizer_for(schema, [graph], cardinality_block=True)
    policy = QPolicy(QNetworkSpec(featurizer.state_dim, featurizer.action_dim, MLPConfig(hidden=(16, 8))), "min", 0)
    model = LearnedModel(policy, featurizer, COST_MODELS["cm2"], TrainConfig(dp_threshold=0))
    fresh = partial(PlanningContext, graph, est)
    learned = planning_row("q1", fresh, LearnedPlanner(model), repeats=2)
    exact = planning_row("q2", fresh, LearnedPlanner(model, dp_threshold=13), repeats=2)  # DPccp below the threshold
    ctx = fresh()
    optimum = enumerate_plan("dpccp", ctx, model.cost_model).cost
    assert learned["relations"] == exact["relations"] == 12
    assert learned["hybrid_cost"] == pytest.approx(plan_cost(LearnedPlanner(model).plan(ctx).plan, model.cost_model,
                                                             ctx) / optimum)  # fmt: skip
    assert learned["left_deep_cost"] == pytest.approx(enumerate_plan("left_deep", ctx, model.cost_model).cost / optimum)
    assert exact["hybrid_cost"] == 1.0 and learned["hybrid_cost"] >= 1.0 - 1e-12 and learned["left_deep_cost"] >= 1.0
    assert all(row[m] > 0 for row in (learned, exact) for m in ("hybrid", "dpccp", "left_deep"))
    older = {"query": "q3", "relations": 5, "hybrid": 1e-4, "dpccp": 1e-4, "left_deep": 1e-4}
    lines = planning_lines([learned, exact, older])
    assert "hybrid cost / DPccp" in lines[4]
    row12 = next(line for line in lines if line.startswith("| 12 |"))
    geo = (learned["hybrid_cost"] * exact["hybrid_cost"]) ** 0.5
    assert row12.split(" | ")[6] == f"{geo:.3f}"
    assert next(line for line in lines if line.startswith("| 5 |")).endswith("| 1.0 |  |  |")


def test_the_learning_table_shows_each_folds_arm_bound_infinite_where_it_could_not_be_measured() -> None:
    fold = {"train_queries": 30, "executions": 400, "learning_wall_s": 60.0}
    results = Results(learning={"job": [{"fold": 0, **fold, "arm_fit_rmse": 0.12, "arm_bound": 0.734},
                                        {"fold": 1, **fold, "arm_fit_rmse": 0.1, "arm_bound": None},
                                        {"fold": 2, **fold}]},  # no arm ran: neither figure
                      guard_learning={"job": {"executions": 9, "learning_wall_s": 3.0}})  # fmt: skip
    rows = [line for line in learning_lines(results) if line.startswith("| job")]
    assert rows[0].endswith("| 0.12 | 0.73 |") and rows[1].endswith("| 0.10 | inf |")
    assert rows[2].endswith("| 60 |  |  |") and rows[3].endswith("| 3 | | |")
