"""`DQN.learn` on Gymnasium toys with known optima, the terminated/truncated TD targets, and the callbacks."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from rich.console import Console

from rlqopt.rl import (
    DQN,
    ActionSubset,
    Callback,
    CSVLogger,
    DQNConfig,
    EpisodeStats,
    EvalCallback,
    LinearSchedule,
    MLPConfig,
    ProgressBar,
    QNetworkSpec,
    QPolicy,
    ReplayBatch,
    Transition,
    check_candidate_env,
    configure_torch_threads,
    episode,
    evaluate,
    margin_targets,
    policy_for,
)

configure_torch_threads()


class Chain(gym.Env[np.ndarray, Any]):
    """States 0..6, start 1; left/right; -0.01 a step, +0.1 for reaching 0, +1 for reaching 6 (both terminal).

    The optimum walks right: 5 steps, return 4 * -0.01 + 1 = 0.96; the near exit pays 0.1.
    """

    N, START = 7, 1

    def __init__(self, max_steps: int = 20) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, (self.N,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.max_steps = max_steps
        self.state, self.t = self.START, 0

    def _obs(self) -> np.ndarray:
        return np.eye(self.N, dtype=np.float32)[self.state]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.state, self.t = self.START, 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.state += 1 if action == 1 else -1
        self.t += 1
        terminated = self.state in (0, self.N - 1)
        reward = 1.0 if self.state == self.N - 1 else 0.1 if self.state == 0 else -0.01
        return self._obs(), reward, terminated, not terminated and self.t >= self.max_steps, {}


EDGES = {0: [(1, 2.0), (2, 1.0), (3, 5.0)], 1: [(4, 1.0)], 2: [(1, 0.5), (4, 3.0), (3, 1.0)], 3: [(4, 1.0)], 4: []}


class ShortestPath(gym.Env[Any, Any]):
    """A weighted DAG from node 0 to node 4; each out-edge is a candidate row [one_hot(head), weight].

    A different number of candidates per node, as in join ordering. Reward -weight; the optimum is
    0 -> 2 -> 1 -> 4, return -2.5.
    """

    N = 5

    def __init__(self) -> None:
        box = spaces.Box(-np.inf, np.inf, (self.N + 1,), np.float32)
        self.observation_space = spaces.Dict(
            {"state": spaces.Box(0.0, 1.0, (self.N,), np.float32), "candidates": spaces.Sequence(box, stack=True)}
        )
        self.action_space = spaces.Discrete(3)
        self.node = 0

    def _obs(self) -> dict[str, np.ndarray]:
        rows = [np.append(np.eye(self.N)[u], w) for u, w in EDGES[self.node]]
        candidates = np.array(rows, np.float32).reshape(len(rows), self.N + 1)
        return {"state": np.eye(self.N, dtype=np.float32)[self.node], "candidates": candidates}

    def _info(self) -> dict[str, Any]:
        return {"action_mask": np.arange(3) < len(EDGES[self.node])}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self.node = 0
        return self._obs(), self._info()

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        head, weight = EDGES[self.node][action]  # an illegal row raises IndexError
        self.node = head
        return self._obs(), -weight, not EDGES[head], False, self._info()


def chain_config(**overrides: Any) -> DQNConfig:
    settings: dict[str, Any] = dict(
        gamma=0.99, learning_rate=3e-3, batch_size=32, tau=0.05, target_update_interval=1, learning_starts=100,
        train_freq=2, exploration=LinearSchedule(1.0, 0.05, 800),
    )  # fmt: skip
    return DQNConfig(**{**settings, **overrides})


def test_learn_solves_the_chain_to_its_optimum() -> None:
    env = Chain()
    check_env(env, skip_render_check=True)
    algo = DQN(policy_for(env, MLPConfig(hidden=(32, 32)), seed=0), chain_config())
    algo.learn(env, 1500, seed=0)
    (best,) = evaluate(Chain(), algo.policy, 1, seed=0)
    assert (best.episode_return, best.length, best.terminated) == (pytest.approx(0.96), 5, True)


def test_learn_finds_the_shortest_path_over_variable_candidate_sets() -> None:
    env = ShortestPath()
    check_candidate_env(env)
    config = chain_config(gamma=1.0)
    algo = DQN(policy_for(env, MLPConfig(hidden=(32, 32)), seed=0), config)
    algo.learn(env, 1500, seed=0)
    (best,) = evaluate(ShortestPath(), algo.policy, 1)
    assert (best.episode_return, best.length) == (pytest.approx(-2.5), 3)
    q = algo.policy.q_values(torch.eye(5)[0], torch.from_numpy(env.reset()[0]["candidates"]))
    assert q.numpy() == pytest.approx([-3.0, -2.5, -6.0], abs=0.15)  # Q*(0, e) = -(w(e) + dist(head))


def test_check_candidate_env_rejects_an_env_whose_seeded_reset_is_not_reproducible() -> None:
    class Unseeded(ShortestPath):
        resets = 0

        def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
            super().reset(seed=seed)
            self.resets += 1
            self.node = 1 + self.resets % 2  # another start on every reset, whatever the seed
            return self._obs(), self._info()

    with pytest.raises(AssertionError):
        check_candidate_env(Unseeded())


@pytest.mark.parametrize("double", [True, False])
def test_td_target_bootstraps_on_truncation_and_not_on_termination(double: bool) -> None:
    spec = QNetworkSpec(2, 2, MLPConfig(hidden=(8,)))
    policy = QPolicy(spec, seed=3)
    with torch.no_grad():  # the target and online nets differ, so double DQN's selection is visible
        list(policy.q_net_target.parameters())[-1].add_(0.7)
    algo = DQN(policy, DQNConfig(gamma=0.9, double=double))
    nxt = torch.tensor([[1.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 1.0]])  # one next state, two candidates
    batch = ReplayBatch(
        state_actions=torch.zeros(2, 4),
        rewards=torch.tensor([0.5, 0.5]),
        terminated=torch.tensor([1.0, 0.0]),  # row 0 terminated; row 1 truncated (or simply not over)
        next_state_actions=torch.cat([nxt, nxt]),
        next_owner=torch.tensor([0, 0, 1, 1]),
    )
    with torch.no_grad():
        selector = policy.q_net(nxt) if double else policy.q_net_target(nxt)
        bootstrap = float(policy.q_net_target(nxt)[int(selector.argmax())])
    y = algo.td_targets(batch)
    assert float(y[0]) == pytest.approx(0.5)
    assert float(y[1]) == pytest.approx(0.5 + 0.9 * bootstrap)
    assert bootstrap != pytest.approx(0.0, abs=1e-3)


class Recorder(Callback):
    def __init__(self) -> None:
        self.started: int | None = None
        self.steps: list[tuple[int, Transition]] = []
        self.episodes: list[EpisodeStats] = []
        self.ended = False

    def on_start(self, algo: DQN, total_steps: int) -> None:
        self.started = total_steps

    def on_step(self, step: int, transition: Transition, epsilon: float) -> bool:
        self.steps.append((step, transition))
        return True

    def on_episode(self, stats: EpisodeStats) -> None:
        self.episodes.append(stats)

    def on_end(self) -> None:
        self.ended = True


def test_learn_stores_truncated_steps_as_bootstrapping_and_terminal_ones_as_not() -> None:
    env = Chain(max_steps=4)  # short enough that random walks are often cut off
    algo = DQN(policy_for(env, seed=0), chain_config(learning_starts=10_000))  # collect only
    recorder = Recorder()
    algo.learn(env, 300, recorder, seed=1)
    assert algo.buffer is not None
    batch = algo.buffer.gather(np.arange(len(algo.buffer)))
    counts = np.bincount(batch.next_owner.numpy(), minlength=len(algo.buffer))
    kinds = {(t.terminated, t.truncated) for _, t in recorder.steps}
    assert {(True, False), (False, True), (False, False)} <= kinds
    for i, (_, t) in enumerate(recorder.steps):
        assert float(batch.terminated[i]) == float(t.terminated)
        assert counts[i] == (0 if t.terminated else 2)  # a truncated step keeps its next state's two actions


def test_callbacks_receive_episode_statistics(tmp_path: Path) -> None:
    env = Chain()
    recorder, log = Recorder(), CSVLogger(tmp_path / "episodes.csv")
    out = io.StringIO()
    bar = ProgressBar(console=Console(file=out, force_terminal=False, width=100))
    evaluation = EvalCallback(Chain(), every=100, episodes=2, initial=True)
    algo = DQN(policy_for(env, seed=0), chain_config())
    algo.learn(env, 400, [recorder, log, bar, evaluation], seed=0)
    assert recorder.started == 400 and recorder.ended and [s for s, _ in recorder.steps] == list(range(1, 401))
    assert recorder.episodes, "no episode finished in 400 steps"
    rewards, length, at = 0.0, 0, 0  # rebuild each episode's statistics from the transitions
    for stats in recorder.episodes:
        while True:
            step, t = recorder.steps[at]
            at, rewards, length = at + 1, rewards + t.reward, length + 1
            if t.done:
                break
        assert (stats.step, stats.length, stats.terminated) == (step, length, t.terminated)
        assert stats.episode_return == pytest.approx(rewards)
        rewards, length = 0.0, 0
    assert [s.episode for s in recorder.episodes] == list(range(len(recorder.episodes)))
    for stats in recorder.episodes:  # updates run at steps > learning_starts (100) divisible by train_freq (2)
        updated = any(n > 100 and n % 2 == 0 for n in range(stats.step - stats.length + 1, stats.step + 1))
        assert np.isnan(stats.loss) != updated, stats
    with (tmp_path / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [s.step for s in recorder.episodes]
    assert [float(r["episode_return"]) for r in rows] == pytest.approx([s.episode_return for s in recorder.episodes])
    assert "400/400" in out.getvalue()
    assert [e.step for e in evaluation.history] == [0, 100, 200, 300, 400]  # initial: once before training
    assert all(len(e.returns) == 2 for e in evaluation.history)
    seconds = [e.seconds for e in evaluation.history]
    assert seconds[0] >= 0 and seconds == sorted(seconds)


def test_eval_callback_stops_training_at_its_threshold() -> None:
    env = Chain()
    stop = EvalCallback(Chain(), every=200, episodes=1, stop_at=0.95)
    algo = DQN(policy_for(env, MLPConfig(hidden=(32, 32)), seed=0), chain_config())
    algo.learn(env, 5000, stop, seed=0)
    assert stop.history[-1].mean_return >= 0.95
    assert algo.num_steps == stop.history[-1].step < 5000


def test_eval_callback_keeps_the_best_weights() -> None:
    env = Chain()
    keep = EvalCallback(Chain(), every=50, episodes=1, initial=True, keep_best=True)
    algo = DQN(policy_for(env, MLPConfig(hidden=(32, 32)), seed=0), chain_config())
    algo.learn(env, 600, keep, seed=0)
    returns = [e.mean_return for e in keep.history]
    assert keep.best is not None and keep.best.mean_return == max(returns) and keep.best_weights is not None
    assert min(returns) < max(returns)  # the curve moved, so which weights were kept matters
    algo.policy.q_net.load_state_dict(keep.best_weights)
    (again,) = evaluate(Chain(), algo.policy, 1, seed=0)
    assert again.episode_return == pytest.approx(max(returns))


def test_learn_is_deterministic_for_a_seed() -> None:
    def weights(seed: int) -> list[torch.Tensor]:
        env = Chain()
        algo = DQN(policy_for(env, seed=0), chain_config(learning_starts=50))
        algo.learn(env, 200, seed=seed)
        return [p.detach().clone() for p in algo.policy.q_net.parameters()]

    a, b, c = weights(0), weights(0), weights(1)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(a, c, strict=True))


def test_learn_refuses_a_cost_policy_and_a_misshapen_network() -> None:
    env = Chain()
    with pytest.raises(ValueError, match="sense='max'"):
        DQN(QPolicy(QNetworkSpec(7, 2), sense="min")).learn(env, 10)
    with pytest.raises(ValueError, match="dims"):
        DQN(QPolicy(QNetworkSpec(6, 2))).learn(env, 10)


class Pick(gym.Env[np.ndarray, Any]):
    """A one-step bandit: action a pays VALUES[a]; the env's own mask forbids the last action."""

    VALUES = (0.1, 1.0, 0.3, 0.5)

    def __init__(self) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Discrete(4)
        self.taken: list[int] = []

    def _info(self) -> dict[str, Any]:
        return {"action_mask": np.array([True, True, True, False])}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.ones(1, np.float32), self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.taken.append(int(action))
        return np.ones(1, np.float32), self.VALUES[action], True, False, self._info()


def test_action_subset_restricts_what_learn_explores_and_picks() -> None:
    inner = Pick()
    env = ActionSubset(inner, [0, 2, 3])  # hides the best action (1); the env's own mask hides 3
    config = chain_config(gamma=0.0, learning_starts=20, exploration=LinearSchedule(1.0, 0.05, 150))
    algo = DQN(policy_for(env, MLPConfig(hidden=(16,)), seed=0), config)
    algo.learn(env, 300, seed=0)
    assert set(inner.taken) == {0, 2}  # explored only the subset's legal actions, both of them
    (best,) = evaluate(env, algo.policy, 1)
    assert best.episode_return == pytest.approx(0.3)
    with pytest.raises(ValueError, match="not all in"):
        ActionSubset(Pick(), [0, 4])


def walker(direction: int) -> Any:
    return lambda c: int(np.flatnonzero(c.actions == direction)[0])


def test_margin_targets_value_the_demonstrated_row_by_its_return_to_go() -> None:
    (demo,) = [episode(Chain(), walker(1), seed=0)]  # right from 1: four steps of -0.01, then +1
    targets = margin_targets([demo], gamma=0.9, margin=0.2)
    batch = targets.gather(np.arange(len(targets)))
    assert len(targets) == 2 * len(demo) == 10 and float(batch.terminated.min()) == 1.0
    rewards = [-0.01, -0.01, -0.01, -0.01, 1.0]
    to_go = [sum(r * 0.9 ** (k - n) for k, r in enumerate(rewards) if k >= n) for n in range(5)]
    for slot, expected in enumerate(reversed(to_go)):  # the buffer holds the episode backwards
        demonstrated = 2 * slot + 1  # row 1 (right) of each state; row 0 (left) is margin worse
        assert float(batch.rewards[demonstrated]) == pytest.approx(expected, abs=1e-6)
        assert float(batch.rewards[demonstrated - 1]) == pytest.approx(expected - 0.2, abs=1e-6)


@pytest.mark.parametrize(("direction", "expected"), [(1, 0.96), (0, 0.1)])
def test_pretraining_on_a_demonstrator_reproduces_it_and_learn_fine_tunes_from_a_prefilled_buffer(
    direction: int, expected: float
) -> None:
    demos = [episode(Chain(), walker(direction), seed=0) for _ in range(2)]
    targets = margin_targets(demos, gamma=0.99, margin=0.1)
    policy = policy_for(Chain(), MLPConfig(hidden=(32, 32)), seed=0)
    DQN(policy, chain_config()).train(targets, 400, np.random.default_rng(0))
    (greedy,) = evaluate(Chain(), policy, 1)
    assert greedy.episode_return == pytest.approx(expected)  # the demonstrator's return, optimal or not
    algo = DQN(policy, chain_config(learning_starts=0, train_freq=2, exploration=LinearSchedule(0.0, 0.0, 1)))
    for t in (t for demo in demos for t in demo):
        algo.remember(t)
    algo.learn(Chain(), 40, seed=0, demonstrations=targets)
    assert algo.buffer is not None and len(algo.buffer) == sum(map(len, demos)) + 40
    assert algo.updates == 2 * (40 // 2)  # no learning_starts wait; every phase one replay + one demo update
    (after,) = evaluate(Chain(), algo.policy, 1)
    assert after.episode_return == pytest.approx(expected)  # the margins held the prior through fine-tuning
    with pytest.raises(ValueError, match="demonstrations hold"):
        DQN(policy_for(Chain(), seed=0)).learn(Chain(), 1, demonstrations=margin_targets(
            [episode(Pick(), lambda c: 0, seed=0)], 0.9, 0.1))  # fmt: skip


def test_eval_callback_min_improvement_keeps_the_earlier_point_unless_clearly_beaten(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import rlqopt.rl.callbacks as callbacks_module

    scripted = iter([-10.0, -9.9, -9.5, -8.0, -7.9] * 2)  # the mean returns of five evaluations, per callback

    def fake_evaluate(env: object, policy: object, episodes: int, seed: object) -> list[EpisodeStats]:
        return [EpisodeStats(0, 1, next(scripted), 1, True)]

    monkeypatch.setattr(callbacks_module, "evaluate", fake_evaluate)
    algo = DQN(policy_for(Chain(), seed=0), chain_config())
    kept = {}
    for m in (0.1, 0.0):
        cb = EvalCallback(Chain(), every=1, episodes=1, keep_best=True, min_improvement=m)
        cb.on_start(algo, 5)
        for step in range(1, 6):
            cb.on_step(step, None, 0.0)  # type: ignore[arg-type]
        assert cb.best is not None and cb.best_weights is not None
        kept[m] = cb.best.step
    assert kept[0.0] == 5  # the highest return
    assert kept[0.1] == 4  # -9.9 and -9.5 are within 10% of -10, -7.9 within 10% of -8
    with pytest.raises(ValueError, match="min_improvement"):
        EvalCallback(Chain(), every=1, min_improvement=-0.1)
