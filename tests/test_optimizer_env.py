# ruff: noqa: F811  (the fixtures imported from test_learned_dq are parameters here)
"""The join-order env (`optimizer.env`): Gymnasium's API, and the optimizer's plans, costs and features through it.

The JOB setup and the trained model are `tests/test_learned_dq.py`'s fixtures.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rlqopt.optimizer.context import PlanningContext
from rlqopt.optimizer.cost_models import get_cost_model, plan_cost
from rlqopt.optimizer.enumerators import enumerate_plan
from rlqopt.optimizer.env import JoinOrderEnv, Pair, block_inputs, encode, legal_pairs
from rlqopt.optimizer.latency import pairs_of
from rlqopt.optimizer.learned import LearnedModel, LearnedPlanner, query_graph
from rlqopt.rl import (
    DQN,
    Callback,
    Choice,
    DQNConfig,
    EpisodeStats,
    LinearSchedule,
    MLPConfig,
    Transition,
    check_candidate_env,
    episode,
    greedy_chooser,
)
from rlqopt.rl import policy_for as rl_policy_for
from tests.test_learned_dq import JobSetup, job, trained  # noqa: F401  (fixtures)

TWO = "SELECT t.title FROM title t, movie_companies mc WHERE t.id = mc.movie_id AND mc.note LIKE '%(co-production)%'"
SMALL = ["3a", "5a"]  # 4 and 5 relations


def _env(job: JobSetup, names: list[str], cost_model: str = "cm1", **kw: object) -> JoinOrderEnv:
    return JoinOrderEnv({n: job.contexts[n] for n in names}, get_cost_model(cost_model), job.featurizer, **kw)  # type: ignore[arg-type]


def test_a_two_relation_query_passes_gymnasiums_check_env(job: JobSetup) -> None:
    """With two relations every action of Discrete(2) is legal, so check_env's random actions are too."""
    estimator = job.contexts["1a"].estimator
    ctx = PlanningContext(query_graph(TWO, "postgres", estimator.catalog.columns), estimator)
    env = JoinOrderEnv({"two": ctx}, get_cost_model("cm1"), job.featurizer)
    assert env.max_candidates == 2
    check_env(env, skip_render_check=True)


def test_larger_queries_pass_the_api_checks_on_legal_actions(job: JobSetup) -> None:
    """check_env steps on action_space.sample(), illegal once a state has fewer pairs than K_max; the same
    checks on legal actions (`rl.check_candidate_env`), over a multi-query env whose reset draws the query."""
    env = _env(job, ["1a", "13a", "29a"])
    check_candidate_env(env, seed=3, episodes=3)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["action_mask"].sum() == len(info["pairs"]) == len(obs["candidates"])
    with pytest.raises(ValueError, match="legal"):
        env.step(len(info["pairs"]))


@pytest.mark.parametrize("cost_model", ["cm1", "cm2", "cm3"])
def test_replaying_the_enumerators_plans_through_the_env_gives_the_same_plan_and_cost(
    job: JobSetup, cost_model: str
) -> None:
    cm = get_cost_model(cost_model)
    names = ["1a", "8a", "13a", "17a", "22a", "29a", "33c"]
    env = _env(job, names, cost_model)
    for name in names:
        for enumerator in ("dpccp", "goo", "left_deep"):
            plan = enumerate_plan(enumerator, job.contexts[name], cm).plan
            moves = iter(pairs_of(plan))

            def replay(c: Choice, moves: Iterator[Pair] = moves) -> int:
                return int(c.info["pairs"].index(next(moves)))

            walk = episode(env, replay, options={"query": name})
            assert walk[-1].terminated and walk[-1].info["plan"] == plan, (name, enumerator)
            assert -sum(t.reward for t in walk) == pytest.approx(plan_cost(plan, cm, job.contexts[name]), rel=1e-9)


def test_the_envs_rows_are_the_planners_featurisation(job: JobSetup) -> None:
    """Row k of obs["candidates"] is `Featurizer.candidates` of pair k of `legal_pairs`, with every block on."""
    from rlqopt.optimizer.featurize import Featurizer

    featurizer = Featurizer(job.schema, job.featurizer.max_predicates, physical_block=True, index_block=True,
                            cardinality_block=True)  # fmt: skip
    cm, ctx = get_cost_model("cm1"), job.contexts["13a"]
    env = JoinOrderEnv({"13a": ctx}, cm, featurizer)
    enc = encode(featurizer, ctx)

    def check(c: Choice) -> int:
        pairs = legal_pairs(ctx.graph, c.info["vertices"])
        assert c.info["pairs"] == pairs
        assert np.array_equal(
            c.candidates, featurizer.candidates(enc, pairs, *block_inputs(featurizer, ctx, cm, pairs))
        )
        assert np.array_equal(c.state, enc.state)
        return len(pairs) - 1

    assert len(episode(env, check, seed=0)) == ctx.graph.n - 1


def test_a_greedy_rollout_in_the_env_is_the_learned_planners_greedy_plan(job: JobSetup, trained: LearnedModel) -> None:
    """The greedy planner (numpy scoring, Q reused for pairs that survive a contraction) against the policy's
    greedy rollout in the env (a full torch rescoring of every legal pair at every step), on every JOB query."""
    planner = LearnedPlanner(trained, beam_width=1, dp_threshold=0, dp_finish=1, greedy_threshold=0)
    env = JoinOrderEnv(job.contexts, trained.cost_model, trained.featurizer)
    for name, ctx in job.contexts.items():
        walk = episode(env, greedy_chooser(trained.policy), options={"query": name})
        assert walk[-1].info["plan"] == planner.plan(ctx).plan, name


def test_dqn_learns_online_through_the_env_with_returns_equal_to_minus_the_plan_costs(job: JobSetup) -> None:
    """`rl.DQN.learn` end to end on the env (reward -J / the query's optimum): every episode it reports is one
    plan, n - 1 joins long, terminated, and its return is minus that plan's cost over the optimum (<= -1).
    How well online TD learns join ordering is not asserted: docs/rl.md says what 1000 steps reached."""
    cm = get_cost_model("cm1")
    optimum = {n: enumerate_plan("dpccp", job.contexts[n], cm).cost for n in SMALL}
    env = _env(job, SMALL, reward_scale=optimum)
    config = DQNConfig(
        gamma=1.0, batch_size=32, learning_starts=50, train_freq=2, exploration=LinearSchedule(1.0, 0.1, 100)
    )
    episodes: list[tuple[EpisodeStats, dict]] = []

    class Plans(Callback):
        def on_step(self, step: int, transition: Transition, epsilon: float) -> bool:
            self.last = transition.info
            return True

        def on_episode(self, stats: EpisodeStats) -> None:
            episodes.append((stats, self.last))

    algo = DQN(rl_policy_for(env, MLPConfig(hidden=(32,)), seed=0), config).learn(env, 200, [Plans()], seed=0)
    assert algo.updates > 0 and len(episodes) >= 200 // 5
    for stats, info in episodes:
        ctx = job.contexts[info["query"]]
        assert stats.terminated and stats.length == ctx.graph.n - 1
        assert stats.episode_return == pytest.approx(-plan_cost(info["plan"], cm, ctx) / optimum[info["query"]])
        assert stats.episode_return <= -1.0 + 1e-9
    assert {info["query"] for _, info in episodes} == set(SMALL)  # reset draws the queries from its generator
