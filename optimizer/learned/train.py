"""Training DQ: regress Q on sampled tuples, then refine on the states the trained planner itself reaches."""

from __future__ import annotations

import copy
import zlib
from collections.abc import Callable, Iterable
from dataclasses import replace

import numpy as np
import torch

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.featurize import Featurizer
from rlqopt.optimizer.learned.model import LearnedModel, TrainConfig
from rlqopt.optimizer.learned.sampling import Guide, QuerySamples, q_targets, sample
from rlqopt.optimizer.threads import configure_threads
from rlqopt.rl import DQN, DQNConfig, MLPConfig, QNetworkSpec, QPolicy, ReplayBuffer, seeded


def fit(
    samples: Iterable[QuerySamples],
    featurizer: Featurizer,
    cost_model: CostModel,
    config: TrainConfig,
    on_update: Callable[[int, float], None] | None = None,
    init: QPolicy | None = None,
    updates: int | None = None,
) -> LearnedModel:
    """Regress Q on the tuples of ``samples`` (Huber loss on terminal targets through the rl core).

    With ``init``, training continues from a copy of that policy's weights (a refinement round)
    for ``updates`` steps (default ``config.updates``); ``init`` itself is left as it was.
    """
    configure_threads()
    data = list(samples)
    n_tuples = sum(s.n_tuples for s in data)
    if n_tuples == 0:
        raise ValueError("no training tuples: every training query has a single relation")
    spec = QNetworkSpec(featurizer.state_dim, featurizer.action_dim, MLPConfig(hidden=config.hidden))
    rng = seeded(config.seed)
    policy = copy.deepcopy(init) if init is not None else QPolicy(spec, sense="min", seed=config.seed)
    buffer = ReplayBuffer(capacity=n_tuples, feature_dim=spec.input_dim)
    for query in data:
        targets = iter(q_targets(query, config.gamma, config.normalization))
        for step in query.steps:
            for row in step.candidates:
                buffer.add(np.concatenate([step.state, row]), float(next(targets)), terminated=True)
    # Terminal transitions: the DP label is the whole target, so gamma enters through q_targets, not the TD step.
    algo = DQN(policy, DQNConfig(gamma=0.0, learning_rate=config.learning_rate, batch_size=config.batch_size))
    losses = algo.train(buffer, config.updates if updates is None else updates, rng, on_update)
    tail = losses[-max(1, len(losses) // 20) :]
    metrics = {"train_queries": len(data), "train_tuples": n_tuples, "final_loss": float(np.mean(tail))}
    return LearnedModel(policy, featurizer, cost_model, config, metrics)


def policy_guide(policy: QPolicy) -> Guide:
    """The greedy choice of ``policy`` as a `sample` guide."""

    def guide(state: np.ndarray, candidates: np.ndarray) -> int:
        return policy.best_index(policy.q_values(torch.from_numpy(state), torch.from_numpy(candidates)))

    return guide


def refine(
    learned: LearnedModel,
    samples: dict[str, QuerySamples],
    contexts: dict[str, PlanningContext],
    on_query: Callable[[str], None] | None = None,
    on_update: Callable[[int, float], None] | None = None,
) -> tuple[LearnedModel, dict[str, QuerySamples]]:
    """``config.refine_rounds`` rounds of: plan every training query with the current model, label each
    state it reaches that sampling never visited (J + V_ld for all candidates), continue training on the union.

    DP-guided walks only show states near the optimal path; a learned planner's first mistake takes it
    elsewhere, where it had no data. These rounds (DAgger-style) put its own states into the training set.
    """
    config = learned.config
    for round_ in range(config.refine_rounds):
        guide = policy_guide(learned.policy)
        merged = {}
        for name, ctx in contexts.items():
            rng = np.random.default_rng([config.seed, round_ + 1, zlib.crc32(name.encode())])
            extra = sample(
                name, ctx, learned.cost_model, learned.featurizer, 0.0, rng, 1, guide, completion=config.completion
            )
            known = {step.vertices for step in samples[name].steps}
            new_steps = tuple(step for step in extra.steps if step.vertices not in known)
            merged[name] = replace(samples[name], steps=samples[name].steps + new_steps)
            if on_query is not None:
                on_query(name)
        samples = {**samples, **merged}
        learned = fit(
            [samples[n] for n in contexts], learned.featurizer, learned.cost_model, config, on_update,
            init=learned.policy, updates=config.updates // 2,
        )  # fmt: skip
        learned.metrics["refine_rounds"] = round_ + 1
    return learned, samples


def fit_and_refine(
    samples: dict[str, QuerySamples],
    contexts: dict[str, PlanningContext],
    featurizer: Featurizer,
    cost_model: CostModel,
    config: TrainConfig,
    on_step: Callable[..., None] | None = None,
) -> tuple[LearnedModel, dict[str, QuerySamples]]:
    """Cost-model training on the queries of ``contexts``: `fit` on their samples, then `refine`.

    The one pre-training both the server's pipeline and the benchmarks run, so a benchmark measures the
    model a user gets. ``on_step`` is called per update and per refined query (`training_steps` of them).
    """
    learned = fit([samples[n] for n in contexts], featurizer, cost_model, config, on_step)
    return refine(learned, samples, contexts, on_step, on_step)


def training_steps(config: TrainConfig, queries: int) -> int:
    """How many times `fit_and_refine` calls ``on_step`` on ``queries`` queries (a progress bar's total)."""
    return config.updates + (queries + config.updates // 2) * config.refine_rounds
