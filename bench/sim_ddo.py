"""Fig. 2.23 of the thesis: Four Rooms reward curves of DQN with atomic actions (A) and with DDO options
(H1u, H2u, H1s, H2s), options found from the supervisor ("supervised") or from the atomic agent's own
greedy trajectories after `--exploration-episodes` ("exploration"). Means over trials with 95% CIs.

    .venv/bin/python -m rlqopt.bench.sim_ddo               # a quick check: 2 trials, too few to decide the goal
    .venv/bin/python -m rlqopt.bench.sim_ddo --trials 4 --atomic-episodes 5000 --option-episodes 1000 \\
        --exploration-episodes 2000 --compare-at 1000      # the issue's comparison in docs/results/sim-ddo.md
    .venv/bin/python -m rlqopt.bench.sim_ddo --trials 15 --horizon 100 --atomic-episodes 5000 \\
        --option-episodes 5000 --exploration-episodes 2000 --compare-at 1000  # the thesis' scale (hours of CPU)

The goal: H2u's reward after 1000 episodes >= A's after 5000, and the ratio of episodes A needs to
H2u's to reach A's final reward. Both are only evidence when A learned, so the report sets A against a
random walk and the value-iteration supervisor and calls the goal undecidable when A stayed at chance.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import stats

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.sim.options.ddo import DDOConfig, fit_hierarchy
from rlqopt.sim.options.dqn_options import OptionsDQNConfig
from rlqopt.sim.options.experiment import OPTION_METHODS, TrialConfig, references, run_trial

METHODS = ("A", *OPTION_METHODS)
SETTINGS = ("supervised", "exploration")


def _trial(args: tuple[int, TrialConfig]) -> dict[tuple[str, str], list[float]]:
    from rlqopt.rl import configure_torch_threads

    configure_torch_threads(1)
    seed, cfg = args
    started = time.time()
    curves = run_trial(seed, cfg, progress=lambda m: print(f"  trial {seed}: {m} ({time.time() - started:.0f} s)"))
    return curves


def blocks(returns: Sequence[float], block: int) -> np.ndarray:
    """Mean reward per episode over consecutive blocks of `block` episodes."""
    r = np.asarray(returns, dtype=float)
    return r[: len(r) // block * block].reshape(-1, block).mean(axis=1)


def mean_ci(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over axis 0 and the half-width of its 95% t-interval (0 for one trial)."""
    mean = values.mean(axis=0)
    if len(values) < 2:
        return mean, np.zeros_like(mean)
    return mean, stats.t.ppf(0.975, len(values) - 1) * values.std(axis=0, ddof=1) / np.sqrt(len(values))


def trailing(curve: np.ndarray, width: int) -> np.ndarray:
    """The mean of the last `width` blocks at each block (fewer at the start): one block is too noisy."""
    sums = np.cumsum(np.concatenate([[0.0], curve]))
    ends = np.arange(1, len(curve) + 1)
    starts = np.maximum(ends - width, 0)
    return (sums[ends] - sums[starts]) / (ends - starts)


def episodes_to_reach(curve: np.ndarray, level: float, block: int) -> int | None:
    """The first block end at which `curve` reaches `level`."""
    hit = np.flatnonzero(curve >= level)
    return int((hit[0] + 1) * block) if len(hit) else None


def learned(final_low: float, random: float) -> bool:
    """A curve learned when the lower end of its final interval clears the random walk."""
    return final_low > random


def goal_verdict(h2u_at: float, a_final: float, a_low: float, random: float) -> str:
    """The issue's goal (H2u early >= A late) is only evidence when A learned: beating an A that stayed at
    chance says the options beat a random walk, which is not the claim."""
    if not learned(a_low, random):
        return (f"**not decidable: A did not learn** (its final {a_final:.3f} +- {a_final - a_low:.3f} does not "
                f"clear the random walk's {random:.3f}), so H2u's {h2u_at:.3f} is compared with chance, not with "
                "a learned A.")  # fmt: skip
    return f"H2u {h2u_at:.3f} vs A {a_final:.3f}: " + ("**met**." if h2u_at >= a_final else "**not met**.")


def draw_options(cfg: TrialConfig, path: Path, seed: int = 0, starts: int = 6) -> None:
    """Fig. 2.22: where each first-level option discovered from the supervisor goes, from a few starts.

    Each option runs alone (its control policy until its termination fires) without slips, from the same
    start cells, so the paths show what the option does rather than the noise."""
    import gymnasium as gym
    import matplotlib.pyplot as plt

    from rlqopt.sim.options import fourrooms as fr
    from rlqopt.sim.options.hierarchy import OptionsWrapper

    class Trace(gym.Wrapper[Any, Any, Any, Any]):
        def step(self, action: Any) -> Any:
            out = self.env.step(action)
            cells.append((int(out[0][0]), int(out[0][1])))
            return out

    data = fr.demonstrate(fr.Supervisor.solve(), cfg.demonstrations, cfg.demonstration_length, seed=seed * 1000)
    x = np.stack([fr.coordinate_features(o) for o in data.observations.reshape(-1, 4)])
    x = x.reshape(*data.actions.shape, -1)
    hierarchy = fit_hierarchy(x, data.actions, 4, 1, cfg.ddo, seed=seed)  # H1u: H2u's first level, alone
    k = hierarchy.levels[0].n_options
    env = OptionsWrapper(Trace(fr.FourRoomsEnv(cfg.max_option_duration, slip=0.0)), hierarchy,
                         fr.coordinate_features, cfg.dqn.gamma, cfg.max_option_duration, seed)  # fmt: skip
    chosen = np.random.default_rng(seed).choice(len(fr.CELLS), starts, replace=False)
    fig, axes = plt.subplots(1, k, figsize=(4 * k, 3.4))
    for option, ax in enumerate(axes):
        ax.imshow(~fr.FREE, cmap="Greys", origin="upper")
        for i in chosen:
            cells = [fr.CELLS[int(i)]]
            env.reset(seed=seed, options={"agent": cells[0]})
            env.step(env.n_atomic + option)
            ys, xs = zip(*cells, strict=True)
            ax.plot(xs, ys, marker=".", ms=3)
            ax.plot(xs[0], ys[0], "ko", ms=4)
        ax.set_title(f"option {option}")
        ax.set_xticks([])
        ax.set_yticks([])
    save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--atomic-episodes", type=int, default=1500)
    parser.add_argument("--option-episodes", type=int, default=300)
    parser.add_argument("--exploration-episodes", type=int, default=1200)
    parser.add_argument("--explore-episodes", type=int, default=300, help="epsilon falls from 1 to 0.2 over these")
    parser.add_argument("--compare-at", type=int, default=300, help="H2u's episode count in the goal")
    parser.add_argument("--block", type=int, default=50)
    parser.add_argument("--window", type=int, default=250, help="episodes averaged into 'reward after N episodes'")
    parser.add_argument("--ddo-iterations", type=int, default=8)
    parser.add_argument("--ddo-gradient-steps", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--options-figure-only", action="store_true", help="only Fig. 2.22: sim-ddo-options.png")
    parser.add_argument("--no-options-figure", action="store_true", help="keep sim-ddo-options.png as it is")
    args = parser.parse_args(argv)
    cfg = TrialConfig(
        horizon=args.horizon, atomic_episodes=args.atomic_episodes, option_episodes=args.option_episodes,
        exploration_episodes=args.exploration_episodes,
        dqn=replace(OptionsDQNConfig(), explore_episodes=args.explore_episodes),
        ddo=replace(DDOConfig(), iterations=args.ddo_iterations, gradient_steps=args.ddo_gradient_steps),
    )  # fmt: skip
    if args.options_figure_only:
        draw_options(cfg, args.out / "sim-ddo-options.png")
        return
    started = time.time()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        trials = list(pool.map(_trial, [(seed, cfg) for seed in range(args.trials)]))
    wall = time.time() - started
    curves = {key: np.array([blocks(t[key], args.block) for t in trials]) for key in trials[0]}
    write(curves, cfg, args, wall, argv)
    if not args.no_options_figure:
        draw_options(cfg, args.out / "sim-ddo-options.png")


def write(curves: dict[tuple[str, str], np.ndarray], cfg: TrialConfig, args: argparse.Namespace,
          wall: float, argv: Sequence[str] | None) -> None:  # fmt: skip
    import matplotlib.pyplot as plt

    out, block = args.out, args.block
    with (out / "sim-ddo.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["setting", "method", "trial", "episodes", "mean_reward_per_episode"])
        for (setting, method), values in curves.items():
            for trial, row in enumerate(values):
                writer.writerows([setting, method, trial, (i + 1) * block, f"{v:.4f}"] for i, v in enumerate(row))
    refs = references(cfg.horizon, cfg.dqn.epsilon)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    width = max(1, args.window // block)
    smooth = {key: np.array([trailing(row, width) for row in values]) for key, values in curves.items()}
    a_curve, a_ci = mean_ci(smooth["supervised", "A"])
    a_final, a_low = float(a_curve[-1]), float(a_curve[-1] - a_ci[-1])
    a_learned = learned(a_low, refs.random)
    a_reach = episodes_to_reach(a_curve, a_final, block)
    table = Table("setting", "method", "episodes", "final reward (95% CI)", f"at {args.compare_at}",
                  "episodes to A's final", "A's episodes / those")  # fmt: skip
    rows = []
    for ax, setting in zip(axes, SETTINGS, strict=True):
        for method in METHODS:
            mean, ci = mean_ci(curves[setting, method])
            x = (np.arange(len(mean)) + 1) * block
            ax.plot(x, mean, label=method)
            ax.fill_between(x, mean - ci, mean + ci, alpha=0.2)
            smoothed, smoothed_ci = mean_ci(smooth[setting, method])
            reach = episodes_to_reach(smoothed, a_final, block)
            at = smoothed[min(args.compare_at // block, len(mean)) - 1]
            ratio = f"{a_reach / reach:.1f}x" if a_learned and a_reach and reach and method != "A" else "-"
            final = f"{smoothed[-1]:.3f} +- {smoothed_ci[-1]:.3f}"
            rows.append((setting, method, len(mean) * block, final, f"{at:.3f}",
                         str(reach) if reach else f"not within {len(mean) * block}", ratio))  # fmt: skip
            table.add_row(*map(str, rows[-1]))
        for level, name, style in ((refs.random, "random", ":"), (refs.supervisor_epsilon, "supervisor, eps", "--")):
            ax.axhline(level, color="grey", ls=style, lw=1, label=name)
        ax.set_title(f"Four Rooms, {setting} options")
        ax.set_xlabel("episodes")
        ax.set_xscale("log")
        ax.legend()
    axes[0].set_ylabel(f"reward per {cfg.horizon}-step episode (block means of {block})")
    save_figure(fig, out / "sim-ddo.png")
    Console().print(table)
    h2u_at = float(mean_ci(smooth["supervised", "H2u"])[0][args.compare_at // block - 1])
    # argparse reads sys.argv when main() is given no argv; the report records what it ran with either way
    command = " ".join(["python -m rlqopt.bench.sim_ddo", *(sys.argv[1:] if argv is None else argv)])
    goal = f"H2u after {args.compare_at} episodes >= A after {cfg.atomic_episodes}" + (
        "" if (args.compare_at, cfg.atomic_episodes) == (1000, 5000) else " (the issue: 1000 against 5000)"
    )
    verdict = goal_verdict(h2u_at, a_final, a_low, refs.random)
    gap = (a_final - refs.random) / max(refs.supervisor_epsilon - refs.random, 1e-9)
    lines = [
        "# DDO options in Four Rooms (thesis Fig. 2.23)", "",
        f"Measured: {stamp()}; `{command}`; {args.trials} trials ({wall / 60:.0f} min wall, {args.jobs} processes).",
        "", "![curves](sim-ddo.png)", "",
        f"Episodes of {cfg.horizon} steps; DQN with epsilon {cfg.dqn.epsilon} (falling to it from 1 over the first "
        f"{cfg.dqn.explore_episodes} episodes of every learner), gamma {cfg.dqn.gamma}, an MLP "
        f"{cfg.dqn.hidden} over the agent and apple cells (one-hot, and their coordinates); A trained "
        f"{cfg.atomic_episodes} episodes, each option variant {cfg.option_episodes}. DDO: {cfg.demonstrations} "
        f"demonstrations of {cfg.demonstration_length} steps, 4 options per level, {cfg.ddo.iterations} E-steps "
        f"of {cfg.ddo.gradient_steps} Adam steps. Exploration setting: options from {cfg.demonstrations} greedy "
        f"trajectories of A's policy after {cfg.exploration_episodes} episodes; its option curves start from "
        "scratch after discovery (the atomic episodes spent first are not on their x-axis).", "",
        f"References per {cfg.horizon}-step episode (200 seeded episodes each): a random walk {refs.random:.3f}; "
        f"the value-iteration supervisor {refs.supervisor:.3f}, and {refs.supervisor_epsilon:.3f} with "
        f"{cfg.dqn.epsilon:.0%} random moves (the ceiling of an epsilon-greedy curve). A's final reward closes "
        f"{gap:.0%} of the gap from the random walk to that ceiling; A "
        + ("learned (its interval's lower end clears the random walk)." if a_learned else "**did not learn**."), "",
        "| setting | method | episodes | final reward (95% CI) | at " + str(args.compare_at)
        + " | episodes to reach A's final | A's episodes / those |", "|---|---|---|---|---|---|---|",
        *("| " + " | ".join(map(str, r)) + " |" for r in rows), "",
        f"**Goal** ({goal}): {verdict} The last column is the ratio of the episodes A needs to reach its own final "
        "reward to those each option variant needs (only where A learned). "
        f"Rewards are means over the last {width * block} episodes at each point (the curves plot "
        f"{block}-episode blocks), across trials; CIs are 95% t-intervals over trials.", "",
    ]  # fmt: skip
    (out / "sim-ddo.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
