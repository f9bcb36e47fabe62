"""Four Rooms and its value-iteration supervisor."""

from __future__ import annotations

import numpy as np

from rlqopt.sim.options.fourrooms import CELLS, DOORS, ROOM_CELLS, FourRoomsEnv, Supervisor, demonstrate, moved


def test_the_grid_is_four_rooms_joined_by_four_doors() -> None:
    assert all(0 <= r < 11 and 0 <= c < 15 for r, c in CELLS)
    assert len(DOORS) == 4 and all(door in CELLS for door in DOORS)
    assert len(ROOM_CELLS) == 4 and sum(len(room) for room in ROOM_CELLS) + len(DOORS) == len(CELLS)
    assert moved((0, 6), 1) == (0, 6)  # the wall between the top rooms stops a move right
    assert moved((2, 6), 1) == (2, 7)  # except at the door


def test_the_supervisor_collects_apples_far_faster_than_chance() -> None:
    supervised = demonstrate(Supervisor.solve(), n=2, length=500, seed=0).rewards.sum(axis=1)
    env = FourRoomsEnv(horizon=500)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    random_total = sum(env.step(int(rng.integers(4)))[1] for _ in range(500))
    assert supervised.min() >= 20
    assert random_total <= 8
