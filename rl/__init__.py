"""The shared deep Q-learning core: Q(s, a) over (state, candidate) features with a variable candidate set.

Used by the learned join optimizer (a candidate is a contraction) and by the
simulators (a candidate is a one-hot action), online on Gymnasium envs (`DQN.learn`)
or offline on a filled replay buffer (`DQN.train`). It depends on nothing else in rlqopt.
"""

from rlqopt.rl.callbacks import Callback, CallbackList, CSVLogger, EvalCallback, Evaluation, ProgressBar
from rlqopt.rl.demonstrations import margin_targets
from rlqopt.rl.dqn import DQN, DQNConfig, segment_best
from rlqopt.rl.env import (
    ActionSubset,
    Choice,
    Chooser,
    EpisodeStats,
    Transition,
    check_candidate_env,
    choice,
    episode,
    evaluate,
    greedy_chooser,
    network_dims,
    policy_for,
    transitions,
)
from rlqopt.rl.network import MLPConfig, QNetwork, QNetworkSpec, one_hot_actions, pair_features
from rlqopt.rl.persist import LoadedModel, ModelLoadError, SchemaMismatchError, load_policy, read_manifest, save_policy
from rlqopt.rl.policy import QPolicy, Sense
from rlqopt.rl.replay import ReplayBatch, ReplayBuffer
from rlqopt.rl.schedule import ExponentialSchedule, LinearSchedule
from rlqopt.rl.seeding import configure_blas_threads, configure_torch_threads, seeded

__all__ = [
    "DQN",
    "ActionSubset",
    "CSVLogger",
    "Callback",
    "CallbackList",
    "Choice",
    "Chooser",
    "DQNConfig",
    "EpisodeStats",
    "EvalCallback",
    "Evaluation",
    "ExponentialSchedule",
    "LinearSchedule",
    "LoadedModel",
    "MLPConfig",
    "ModelLoadError",
    "ProgressBar",
    "QNetwork",
    "QNetworkSpec",
    "QPolicy",
    "ReplayBatch",
    "ReplayBuffer",
    "SchemaMismatchError",
    "Sense",
    "Transition",
    "check_candidate_env",
    "choice",
    "configure_blas_threads",
    "configure_torch_threads",
    "episode",
    "evaluate",
    "greedy_chooser",
    "load_policy",
    "margin_targets",
    "network_dims",
    "one_hot_actions",
    "pair_features",
    "policy_for",
    "read_manifest",
    "save_policy",
    "seeded",
    "segment_best",
    "transitions",
]
