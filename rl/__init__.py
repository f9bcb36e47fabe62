"""The shared deep Q-learning core: Q(s, a) over (state, candidate) features with a variable candidate set.

Used by the learned join optimizer (a candidate is a contraction) and by the
simulators (a candidate is a one-hot action). It depends on nothing else in rlqopt.
"""

from rl.dqn import DQN, DQNConfig, segment_best
from rl.network import MLPConfig, QNetwork, QNetworkSpec, one_hot_actions, pair_features
from rl.persist import LoadedModel, ModelLoadError, SchemaMismatchError, load_policy, read_manifest, save_policy
from rl.policy import QPolicy, Sense
from rl.replay import ReplayBatch, ReplayBuffer
from rl.schedule import ExponentialSchedule, LinearSchedule
from rl.seeding import configure_blas_threads, configure_torch_threads, seeded

__all__ = [
    "DQN",
    "DQNConfig",
    "ExponentialSchedule",
    "LinearSchedule",
    "LoadedModel",
    "MLPConfig",
    "ModelLoadError",
    "QNetwork",
    "QNetworkSpec",
    "QPolicy",
    "ReplayBatch",
    "ReplayBuffer",
    "SchemaMismatchError",
    "Sense",
    "configure_blas_threads",
    "configure_torch_threads",
    "load_policy",
    "one_hot_actions",
    "pair_features",
    "read_manifest",
    "save_policy",
    "seeded",
    "segment_best",
]
