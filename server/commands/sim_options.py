"""`rlqopt sim ddo` and `rlqopt sim swirl`: one seeded run of the robot-learning simulations of `sim/`.

Each prints a small table; the multi-trial figures with confidence intervals are `python -m rlqopt.bench.sim_ddo`
and `python -m rlqopt.bench.sim_swirl`. (`server/cli.py` adds both to the `rlqopt sim` group of `sim.py`,
beside `rlqopt sim cloth`.)
"""

from __future__ import annotations

from dataclasses import replace
from enum import StrEnum
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

console = Console()


class OptionsMethod(StrEnum):
    A = "A"
    H1u = "H1u"
    H2u = "H2u"
    H1s = "H1s"
    H2s = "H2s"


class SwirlTask(StrEnum):
    parking = "parking"
    acrobot = "acrobot"


class SwirlMethod(StrEnum):
    swirl = "swirl"
    q = "q"
    bc = "bc"


def ddo(
    method: Annotated[
        OptionsMethod,
        typer.Option(
            help="A: atomic actions; H1/H2: one or two levels of options, u: uniform meta-control, s: MLP meta-control."
        ),
    ] = OptionsMethod.H2u,
    episodes: Annotated[int, typer.Option(help="DQN episodes.")] = 200,
    explore_episodes: Annotated[int, typer.Option(help="Episodes over which epsilon falls from 1 to 0.2.")] = 0,
    horizon: Annotated[int, typer.Option(help="Steps per episode.")] = 50,
    demonstrations: Annotated[int, typer.Option(help="Supervisor trajectories for DDO.")] = 50,
    length: Annotated[int, typer.Option(help="Steps per supervisor trajectory.")] = 1000,
    iterations: Annotated[int, typer.Option(help="DDO E-steps.")] = 8,
    block: Annotated[int, typer.Option(help="Episodes per printed row.")] = 50,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Four Rooms: DDO options from the value-iteration supervisor, then DQN with those options."""
    import gymnasium as gym

    from rlqopt.sim.options.ddo import DDOConfig
    from rlqopt.sim.options.dqn_options import OptionsDQNConfig, learn
    from rlqopt.sim.options.experiment import TrialConfig, discover
    from rlqopt.sim.options.fourrooms import FourRoomsEnv, Supervisor, coordinate_features, demonstrate, q_features
    from rlqopt.sim.options.hierarchy import OptionsWrapper

    cfg = TrialConfig(horizon=horizon, demonstrations=demonstrations, demonstration_length=length,
                      ddo=replace(DDOConfig(), iterations=iterations))  # fmt: skip
    env: gym.Env[Any, Any] = FourRoomsEnv(horizon)
    if method != OptionsMethod.A:
        console.print(f"DDO on {demonstrations} supervisor trajectories of {length} steps ...")
        data = demonstrate(Supervisor.solve(), demonstrations, length, seed=seed * 1000)
        hierarchy = discover(data.observations, data.actions, cfg, seed)[method.value]
        env = OptionsWrapper(env, hierarchy, coordinate_features, cfg.dqn.gamma, cfg.max_option_duration, seed)
    console.print(f"DQN ({method.value}) for {episodes} episodes ...")
    dqn = replace(OptionsDQNConfig(), episodes=episodes, explore_episodes=explore_episodes)
    returns = learn(env, q_features, dqn, seed).returns
    table = Table("episodes", f"mean reward per {horizon}-step episode")
    for start in range(0, len(returns), block):
        table.add_row(
            f"{start + 1}-{min(start + block, len(returns))}", f"{np.mean(returns[start : start + block]):.3f}"
        )
    console.print(table)


def swirl(
    task: Annotated[SwirlTask, typer.Option()] = SwirlTask.parking,
    method: Annotated[
        SwirlMethod, typer.Option(help="swirl, q (sparse Q-learning) or bc (SVM cloning).")
    ] = SwirlMethod.swirl,
    demonstrations: Annotated[int, typer.Option(help="Expert demonstrations (swirl, bc).")] = 5,
    rollouts: Annotated[int, typer.Option(help="Q-learning episodes (swirl, q).")] = 500,
    eval_every: Annotated[int, typer.Option(help="Rollouts between greedy evaluations.")] = 100,
    eval_episodes: Annotated[int, typer.Option(help="Fresh starts per evaluation.")] = 10,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Parallel parking or acrobot: SWIRL (TSC segments, a reward per segment), or a baseline."""
    from rlqopt.sim.swirl.experiment import TASKS, bc_score, q_curve, swirl_model
    from rlqopt.sim.swirl.tsc import TSCConfig

    spec = TASKS[task.value]
    if method == SwirlMethod.bc:
        score = bc_score(spec, spec.demonstrate(demonstrations, seed * 1000), eval_episodes, seed)
        console.print(f"BC with {demonstrations} demonstrations: success {score.success:.2f}, {score.steps:.0f} steps")
        return
    reward, cloned = None, None
    if method == SwirlMethod.swirl:
        reward, cloned = swirl_model(spec, spec.demonstrate(demonstrations, seed * 1000), TSCConfig(seed=seed))
        console.print(f"TSC: {reward.n_segments} segments")
    curve = q_curve(spec, reward, cloned, rollouts, eval_every, eval_episodes, seed)
    table = Table("rollouts", "success", "mean steps")
    for r, s, n in zip(curve.rollouts, curve.success, curve.steps, strict=True):
        table.add_row(str(r), f"{s:.2f}", f"{n:.0f}")
    console.print(table)
