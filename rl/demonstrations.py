"""Learning from demonstrations: a prior policy's episodes as large-margin Q targets (DQfD, Hester et al. 2018).

A demonstrator (a planner, a hand-written controller) is rolled out through `rl.episode`; its episodes
become regression targets in which the demonstrated row is worth its discounted return to go and every
other candidate of the same state ``margin`` less. Pre-training on them (`DQN.train`) makes the greedy
policy reproduce the demonstrator while its Q values are already on the scale of the true returns, so
fine-tuning with `DQN.learn` (the same episodes pre-filled with `DQN.remember`, the targets kept with
``demonstrations=``) starts from the prior instead of a random walk. The targets are written as
terminal transitions (y = the target), so they go through the core's own update, not a second loss.
"""

from __future__ import annotations

from collections.abc import Sequence

from rlqopt.rl.env import Transition
from rlqopt.rl.replay import ReplayBuffer


def margin_targets(episodes: Sequence[Sequence[Transition]], gamma: float, margin: float) -> ReplayBuffer:
    """One target per candidate of every demonstrated state: return to go for the demonstrated row, ``margin``
    less for the others (so a demonstrated action wins by ``margin``; a state with one candidate keeps it)."""
    if not episodes or not all(episodes):
        raise ValueError("margin_targets needs at least one non-empty episode")
    rows = sum(len(t.before.candidates) for ep in episodes for t in ep)
    first = episodes[0][0].before.state_actions()
    out = ReplayBuffer(rows, first.shape[1])
    for ep in episodes:
        to_go = 0.0
        for t in reversed(ep):
            to_go = t.reward + gamma * to_go
            for row, state_action in enumerate(t.before.state_actions()):
                out.add(state_action, to_go - (0.0 if row == t.row else margin), True)
    return out
