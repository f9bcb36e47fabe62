"""A label budget: k tuples with their correct values, given by the user to calibrate the cleaner.

A label names its tuple by the spec's `key` column when the spec has one, else by ``row``, the tuple's
0-based position in the table as read (a CSV's data rows in file order; give a key for an engine table,
whose row order the engine does not promise). Its other fields are columns and their correct values, as
text; an empty value says the cell is correctly missing. A column a label leaves out is not labelled.

As a file (``rlqopt clean --labels FILE``) it is a CSV whose header is ``row`` (or the key column) and
some of the table's columns; in a spec (and so in an HTTP cleaning job) it is ``labels:``, a list of
mappings of the same fields.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from rlqopt.cleaning.errors import SpecError
from rlqopt.cleaning.expr import plain

ROW = "row"


def as_text(value: Any) -> str:
    """A cell as a label states it: missing is the empty string, anything else its text."""
    value = plain(value)
    return "" if value is None else str(value)


@dataclass(frozen=True)
class Labels:
    """The labelled tuples: each its name (a key value, or a row position under `by` = ``row``) and its
    labelled (column, correct text) pairs."""

    by: str
    tuples: tuple[tuple[str, tuple[tuple[str, str], ...]], ...]

    def check(self, columns: Sequence[str]) -> None:
        """What can be checked without the rows: the columns the labels name (and `by`), and that a row
        position is a whole number. A SpecError names the first label at fault."""
        if self.by != ROW and self.by not in columns:
            raise SpecError("labels", f"labels name rows by {self.by!r}, which the table lacks")
        for n, (name, values) in enumerate(self.tuples):
            if self.by == ROW and not name.isdigit():
                raise SpecError(f"labels[{n}]", f"row is a 0-based row position, got {name!r}")
            for column, _ in values:
                if column not in columns:
                    raise SpecError(f"labels[{n}].{column}", f"unknown column {column!r}")

    def cells(self, df: pd.DataFrame) -> dict[tuple[int, str], str]:
        """(row position, column) -> the correct text, for the labelled cells of `df`; a label naming no row
        or no column of `df` is a SpecError."""
        self.check(list(df.columns))
        if self.by == ROW:
            positions = {str(i): i for i in range(len(df))}
        else:
            positions = {}
            for i, v in enumerate(df[self.by]):
                positions.setdefault(as_text(v), i)
        out: dict[tuple[int, str], str] = {}
        for n, (name, values) in enumerate(self.tuples):
            if name not in positions:
                raise SpecError(f"labels[{n}]", f"no row with {self.by} {name!r}")
            for column, value in values:
                out[positions[name], column] = value
        return out


def parse_labels(records: Any, key: str | None, where: str = "labels") -> Labels:
    """Labels from a list of mappings (a spec's ``labels``, or a labels file's rows)."""
    by = key or ROW
    if not isinstance(records, Sequence) or isinstance(records, str) or not records:
        raise SpecError(where, "expected a non-empty list of labelled tuples")
    tuples = []
    for n, record in enumerate(records):
        if not isinstance(record, Mapping) or by not in record:
            raise SpecError(f"{where}[{n}]", f"a labelled tuple is a mapping naming its row by {by!r}")
        values = tuple((str(c), as_text(v)) for c, v in record.items() if c != by)
        tuples.append((as_text(record[by]), values))
    return Labels(by, tuple(tuples))


def read_labels(path: Path, key: str | None, encoding: str = "utf-8") -> Labels:
    """Labels from a CSV file whose header is ``row`` (or the key column) and some of the table's columns."""
    try:
        with path.open(newline="", encoding=encoding) as fh:
            records = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise SpecError("labels", f"cannot read {path}: {exc}") from None
    return parse_labels(records, key, f"labels ({path.name})")
