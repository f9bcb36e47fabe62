"""Surgical cloth tensioning (thesis ch. 6): Table 6.1, Fig. 6.2, Fig. 6.3, robustness and simulator speed.

    .venv/bin/python -m rlqopt.bench.sim_cloth                # everything, the thesis' sizes
    .venv/bin/python -m rlqopt.bench.sim_cloth --contours 1,2,9 --trials 5 --episodes 15 --parts table,speed

Writes docs/results/sim-cloth.{md,csv,png}, sim-cloth-sheets.png (the sheet before and after, desired and
achieved cut, per method) and sim-cloth-contours.png (the 17 contours).

* table: per contour, % improvement of each method's symmetric difference over no tension, paired per
  evaluation sheet (the same seeds for every method), mean and 95% t-interval over ``--trials`` sheets, and
  the mean over the contours. The fixed policy is searched and the DQNs trained once per contour on their
  own seeds; the evaluation sheets differ in their springs' stiffness (heterogeneity) and are never trained on.
  The uninitialised DQN (``--episodes``) can be restricted to ``--dqn-contours`` when its training does not
  fit the budget; the analytic-initialised one fine-tunes ``--finetune-episodes``. Where a method did not run
  on every contour, the means of all methods over the contours it ran on are reported too.
* curves (Fig. 6.2): the DQNs' greedy error, the mean over ``--eval-sheets`` held-out sheets, every
  ``--eval-every`` episodes, on the ``--curve-contours``, against the analytic policy's mean error on the
  same sheets; "episodes to analytic" is the first evaluation at or below it.
* arms (Fig. 6.3): the uninitialised DQN with 1-4 arms on ``--arms-contour``: episodes and wall time until
  its greedy error crosses below the analytic policy's with as many arms.
* robust: the policies tuned on the nominal sheet, evaluated with the spring constant and the mass x0.8 / x1.2
  (on the curve contours, ``--robust-trials`` sheets each).
* speed: CPU seconds of one 200-step episode on a 25 x 25 sheet (the hold policy, one core).
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import stats

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.sim.cloth.contours import CONTOURS, contour
from rlqopt.sim.cloth.env import ClothConfig, ClothEnv
from rlqopt.sim.cloth.learning import EVAL_SEED, LearnConfig, train
from rlqopt.sim.cloth.methods import METHODS, Prepared, prepare
from rlqopt.sim.cloth.policies import Analytic, Episode, Hold, run_episode
from rlqopt.sim.cloth.sheet import SheetParams

TENSIONED = [m for m in METHODS if m != "none"]


@dataclass(frozen=True)
class Row:
    part: str
    contour: int
    method: str
    setting: str
    mean: float
    ci: float
    n: int


def interval(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% t-interval."""
    v = np.asarray(values, dtype=float)
    if v.size < 2:
        return float(v.mean()), float("nan")
    return float(v.mean()), float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size))


def evaluate(prepared: Prepared, seeds: Sequence[int], sheet: SheetParams | None = None) -> list[Episode]:
    config = prepared.config if sheet is None else replace(prepared.config, sheet=sheet)
    env = ClothEnv(config)
    return [run_episode(env, prepared.policy, seed) for seed in seeds]


def improvement(errors: Sequence[float], baseline: Sequence[float]) -> list[float]:
    return [100.0 * (1.0 - e / b) for e, b in zip(errors, baseline, strict=True)]


def part_table(args: argparse.Namespace, base: ClothConfig, learn: LearnConfig, console: Console) -> tuple[
    list[Row], dict[int, dict[str, Prepared]], dict[int, dict[str, Episode]]
]:  # fmt: skip
    rows: list[Row] = []
    prepared_all: dict[int, dict[str, Prepared]] = {}
    shown: dict[int, dict[str, Episode]] = {}
    seeds = list(range(args.trials))
    for number in args.contours:
        config = replace(base, contour=number)
        start = time.perf_counter()
        budgets = {"dqn": learn, "dqn-analytic": replace(learn, episodes=args.finetune_episodes)}
        run = [m for m in METHODS if m != "dqn" or number in args.dqn_contours]
        prepared = {
            m: prepare(m, config, seed=0, learn=budgets.get(m, learn), fixed_candidates=args.fixed_candidates)
            for m in run
        }  # fmt: skip
        episodes = {m: evaluate(p, seeds) for m, p in prepared.items()}
        baseline = [e.error for e in episodes["none"]]
        rows.append(Row("table", number, "none", "error mm^2", *interval(baseline), len(seeds)))
        for m in (m for m in TENSIONED if m in episodes):
            gains = improvement([e.error for e in episodes[m]], baseline)
            rows.append(Row("table", number, m, "improvement %", *interval(gains), len(seeds)))
        prepared_all[number] = prepared
        shown[number] = {m: eps[0] for m, eps in episodes.items()}
        for m, p in prepared.items():
            if p.learned is not None:
                for point in p.learned.curve:
                    rows.append(Row("curve", number, m, f"episode {point.episode}", point.error, point.seconds, 1))
        analytic_eval = analytic_reference(config, learn.eval_episodes)
        rows.append(Row("curve", number, "analytic", "eval sheet", analytic_eval, float("nan"), 1))
        summary = ", ".join(f"{r.method} {r.mean:.1f}" for r in rows if r.contour == number and r.part == "table")
        console.print(f"contour {number} ({contour(number).name}): {time.perf_counter() - start:.0f} s, {summary}")
    ran = [r for r in rows if r.part == "table" and r.method in TENSIONED]
    everywhere = set(args.contours)
    for m in TENSIONED:
        everywhere &= {r.contour for r in ran if r.method == m}
    for m in TENSIONED:
        means = [r.mean for r in ran if r.method == m]
        label = "improvement % (mean over contours)"
        rows.append(Row("table", 0, m, label, float(np.mean(means)), float("nan"), len(means)))
        if everywhere != set(args.contours):
            shared = [r.mean for r in ran if r.method == m and r.contour in everywhere]
            label = f"improvement % (mean over contours {','.join(map(str, sorted(everywhere)))})"
            rows.append(Row("table", -1, m, label, float(np.mean(shared)), float("nan"), len(shared)))
    return rows, prepared_all, shown


def analytic_reference(config: ClothConfig, sheets: int) -> float:
    """The analytic policy's mean error on the learning curve's held-out sheets (the first seeded with EVAL_SEED,
    the rest continuing its generator, as `rl.evaluate` draws them)."""
    env = ClothEnv(config)
    return float(np.mean([run_episode(env, Analytic(), EVAL_SEED if n == 0 else None).error for n in range(sheets)]))


def crossing(curve: list[Row], target: float) -> Row | None:
    for r in curve:
        if r.mean <= target:
            return r
    return None


def part_arms(args: argparse.Namespace, base: ClothConfig, learn: LearnConfig) -> list[Row]:
    rows = []
    for arms in args.arms:
        config = replace(base, contour=args.arms_contour, arms=arms)
        target = analytic_reference(config, learn.eval_episodes)
        learned = train(config, learn, seed=0)
        hit = next((p for p in learned.curve if p.error <= target), None)
        rows.append(Row("arms", args.arms_contour, "dqn", f"{arms} arms: analytic error", target, float("nan"), 1))
        best = min(p.error for p in learned.curve)
        rows.append(Row("arms", args.arms_contour, "dqn", f"{arms} arms: best greedy error", best, float("nan"), 1))
        episodes = float(hit.episode) if hit else float("nan")
        seconds = hit.seconds if hit else float("nan")
        rows.append(Row("arms", args.arms_contour, "dqn", f"{arms} arms: episodes to analytic", episodes, seconds, 1))
    return rows


def part_robust(args: argparse.Namespace, prepared: dict[int, dict[str, Prepared]]) -> list[Row]:
    rows = []
    seeds = list(range(args.robust_trials))
    for label, k, m in (("k x0.8", 0.8, 1.0), ("k x1.2", 1.2, 1.0), ("m x0.8", 1.0, 0.8), ("m x1.2", 1.0, 1.2)):
        per_method: dict[str, list[float]] = {meth: [] for meth in TENSIONED}
        for methods in (prepared[c] for c in args.curve_contours if c in prepared):
            sheet = methods["none"].config.sheet.scaled(stiffness=k, mass=m)
            baseline = [e.error for e in evaluate(methods["none"], seeds, sheet)]
            for meth in (meth for meth in TENSIONED if meth in methods):
                gains = improvement([e.error for e in evaluate(methods[meth], seeds, sheet)], baseline)
                per_method[meth].append(float(np.mean(gains)))
        for meth, values in ((meth, v) for meth, v in per_method.items() if v):
            setting = f"{label}: improvement % (mean over contours)"
            rows.append(Row("robust", 0, meth, setting, float(np.mean(values)), float("nan"), len(values)))
    return rows


def part_speed() -> list[Row]:
    env = ClothEnv(ClothConfig(contour=2, steps=200, sheet=SheetParams(rows=25, cols=25)))
    times = []
    for seed in range(3):
        start = time.process_time()
        run_episode(env, Hold(), seed)
        times.append(time.process_time() - start)
    setting = "CPU s per 200-step episode, 25 x 25 (median of 3, incl. reset)"
    return [Row("speed", 2, "hold", setting, float(np.median(times)), float("nan"), 3)]


def draw(rows: list[Row], shown: dict[int, dict[str, Episode]], base: ClothConfig, out: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    table = [r for r in rows if r.part == "table" and r.contour > 0 and r.method != "none"]
    contours = sorted({r.contour for r in table})
    width = 0.8 / len(TENSIONED)
    for n, m in enumerate(TENSIONED):
        vals = [next((r for r in table if r.contour == c and r.method == m), None) for c in contours]
        axes[0].bar(np.arange(len(contours)) + n * width, [v.mean if v else np.nan for v in vals], width,
                    yerr=[v.ci if v else np.nan for v in vals], label=m, capsize=2)  # fmt: skip
    axes[0].set_xticks(np.arange(len(contours)) + 0.4 - width / 2, [str(c) for c in contours])
    axes[0].set(xlabel="contour", ylabel="% improvement over no tension", title="Table 6.1 (95% CI)")
    axes[0].axhline(0, color="black", lw=0.5)
    axes[0].legend(fontsize=7)
    curves = [r for r in rows if r.part == "curve"]
    for c in sorted({r.contour for r in curves}):
        for m, style in (("dqn", "-"), ("dqn-analytic", "--")):
            pts = [(int(r.setting.split()[1]), r.mean) for r in curves if r.contour == c and r.method == m]
            if pts:
                axes[1].plot(*zip(*pts, strict=True), style, label=f"{m}, contour {c}")
        ref = [r.mean for r in curves if r.contour == c and r.method == "analytic"]
        if ref:
            axes[1].axhline(ref[0], color="gray", lw=0.7, ls=":")
    axes[1].set(
        xlabel="training episodes", ylabel="greedy error (mm^2), held-out sheet", title="Fig. 6.2 (dotted: analytic)"
    )
    axes[1].set_yscale("log")
    axes[1].legend(fontsize=6)
    arms = [r for r in rows if r.part == "arms" and r.setting.endswith("episodes to analytic")]
    if arms:
        axes[2].bar([r.setting.split()[0] for r in arms], [r.mean for r in arms])
        axes[2].set(xlabel="arms", ylabel="episodes to cross analytic (nan: not within budget)", title="Fig. 6.3")
    save_figure(fig, out / "sim-cloth.png")
    if shown:
        number = next(iter(shown))
        episodes = shown[number]
        fig, axes = plt.subplots(2, len(episodes), figsize=(3.2 * len(episodes), 6.4))
        env = ClothEnv(replace(base, contour=number))
        for col, (m, ep) in enumerate(episodes.items()):
            for row, (positions, alive) in enumerate(((ep.rest, np.ones_like(ep.alive)), (ep.final, ep.alive))):
                ax = axes[row, col]
                i, j = env.sheet.i[alive], env.sheet.j[alive]
                xs, ys = np.stack([positions[i, 0], positions[j, 0]]), np.stack([positions[i, 1], positions[j, 1]])
                ax.plot(xs, ys, color="0.8", lw=0.3)
                ax.plot(*np.vstack([env.desired, env.desired[:1]]).T, color="tab:blue", lw=1, label="desired")
                if row == 1:
                    ax.plot(*np.vstack([ep.achieved, ep.achieved[:1]]).T, color="tab:red", lw=1, label="achieved")
                ax.set_aspect("equal")
                ax.set_xlim(-5, env.config.sheet.width + 5)
                ax.set_ylim(-5, env.config.sheet.height + 5)
                ax.set_title(f"{m}: " + ("before" if row == 0 else f"after, error {ep.error:.0f} mm^2"), fontsize=8)
                ax.axis("off")
        axes[1, 0].legend(fontsize=6, loc="lower left")
        save_figure(fig, out / "sim-cloth-sheets.png")
    fig, axes = plt.subplots(3, 6, figsize=(14, 7.5))
    for ax, (n, shape) in zip(axes.ravel(), enumerate(CONTOURS, start=1), strict=False):
        outline = shape.points(1.0, 1.0, 300)
        ring = np.vstack([outline, outline[:1]]) if shape.closed else outline
        ax.plot(ring[:, 0], ring[:, 1], color="tab:red")
        ax.plot([0, 1, 1, 0, 0], [0, 0, 1, 1, 0], color="0.6", lw=0.8)
        ax.set_title(f"{n}. {shape.name} ({'closed' if shape.closed else 'open'})", fontsize=8)
        ax.set_aspect("equal")
        ax.axis("off")
    axes.ravel()[-1].axis("off")
    save_figure(fig, out / "sim-cloth-contours.png")


def write(rows: list[Row], args: argparse.Namespace, out: Path) -> None:
    with (out / "sim-cloth.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["part", "contour", "method", "setting", "mean", "ci95_or_seconds", "n"])
        for r in rows:
            writer.writerow([r.part, r.contour, r.method, r.setting, f"{r.mean:.4g}", f"{r.ci:.4g}", r.n])
    lines = ["# Surgical cloth tensioning (thesis ch. 6)", "", f"_{stamp()}_", "",
             f"Run: `python -m rlqopt.bench.sim_cloth {' '.join(args.argv)}`", "",
             "## Table 6.1: % improvement in symmetric difference over no tension (mean ± 95% CI)", "",
             "| contour | no tension (mm²) | " + " | ".join(TENSIONED) + " |",
             "|---|---|" + "---|" * len(TENSIONED)]  # fmt: skip
    table = [r for r in rows if r.part == "table"]
    for c in sorted({r.contour for r in table if r.contour > 0}):
        cells = {r.method: r for r in table if r.contour == c}
        lines.append(f"| {c}. {contour(c).name} | {cells['none'].mean:.1f} ± {cells['none'].ci:.1f} | "
                     + " | ".join(f"{cells[m].mean:.1f} ± {cells[m].ci:.1f}" if m in cells else "not run"
                                  for m in TENSIONED) + " |")  # fmt: skip
    for key in (0, -1):  # the mean over all contours (n per method), then over those every method ran on
        means = {r.method: r for r in table if r.contour == key}
        if means:
            label = "mean" if key == 0 else next(iter(means.values())).setting.split("(")[1].rstrip(")")
            summary = [f"**{means[m].mean:.1f}**" + ("" if key or means[m].n == len(args.contours) else
                     f" ({means[m].n} contours)") for m in TENSIONED]  # fmt: skip
            lines.append(f"| **{label}** | | " + " | ".join(summary) + " |")
    sections = (("curve", "Fig. 6.2: greedy error on the held-out sheet while training"),
                ("arms", "Fig. 6.3: arms"), ("robust", "Robustness"), ("speed", "Simulator speed"))  # fmt: skip
    for part, title in sections:
        part_rows = [r for r in rows if r.part == part]
        if part_rows:
            lines += [
                "",
                f"## {title}",
                "",
                "| contour | method | setting | value | CI / seconds |",
                "|---|---|---|---|---|",
            ]
            lines += [f"| {r.contour} | {r.method} | {r.setting} | {r.mean:.4g} | {r.ci:.3g} |" for r in part_rows]
    lines += ["", "![results](sim-cloth.png)", "", "![sheets](sim-cloth-sheets.png)", ""]
    (out / "sim-cloth.md").write_text("\n".join(lines))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ints = lambda s: [int(v) for v in s.split(",") if v]  # noqa: E731
    parser.add_argument("--contours", type=ints, default=list(range(1, len(CONTOURS) + 1)))
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=100, help="uninitialised DQN: training episodes")
    parser.add_argument("--finetune-episodes", type=int, default=30, help="analytic-initialised DQN: fine-tuning")
    parser.add_argument("--dqn-contours", type=ints, default=None, help="uninitialised DQN only here (default all)")
    parser.add_argument("--eval-every", type=int, default=5)
    parser.add_argument(
        "--eval-sheets",
        type=int,
        default=LearnConfig.eval_episodes,
        help="held-out sheets per learning-curve point (model selection averages them)",
    )
    parser.add_argument("--robust-trials", type=int, default=3, help="sheets per perturbation (curve contours)")
    parser.add_argument("--fixed-candidates", type=int, default=8)
    parser.add_argument("--curve-contours", type=ints, default=[2, 9, 13])
    parser.add_argument("--arms", type=ints, default=[1, 2, 3, 4])
    parser.add_argument("--arms-contour", type=int, default=2)
    parser.add_argument("--rows", type=int, default=25, help="sheet grid size (rows = cols) for table/arms/robust")
    parser.add_argument("--steps", type=int, default=200, help="cutting steps per episode")
    parser.add_argument("--parts", default="table,arms,robust,speed")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    args.argv = list(argv) if argv is not None else __import__("sys").argv[1:]
    args.dqn_contours = args.contours if args.dqn_contours is None else args.dqn_contours
    parts = set(args.parts.split(","))
    console = Console()
    spacing = 96.0 / (args.rows - 1)
    base = ClothConfig(steps=args.steps, sheet=SheetParams(rows=args.rows, cols=args.rows, spacing=spacing))
    learn = LearnConfig(episodes=args.episodes, eval_every=args.eval_every, eval_episodes=args.eval_sheets)
    rows: list[Row] = []
    shown: dict[int, dict[str, Episode]] = {}
    prepared: dict[int, dict[str, Prepared]] = {}
    if "table" in parts:
        table_rows, prepared, shown = part_table(args, base, learn, console)
        rows += [r for r in table_rows if r.part == "table" or r.contour in args.curve_contours]
    if "arms" in parts:
        rows += part_arms(args, base, learn)
    if "robust" in parts and prepared:
        rows += part_robust(args, prepared)
    if "speed" in parts:
        rows += part_speed()
    out = Table("part", "contour", "method", "setting", "mean", "CI / s")
    for r in rows:
        out.add_row(r.part, str(r.contour), r.method, r.setting, f"{r.mean:.4g}", f"{r.ci:.3g}")
    console.print(out)
    args.out.mkdir(parents=True, exist_ok=True)
    write(rows, args, args.out)
    draw(rows, shown, base, args.out)


if __name__ == "__main__":
    main()
