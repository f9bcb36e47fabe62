"""The DQN core on toy MDPs whose optimal Q is known exactly (value iteration / shortest paths)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from rlqopt.rl import (
    DQN,
    DQNConfig,
    LinearSchedule,
    MLPConfig,
    QNetworkSpec,
    QPolicy,
    ReplayBuffer,
    SchemaMismatchError,
    configure_torch_threads,
    load_policy,
    one_hot_actions,
    pair_features,
    save_policy,
    seeded,
    segment_best,
)

configure_torch_threads()

# --- a fixed-action chain: states 0..N-1, actions left/right, reward 1 for stepping into the goal ---
N_CHAIN, GAMMA = 6, 0.9
GOAL = N_CHAIN - 1


def chain_step(state: int, action: int) -> tuple[int, float, bool]:
    nxt = max(0, state - 1) if action == 0 else state + 1
    return nxt, (1.0 if nxt == GOAL else 0.0), nxt == GOAL


def chain_q_star() -> np.ndarray:
    """Q* of the chain by value iteration."""
    q = np.zeros((GOAL, 2))
    for _ in range(500):
        v = np.append(q.max(axis=1), 0.0)  # the goal is terminal, worth 0
        q = np.array(
            [[r + GAMMA * v[s2] * (not d) for s2, r, d in (chain_step(s, a) for a in (0, 1))] for s in range(GOAL)]
        )
    return q


def one_hot(i: int, n: int) -> torch.Tensor:
    return torch.nn.functional.one_hot(torch.tensor(i), n).float()


ACTIONS = one_hot_actions(2)


def chain_pairs(state: int) -> np.ndarray:
    return pair_features(one_hot(state, N_CHAIN), ACTIONS).numpy()


def chain_agent(seed: int) -> tuple[QPolicy, DQN]:
    spec = QNetworkSpec(state_dim=N_CHAIN, action_dim=2, mlp=MLPConfig(hidden=(64, 64)))
    policy = QPolicy(spec, sense="max", seed=seed)
    return policy, DQN(policy, DQNConfig(gamma=GAMMA, learning_rate=3e-3, batch_size=32, target_update_interval=50))


def learned_chain_q(policy: QPolicy) -> np.ndarray:
    return np.stack([policy.q_values(one_hot(s, N_CHAIN), ACTIONS).numpy() for s in range(GOAL)])


def test_chain_q_matches_value_iteration_from_online_epsilon_greedy_episodes() -> None:
    rng = seeded(0)
    policy, algo = chain_agent(seed=0)
    buffer = ReplayBuffer(capacity=5000, feature_dim=N_CHAIN + 2)
    epsilon = LinearSchedule(start=1.0, end=0.2, duration=1500)
    step = 0
    while step < 3000:
        state, done, t = int(rng.integers(GOAL)), False, 0
        while not done and t < 30:
            action = policy.act(one_hot(state, N_CHAIN), ACTIONS, epsilon(step), rng)
            nxt, reward, done = chain_step(state, action)
            buffer.add(chain_pairs(state)[action], reward, done, None if done else chain_pairs(nxt))
            state, t, step = nxt, t + 1, step + 1
            if len(buffer) >= 64:
                algo.update(buffer.sample(32, rng))
    algo.train(buffer, 2000, rng)
    q_star, q = chain_q_star(), learned_chain_q(policy)
    assert np.abs(q - q_star).max() < 0.05, f"learned Q\n{q}\nvs Q*\n{q_star}"
    assert (q.argmax(axis=1) == 1).all()  # going right is optimal everywhere


@pytest.mark.parametrize(("double", "tau", "interval"), [(True, 1.0, 50), (False, 0.05, 1)])
def test_chain_q_converges_with_periodic_or_polyak_targets(double: bool, tau: float, interval: int) -> None:
    rng = seeded(1)
    spec = QNetworkSpec(N_CHAIN, 2, MLPConfig(hidden=(64, 64)))
    policy = QPolicy(spec, seed=1)
    algo = DQN(
        policy,
        DQNConfig(
            gamma=GAMMA, learning_rate=3e-3, batch_size=32, double=double, tau=tau, target_update_interval=interval
        ),
    )
    buffer = ReplayBuffer(capacity=100, feature_dim=N_CHAIN + 2)
    for s in range(GOAL):  # every (state, action) once: full coverage, so Q* is the unique fixed point
        for a in (0, 1):
            nxt, reward, done = chain_step(s, a)
            buffer.add(chain_pairs(s)[a], reward, done, None if done else chain_pairs(nxt))
    algo.train(buffer, 3000, rng)
    assert np.abs(learned_chain_q(policy) - chain_q_star()).max() < 0.05


# --- a variable-candidate cost problem: shortest paths in a weighted DAG, Q*(v, e) = w(e) + dist(head(e)) ---
EDGES = {0: [(1, 2.0), (2, 1.0), (3, 5.0)], 1: [(4, 1.0)], 2: [(1, 0.5), (4, 3.0), (3, 1.0)], 3: [(4, 1.0)], 4: []}
N_NODES = 5


def dag_distance() -> dict[int, float]:
    dist = {4: 0.0}
    for v in (3, 1, 2, 0):
        dist[v] = min(w + dist[u] for u, w in EDGES[v])
    return dist


def dag_candidates(v: int) -> torch.Tensor:
    return torch.stack([torch.cat([one_hot(u, N_NODES), torch.tensor([w])]) for u, w in EDGES[v]])


def test_variable_candidate_sets_learn_shortest_path_costs_to_go() -> None:
    rng = seeded(2)
    spec = QNetworkSpec(state_dim=N_NODES, action_dim=N_NODES + 1)
    policy = QPolicy(spec, sense="min", seed=2)
    algo = DQN(policy, DQNConfig(gamma=1.0, learning_rate=3e-3, batch_size=16, target_update_interval=25))
    buffer = ReplayBuffer(capacity=100, feature_dim=spec.input_dim)
    for v, out in EDGES.items():
        pairs = pair_features(one_hot(v, N_NODES), dag_candidates(v)) if out else None
        for k, (u, w) in enumerate(out):
            assert pairs is not None
            done = not EDGES[u]
            nxt = None if done else pair_features(one_hot(u, N_NODES), dag_candidates(u)).numpy()
            buffer.add(pairs[k].numpy(), w, done, nxt)
    algo.train(buffer, 5000, rng)  # bootstrapped gamma=1 targets: 3000 steps left node 2 off by 0.11
    dist = dag_distance()
    for v, out in EDGES.items():
        if not out:
            continue
        q = policy.q_values(one_hot(v, N_NODES), dag_candidates(v)).numpy()
        expected = np.array([w + dist[u] for u, w in out])
        assert np.abs(q - expected).max() < 0.1, (v, q, expected)
        assert policy.greedy(one_hot(v, N_NODES), dag_candidates(v)) == int(expected.argmin())


def test_segment_best_picks_per_row_extremes_and_marks_empty_rows() -> None:
    values = torch.tensor([3.0, 1.0, 1.0, 7.0, 2.0])
    owner = torch.tensor([0, 0, 0, 2, 2])
    assert segment_best(values, owner, 3, "min").tolist() == [1, -1, 4]
    assert segment_best(values, owner, 3, "max").tolist() == [0, -1, 3]


def test_training_is_deterministic_for_a_seed() -> None:
    def run() -> np.ndarray:
        rng = seeded(7)
        policy, algo = chain_agent(seed=7)
        buffer = ReplayBuffer(capacity=100, feature_dim=N_CHAIN + 2)
        for s in range(GOAL):
            for a in (0, 1):
                nxt, reward, done = chain_step(s, a)
                buffer.add(chain_pairs(s)[a], reward, done, None if done else chain_pairs(nxt))
        algo.train(buffer, 50, rng)
        return learned_chain_q(policy)

    assert np.array_equal(run(), run())


def test_replay_rejects_malformed_transitions() -> None:
    buffer = ReplayBuffer(capacity=4, feature_dim=3)
    with pytest.raises(ValueError, match="shape"):
        buffer.add(np.zeros(2), 0.0, True)
    with pytest.raises(ValueError, match="non-terminal"):
        buffer.add(np.zeros(3), 0.0, False)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(1, np.random.default_rng(0))
    for i in range(6):  # ring: only the last four survive
        buffer.add(np.full(3, i), float(i), True)
    assert len(buffer) == 4
    assert sorted(buffer.gather(np.arange(4)).rewards.tolist()) == [2.0, 3.0, 4.0, 5.0]


def test_save_load_round_trip_and_schema_refusal(tmp_path: Path) -> None:
    policy, _ = chain_agent(seed=3)
    featurizer = {"kind": "toy-chain", "n_states": N_CHAIN}
    save_policy(tmp_path, policy, featurizer, extra={"metrics": {"note": "untrained"}})
    loaded = load_policy(tmp_path, featurizer)
    assert np.array_equal(learned_chain_q(loaded.policy), learned_chain_q(policy))
    assert loaded.manifest["metrics"] == {"note": "untrained"}
    with pytest.raises(SchemaMismatchError, match="n_states: model has 6, offered 7"):
        load_policy(tmp_path, {"kind": "toy-chain", "n_states": 7})
