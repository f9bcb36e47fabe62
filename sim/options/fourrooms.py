"""Four Rooms (thesis §2.6): a 15 x 11 grid of four rooms joined by four doors, with a respawning apple.

The agent moves in four directions; with probability 0.3 its move is replaced by a uniformly random one,
so a demonstrator's action is a noisy label of where it went, which is what DDO has to see through.
An apple sits in a random cell of a random room; stepping onto it pays 1 and it respawns elsewhere.
The observation is (agent row, agent column, apple row, apple column) as integers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from threadpoolctl import threadpool_limits

ROWS, COLS = 11, 15
WALL_ROW, WALL_COL = 5, 7
DOORS = ((2, WALL_COL), (8, WALL_COL), (WALL_ROW, 3), (WALL_ROW, 11))
MOVES = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)])  # up, right, down, left
SLIP = 0.3


def _free_mask() -> np.ndarray:
    free = np.ones((ROWS, COLS), dtype=bool)
    free[WALL_ROW, :] = False
    free[:, WALL_COL] = False
    for door in DOORS:
        free[door] = True
    return free


FREE = _free_mask()
CELLS: list[tuple[int, int]] = [(int(r), int(c)) for r, c in np.argwhere(FREE)]
CELL_INDEX = {cell: i for i, cell in enumerate(CELLS)}


def room_of(cell: tuple[int, int]) -> int | None:
    """0..3 (top-left, top-right, bottom-left, bottom-right), or None for a door."""
    r, c = cell
    if r == WALL_ROW or c == WALL_COL:
        return None
    return 2 * int(r > WALL_ROW) + int(c > WALL_COL)


ROOM_CELLS = [[cell for cell in CELLS if room_of(cell) == room] for room in range(4)]


def moved(cell: tuple[int, int], move: int) -> tuple[int, int]:
    """Where a move from `cell` lands: walls and the grid's edge leave the agent where it was."""
    r, c = cell[0] + int(MOVES[move][0]), cell[1] + int(MOVES[move][1])
    if 0 <= r < ROWS and 0 <= c < COLS and FREE[r, c]:
        return (r, c)
    return cell


def transition_matrix() -> np.ndarray:
    """P[a, i, j]: the probability that intending move a from cell i lands in cell j, slips included."""
    n = len(CELLS)
    P = np.zeros((4, n, n))
    for a in range(4):
        for i, cell in enumerate(CELLS):
            for actual in range(4):
                p = (1.0 - SLIP) * (actual == a) + SLIP / 4
                P[a, i, CELL_INDEX[moved(cell, actual)]] += p
    return P


class FourRoomsEnv(gym.Env[np.ndarray, np.int64]):
    """An apple-collecting episode of `horizon` steps; it never ends early, the apple just respawns.

    `rooms` narrows where the apple spawns and the agent starts (the walls stay): one room is the small
    task on which a learner is checked before the four, as its apples are never more than a room away."""

    def __init__(self, horizon: int = 1000, slip: float = SLIP, rooms: tuple[int, ...] = (0, 1, 2, 3)) -> None:
        if not rooms or any(room not in range(4) for room in rooms):
            raise ValueError(f"rooms must be a non-empty subset of 0..3, got {rooms}")
        self.horizon, self.slip, self.rooms = horizon, slip, tuple(rooms)
        self._starts = CELLS if len(set(rooms)) == 4 else [cell for room in rooms for cell in ROOM_CELLS[room]]
        self.observation_space = gym.spaces.Box(0, max(ROWS, COLS) - 1, shape=(4,), dtype=np.int64)
        self.action_space = gym.spaces.Discrete(4)
        self.agent: tuple[int, int] = CELLS[0]
        self.apple: tuple[int, int] = CELLS[1]
        self.steps = 0

    def _spawn_apple(self) -> tuple[int, int]:
        room = ROOM_CELLS[self.rooms[int(self.np_random.integers(len(self.rooms)))]]
        choices = [cell for cell in room if cell != self.agent]
        return choices[int(self.np_random.integers(len(choices)))]

    def _obs(self) -> np.ndarray:
        return np.array([*self.agent, *self.apple], dtype=np.int64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        start = (options or {}).get("agent")  # a chosen start cell, else a random one
        if start is None:
            start = self._starts[int(self.np_random.integers(len(self._starts)))]
        self.agent = tuple(start)
        self.apple = self._spawn_apple()
        self.steps = 0
        return self._obs(), {}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict]:
        move = int(action)
        if self.np_random.random() < self.slip:
            move = int(self.np_random.integers(4))
        self.agent = moved(self.agent, move)
        reward = 0.0
        if self.agent == self.apple:
            reward = 1.0
            self.apple = self._spawn_apple()
        self.steps += 1
        return self._obs(), reward, False, self.steps >= self.horizon, {}


def coordinate_features(obs: np.ndarray) -> np.ndarray:
    """Positions scaled to [-1, 1]: the input of DDO's two-unit policies, which can only cut the plane."""
    scale = np.array([ROWS - 1, COLS - 1, ROWS - 1, COLS - 1], dtype=np.float32)
    return (2.0 * np.asarray(obs, dtype=np.float32) / scale - 1.0).astype(np.float32)


def one_hot_features(obs: np.ndarray) -> np.ndarray:
    """Agent cell and apple cell as two one-hots."""
    out = np.zeros(2 * len(CELLS), dtype=np.float32)
    out[CELL_INDEX[(int(obs[0]), int(obs[1]))]] = 1.0
    out[len(CELLS) + CELL_INDEX[(int(obs[2]), int(obs[3]))]] = 1.0
    return out


def q_features(obs: np.ndarray) -> np.ndarray:
    """What DQN's Q-network reads: both cells as one-hots (which tell cells apart, walls and doors included)
    and as scaled coordinates with the apple's offset from the agent (which say where the apple lies).

    From one-hots alone the network must learn every (agent cell, apple cell) pair on its own, 144 x 144
    of them, from an apple every few episodes: a DQN on them stayed at chance for 2500 episodes of the four
    rooms. The offset is the same in every pair with the same geometry, so what one apple teaches carries."""
    coords = coordinate_features(obs)
    return np.concatenate([one_hot_features(obs), coords, coords[2:] - coords[:2]])


@dataclass(frozen=True)
class Supervisor:
    """Greedy actions of value iteration toward each possible apple cell, for the slip dynamics."""

    policy: np.ndarray  # [apple cell, agent cell] -> move

    @classmethod
    def solve(cls, gamma: float = 0.95, sweeps: int = 200) -> Supervisor:
        """Value iteration for every apple cell at once: V[i, g] is the value of cell i with the apple at g."""
        P = transition_matrix()
        n = len(CELLS)
        # the expected pay of a move toward apple g is the chance it lands on g: P[a, i, g] itself
        V = np.zeros((n, n))
        Q = P.copy()
        with threadpool_limits(1, user_api="blas"):  # 144 x 144 products: BLAS threads only contend
            for _ in range(sweeps):
                continuing = V.copy()
                np.fill_diagonal(continuing, 0.0)  # taking the apple ends that sub-problem
                Q = P + gamma * P @ continuing
                V = Q.max(axis=0)
        return cls(np.ascontiguousarray(Q.argmax(axis=0).T))

    def act(self, obs: np.ndarray) -> int:
        agent, apple = CELL_INDEX[(int(obs[0]), int(obs[1]))], CELL_INDEX[(int(obs[2]), int(obs[3]))]
        return int(self.policy[apple, agent])


@dataclass(frozen=True)
class Demonstrations:
    """Equal-length trajectories: observations [N, T, 4] and the supervisor's intended moves [N, T]."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray  # [N, T]


def demonstrate(supervisor: Supervisor, n: int = 50, length: int = 1000, seed: int = 0) -> Demonstrations:
    env = FourRoomsEnv(horizon=length)
    obs_all = np.zeros((n, length, 4), dtype=np.int64)
    act_all = np.zeros((n, length), dtype=np.int64)
    rew_all = np.zeros((n, length))
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        for t in range(length):
            action = supervisor.act(obs)
            obs_all[i, t], act_all[i, t] = obs, action
            obs, rew_all[i, t], _, _, _ = env.step(action)
    return Demonstrations(obs_all, act_all, rew_all)
