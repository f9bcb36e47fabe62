"""DQ on TPC-H, part (a) of issue 5 item 4: learned plan cost relative to exhaustive DPccp on held-out queries.

Queries come from `workloads.tpch.generate_queries` (fresh substitution parameters per query, seeded); each is
planned on its largest reorderable block, and templates whose block has a single relation are left out (nothing
to order). Two kinds of held-out set:

* ``params``: train on ``--train-per-template`` queries of every template (seed 0), test on
  ``--test-per-template`` fresh ones of the same templates (seed 1): new constants, known join graphs;
* ``templates<k>``: ``--template-folds`` folds over the templates; train on the other folds' training
  queries, test on this fold's test queries: join graphs the model never saw.

    .venv/bin/rlqopt workload tpch-data --sf 0.01 --engine duckdb --database data/learned-tpch-sf0.01.duckdb
    .venv/bin/python -m rlqopt.bench.learned_tpch --database data/learned-tpch-sf0.01.duckdb

Writes docs/results/learned-tpch.{md,csv,png}.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from functools import cache, partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from rich.console import Console

from rlqopt.bench.learned import HEURISTICS, RESULTS, Bench, CostRow, _summary, _write_csv, _write_md, learned_rows
from rlqopt.bench.results import stamp
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.optimizer.cardinality import TextbookEstimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import get_cost_model
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.extract import ColumnsOf
from rlqopt.optimizer.featurize import Schema
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.learned import TrainConfig, featurizer_for, query_graph, sample_workload
from rlqopt.workloads.tpch.queries import TEMPLATE_IDS
from rlqopt.workloads.tpch.training import (
    TEST_PER_TEMPLATE,
    TEST_SEED,
    TRAIN_PER_TEMPLATE,
    TRAIN_SEED,
    named_queries,
    template_folds,
)

console = Console()


def tpch_graphs(
    columns_of: ColumnsOf, templates: Sequence[int], per_template: int, seed: int, sf: float, prefix: str
) -> dict[str, tuple[int, QueryGraph]]:
    """name -> (template, graph) for ``per_template`` generated queries of each template."""
    return {
        name: (q.template, query_graph(q.sql, "postgres", columns_of))
        for name, q in named_queries(templates, per_template, seed, sf, prefix).items()
    }


def plannable_templates(columns_of: ColumnsOf, sf: float) -> list[int]:
    """Templates whose largest reorderable block joins at least two relations (the block's shape is seed-free)."""
    probe = tpch_graphs(columns_of, TEMPLATE_IDS, 1, TRAIN_SEED, sf, "probe")
    return [t for t, g in probe.values() if g.n >= 2]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--database", type=Path, required=True, help="DuckDB file from `rlqopt workload tpch-data`")
    parser.add_argument("--sf", type=float, default=0.01, help="scale factor the parameters are drawn for")
    parser.add_argument("--cost-models", default="cm1,cm2,cm3")
    parser.add_argument("--train-per-template", type=int, default=TRAIN_PER_TEMPLATE)
    parser.add_argument("--test-per-template", type=int, default=TEST_PER_TEMPLATE)
    parser.add_argument("--template-folds", type=int, default=2)
    parser.add_argument("--updates", type=int, default=TrainConfig.updates)
    parser.add_argument("--beam-width", type=int, default=TrainConfig.beam_width, help="planner beams (1 = greedy)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    cost_models = args.cost_models.split(",")
    conn = DuckDBConnector(args.database, read_only=True)
    estimator = TextbookEstimator(conn)
    columns_of = estimator.catalog.columns
    templates = plannable_templates(columns_of, args.sf)
    train = tpch_graphs(columns_of, templates, args.train_per_template, TRAIN_SEED, args.sf, "train")
    test = tpch_graphs(columns_of, templates, args.test_per_template, TEST_SEED, args.sf, "test")
    graphs = {n: g for n, (_, g) in {**train, **test}.items()}
    template_of = {n: t for n, (t, _) in {**train, **test}.items()}
    schema = Schema.from_catalog(conn.tables(), estimator.catalog)
    featurizer = featurizer_for(schema, graphs.values(), cardinality_block=True)
    config = TrainConfig(updates=args.updates, beam_width=args.beam_width)
    contexts = {n: PlanningContext(g, estimator) for n, g in graphs.items()}
    bench = Bench(graphs, estimator, featurizer, config, contexts)
    folds = template_folds(templates, args.template_folds)
    splits = [("params", list(train), list(test))] + [
        (f"templates{k}", [n for n in train if template_of[n] not in fold], [n for n in test if template_of[n] in fold])
        for k, fold in enumerate(folds)
    ]
    rows: list[CostRow] = []
    for cm_name in cost_models:
        model = get_cost_model(cm_name)
        start = time.perf_counter()
        reference = {n: {m: enumerate_plan(m, ctx, model).cost for m in ("dpccp", *HEURISTICS)}
                     for n, ctx in contexts.items()}  # fmt: skip
        samples = cache(partial(sample_workload, contexts, model, featurizer, config.epsilon, config.episodes,
                                config.seed, completion=config.completion))  # fmt: skip
        for split_name, train_names, test_names in splits:
            rows += learned_rows(bench, model, samples, split_name, train_names, test_names, reference)
            for n in test_names:
                rows += [CostRow(cm_name, split_name, n, graphs[n].n, m, reference[n][m] / reference[n]["dpccp"])
                         for m in HEURISTICS]  # fmt: skip
        console.print(f"{cm_name}: done in {time.perf_counter() - start:.0f}s")
    args.out.mkdir(parents=True, exist_ok=True)
    _write_csv(args.out / "learned-tpch.csv", ["cost_model", "split", "query", "relations", "method", "ratio"],
               [(r.cost_model, r.split, r.query, r.relations, r.method, f"{r.ratio:.6g}") for r in rows])  # fmt: skip
    methods = ("learned", "learned_greedy", *HEURISTICS)
    split_kinds = (("params", lambda s: s == "params"), ("held-out templates", lambda s: s.startswith("templates")))
    lines = ["| cost model | held-out | method | geo-mean | median | max | queries |", "|---|---|---|---|---|---|---|"]
    fig, axes = plt.subplots(1, len(cost_models), figsize=(5 * len(cost_models), 4.2), squeeze=False)
    for ax, cm in zip(axes[0], cost_models, strict=True):
        ax.boxplot([[r.ratio for r in rows if r.cost_model == cm and r.split == "params" and r.method == m]
                    for m in methods], tick_labels=methods)  # fmt: skip
        ax.set_yscale("log")
        ax.set_title(f"{cm}: cost / DPccp, held-out parameters")
        ax.tick_params(axis="x", rotation=45)
        for kind, keep in split_kinds:
            for m in methods:
                g, med, mx, k = _summary(rows, cm, keep, m)
                lines.append(f"| {cm} | {kind} | {m} | {g:.3f} | {med:.3f} | {mx:.2f} | {k} |")
    fig.tight_layout()
    fig.savefig(args.out / "learned-tpch.png", dpi=120)
    plt.close(fig)
    command = (
        f"`.venv/bin/python -m rlqopt.bench.learned_tpch --database {args.database} --sf {args.sf} "
        f"--cost-models {args.cost_models} --train-per-template {args.train_per_template} "
        f"--test-per-template {args.test_per_template} --template-folds {args.template_folds} "
        f"--updates {args.updates} --beam-width {args.beam_width}`"
    )
    intro = (
        f"TPC-H on `{args.database.name}` (DuckDB, built by `.venv/bin/rlqopt workload tpch-data --sf {args.sf} "
        f"--engine duckdb --database {args.database}`; parameters for sf {args.sf}), textbook estimator, features "
        f"V_rel + V_cond + index block + cardinality block. Templates planned (largest reorderable block has >= 2 "
        f"relations): {templates}; relations per block: {sorted({g.n for g in graphs.values()})}. "
        f"{len(train)} training queries (seed 0), {len(test)} held-out (seed 1). Held-out kinds: `params` = same "
        f"templates, new constants; `held-out templates` = {args.template_folds} folds over the templates, each "
        f"model tested only on templates it never trained on. Training: {config.updates} updates + "
        f"{config.refine_rounds} refinement round(s), epsilon={config.epsilon}, episodes={config.episodes}, "
        f"gamma={config.gamma}, {config.completion} completion, MLP {list(config.hidden)}, seed {config.seed}; "
        f"planning with beam width {config.beam_width} (`learned_greedy`: the same models with width 1). "
        f"Ratios are plan cost / DPccp cost under the same cost model. Command: {command}. Measured: {stamp()}."
    )
    _write_md(args.out / "learned-tpch.md", "DQ on TPC-H: cost relative to exhaustive DP (held-out)", intro, lines)
    console.print("\n".join(lines))
    conn.close()


if __name__ == "__main__":
    main()
