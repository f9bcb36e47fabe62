"""BART-style error injection: any clean table made dirty at chosen rates, with the ground truth kept.

Cleaning is judged on data it has never seen, so its benchmarks and tests cannot rest on one dirty
dataset: this turns any clean table (hospital's and adult's clean files, TPC-H's customer, supplier and
part, imdb-synth tables) into a benchmark, as BART (Arocena et al., VLDB 2015) does, one error type at a
time or in mixes. Every changed cell is recorded with its type, so precision and recall can be reported
per error type.

The error types:

* ``typo``: one character replaced, inserted, deleted or two swapped;
* ``format``: the value written another way that means the same: a unit suffix on a number, a padded
  code losing its zeros, ``0`` as ``0.0``, a date or time in another layout, case or outer whitespace;
* ``fd``: a violation of a functional dependency that holds on the clean table: the dependent value of
  one tuple in a group set to the value of another group;
* ``missing``: the cell emptied;
* ``swap``: the values of two columns of one tuple exchanged.

Everything is text (``dtype=str``), as a CSV is, and every choice comes from the seed.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

ERROR_TYPES = ("typo", "format", "fd", "missing", "swap")
UNITS = ("kg", "cm", "%", "min", "USD")  # generic unit words: any number may get one
_DATE = re.compile(r"^(\d{4})-(\d{2})-(\d{2})$")
_TIME = re.compile(r"^(\d{1,2}):(\d{2})$")  # with seconds, a 12-hour h:MM AM would lose them
_INT = re.compile(r"^-?\d+$")
_NUMBER = re.compile(r"^-?\d+(\.\d+)?$")


@dataclass(frozen=True)
class FD:
    lhs: str
    rhs: str

    def __str__(self) -> str:
        return f"{self.lhs} ⇒ {self.rhs}"


@dataclass(frozen=True)
class ErrorMix:
    """The share of cells (of the columns each type can reach) that get each error type."""

    rates: dict[str, float]

    def __post_init__(self) -> None:
        unknown = set(self.rates) - set(ERROR_TYPES)
        if unknown:
            raise ValueError(f"unknown error types {sorted(unknown)}; known: {', '.join(ERROR_TYPES)}")
        if any(not 0.0 <= r <= 1.0 for r in self.rates.values()):
            raise ValueError("error rates are shares of cells, between 0 and 1")


@dataclass
class InjectedTable:
    clean: pd.DataFrame
    dirty: pd.DataFrame
    fds: list[FD]
    errors: dict[tuple[int, str], str] = field(default_factory=dict)  # (row, column) -> error type

    def by_type(self) -> dict[str, int]:
        out = dict.fromkeys(ERROR_TYPES, 0)
        for kind in self.errors.values():
            out[kind] += 1
        return out


def exact_fds(clean: pd.DataFrame, min_group: int = 2) -> list[FD]:
    """Single-column FDs that hold exactly on ``clean``, where the left side forms groups (not a key) and
    the right side is not constant: the dependencies a violation can be injected into and found from."""
    out = []
    for lhs in clean.columns:
        sizes = clean.groupby(lhs, sort=False).size()
        if sizes.empty or sizes.max() < min_group or len(sizes) == len(clean):
            continue
        for rhs in clean.columns:
            if rhs == lhs or clean[rhs].nunique() < 2:
                continue
            if (clean.groupby(lhs, sort=False)[rhs].nunique() <= 1).all():
                out.append(FD(lhs, rhs))
    return out


def typo(value: str, rng: np.random.Generator) -> str:
    if not value:
        return "x"
    pos = int(rng.integers(len(value)))
    letter = str(rng.choice(list("abcdefghijklmnopqrstuvwxyz")))
    kind = int(rng.integers(4))
    if kind == 0:
        changed = value[:pos] + letter + value[pos + 1 :]
    elif kind == 1:
        changed = value[:pos] + letter + value[pos:]
    elif kind == 2 and len(value) > 1:
        changed = value[:pos] + value[pos + 1 :]
    else:
        j = min(pos + 1, len(value) - 1)
        chars = list(value)
        chars[pos], chars[j] = chars[j], chars[pos]
        changed = "".join(chars)
    return changed if changed != value else value + letter


def reformat(value: str, rng: np.random.Generator) -> str | None:
    """``value`` written another way that means the same, or None when no rewriting applies to it."""
    if m := _DATE.match(value):
        y, mo, d = m.groups()
        return str(rng.choice([f"{mo}/{d}/{y}", f"{d}.{mo}.{y}", f"{y}{mo}{d}"]))
    if m := _TIME.match(value):
        h, mi = int(m.group(1)), m.group(2)
        return f"{(h - 1) % 12 + 1}:{mi} {'PM' if h >= 12 else 'AM'}"
    if _INT.match(value) and len(value) > 1 and value.startswith("0"):
        return value.lstrip("0") or "0"
    if _INT.match(value):
        return str(rng.choice([f"{value}.0", f"{value} {rng.choice(UNITS)}"]))
    if _NUMBER.match(value):
        return f"{value}{rng.choice(UNITS)}"
    if any(c.isalpha() for c in value):
        changed = str(rng.choice([value.upper(), value.lower(), f" {value}", f"{value} "]))
        return changed if changed != value else f" {value}"
    return None


def _cells(n_rows: int, rate: float, taken: set[int], rng: np.random.Generator) -> list[int]:
    """Rows to hit in one column: ``rate`` of them, none already hit there."""
    want = round(rate * n_rows)
    free = np.array([i for i in range(n_rows) if i not in taken], dtype=np.int64)
    return sorted(rng.choice(free, size=min(want, len(free)), replace=False).tolist()) if want else []


def inject(
    clean: pd.DataFrame,
    mix: ErrorMix,
    *,
    fds: Sequence[FD] | None = None,
    columns: Sequence[str] | None = None,
    seed: int = 0,
) -> InjectedTable:
    """``clean`` with errors injected at ``mix``'s rates (each cell gets at most one).

    ``fds`` (default: `exact_fds` of ``clean``) are where violations go; ``columns`` (default all) are
    the ones the other error types may touch. Rows keep their order, so row i of the dirty table is
    row i of the clean one.
    """
    clean = clean.astype(str).reset_index(drop=True)
    dirty = clean.copy()
    rng = np.random.default_rng(seed)
    fds = list(exact_fds(clean) if fds is None else fds)
    for fd in fds:
        for side in (fd.lhs, fd.rhs):
            if side not in clean.columns:
                raise ValueError(f"FD {fd}: no column {side!r}")
    targets = list(clean.columns if columns is None else columns)
    hit: dict[str, set[int]] = {c: set() for c in clean.columns}
    errors: dict[tuple[int, str], str] = {}

    def was(row: int, column: str) -> str:
        return str(clean.at[row, column])

    def put(row: int, column: str, value: str, kind: str) -> None:
        if value != was(row, column):
            dirty.at[row, column] = value
            errors[row, column] = kind
            hit[column].add(row)

    n = len(clean)
    for fd in fds if mix.rates.get("fd") else []:
        groups = clean[clean[fd.rhs] != ""].groupby(fd.lhs, sort=False)[fd.rhs].first()
        if len(groups) < 2:
            continue
        # A violation must be findable: in a group of 3 or more (in 2, one change is a tie), both sides present
        # (a missing cell is no evidence).
        small = clean.groupby(fd.lhs, sort=False)[fd.rhs].transform("size") < 3
        absent = (clean[fd.lhs] == "") | (clean[fd.rhs] == "")
        unusable = set(np.flatnonzero((small | absent).to_numpy()).tolist())
        for row in _cells(n, mix.rates["fd"], hit[fd.rhs] | unusable, rng):
            others = groups[groups != was(row, fd.rhs)]
            if len(others):
                put(row, fd.rhs, str(others.iloc[int(rng.integers(len(others)))]), "fd")
    for column in targets:
        for row in _cells(n, mix.rates.get("typo", 0.0), hit[column], rng):
            put(row, column, typo(was(row, column), rng), "typo")
        for row in _cells(n, mix.rates.get("format", 0.0), hit[column], rng):
            changed = reformat(was(row, column), rng)
            if changed is not None:
                put(row, column, changed, "format")
        for row in _cells(n, mix.rates.get("missing", 0.0), hit[column], rng):
            put(row, column, "", "missing")
    if mix.rates.get("swap") and len(targets) > 1:
        for row in _cells(n, mix.rates["swap"], set(), rng):
            a, b = (str(c) for c in rng.choice(targets, size=2, replace=False))
            if row in hit[a] or row in hit[b] or was(row, a) == was(row, b):
                continue
            put(row, a, was(row, b), "swap")
            put(row, b, was(row, a), "swap")
    return InjectedTable(clean, dirty, fds, errors)


MIXES = {  # the benchmark's error mixes, 5% of cells in all
    "fd+typo": ErrorMix({"fd": 0.03, "typo": 0.02}),
    "format+missing": ErrorMix({"format": 0.03, "missing": 0.02}),
    "all": ErrorMix({"fd": 0.015, "typo": 0.01, "format": 0.015, "missing": 0.005, "swap": 0.005}),
}
