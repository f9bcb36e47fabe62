"""Composable quality functions: what "clean" means, scored in [0, 1] (1 = clean).

One module per kind, so that a new kind of constraint is a new room rather
than more of one: `base` (the interface search sees), `fd` and `denial`
(rules over pairs of rows), `cells` (codebooks, patterns, ranges), `stats`
(outliers, correlation), `model` (classifier accuracy), `misplaced` (rows
whose FD key is wrong), `edit` (the edit penalty) and `combine` (weighted
sum, product). This package's names are the ones callers outside it use.

A missing cell (NULL or empty, `cleaning.expr.missing`) is no evidence: a row
with a missing cell in an FD's or denial constraint's attributes forms no
group and takes part in no violation, and the per-cell checks exempt it.
"""

from rlqopt.cleaning.quality.base import CellMask, CellPredicate, CountingQuality, QualityFunction, Separability, union
from rlqopt.cleaning.quality.cells import Domain, NumericRange, Pattern, type_check
from rlqopt.cleaning.quality.combine import Product, WeightedSum
from rlqopt.cleaning.quality.denial import DenialConstraint, Predicate, fd_of, parse_dc
from rlqopt.cleaning.quality.edit import EditPenalty
from rlqopt.cleaning.quality.fd import FunctionalDependency, parse_fd
from rlqopt.cleaning.quality.misplaced import Misplaced
from rlqopt.cleaning.quality.model import ModelAccuracy
from rlqopt.cleaning.quality.stats import Correlation, MADOutlier, ZScoreOutlier

__all__ = [
    "CellMask",
    "CellPredicate",
    "Correlation",
    "CountingQuality",
    "DenialConstraint",
    "Domain",
    "EditPenalty",
    "FunctionalDependency",
    "MADOutlier",
    "Misplaced",
    "ModelAccuracy",
    "NumericRange",
    "Pattern",
    "Predicate",
    "Product",
    "QualityFunction",
    "Separability",
    "WeightedSum",
    "ZScoreOutlier",
    "fd_of",
    "parse_dc",
    "parse_fd",
    "type_check",
    "union",
]
