"""Why the option agents of Fig. 2.23 looked level at 1.0-1.1 apples per episode: a probe of one seeded trial.

`bench.sim_ddo` trains the option agents 1000 episodes and compares them there. Two readings of their flat
curves were possible: the options themselves cap the agent (an epsilon-random pick of a long option wasting an
episode), or the DQN over the larger action set is just slower to improve on what the options give. This probe
separates them on the supervised setting's options (the bench's DDO settings):

* fixed policies, no learning: each option chosen at every decision, options chosen uniformly (H2u's and H1u's),
  every action uniformly; with the standard error over episodes, the mean duration of a decision and the share of
  decisions that were single moves;
* learning curves of A, H1u and H2u to ``--episodes`` (means per ``--block`` episodes, epsilon-greedy as trained);
* the trained H2u agent greedy, epsilon-greedy over all its actions, and epsilon-random over atomic moves only.

    .venv/bin/python -m rlqopt.bench.sim_ddo_probe --episodes 5000

Writes docs/results/sim-ddo-probe.{md,csv,png}.
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Callable, Sequence
from dataclasses import astuple, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from rlqopt.bench.results import RESULTS, save_figure, stamp
from rlqopt.bench.sim_ddo import blocks
from rlqopt.rl import QPolicy, configure_torch_threads, one_hot_actions
from rlqopt.sim.options.ddo import DDOConfig
from rlqopt.sim.options.dqn_options import OptionsDQNConfig, learn
from rlqopt.sim.options.experiment import TrialConfig, discover, references
from rlqopt.sim.options.fourrooms import FourRoomsEnv, Supervisor, coordinate_features, demonstrate, q_features
from rlqopt.sim.options.hierarchy import OptionsWrapper

console = Console()
Chooser = Callable[[np.ndarray, np.random.Generator], int]


@dataclass(frozen=True)
class Evaluation:
    apples: float  # per episode
    se: float  # its standard error over the episodes
    steps_per_decision: float
    moves_share: float  # of the decisions, the share that were single moves, not options


def evaluate(env: OptionsWrapper, choose: Chooser, episodes: int, seed: int) -> Evaluation:
    """A fixed way of choosing actions, on fresh seeded episodes."""
    rng = np.random.default_rng(seed)
    apples, durations, moves = [], [], 0
    for episode in range(episodes):
        obs, _ = env.reset(seed=10_000 + seed + episode)
        total, done = 0.0, False
        while not done:
            action = choose(obs, rng)
            moves += action < env.n_atomic
            obs, _, terminated, truncated, info = env.step(action)
            total += float(info["undiscounted"])
            durations.append(int(info["duration"]))
            done = terminated or truncated
        apples.append(total)
    se = float(np.std(apples, ddof=1) / np.sqrt(episodes)) if episodes > 1 else 0.0
    return Evaluation(float(np.mean(apples)), se, float(np.mean(durations)), moves / len(durations))


def _always(action: int, _obs: np.ndarray, _rng: np.random.Generator) -> int:
    return action


def _greedy(policy: QPolicy, n: int) -> Chooser:
    candidates = one_hot_actions(n)
    return lambda obs, _rng: policy.greedy(torch.from_numpy(q_features(obs)), candidates)


def _epsilon(choose: Chooser, epsilon: float, random_actions: int) -> Chooser:
    return lambda obs, rng: int(rng.integers(random_actions)) if rng.random() < epsilon else choose(obs, rng)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=5000)
    parser.add_argument("--block", type=int, default=500)
    parser.add_argument("--eval-episodes", type=int, default=1000)
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ddo-iterations", type=int, default=8, help="as bench.sim_ddo")
    parser.add_argument("--ddo-gradient-steps", type=int, default=20, help="as bench.sim_ddo")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    configure_torch_threads(1)
    began, seed = time.time(), args.seed
    cfg = TrialConfig(
        horizon=args.horizon, dqn=replace(OptionsDQNConfig(), explore_episodes=300),
        ddo=replace(DDOConfig(), iterations=args.ddo_iterations, gradient_steps=args.ddo_gradient_steps),
    )  # fmt: skip
    data = demonstrate(Supervisor.solve(), cfg.demonstrations, cfg.demonstration_length, seed=seed * 1000)
    hierarchies = discover(data.observations, data.actions, cfg, seed)

    def wrapped(method: str) -> OptionsWrapper:
        return OptionsWrapper(FourRoomsEnv(cfg.horizon), hierarchies[method], coordinate_features, cfg.dqn.gamma,
                              cfg.max_option_duration, seed)  # fmt: skip

    def fixed_policy(method: str, choose: Chooser) -> Evaluation:  # a fresh wrapper: rows do not share its rng
        return evaluate(wrapped(method), choose, args.eval_episodes, seed)

    probe = wrapped("H2u")
    n_atomic, k = probe.n_atomic, probe.k
    n = n_atomic + sum(k)
    fixed: list[tuple[str, Evaluation]] = [
        ("every action of H2u uniformly", fixed_policy("H2u", lambda _o, rng: int(rng.integers(n)))),
        (
            f"H2u's {sum(k)} options uniformly",
            fixed_policy("H2u", lambda _o, rng: n_atomic + int(rng.integers(n - n_atomic))),
        ),
        (f"H1u's {k[0]} options uniformly", fixed_policy("H1u", lambda _o, rng: n_atomic + int(rng.integers(k[0])))),
    ]
    for action in range(n_atomic, n):
        level, index = probe._locate(action)
        always: Chooser = partial(_always, action)
        fixed.append((f"always level-{level} option {index}", fixed_policy("H2u", always)))

    curves: dict[str, np.ndarray] = {}
    trained_h2u: QPolicy | None = None
    for method in ("A", "H1u", "H2u"):
        learner_env: Any = FourRoomsEnv(cfg.horizon) if method == "A" else wrapped(method)
        trained = learn(learner_env, q_features, replace(cfg.dqn, episodes=args.episodes), seed)
        curves[method] = blocks(trained.returns, args.block)
        console.print(f"{method}: {np.round(curves[method], 2).tolist()} ({time.time() - began:.0f} s)")
        if method == "H2u":
            trained_h2u = trained.policy
    assert trained_h2u is not None
    greedy = _greedy(trained_h2u, n)
    learned_rows = [
        ("greedy", fixed_policy("H2u", greedy)),
        (f"epsilon {cfg.dqn.epsilon} over all {n} actions", fixed_policy("H2u", _epsilon(greedy, cfg.dqn.epsilon, n))),
        (f"epsilon {cfg.dqn.epsilon} over the {n_atomic} moves only",
         fixed_policy("H2u", _epsilon(greedy, cfg.dqn.epsilon, n_atomic))),
    ]  # fmt: skip
    refs = references(cfg.horizon, cfg.dqn.epsilon, seed=seed)
    write(args, argv, fixed, curves, learned_rows, refs.random, refs.supervisor_epsilon, time.time() - began)


def write(args: argparse.Namespace, argv: Sequence[str] | None, fixed: list[tuple[str, Evaluation]],
          curves: dict[str, np.ndarray], learned_rows: list[tuple[str, Evaluation]], random: float,
          ceiling: float, wall: float) -> None:  # fmt: skip
    import matplotlib.pyplot as plt

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    with (out / "sim-ddo-probe.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["part", "what", "episodes", "apples_per_episode", "se", "steps_per_decision", "moves_share"])
        for part, rows in (("fixed", fixed), (f"trained H2u ({args.episodes})", learned_rows)):
            writer.writerows([part, what, "", *(f"{v:.4f}" for v in astuple(e))] for what, e in rows)
        for method, curve in curves.items():
            writer.writerows(
                ["curve", method, (i + 1) * args.block, f"{v:.4f}", "", "", ""] for i, v in enumerate(curve)
            )
    fig, ax = plt.subplots(figsize=(7, 4))
    for method, curve in curves.items():
        ax.plot((np.arange(len(curve)) + 1) * args.block, curve, marker="o", label=method)
    ax.axhline(random, ls=":", c="grey", label="random walk")
    ax.axhline(ceiling, ls="--", c="grey", label="supervisor, epsilon")
    ax.set_xlabel("episode")
    ax.set_ylabel(f"apples per {args.horizon}-step episode (means of {args.block})")
    ax.legend()
    save_figure(fig, out / "sim-ddo-probe.png")
    command = " ".join(argv if argv is not None else __import__("sys").argv[1:])
    lines = [
        f"# Why the option agents looked level: a probe of one trial (written {stamp()})",
        "",
        f"`python -m rlqopt.bench.sim_ddo_probe {command}`: seed {args.seed}, supervised options, {wall:.0f} s. One "
        "trial, so it shows where the curves go, not how sure that is.",
        "",
        f"## Fixed policies, no learning ({args.eval_episodes} episodes each)",
        "",
        *_rows("policy", fixed),
        "",
        f"## Learning curves (means per {args.block} episodes, epsilon-greedy as trained)",
        "",
        "| method | " + " | ".join(str((i + 1) * args.block) for i in range(len(next(iter(curves.values()))))) + " |",
        "|---|" + "---:|" * len(next(iter(curves.values()))),
        *(f"| {m} | " + " | ".join(f"{v:.2f}" for v in c) + " |" for m, c in curves.items()),
        "",
        f"References: a random walk {random:.2f}, the supervisor with epsilon's random moves {ceiling:.2f}.",
        "",
        f"## The trained H2u agent after {args.episodes} episodes",
        "",
        *_rows("acting", learned_rows),
        "",
        "![curves](sim-ddo-probe.png)",
        "",
    ]
    (out / "sim-ddo-probe.md").write_text("\n".join(lines))
    table = Table("policy", "apples/episode", "se", "steps/decision", "single moves")
    for what, e in [*fixed, *learned_rows]:
        table.add_row(what, f"{e.apples:.3f}", f"{e.se:.3f}", f"{e.steps_per_decision:.1f}", f"{e.moves_share:.0%}")
    console.print(table)


def _rows(first: str, rows: list[tuple[str, Evaluation]]) -> list[str]:
    return [
        f"| {first} | apples per episode | standard error | steps per decision | decisions that were single moves |",
        "|---|---:|---:|---:|---:|",
        *(f"| {w} | {e.apples:.3f} | {e.se:.3f} | {e.steps_per_decision:.1f} | {e.moves_share:.0%} |" for w, e in rows),
    ]


if __name__ == "__main__":
    main()
