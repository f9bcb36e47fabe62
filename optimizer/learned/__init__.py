"""DQ, the learned join optimizer: regress Q(G, c) from features, then plan greedily on it.

The contraction states themselves are the join-order env's (`optimizer.env`). The parts here, one
module each: the exact linear completion of a state (`states`),
labelled training tuples (`sampling`), the trained model and its manifest (`model`), training and
DAgger-style refinement (`train`), the Q scorer in numpy (`scoring`), the planner (`planner`), the
join problem a workload query trains on (`queries`) and plan-cost comparisons (`evaluation`).
The names below are the package's public surface; callers outside it import them from here.
"""

from rlqopt.optimizer.env import Pair, block_inputs, contract, legal_pairs, physical_labels
from rlqopt.optimizer.learned.evaluation import geometric_mean, relative_costs
from rlqopt.optimizer.learned.model import LearnedModel, TrainConfig, featurizer_config, featurizer_for
from rlqopt.optimizer.learned.planner import LearnedPlan, LearnedPlanner
from rlqopt.optimizer.learned.queries import query_graph
from rlqopt.optimizer.learned.sampling import (
    Guide,
    Normalization,
    QuerySamples,
    StepSample,
    q_targets,
    sample,
    sample_workload,
)
from rlqopt.optimizer.learned.states import CompletionShape, LinearCompletion
from rlqopt.optimizer.learned.train import fit, fit_and_refine, policy_guide, refine, training_steps

__all__ = [
    "CompletionShape",
    "Guide",
    "LearnedModel",
    "LearnedPlan",
    "LearnedPlanner",
    "LinearCompletion",
    "Normalization",
    "Pair",
    "QuerySamples",
    "StepSample",
    "TrainConfig",
    "block_inputs",
    "contract",
    "featurizer_config",
    "featurizer_for",
    "fit",
    "fit_and_refine",
    "geometric_mean",
    "legal_pairs",
    "physical_labels",
    "policy_guide",
    "q_targets",
    "query_graph",
    "refine",
    "relative_costs",
    "sample",
    "sample_workload",
    "training_steps",
]
