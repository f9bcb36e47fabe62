"""A trained DQ model: its Q-network, the featurizer and cost model it was trained for, and its settings.

The manifest written by `LearnedModel.save` carries everything a server needs to rebuild the
planner for another process: the cost model's name, the training settings (plan-time ones too,
such as ``beam_width``) and the featurizer's description, which `load` checks against the caller's.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rlqopt.optimizer.cost_models import CostModel, get_cost_model
from rlqopt.optimizer.enumerators import ENUMERATORS
from rlqopt.optimizer.featurize import Featurizer, Schema, max_predicates_of
from rlqopt.optimizer.graph import QueryGraph
from rlqopt.optimizer.learned.sampling import Normalization
from rlqopt.optimizer.learned.states import CompletionShape
from rlqopt.rl import QPolicy, load_policy, save_policy


@dataclass(frozen=True)
class TrainConfig:
    gamma: float = 1.0
    normalization: Normalization = "query"
    completion: CompletionShape = "zigzag"
    epsilon: float = 0.1
    episodes: int = 3
    hidden: tuple[int, ...] = (128, 64)
    learning_rate: float = 1e-3
    batch_size: int = 128
    updates: int = 2000
    refine_rounds: int = 1
    seed: int = 0
    # Plan-time settings, stored with the model (`LearnedPlanner` reads them; training does not):
    beam_width: int = 2  # partial plans kept per depth (1 = greedy)
    dp_threshold: int = 11  # queries of fewer relations are planned by DPccp (0 = never)
    dp_finish: int = 6  # DPccp finishes each candidate once this many vertices remain (1 = no finish)
    window: int = 1  # above the threshold, DP re-optimises windows of this many fragments of the plan (1 = off)
    rival: str = ""  # a classical enumerator whose plan, polished the same way, is served when cheaper ("" = none)
    # Queries of at least this many relations descend greedily (beam width 1) and DP re-optimises windows of
    # `greedy_window` fragments of the finished plan (0 = never): at that size the beam costs about half the
    # planning time and bought no cost on JOB that the windows do not (docs/rl.md, "Large queries").
    greedy_threshold: int = 15
    greedy_window: int = 4

    def __post_init__(self) -> None:
        if self.completion not in ("left_deep", "zigzag"):
            raise ValueError(f"completion must be 'left_deep' or 'zigzag', got {self.completion!r}")
        if self.normalization not in ("state", "query"):
            raise ValueError(f"normalization must be 'state' or 'query', got {self.normalization!r}")
        if not 0.0 <= self.epsilon <= 1.0 or not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"epsilon and gamma must lie in [0, 1], got {self.epsilon} and {self.gamma}")
        if self.episodes < 1 or self.updates < 1 or self.refine_rounds < 0 or not self.hidden or self.beam_width < 1:
            raise ValueError("episodes, updates and beam_width must be >= 1, refine_rounds >= 0, hidden non-empty")
        if self.dp_threshold < 0 or self.dp_finish < 1:
            raise ValueError(f"dp_threshold must be >= 0 and dp_finish >= 1, got {self.dp_threshold}, {self.dp_finish}")
        if self.window < 1 or self.greedy_window < 1:
            raise ValueError(f"window and greedy_window must be >= 1, got {self.window}, {self.greedy_window}")
        if self.greedy_threshold < 0:
            raise ValueError(f"greedy_threshold must be >= 0, got {self.greedy_threshold}")
        if self.rival and self.rival not in ENUMERATORS:
            raise ValueError(f"rival must be one of {', '.join(ENUMERATORS)} or empty, got {self.rival!r}")

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        return data


@dataclass
class LearnedModel:
    """A trained Q-network with the featurizer and cost model it was trained for."""

    policy: QPolicy
    featurizer: Featurizer
    cost_model: CostModel
    config: TrainConfig
    metrics: dict[str, Any] = field(default_factory=dict)

    def save(self, directory: Path) -> Path:
        return save_policy(
            directory,
            self.policy,
            self.featurizer.describe(),
            extra={"cost_model": self.cost_model.name, "train": self.config.to_dict(), "metrics": self.metrics},
        )

    @classmethod
    def load(cls, directory: Path, featurizer: Featurizer) -> LearnedModel:
        """Load a saved model; raises rl.SchemaMismatchError if ``featurizer`` differs from the training one."""
        loaded = load_policy(directory, featurizer.describe())
        train = dict(loaded.manifest["train"])
        train["hidden"] = tuple(train["hidden"])
        return cls(
            loaded.policy,
            featurizer,
            get_cost_model(loaded.manifest["cost_model"]),
            TrainConfig(**train),
            loaded.manifest.get("metrics", {}),
        )


def featurizer_config(manifest_featurizer: dict[str, Any]) -> dict[str, Any]:
    """The Featurizer constructor arguments a manifest implies (the schema itself comes from the caller)."""
    return {
        "max_predicates": int(manifest_featurizer["max_predicates"]),
        "physical_block": bool(manifest_featurizer["physical_block"]),
        "index_block": bool(manifest_featurizer["index_block"]),
        "cardinality_block": bool(manifest_featurizer.get("cardinality_block", False)),
    }


def featurizer_for(
    schema: Schema, graphs: Iterable[QueryGraph], index_block: bool = True, cardinality_block: bool = False
) -> Featurizer:
    """The featurizer for a schema and workload: N is the most join predicates of any workload query."""
    return Featurizer(schema, max_predicates_of(graphs), index_block=index_block, cardinality_block=cardinality_block)
