"""The DQ learned optimizer on the JOB queries: featurizer content, training tuples, plan validity, persistence.

The database is the JOB schema on DuckDB with a small seeded filling (skewed
foreign keys, a few vocabulary values), enough for the textbook estimator to
give every JOB query distinct, non-trivial sub-join sizes.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import sqlglot
import torch
from sqlglot import exp
from typer.testing import CliRunner

from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.optimizer.cardinality import TextbookEstimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import get_cost_model, plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.featurize import COND_OPS, Featurizer, Schema
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.learned import (
    LearnedModel,
    LearnedPlanner,
    LinearCompletion,
    TrainConfig,
    block_inputs,
    contract,
    featurizer_config,
    featurizer_for,
    fit,
    legal_pairs,
    q_targets,
    query_graph,
    refine,
    sample,
)
from rlqopt.optimizer.learned.scoring import NumpyMLP, QueryScorer
from rlqopt.optimizer.plan import render, validate
from rlqopt.rl import MLPConfig, QNetworkSpec, QPolicy, SchemaMismatchError, read_manifest
from rlqopt.server.cli import app
from rlqopt.workloads.job.queries import load_queries

WORDS = ["production companies", "top 250 rank", "(co-production)", "(presents)", "[us]", "[de]", "sequel", "USA"]


def _fill_job_schema(conn: DuckDBConnector, job_dir: Path) -> None:
    ddl = (job_dir / "schema.sql").read_text()
    for stmt in sqlglot.parse(ddl, read="postgres"):
        conn.execute(stmt.sql("duckdb"))
    words = "[" + ", ".join("'" + w.replace("'", "''") + "'" for w in WORDS) + "]"
    for k, stmt in enumerate(s for s in sqlglot.parse(ddl, read="postgres") if isinstance(s, exp.Create)):
        table = stmt.this.this.name
        rows = 50 + (k * 379) % 1500
        exprs = []
        for col in (d for d in stmt.this.expressions if isinstance(d, exp.ColumnDef)):
            name, is_text = col.name, not col.kind.is_type(*exp.DataType.INTEGER_TYPES)
            if name == "id":
                exprs.append("i + 1")
            elif is_text:
                exprs.append(f"{words}[(1 + hash(i, '{name}') % {len(WORDS)})::BIGINT]")
            else:  # skewed toward small ids, like the popular titles of IMDB
                exprs.append(f"(1 + hash(i, '{name}') % (1 + hash(i, '{name}x') % 400))::BIGINT")
        conn.execute(f"INSERT INTO {table} SELECT {', '.join(exprs)} FROM range({rows}) t(i)")
    for stmt in sqlglot.parse((job_dir / "fkindexes.sql").read_text(), read="postgres"):
        conn.execute(stmt.sql("duckdb"))


@dataclass
class JobSetup:
    conn: DuckDBConnector
    schema: Schema
    graphs: dict[str, QueryGraph]
    contexts: dict[str, PlanningContext]
    featurizer: Featurizer


@pytest.fixture(scope="session")
def job(job_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[JobSetup]:
    conn = DuckDBConnector(tmp_path_factory.mktemp("job") / "job.duckdb")
    _fill_job_schema(conn, job_dir)
    estimator = TextbookEstimator(conn)
    schema = Schema.from_catalog(conn.tables(), estimator.catalog)
    graphs = {
        name: query_graph(sql, "postgres", estimator.catalog.columns) for name, sql in load_queries(job_dir).items()
    }
    contexts = {name: PlanningContext(g, estimator) for name, g in graphs.items()}
    yield JobSetup(conn, schema, graphs, contexts, featurizer_for(schema, graphs.values()))
    conn.close()


TRAIN = ["1a", "2a", "3a", "6a", "8a", "13a", "17a", "22a", "25a", "33a"]


@pytest.fixture(scope="session")
def trained(job: JobSetup) -> LearnedModel:
    cm = get_cost_model("cm1")
    rng = np.random.default_rng(0)
    samples = [sample(n, job.contexts[n], cm, job.featurizer, 0.2, rng, episodes=2) for n in TRAIN]
    return fit(samples, job.featurizer, cm, TrainConfig(hidden=(64, 32), updates=300, seed=0))


def _textbook_reference(est: TextbookEstimator, graph: QueryGraph, mask: int) -> float:
    """The textbook estimate as first written (dict-based union-find), to pin the fast path's floats to it."""
    rows = 1.0
    for i in range(graph.n):
        if mask >> i & 1:
            rows *= est.filtered_rows(graph, i)
    facts = est._prepare(graph)
    parent: dict[int, int] = {}
    low: dict[int, float] = {}
    for emask, a, b in facts.equi:
        if emask & mask != emask:
            continue
        while a in parent:
            a = parent[a]
        while b in parent:
            b = parent[b]
        if a != b:
            ndv_a, ndv_b = low.get(a, facts.ndvs[a]), low.get(b, facts.ndvs[b])
            rows /= max(ndv_a, ndv_b)
            parent[a] = b
            low[b] = min(ndv_a, ndv_b)
    for emask, sel in facts.others:
        if emask & mask == emask:
            rows *= sel
    return max(1.0, rows)


@pytest.mark.parametrize("name", ["1a", "13a", "29a", "33c"])
def test_textbook_fast_path_is_bit_identical_on_every_connected_subset(job: JobSetup, name: str) -> None:
    graph = job.graphs[name]
    est = job.contexts[name].estimator
    assert isinstance(est, TextbookEstimator)
    ctx = PlanningContext(graph, est)
    enumerate_plan("dpccp", ctx, get_cost_model("cm1"))  # fills the memo with every connected subset
    memo = dict(ctx.rows.__self__)  # type: ignore[attr-defined]
    assert len(memo) > 2 * graph.n
    for mask, rows in memo.items():
        assert rows == _textbook_reference(est, graph, mask) == est.estimate(graph, mask).rows, mask


def test_schema_from_the_database_matches_the_ddl(job: JobSetup, job_dir: Path) -> None:
    ddl = Schema.from_ddl((job_dir / "schema.sql").read_text(), (job_dir / "fkindexes.sql").read_text())
    assert dict(job.schema.columns) == dict(ddl.columns)
    assert ("movie_companies", "company_type_id") in job.schema.indexed


def test_featurizer_shapes_and_content_on_query_1a(job: JobSetup) -> None:
    f, g, ctx = job.featurizer, job.graphs["1a"], job.contexts["1a"]
    a = f.n_attributes
    assert a == sum(len(c) for c in job.schema.columns.values())
    assert f.max_predicates == 9  # most predicates between two join inputs on JOB (its largest query has 28 edges)
    assert f.state_dim == a
    assert f.action_dim == 2 * a + f.max_predicates * (a + len(COND_OPS)) + a  # V_rel (with A_G) + V_cond + index

    delta = [ctx.selection_factor(i) for i in range(g.n)]
    enc = f.encode(g, delta)
    ct, mc = g.index("ct"), g.index("mc")
    attr = f.attr_index
    # A_G: every attribute 1a mentions, at its relation's reduction factor; nothing else.
    mentioned = {"company_type.kind", "company_type.id", "info_type.info", "info_type.id", "movie_companies.note",
                 "movie_companies.company_type_id", "movie_companies.movie_id", "movie_info_idx.movie_id",
                 "movie_info_idx.info_type_id", "title.id"}  # fmt: skip
    assert {f.attributes[i] for i in np.flatnonzero(enc.state)} == mentioned
    assert enc.state[attr["company_type.kind"]] == pytest.approx(delta[ct])
    assert enc.state[attr["movie_companies.note"]] == pytest.approx(delta[mc])

    row = f.candidates(enc, [(1 << ct, 1 << mc)])[0]
    left, right, cond = row[:a], row[a : 2 * a], row[2 * a : 2 * a + f.max_predicates * (a + 4)]
    assert {f.attributes[i] for i in np.flatnonzero(left)} == {"company_type.kind", "company_type.id"}
    assert left[attr["company_type.id"]] == pytest.approx(delta[ct])
    assert {f.attributes[i] for i in np.flatnonzero(right)} == {
        "movie_companies.note", "movie_companies.company_type_id", "movie_companies.movie_id"}  # fmt: skip
    slots = cond.reshape(f.max_predicates, a + 4)
    assert {f.attributes[i] for i in np.flatnonzero(slots[0, :a])} == {
        "company_type.id",
        "movie_companies.company_type_id",
    }
    assert slots[0, a:].tolist() == [1.0, 0.0, 0.0, 0.0]  # "="
    assert not slots[1:].any()  # one predicate joins ct and mc
    indexed = row[-a:]
    assert {f.attributes[i] for i in np.flatnonzero(indexed)} == {"movie_companies.company_type_id",
                                                                  "movie_companies.movie_id"}  # fmt: skip
    assert f.describe()["n_attributes"] == a and f.describe()["max_predicates"] == f.max_predicates


def test_featurizer_rejects_attributes_outside_its_schema(job: JobSetup) -> None:
    small = Featurizer(Schema({"title": ("id", "title")}), max_predicates=4)
    with pytest.raises(ValueError, match="not in the featurizer's schema"):
        small.encode(job.graphs["1a"], [1.0] * job.graphs["1a"].n)


@pytest.mark.parametrize("cost_model", ["cm1", "cm2", "cm3"])
def test_linear_completion_of_the_start_state_equals_linear_dp(job: JobSetup, cost_model: str) -> None:
    cm = get_cost_model(cost_model)
    for name in ("1a", "13a", "33a"):
        ctx = job.contexts[name]
        start = tuple(1 << i for i in range(ctx.graph.n))
        for shape in ("left_deep", "zigzag"):
            expected = enumerate_plan(shape, ctx, cm).cost
            assert LinearCompletion(ctx, cm, shape).cost(start) == pytest.approx(expected), (name, shape)


def test_sample_emits_bellman_targets_for_every_candidate(job: JobSetup) -> None:
    cm, ctx = get_cost_model("cm2"), job.contexts["13a"]
    s = sample("13a", ctx, cm, job.featurizer, 0.0, np.random.default_rng(0))
    first = s.steps[0]
    assert first.candidates.shape == (len(legal_pairs(ctx.graph, tuple(1 << i for i in range(ctx.graph.n)))),
                                      job.featurizer.action_dim)  # fmt: skip
    assert len(s.steps) == ctx.graph.n - 1  # epsilon = 0: one greedy walk
    # Contracting first and completing left-deep can only match or beat left-deep DP (the vertex may go right).
    assert (first.step_costs + first.rest_costs).min() <= s.scale * (1 + 1e-9)
    full, discounted = q_targets(s, 1.0, "query"), q_targets(s, 0.5, "query")
    assert full.shape == (s.n_tuples,) and (discounted <= full + 1e-6).all()
    assert full[: len(first.step_costs)].min() <= 1e-9  # relative to the query's left-deep optimum
    per_state = q_targets(s, 1.0, "state")
    offsets = np.cumsum([0] + [st.candidates.shape[0] for st in s.steps])
    for k in range(len(s.steps)):  # a log-advantage: the best candidate of each state is 0, the others above
        chunk = per_state[offsets[k] : offsets[k + 1]]
        assert chunk.min() == pytest.approx(0.0, abs=1e-6) and (chunk >= 0).all()


def test_learned_plans_are_valid_for_every_job_query(job: JobSetup, trained: LearnedModel) -> None:
    """The hybrid as served: DPccp's plan below the threshold; above it valid, and never dearer than the
    learned descent alone (its greedy plan, DP-finished, is among its candidates)."""
    hybrid, learned, greedy = (
        LearnedPlanner(trained),
        LearnedPlanner(trained, dp_threshold=0, dp_finish=1, greedy_threshold=0),
        LearnedPlanner(trained, 1, 0, 1, greedy_threshold=0),
    )
    assert len(job.graphs) == 113 and hybrid.dp_threshold == TrainConfig.dp_threshold > 2
    cm, above = trained.cost_model, 0
    for name, ctx in job.contexts.items():
        plan = hybrid.plan(ctx).plan
        validate(plan, ctx.graph)
        validate(learned.plan(ctx).plan, ctx.graph)
        if ctx.graph.n < hybrid.dp_threshold:
            assert plan == enumerate_plan("dpccp", ctx, cm).plan, name
        else:
            above += 1
            assert plan_cost(plan, cm, ctx) <= plan_cost(greedy.plan(ctx).plan, cm, ctx) * (1 + 1e-9), name
    assert above > 0


def test_numpy_scorer_gives_the_torch_networks_q_on_every_feature_block(job: JobSetup) -> None:
    """The planner's block-split numpy forward pass against the torch network on the full candidate vectors."""
    f = featurizer_for(job.schema, job.graphs.values(), cardinality_block=True)
    f = Featurizer(job.schema, f.max_predicates, physical_block=True, index_block=True, cardinality_block=True)
    policy = QPolicy(QNetworkSpec(f.state_dim, f.action_dim, MLPConfig(hidden=(32, 16))), sense="min", seed=3)
    mlp, cm = NumpyMLP.from_policy(policy), get_cost_model("cm1")
    for name in ("1a", "29a", "33c"):
        ctx = job.contexts[name]
        enc = f.encode(ctx.graph, [ctx.selection_factor(i) for i in range(ctx.graph.n)])
        scorer, vertices = QueryScorer(f, mlp, enc), tuple(1 << i for i in range(ctx.graph.n))
        while len(vertices) > 1:
            pairs = legal_pairs(ctx.graph, vertices)
            labels, rows = block_inputs(f, ctx, cm, pairs)
            expected = policy.q_values(
                torch.from_numpy(enc.state), torch.from_numpy(f.candidates(enc, pairs, labels, rows))
            )
            np.testing.assert_allclose(scorer.score(pairs, labels, rows), expected.numpy(), rtol=1e-5, atol=1e-5)
            vertices = contract(vertices, *pairs[len(pairs) // 2])


def test_beam_search_plans_validly_and_never_worse_than_greedy(job: JobSetup, trained: LearnedModel) -> None:
    greedy = LearnedPlanner(trained, 1, 0, 1, greedy_threshold=0)
    beam = LearnedPlanner(trained, dp_threshold=0, dp_finish=1, greedy_threshold=0)
    assert beam.beam_width == TrainConfig.beam_width > 1  # the default plans with a beam
    cm, better = trained.cost_model, 0
    for name, ctx in job.contexts.items():
        plan = beam.plan(ctx).plan
        validate(plan, ctx.graph)
        beam_cost, greedy_cost = plan_cost(plan, cm, ctx), plan_cost(greedy.plan(ctx).plan, cm, ctx)
        assert beam_cost <= greedy_cost * (1 + 1e-9), name
        better += beam_cost < greedy_cost * (1 - 1e-9)
    assert better > 0  # the beam does find cheaper plans than greedy on some queries
    with pytest.raises(ValueError, match="beam_width must be >= 1"):
        LearnedPlanner(trained, beam_width=0)


def test_the_beam_width_travels_in_the_manifest(job: JobSetup, trained: LearnedModel, tmp_path: Path) -> None:
    wide = LearnedModel(trained.policy, trained.featurizer, trained.cost_model, replace(trained.config, beam_width=3))
    wide.save(tmp_path)
    assert read_manifest(tmp_path)["train"]["beam_width"] == 3
    loaded = LearnedModel.load(tmp_path, trained.featurizer)
    planner = LearnedPlanner(loaded)
    assert planner.beam_width == 3
    for name in ("29a", "17a", "33c"):
        ctx = job.contexts[name]
        assert planner.plan(ctx).plan == LearnedPlanner(trained, beam_width=3).plan(ctx).plan, name


def test_save_load_plan_round_trip_is_identical(job: JobSetup, trained: LearnedModel, tmp_path: Path) -> None:
    trained.save(tmp_path)
    manifest = read_manifest(tmp_path)
    loaded = LearnedModel.load(tmp_path, Featurizer(job.schema, **featurizer_config(manifest["featurizer"])))
    assert loaded.cost_model.name == "cm1" and loaded.metrics == trained.metrics
    before, after = LearnedPlanner(trained), LearnedPlanner(loaded)
    for name, ctx in job.contexts.items():
        assert render(before.plan(ctx).plan, ctx.graph) == render(after.plan(ctx).plan, ctx.graph), name


def test_a_model_refuses_a_different_schema(job: JobSetup, trained: LearnedModel, tmp_path: Path) -> None:
    trained.save(tmp_path)
    other = Schema({**job.schema.columns, "extra_table": ("id",)}, job.schema.indexed)
    with pytest.raises(SchemaMismatchError, match=r"n_attributes: model has \d+, offered \d+"):
        LearnedModel.load(tmp_path, Featurizer(other, job.featurizer.max_predicates, index_block=True))
    with pytest.raises(SchemaMismatchError, match="index_block"):
        LearnedModel.load(tmp_path, Featurizer(job.schema, job.featurizer.max_predicates, index_block=False))


def test_the_learned_planner_is_an_enumerator_for_its_own_cost_model(job: JobSetup, trained: LearnedModel) -> None:
    search = LearnedPlanner(trained).enumerator()
    validate(search(job.contexts["2a"], get_cost_model("cm1"), 0), job.graphs["2a"])
    with pytest.raises(ValueError, match="trained for cost model 'cm1', not 'cm3'"):
        search(job.contexts["2a"], get_cost_model("cm3"), 0)


def test_refinement_labels_the_planners_own_states(job: JobSetup, trained: LearnedModel) -> None:
    names = ["1a", "13a"]
    contexts = {n: job.contexts[n] for n in names}
    samples = {n: sample(n, job.contexts[n], trained.cost_model, job.featurizer, 0.0, np.random.default_rng(0))
               for n in names}  # fmt: skip
    refined, grown = refine(replace_updates(trained, 20), samples, contexts)
    assert refined.metrics["refine_rounds"] == 1
    for n in names:
        before = {s.vertices for s in samples[n].steps}
        after = [s.vertices for s in grown[n].steps]
        assert before <= set(after) and len(after) == len(set(after))  # old states kept, none twice


def replace_updates(model: LearnedModel, updates: int) -> LearnedModel:
    """The same weights, configured for one short refinement round."""
    config = replace(model.config, updates=updates, refine_rounds=1)
    return LearnedModel(model.policy, model.featurizer, model.cost_model, config)


def test_plan_command_plans_with_a_saved_model_and_refuses_another_schema(
    job_dir: Path, trained: LearnedModel, tmp_path: Path
) -> None:
    trained.save(tmp_path / "model")
    same = DuckDBConnector(tmp_path / "same.duckdb")
    _fill_job_schema(same, job_dir)
    same.close()
    sql = load_queries(job_dir)["1a"]
    runner = CliRunner()
    ok = runner.invoke(
        app, ["plan", sql, "--model", str(tmp_path / "model"), "--database", str(tmp_path / "same.duckdb")]
    )
    assert ok.exit_code == 0, ok.output
    assert '"cost_model": "cm1"' in ok.output and "JOIN" in ok.output
    other = DuckDBConnector(tmp_path / "other.duckdb")
    other.execute("CREATE TABLE title (id INTEGER, title TEXT)")
    other.close()
    refused = runner.invoke(
        app, ["plan", sql, "--model", str(tmp_path / "model"), "--database", str(tmp_path / "other.duckdb")]
    )
    assert refused.exit_code == 2
    assert "refusing to load" in refused.output and "n_attributes" in refused.output


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_training_beats_an_untrained_network_on_held_out_queries(
    job: JobSetup, trained: LearnedModel, seed: int
) -> None:
    """What training buys, measured where it was not trained: the network alone (greedy, no DP) plans the
    held-out JOB queries cheaper than the same network with seeded random weights, for each of three seeds."""
    spec = QNetworkSpec(job.featurizer.state_dim, job.featurizer.action_dim, MLPConfig(hidden=trained.config.hidden))
    untrained = LearnedModel(QPolicy(spec, sense="min", seed=seed), job.featurizer, trained.cost_model, trained.config)
    cm, held_out = trained.cost_model, [n for n in job.contexts if n not in TRAIN]

    def geomean_vs_dpccp(model: LearnedModel) -> float:
        planner = LearnedPlanner(model, 1, 0, 1, greedy_threshold=0)  # beam 1, no DP: the network decides every step
        ratios = [
            plan_cost(planner.plan(job.contexts[n]).plan, cm, job.contexts[n])
            / enumerate_plan("dpccp", job.contexts[n], cm).cost
            for n in held_out
        ]
        return float(np.exp(np.mean(np.log(ratios))))

    assert geomean_vs_dpccp(trained) < geomean_vs_dpccp(untrained)
