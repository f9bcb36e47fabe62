"""Vectorised sampling helpers for the synthetic IMDB: skewed-but-capped foreign keys and Arrow columns.

Each function is a pure function of its inputs and the generator it is handed, so a table's data
depends only on (seed, table name) and the order of these calls.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc


def rng_for(seed: int, table: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(table.encode())])


def strings(values: Sequence[str], idx: np.ndarray, null: np.ndarray | None = None) -> pa.Array:
    """values[idx] as an Arrow string array, NULL where `null` is true."""
    return pa.array(list(values), type=pa.string()).take(pa.array(idx.astype(np.int64), mask=null))


def ints(values: np.ndarray, null: np.ndarray | None = None) -> pa.Array:
    return pa.array(values.astype(np.int32), type=pa.int32(), mask=null)


def join(*parts: pa.Array | str) -> pa.Array:
    return pc.binary_join_element_wise(*parts, "")


def choice(
    rng: np.random.Generator, weights: Mapping[Any, float] | Sequence[float] | np.ndarray, size: int
) -> np.ndarray:
    """`size` indices into `weights` drawn in proportion to them (a mapping's values, in order)."""
    w = np.asarray(list(weights.values()) if isinstance(weights, Mapping) else weights, dtype=float)
    return rng.choice(len(w), size=size, p=w / w.sum())


def zipf(rank: np.ndarray, a: float) -> np.ndarray:
    """Popularity weight of each entity from its rank (0 = most popular)."""
    return (rank.astype(float) + 1.0) ** -a


def rank_of(key: np.ndarray) -> np.ndarray:
    """Rank of every entry of `key`, 0 for the largest."""
    rank = np.empty(len(key), dtype=np.int64)
    rank[np.argsort(-key, kind="stable")] = np.arange(len(key))
    return rank


def bounded_counts(weights: np.ndarray, total: int, cap: int, rng: np.random.Generator) -> np.ndarray:
    """Children per parent: about `total` in all, in proportion to `weights`, none above `cap`."""
    expected = total * weights / weights.sum()
    for _ in range(20):
        over = expected > cap
        excess = float((expected[over] - cap).sum())
        if excess < 1e-9:
            break
        expected[over] = cap
        free = ~over
        expected[free] += excess * expected[free] / expected[free].sum()
    return np.minimum(rng.poisson(expected), cap)


def foreign_keys(weights: np.ndarray, length: int, cap: int, rng: np.random.Generator) -> np.ndarray:
    """`length` 0-based parent indices, Zipf-skewed by `weights`, at most about `cap` uses of each parent."""
    keys = rng.permutation(np.repeat(np.arange(len(weights)), bounded_counts(weights, length, cap, rng)))
    if len(keys) < length:  # the ceiling cut some draws: spread the rest evenly so no parent exceeds it by much
        keys = np.concatenate([keys, rng.integers(0, len(weights), size=length - len(keys))])
    return keys[:length]


def assortative(
    child_parent: np.ndarray,
    parent_weight: np.ndarray,
    keys: np.ndarray,
    key_weight: np.ndarray,
    noise: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Reorder foreign keys `keys` so popular keys tend to land on rows of popular parents.

    Rows and keys are each sorted by log-popularity plus Gaussian noise and paired in that order,
    so the multiset of keys (and its per-key ceiling) is unchanged; `noise` sets how loose the pairing is.
    """
    row_score = np.log(parent_weight[child_parent]) + rng.normal(0, noise, len(child_parent))
    key_score = np.log(key_weight[keys]) + rng.normal(0, noise, len(keys))
    out = np.empty_like(keys)
    out[np.argsort(-row_score, kind="stable")] = keys[np.argsort(-key_score, kind="stable")]
    return out


def group_position(group: np.ndarray) -> np.ndarray:
    """Position of each row within its run of equal, contiguous `group` values (0, 1, 2, …)."""
    starts = np.r_[0, np.flatnonzero(np.diff(group)) + 1]
    lengths = np.diff(np.r_[starts, len(group)])
    return np.arange(len(group)) - np.repeat(starts, lengths)


def hex32(rng: np.random.Generator, n: int) -> pa.Array:
    digits = np.frombuffer(b"0123456789abcdef", dtype=np.uint8)[rng.integers(0, 16, size=(n, 32))]
    return pa.array(np.frombuffer(digits.tobytes(), dtype="S32").astype("U32"), type=pa.string())


_CODES = [f"{chr(65 + i // 100)}{i % 100 * 7 % 1000:03d}" for i in range(2600)]


def codes(rng: np.random.Generator, n: int, first_letters: np.ndarray | None = None) -> pa.Array:
    """Soundex-shaped codes (a letter, three digits); with `first_letters` (0-25), starting with that letter."""
    letters = rng.integers(0, 26, n) if first_letters is None else first_letters
    return strings(_CODES, letters * 100 + rng.integers(0, 100, n))


def append_rows(table: pa.Table, rows: list[dict[str, Any]]) -> pa.Table:
    """`table` with `rows` appended (ids continue after the last one)."""
    if not rows:
        return table
    start = table.num_rows + 1
    extra = pa.Table.from_pylist([{"id": start + i, **r} for i, r in enumerate(rows)], schema=table.schema)
    return pa.concat_tables([table, extra])
