"""What the tables drawn after `title` and `name` depend on: each title's and person's attributes, and how
the fact tables' rows fan out over titles (the caps and the heavy series of `synth`'s docstring).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from rlqopt.workloads.imdb import vocab
from rlqopt.workloads.imdb.sampling import bounded_counts

# Per-parent fan-out ceilings (see `synth`'s docstring).
CAP = {
    "cast_info": 60, "movie_info": 30, "movie_keyword": 25, "movie_companies": 12, "aka_title": 4,
    "person_cast": 80, "person_info": 15, "aka_name": 4, "char_cast": 120, "company_mc": 150, "keyword_mk": 400,
}  # fmt: skip
# The long-running TV series (see `synth`'s docstring): this share of the titles, with this many rows each
# in the fact tables, whatever the scale.
HEAVY_SHARE = 0.00008
HEAVY = {"cast_info": 15000, "movie_info": 6000, "movie_keyword": 1200, "movie_companies": 900}


@dataclass(frozen=True)
class Titles:
    """Per-title attributes later tables depend on (0-based index = id - 1)."""

    kind: np.ndarray  # kind_type id
    year: np.ndarray  # production year (0 = NULL)
    weight: np.ndarray  # popularity weight
    rank: np.ndarray  # popularity rank, 0 = most popular
    genre: np.ndarray  # index into vocab.GENRES
    country: np.ndarray  # index into vocab.COUNTRIES
    title: pa.Array
    facts: dict[int, vocab.TitleFact]  # famous titles (by index) and what the real IMDB says about them
    heavy: np.ndarray  # the long-running series with the big fan-out (sorted indices)


@dataclass(frozen=True)
class People:
    gender: np.ndarray  # 0 m, 1 f, 2 NULL
    weight: np.ndarray
    surname: np.ndarray
    given: np.ndarray  # index into the gender's given-name list (NULL gender uses the male list)
    named: dict[str, int]  # famous people's names -> index


def fan_out(rng: np.random.Generator, t: Titles, n: int, table: str) -> np.ndarray:
    """The 0-based title of each of about `n` rows of a fact table, sorted: `HEAVY[table]` for each heavy series,
    the rest in proportion to popularity, at most `CAP[table]` per title."""
    weight = t.weight.copy()
    weight[t.heavy] = 0.0
    counts = bounded_counts(weight, max(0, n - HEAVY[table] * len(t.heavy)), CAP[table], rng)
    counts[t.heavy] = HEAVY[table]
    return np.repeat(np.arange(len(t.kind)), counts)
