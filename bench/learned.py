"""The DQ learned join optimizer against exhaustive DP and the classical heuristics, on JOB (synthetic IMDB).

Four experiments, each per cost model (CM1, CM2, CM3), all costs priced by that model with the textbook
estimator (exact filtered base counts, 1/max(NDV) joins), all ratios relative to exhaustive bushy DP (DPccp):

(a) held-out cost ratio of hybrid, learned, left-deep, right-deep, zig-zag, greedy (GOO), IK-KBZ and QuickPick on
    the committed random 90/23 split and on 4-fold cross-validation (the thesis's Figure 5.1); "hybrid" is the
    planner as served (DPccp below the DP threshold, the learned beam and a DP finish above it), "learned" the
    same model with the DP off (the configured beam width), "learned_greedy" with the DP off and beam width 1;
(b) planning time against relations for hybrid, learned (beam and greedy), DPccp and left-deep DP: the median of
    5 runs of each, interleaved per query, each run on a fresh planning context so no memoised cardinality
    carries over;
(c) the learning curve: held-out geometric mean against the number of training queries (Figure 5.2);
(d) sensitivity to the sampling epsilon and the discount gamma (Figure 5.4).

    .venv/bin/python -m rlqopt.bench.learned --database data/imdb.duckdb
    .venv/bin/python -m rlqopt.bench.learned --database data/imdb.duckdb --cost-models cm1 --parts a \\
        --updates 500  # quick

Writes docs/results/learned-{costs,planning-time,curve,sensitivity}.{md,csv,png}, and learned.md (headlines) when
part (a) runs; every report names the command, the commit and the load average it was measured at.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cache, partial
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from rich.console import Console
from rich.progress import Progress

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.optimizer.cardinality import TextbookEstimator
from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel, get_cost_model, plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.featurize import Featurizer, Schema
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.learned import (
    LearnedModel,
    LearnedPlanner,
    QuerySamples,
    TrainConfig,
    featurizer_for,
    fit_and_refine,
    geometric_mean,
    query_graph,
    sample_workload,
)
from rlqopt.workloads.job.queries import load_queries
from rlqopt.workloads.job.splits import standard_folds, standard_split

Row = tuple[Any, ...]  # one CSV line
Samples = Callable[
    [], dict[str, QuerySamples]
]  # the workload's samples, drawn on first use (a cached model needs none)
HEURISTICS = ("left_deep", "right_deep", "zigzag", "goo", "ikkbz", "quickpick")
LEARNED = ("hybrid", "hybrid_polished", "learned", "learned_greedy")
TIMED = (*LEARNED, "dpccp", "left_deep")
CURVE_SIZES = (10, 20, 30, 50, 70, 90)
EPSILONS = (0.0, 0.1, 0.2, 0.5, 1.0)
GAMMAS = (0.5, 0.8, 0.95, 1.0)
console = Console()


@dataclass
class Bench:
    graphs: dict[str, QueryGraph]
    estimator: TextbookEstimator
    featurizer: Featurizer
    config: TrainConfig
    contexts: dict[str, PlanningContext]
    # Part (a)'s models by (cost model, split): part (b) times the random split's instead of training it again.
    trained: dict[tuple[str, str], LearnedModel] = field(default_factory=dict)
    model_dir: Path | None = None  # trained models kept across runs, by cost model, training queries and settings

    def fresh_context(self, name: str) -> PlanningContext:
        return PlanningContext(self.graphs[name], self.estimator)


@dataclass(frozen=True)
class CostRow:
    cost_model: str
    split: str  # "random" or "cv<k>"
    query: str
    relations: int
    method: str
    ratio: float  # cost / DPccp cost


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)


def exhaustive_costs(bench: Bench, model: CostModel) -> dict[str, dict[str, float]]:
    """Cost of every classical enumerator's plan per query, DPccp included."""
    out: dict[str, dict[str, float]] = {}
    for name, ctx in bench.contexts.items():
        out[name] = {m: enumerate_plan(m, ctx, model).cost for m in ("dpccp", *HEURISTICS)}
    return out


def model_path(bench: Bench, model: CostModel, train: Sequence[str], config: TrainConfig) -> Path | None:
    """Where ``bench.model_dir`` keeps the model of these training queries and training settings (None: no dir)."""
    if bench.model_dir is None:
        return None
    plan_time = ("beam_width", "dp_threshold", "dp_finish", "window", "rival", "greedy_threshold", "greedy_window")
    trained_with = {k: v for k, v in config.to_dict().items() if k not in plan_time}
    key = json.dumps([model.name, sorted(train), trained_with, bench.featurizer.describe()], sort_keys=True)
    return bench.model_dir / f"{model.name}-{hashlib.sha256(key.encode()).hexdigest()[:16]}"


def train_model(
    bench: Bench, model: CostModel, samples: Samples, train: Sequence[str], config: TrainConfig
) -> LearnedModel:
    """The server's pre-training (`fit_and_refine`) on the training queries' samples, or the same model kept in
    ``bench.model_dir`` by an earlier run (training is deterministic: same queries, settings and seed).

    The key leaves out the plan-time settings, which do not change the network; a loaded model plans with
    this run's (``config``).
    """
    path = model_path(bench, model, train, config)
    if path is not None and path.is_dir():
        return replace(LearnedModel.load(path, bench.featurizer), config=config)
    learned, _ = fit_and_refine(samples(), {n: bench.contexts[n] for n in train}, bench.featurizer, model, config)
    if path is not None:
        learned.save(path)
    return learned


def planners(trained: LearnedModel) -> dict[str, LearnedPlanner]:
    """The model as served (its manifest's beam width and DP settings), and its learned search alone."""
    return {
        "hybrid": LearnedPlanner(trained),
        "hybrid_polished": LearnedPlanner(trained, window=4, rival="goo"),
        "learned": LearnedPlanner(trained, dp_threshold=0, dp_finish=1, window=1, rival="", greedy_threshold=0),
        "learned_greedy": LearnedPlanner(
            trained, beam_width=1, dp_threshold=0, dp_finish=1, window=1, rival="", greedy_threshold=0
        ),
    }


def _learned_ratios(
    bench: Bench, model: CostModel, samples: Samples, train: Sequence[str], test: Sequence[str],
    reference: dict[str, dict[str, float]], config: TrainConfig,
) -> dict[str, float]:  # fmt: skip
    planner = LearnedPlanner(train_model(bench, model, samples, train, config))
    return _ratios(bench, planner, test, reference)


def _ratios(
    bench: Bench, planner: LearnedPlanner, test: Sequence[str], reference: dict[str, dict[str, float]]
) -> dict[str, float]:
    """cost(planner's plan) / cost(DPccp's plan) per test query."""
    model = planner.model.cost_model
    return {n: plan_cost(planner.plan(bench.contexts[n]).plan, model, bench.contexts[n]) / reference[n]["dpccp"]
            for n in test}  # fmt: skip


def learned_rows(
    bench: Bench, model: CostModel, samples: Samples, split_name: str, train: Sequence[str],
    test: Sequence[str], reference: dict[str, dict[str, float]],
) -> list[CostRow]:  # fmt: skip
    """Train on ``train``; test ratios of the three `planners` of the model."""
    trained = bench.trained[model.name, split_name] = train_model(bench, model, samples, train, bench.config)
    rows = []
    for method, planner in planners(trained).items():
        ratios = _ratios(bench, planner, test, reference)
        rows += [CostRow(model.name, split_name, n, bench.graphs[n].n, method, ratios[n]) for n in test]
    return rows


def part_a(bench: Bench, model: CostModel, samples: Samples, reference: dict[str, dict[str, float]]) -> list[CostRow]:
    splits = [("random", standard_split())] + [(f"cv{k}", s) for k, s in enumerate(standard_folds())]
    rows = []
    for split_name, split in splits:
        rows += learned_rows(bench, model, samples, split_name, split.train, split.test, reference)
        for n in split.test:
            n_rel = bench.graphs[n].n
            for m in HEURISTICS:
                rows.append(CostRow(model.name, split_name, n, n_rel, m, reference[n][m] / reference[n]["dpccp"]))
    return rows


def part_b(bench: Bench, model: CostModel, trained: LearnedModel, repeats: int = 5) -> list[Row]:
    """Median planning seconds per query and method, runs interleaved so load affects all methods alike."""
    learned = planners(trained)

    def run(method: str, name: str) -> float:
        ctx = bench.fresh_context(name)
        if method in learned:
            return learned[method].plan(ctx).planning_s
        return enumerate_plan(method, ctx, model).planning_s

    rows = []
    for name in bench.graphs:
        times: dict[str, list[float]] = {m: [] for m in TIMED}
        for _ in range(repeats):
            for method in TIMED:
                times[method].append(run(method, name))
        rows.append((model.name, name, bench.graphs[name].n, *(statistics.median(times[m]) for m in TIMED)))
    return rows


def part_c(bench: Bench, model: CostModel, samples: Samples, reference: dict[str, dict[str, float]]) -> list[Row]:
    split = standard_split()
    order = np.random.default_rng(bench.config.seed).permutation(split.train).tolist()
    rows: list[Row] = []
    for size in CURVE_SIZES:
        ratios = _learned_ratios(bench, model, samples, order[:size], split.test, reference, bench.config)
        values = list(ratios.values())
        rows.append((model.name, size, geometric_mean(values), float(np.median(values)), max(values)))
    return rows


def part_d(bench: Bench, model: CostModel, samples: Samples, reference: dict[str, dict[str, float]]) -> list[Row]:
    split = standard_split()
    train = {n: bench.contexts[n] for n in split.train}
    rows: list[Row] = []
    for eps in EPSILONS:
        resampled = sample_workload(
            train, model, bench.featurizer, eps, bench.config.episodes, bench.config.seed,
            completion=bench.config.completion,
        )  # fmt: skip
        config = replace(bench.config, epsilon=eps)
        drawn: Samples = partial(dict, resampled)
        values = list(_learned_ratios(bench, model, drawn, split.train, split.test, reference, config).values())
        rows.append((model.name, "epsilon", eps, geometric_mean(values), max(values)))
    for gamma in GAMMAS:
        config = replace(bench.config, gamma=gamma)
        values = list(_learned_ratios(bench, model, samples, split.train, split.test, reference, config).values())
        rows.append((model.name, "gamma", gamma, geometric_mean(values), max(values)))
    return rows


def _summary(rows: Sequence[CostRow], cost_model: str, split_filter: Callable[[str], bool], method: str) -> tuple:
    values = [r.ratio for r in rows if r.cost_model == cost_model and split_filter(r.split) and r.method == method]
    return (geometric_mean(values), float(np.median(values)), max(values), len(values))


def report_a(rows: list[CostRow], cost_models: Sequence[str], out: Path) -> list[str]:
    _write_csv(out / "learned-costs.csv", ["cost_model", "split", "query", "relations", "method", "ratio"],
               [(r.cost_model, r.split, r.query, r.relations, r.method, f"{r.ratio:.6g}") for r in rows])  # fmt: skip
    methods = (*LEARNED, *HEURISTICS)
    fig, axes = plt.subplots(1, len(cost_models), figsize=(5 * len(cost_models), 4.2), squeeze=False)
    lines = ["| cost model | split | method | geo-mean | median | max | queries |", "|---|---|---|---|---|---|---|"]
    for ax, cm in zip(axes[0], cost_models, strict=True):
        data = [[r.ratio for r in rows if r.cost_model == cm and r.split == "random" and r.method == m]
                for m in methods]  # fmt: skip
        ax.boxplot(data, tick_labels=methods)
        ax.set_yscale("log")
        ax.set_title(f"{cm}: cost / DPccp, held-out (random 90/23)")
        ax.tick_params(axis="x", rotation=45)
        for split_name, keep in (("random 90/23", lambda s: s == "random"), ("4-fold CV", lambda s: s != "random")):
            for m in methods:
                g, med, mx, k = _summary(rows, cm, keep, m)
                lines.append(f"| {cm} | {split_name} | {m} | {g:.3f} | {med:.3f} | {mx:.2f} | {k} |")
    save_figure(fig, out / "learned-costs.png")
    return lines


def report_b(rows: list[Row], out: Path) -> list[str]:
    _write_csv(out / "learned-planning-time.csv", ["cost_model", "query", "relations", *(f"{m}_s" for m in TIMED)],
               rows)  # fmt: skip
    by_n: dict[int, list[Row]] = {}
    for r in rows:
        by_n.setdefault(int(r[2]), []).append(r)
    sizes = sorted(by_n)
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, m in enumerate(TIMED):
        ax.plot(sizes, [statistics.median(float(r[3 + k]) for r in by_n[n]) * 1000 for n in sizes], "o-", label=m)
    ax.set_yscale("log")
    ax.set_xlabel("relations")
    ax.set_ylabel("planning time, ms (median over queries of the median of 5 runs)")
    ax.legend()
    save_figure(fig, out / "learned-planning-time.png")
    lines = [
        "| relations | queries | hybrid ms | hybrid polished ms | learned (beam) ms | learned greedy ms | DPccp ms "
        "| left-deep DP ms | DPccp / hybrid | DPccp / polished | left-deep / hybrid | DPccp / beam | DPccp / greedy |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n in sizes:
        hybrid, polished, beam, greedy, dpccp, ld = (
            statistics.median(float(r[3 + k]) for r in by_n[n]) for k in range(len(TIMED))
        )
        lines.append(
            f"| {n} | {len(by_n[n])} | {hybrid * 1e3:.2f} | {polished * 1e3:.2f} | {beam * 1e3:.2f} | "
            f"{greedy * 1e3:.2f} | {dpccp * 1e3:.2f} | {ld * 1e3:.2f} | {dpccp / hybrid:.1f}x | "
            f"{dpccp / polished:.1f}x | {ld / hybrid:.1f}x | {dpccp / beam:.1f}x | {dpccp / greedy:.1f}x |"
        )
    return lines


def report_c(rows: list[Row], cost_models: Sequence[str], out: Path) -> list[str]:
    _write_csv(out / "learned-curve.csv", ["cost_model", "train_queries", "geomean", "median", "max"], rows)
    fig, ax = plt.subplots(figsize=(6, 4))
    for cm in cost_models:
        pts = [r for r in rows if r[0] == cm]
        ax.plot([r[1] for r in pts], [r[2] for r in pts], "o-", label=cm)
    ax.axhline(1.25, color="grey", linestyle="--", linewidth=0.8, label="target at 50 queries (1.25)")
    ax.set_xlabel("training queries")
    ax.set_ylabel("held-out geo-mean cost / DPccp")
    ax.legend()
    save_figure(fig, out / "learned-curve.png")
    lines = ["| cost model | training queries | geo-mean | median | max |", "|---|---|---|---|---|"]
    lines += [f"| {r[0]} | {r[1]} | {r[2]:.3f} | {r[3]:.3f} | {r[4]:.2f} |" for r in rows]
    return lines


def report_d(rows: list[Row], cost_models: Sequence[str], out: Path) -> list[str]:
    _write_csv(out / "learned-sensitivity.csv", ["cost_model", "parameter", "value", "geomean", "max"], rows)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, param in zip(axes, ("epsilon", "gamma"), strict=True):
        for cm in cost_models:
            pts = [r for r in rows if r[0] == cm and r[1] == param]
            ax.plot([r[2] for r in pts], [r[3] for r in pts], "o-", label=cm)
        ax.set_xlabel(param)
        ax.set_ylabel("held-out geo-mean cost / DPccp")
        ax.legend()
    save_figure(fig, out / "learned-sensitivity.png")
    lines = ["| cost model | parameter | value | geo-mean | max |", "|---|---|---|---|---|"]
    lines += [f"| {r[0]} | {r[1]} | {r[2]:g} | {r[3]:.3f} | {r[4]:.2f} |" for r in rows]
    return lines


def headline_a(rows: Sequence[CostRow], cost_models: Sequence[str], threshold: int) -> list[str]:
    """Held-out geo-means (max) per cost model and split: all queries, those the hybrid plans with the network
    (>= ``threshold`` relations), and the 17-relation ones (held out only in the CV folds)."""
    methods = (*LEARNED, "left_deep", "goo")
    lines = ["| cost model | split | queries | " + " | ".join(methods) + " |", "|---|---|---|" + "---|" * len(methods)]
    subsets = (("all", lambda n: True), (f">= {threshold} relations", lambda n: n >= threshold),
               ("17 relations", lambda n: n == 17))  # fmt: skip
    for cm in cost_models:
        for split_name, keep in (("random", lambda s: s == "random"), ("4-fold CV", lambda s: s != "random")):
            for subset, size in subsets:
                chosen = [r for r in rows if r.cost_model == cm and keep(r.split) and size(r.relations)]
                if not chosen:
                    continue
                cells = []
                for m in methods:
                    values = [r.ratio for r in chosen if r.method == m]
                    cells.append(f"{geometric_mean(values):.3f} ({max(values):.2f})")
                count = len({(r.split, r.query) for r in chosen})
                lines.append(f"| {cm} | {split_name} | {subset}: {count} | " + " | ".join(cells) + " |")
    return ["Held-out cost / DPccp, geo-mean (max):", "", *lines]


def _write_md(path: Path, title: str, intro: str, lines: list[str]) -> None:
    path.write_text(f"# {title}\n\n{intro}\n\n" + "\n".join(lines) + "\n")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--database", type=Path, required=True, help="DuckDB file with the IMDB tables")
    parser.add_argument("--cost-models", default="cm1,cm2,cm3")
    parser.add_argument("--parts", default="a,b,c,d")
    parser.add_argument("--updates", type=int, default=TrainConfig.updates)
    parser.add_argument("--epsilon", type=float, default=TrainConfig.epsilon)
    parser.add_argument("--episodes", type=int, default=TrainConfig.episodes)
    parser.add_argument("--refine-rounds", type=int, default=TrainConfig.refine_rounds)
    parser.add_argument("--completion", choices=("left_deep", "zigzag"), default=TrainConfig.completion)
    parser.add_argument("--beam-width", type=int, default=TrainConfig.beam_width, help="planner beams (1 = greedy)")
    parser.add_argument("--dp-threshold", type=int, default=TrainConfig.dp_threshold,
                        help="hybrid: DPccp for queries of fewer relations (0 = never)")  # fmt: skip
    parser.add_argument("--dp-finish", type=int, default=TrainConfig.dp_finish,
                        help="hybrid: DPccp finishes each candidate at this many vertices (1 = no finish)")  # fmt: skip
    parser.add_argument("--thesis-features", action="store_true", help="omit the cardinality block (thesis-exact)")
    parser.add_argument("--model-dir", type=Path, help="keep trained models here and reuse them in later runs")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    parts = set(args.parts.split(","))
    cost_models = args.cost_models.split(",")
    args.out.mkdir(parents=True, exist_ok=True)

    conn = DuckDBConnector(args.database, read_only=True)
    estimator = TextbookEstimator(conn)
    schema = Schema.from_catalog(conn.tables(), estimator.catalog)
    graphs = {n: query_graph(sql, "postgres", estimator.catalog.columns) for n, sql in load_queries().items()}
    featurizer = featurizer_for(schema, graphs.values(), cardinality_block=not args.thesis_features)
    config = TrainConfig(
        epsilon=args.epsilon, episodes=args.episodes, updates=args.updates, refine_rounds=args.refine_rounds,
        completion=args.completion, beam_width=args.beam_width, dp_threshold=args.dp_threshold,
        dp_finish=args.dp_finish,
    )  # fmt: skip
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("statistics", total=len(graphs))
        contexts = {}
        for n, g in graphs.items():
            contexts[n] = PlanningContext(g, estimator)
            progress.advance(task)
    bench = Bench(graphs, estimator, featurizer, config, contexts, model_dir=args.model_dir)
    features = "V_rel + V_cond + index block" + ("" if args.thesis_features else " + cardinality block (ours)")
    thesis_flag = " --thesis-features" if args.thesis_features else ""
    setting = (
        f"Database `{args.database.name}` (DuckDB), textbook estimator, features: {features}; "
        f"training: {config.updates} updates + {config.refine_rounds} refinement round(s) of {config.updates // 2}, "
        f"epsilon={config.epsilon}, episodes={config.episodes}, gamma={config.gamma}, "
        f"{config.completion} completion of the remainder, "
        f"targets relative to the {config.normalization}, MLP {list(config.hidden)}, seed {config.seed}; "
        f"planning: hybrid = DPccp below {config.dp_threshold} relations, above it beam width {config.beam_width} "
        f"until {config.dp_finish} vertices remain, each candidate finished by DPccp over those (from "
        f"{config.greedy_threshold} relations greedy descent instead, its plan re-optimised by DP over windows of "
        f"{config.greedy_window} fragments); hybrid_polished = "
        "the hybrid's plan and GOO's, each re-optimised by DP over windows of 4 fragments, the cheaper; "
        f"learned = the same models with no DP, learned_greedy = no DP and width 1. Command: "
        f"`.venv/bin/python -m rlqopt.bench.learned --database {args.database} --cost-models {args.cost_models} "
        f"--parts {args.parts} --updates {args.updates} --refine-rounds {args.refine_rounds} --epsilon {args.epsilon} "
        f"--completion {args.completion} --beam-width {args.beam_width} --dp-threshold {args.dp_threshold} "
        f"--dp-finish {args.dp_finish}"
        f"{thesis_flag}`; at the start: {stamp()}."
    )
    cost_rows: list[CostRow] = []
    time_rows: list[Row] = []
    curve_rows: list[Row] = []
    sens_rows: list[Row] = []
    for cm_name in cost_models:
        model = get_cost_model(cm_name)
        start = time.perf_counter()
        reference = exhaustive_costs(bench, model)
        samples = cache(partial(
            sample_workload, contexts, model, featurizer, config.epsilon, config.episodes, config.seed,
            completion=config.completion,
        ))  # fmt: skip
        console.print(f"{cm_name}: baselines {time.perf_counter() - start:.0f}s")
        if "a" in parts:
            cost_rows += part_a(bench, model, samples, reference)
            console.print(f"{cm_name}: (a) done at {time.perf_counter() - start:.0f}s")
        if "b" in parts and cm_name == cost_models[0]:
            trained = bench.trained.get((cm_name, "random"))
            if trained is None:
                trained = train_model(bench, model, samples, standard_split().train, config)
            time_rows += part_b(bench, model, trained)
            console.print(f"{cm_name}: (b) done at {time.perf_counter() - start:.0f}s")
        if "c" in parts:
            curve_rows += part_c(bench, model, samples, reference)
            console.print(f"{cm_name}: (c) done at {time.perf_counter() - start:.0f}s")
        if "d" in parts:
            sens_rows += part_d(bench, model, samples, reference)
            console.print(f"{cm_name}: (d) done at {time.perf_counter() - start:.0f}s")

    headline: list[str] = [setting, ""]
    if cost_rows:
        lines = report_a(cost_rows, cost_models, args.out)
        _write_md(args.out / "learned-costs.md", "Learned vs classical: cost relative to exhaustive DP (held-out)",
                  setting, lines)  # fmt: skip
        headline += headline_a(cost_rows, cost_models, config.dp_threshold)
        console.print("\n".join(headline[2:]))
    if time_rows:
        lines = report_b(time_rows, args.out)
        note = " Median of 5 interleaved runs per query and method, fresh context per run."
        _write_md(args.out / "learned-planning-time.md", "Planning time against relations", setting + note, lines)
        headline += ["", *lines]
        console.print("\n".join(lines))
    if curve_rows:
        lines = report_c(curve_rows, cost_models, args.out)
        _write_md(args.out / "learned-curve.md", "Learning curve (random split, held-out 23)", setting, lines)
        headline += ["", *lines]
        console.print("\n".join(lines))
    if sens_rows:
        lines = report_d(sens_rows, cost_models, args.out)
        _write_md(args.out / "learned-sensitivity.md", "Sensitivity to epsilon and gamma", setting, lines)
        headline += ["", *lines]
        console.print("\n".join(lines))
    if cost_rows:  # the headline is part (a); runs of other parts alone leave it as it was
        others = [f"`{name}`" for part, name in (("c", "learned-curve.md"), ("d", "learned-sensitivity.md"))
                  if part not in parts]  # fmt: skip
        if others:
            headline += ["", f"Not run with this command; see {' and '.join(others)} for their own runs."]
        _write_md(args.out / "learned.md", "DQ learned optimizer: headline numbers", "", headline)
    conn.close()


if __name__ == "__main__":
    main()
