"""`rlqopt sim cloth`: one tensioning method on one contour, against no tension on the same sheets."""

from __future__ import annotations

from typing import Annotated

import numpy as np
import typer
from rich.console import Console

app = typer.Typer(help="Companion simulations on the shared DQN core (docs/sim.md).", no_args_is_help=True)
console = Console()


@app.command("cloth")
def cloth(
    contour: Annotated[int, typer.Option(help="Contour 1-17 (docs/sim.md draws them).")] = 2,
    method: Annotated[str, typer.Option(help="none, fixed, centroid, analytic, dqn or dqn-analytic.")] = "analytic",
    trials: Annotated[int, typer.Option(help="Evaluation sheets (seeds 0..N-1).")] = 3,
    arms: Annotated[int, typer.Option(help="Tensioning arms (1-4).")] = 1,
    episodes: Annotated[
        int | None, typer.Option(help="DQN methods: training episodes (default: the learner's own, LearnConfig).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the fixed policy's search and of DQN training.")] = 0,
) -> None:
    """Prepare METHOD for the contour (search or train it), cut TRIALS sheets, print the errors."""
    from rlqopt.sim.cloth.env import ClothConfig, ClothEnv
    from rlqopt.sim.cloth.learning import LearnConfig
    from rlqopt.sim.cloth.methods import METHODS, prepare
    from rlqopt.sim.cloth.policies import run_episode

    if method not in METHODS:
        raise typer.BadParameter(f"choose one of {', '.join(METHODS)}", param_hint="--method")
    try:
        config = ClothConfig(contour=contour, arms=arms)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    names = [method] if method == "none" else [method, "none"]
    errors = {}
    for name in names:
        prepared = prepare(name, config, seed, LearnConfig() if episodes is None else LearnConfig(episodes=episodes))
        env = ClothEnv(prepared.config)
        errors[name] = [run_episode(env, prepared.policy, s).error for s in range(trials)]
        console.print(f"{name}: symmetric difference {np.mean(errors[name]):.1f} mm^2 over {trials} sheets "
                      f"({', '.join(f'{e:.1f}' for e in errors[name])})")  # fmt: skip
    if method != "none":
        gain = 100.0 * (1.0 - np.mean(errors[method]) / np.mean(errors["none"]))
        console.print(f"{method} improves on no tension by {gain:.1f}% (contour {contour}, {arms} arm(s))")
