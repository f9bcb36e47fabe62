"""Normalised Levenshtein distance, the edit cost AlphaClean uses as a regulariser.

Only cells that actually changed are compared, so the per-pair Python DP stays
off the hot path; the cache makes repeated (old, new) pairs free.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any


@lru_cache(maxsize=65536)
def levenshtein(a: str, b: str) -> int:
    if a == b:
        return 0
    if len(a) < len(b):
        a, b = b, a
    previous = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        current = [i]
        for j, cb in enumerate(b, 1):
            current.append(min(previous[j] + 1, current[j - 1] + 1, previous[j - 1] + (ca != cb)))
        previous = current
    return previous[-1]


def one_edit(a: str, b: str) -> bool:
    """Whether b is a by exactly one edit: a character replaced, inserted or deleted, or two adjacent ones
    swapped (Damerau's single error, which covers most typing mistakes)."""
    if a == b or abs(len(a) - len(b)) > 1:
        return False
    if len(a) < len(b):
        a, b = b, a
    i = 0
    while i < len(b) and a[i] == b[i]:
        i += 1
    if len(a) != len(b):
        return a[i + 1 :] == b[i:]
    return a[i + 1 :] == b[i + 1 :] or (a[i + 2 :] == b[i + 2 :] and a[i : i + 2] == b[i : i + 2][::-1])


def edit_cost(old: Any, new: Any) -> float:
    """0 for equal values, 1 for a value set from or to NULL, else Levenshtein / longer length."""
    if old is None or new is None:
        return 0.0 if old is new else 1.0
    if isinstance(old, int | float) and isinstance(new, int | float) and not isinstance(old, bool):
        scale = max(abs(float(old)), abs(float(new)), 1e-12)
        return min(1.0, abs(float(old) - float(new)) / scale)
    a, b = str(old), str(new)
    return levenshtein(a, b) / max(len(a), len(b), 1)


def similarity(a: Any, b: Any) -> float:
    return 1.0 - edit_cost(a, b)
