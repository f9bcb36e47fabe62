"""What training produces and serving loads: the DQ model, and what executions taught it besides the join order.

A model directory holds the Q-network and its manifest (`LearnedModel`), and, when the model was trained on
measured latency, the cardinality correction fitted from observed sub-join sizes (``correction.json``) and
the arm model that predicts which hint set and order runs fastest (``arms/``). A directory without the
latter two is a cost-model model and plans as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rlqopt.optimizer.arms.model import ArmModel
from rlqopt.optimizer.correction import SelectivityCorrection
from rlqopt.optimizer.cost_models import CostModel
from rlqopt.optimizer.featurize import Featurizer
from rlqopt.optimizer.learned import LearnedModel

if TYPE_CHECKING:
    from rlqopt.optimizer.training.execution import ServedLatency


@dataclass
class TrainedModel:
    learned: LearnedModel
    correction: SelectivityCorrection | None = None
    arms: ArmModel | None = None
    # Training's measurements of the held-out queries (native and the arm chosen), per query: not saved.
    heldout: list[ServedLatency] = field(default_factory=list)

    @property
    def metrics(self) -> dict[str, Any]:
        return self.learned.metrics

    @property
    def cost_model(self) -> CostModel:
        return self.learned.cost_model

    def save(self, directory: Path) -> Path:
        path = self.learned.save(directory)
        if self.correction is not None:
            self.correction.save(directory)
        if self.arms is not None:
            self.arms.save(directory)
        return path

    @classmethod
    def load(cls, directory: Path, featurizer: Featurizer) -> TrainedModel:
        """Load everything saved at `directory`; raises rl.ModelLoadError (SchemaMismatchError) as LearnedModel does."""
        return cls(LearnedModel.load(directory, featurizer), SelectivityCorrection.load(directory),
                   ArmModel.load(directory))  # fmt: skip
