"""The six tensioning methods by name, each prepared for one contour: what the CLI and the bench run.

Preparing is where a method spends its tuning: the fixed policy's random search, the DQNs' training
(on their own seeds, never the evaluation sheets'). Evaluation then runs the prepared policy on fresh
sheets, every method on the same ones.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from rlqopt.sim.cloth.env import ClothConfig
from rlqopt.sim.cloth.learning import Greedy, LearnConfig, Learned, train
from rlqopt.sim.cloth.policies import Analytic, Centroid, Hold, Policy, search_fixed

METHODS = ("none", "fixed", "centroid", "analytic", "dqn", "dqn-analytic")
TUNING_SEED = 100_000  # the fixed policy's search sheet, apart from every evaluation seed


@dataclass(frozen=True)
class Prepared:
    method: str
    config: ClothConfig  # the environment it runs in (no arms for "none", the searched pinches for "fixed")
    policy: Policy
    learned: Learned | None = None


def prepare(
    method: str, config: ClothConfig, seed: int = 0, learn: LearnConfig | None = None, fixed_candidates: int = 8
) -> Prepared:
    if method == "none":
        return Prepared(method, replace(config, arms=0, pinches=None), Hold())
    if method == "fixed":
        choice = search_fixed(config, fixed_candidates, seed, TUNING_SEED)
        return Prepared(method, choice.config, choice.policy)
    if method == "centroid":
        return Prepared(method, config, Centroid(gain=0.01))
    if method == "analytic":
        return Prepared(method, config, Analytic())
    if method in ("dqn", "dqn-analytic"):
        learned = train(config, learn or LearnConfig(), seed, init_from_analytic=method == "dqn-analytic")
        return Prepared(method, config, Greedy(learned.policy, config.arms), learned)
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
