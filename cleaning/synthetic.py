"""Seeded dirty tables with known ground truth, for tests and benchmarks.

Entities (think hospitals) own a key and several attributes that the key
functionally determines; each entity has `rows_per_entity` rows (so FD blocks
have that size), and a share of the dependent cells get a typo (one character
replaced by 'x', hospital-style). Typos come from a small fixed set of variants
per value, so the same wrong values recur across a large table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class DirtyTable:
    dirty: pd.DataFrame
    clean: pd.DataFrame
    key: str
    attributes: tuple[str, ...]

    def fds(self) -> list[str]:
        return [f"{self.key} ⇒ {a}" for a in self.attributes]


_LETTERS = np.array(list("abcdefghijklmnopqrstuvw"))


def _typo(value: str, variant: int) -> str:
    pos = variant % len(value)
    return value[:pos] + "x" + value[pos + 1 :]


def dirty_table(
    entities: int = 50,
    rows_per_entity: int = 10,
    attributes: int = 4,
    error_rate: float = 0.03,
    *,
    variants: int = 2,
    seed: int = 0,
) -> DirtyTable:
    rng = np.random.default_rng(seed)
    names = [f"a{i}" for i in range(attributes)]
    values = {a: ["".join(rng.choice(_LETTERS, size=8)) for _ in range(entities)] for a in names}
    entity = np.repeat(np.arange(entities), rows_per_entity)
    clean = pd.DataFrame({"id": np.arange(len(entity), dtype=np.int64), "k": [f"k{e:05d}" for e in entity]})
    for a in names:
        clean[a] = np.asarray(values[a], dtype=object)[entity]
    clean["score"] = np.round(rng.normal(50, 10, size=len(entity)), 1)
    clean = clean.astype({"k": object, **{a: object for a in names}})
    dirty = clean.copy()
    for a in names:
        hit = np.flatnonzero(rng.random(len(entity)) < error_rate)
        choice = rng.integers(0, variants, size=len(hit))
        column = dirty[a].to_numpy(copy=True)
        column[hit] = [_typo(column[i], int(v)) for i, v in zip(hit, choice, strict=True)]
        dirty[a] = column
    return DirtyTable(dirty, clean, "k", tuple(names))
