"""Conformance to a column's learned format (`cleaning.profile`): the share of its present cells written
in none of the ways the rest of the column is written.

It is a pattern check whose regex comes from the data instead of the user,
and whose share is over the present cells: a column that is mostly missing
is not cleaner for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import missing, present_sql
from rlqopt.cleaning.quality.cells import Pattern
from rlqopt.connectors import quote_ident, quote_qualified
from rlqopt.connectors.base import Dialect


@dataclass(frozen=True, eq=False)
class FormatConformance(Pattern):
    name: str = "format"

    def rows(self, df: pd.DataFrame) -> int:
        codes = self.codes(df[self.attr])
        return int(np.count_nonzero(codes if codes is not None else ~missing(df[self.attr])))

    def rows_sql(self, table: str, dialect: Dialect) -> str:
        return f"SELECT count(*) FROM {quote_qualified(table)} WHERE {present_sql(quote_ident(self.attr))}"
