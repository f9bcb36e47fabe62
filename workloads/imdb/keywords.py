"""`keyword` (common and queried keywords first) and `movie_keyword`, drawn from each title's main genre."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from rlqopt.workloads.imdb import vocab
from rlqopt.workloads.imdb.entities import CAP, Titles, fan_out
from rlqopt.workloads.imdb.harvest import Filter
from rlqopt.workloads.imdb.literals import literals, unmatched
from rlqopt.workloads.imdb.sampling import codes, foreign_keys, ints, zipf


def keyword(rng: np.random.Generator, n: int, filters: list[Filter]) -> tuple[pa.Table, list[str]]:
    """Keywords, most popular first: the common ones and the ones the queries name, then generated pairs."""
    head = [*vocab.COMMON_KEYWORDS, *(k for ks in vocab.GENRE_KEYWORDS.values() for k in ks)]
    head += literals(filters, "keyword", "keyword")
    head = list(dict.fromkeys(head))
    words = vocab.KEYWORD_WORDS
    pairs = [f"{a}-{b}" for a in words for b in words if a != b]
    extra = [pairs[i] for i in rng.permutation(len(pairs))]
    rounds = max(0, -(-(n - len(head) - len(extra)) // len(extra)))  # numbered variants when pairs run out
    extra += [f"{extra[i]}-{r}" for r in range(2, rounds + 2) for i in range(len(pairs))]
    keywords = [*head, *extra][:n]
    return (
        pa.table(
            {
                "id": ints(np.arange(1, n + 1)),
                "keyword": pa.array(keywords, type=pa.string()),
                "phonetic_code": codes(rng, n),
            }
        ),
        keywords,
    )


def movie_keyword(
    rng: np.random.Generator, n: int, t: Titles, keywords: list[str], sequels: np.ndarray, filters: list[Filter]
) -> pa.Table:
    """Keywords per movie; `sequels` (0-based title indices in a follows link) also get 'sequel'."""
    movie = fan_out(rng, t, n, "movie_keyword")
    m = len(movie)
    kw_weight = zipf(np.arange(len(keywords)), 1.0)
    global_kw = foreign_keys(kw_weight, m, CAP["keyword_mk"], rng)
    # Half of a movie's keywords come from its main genre's list.
    index = {k: i for i, k in enumerate(keywords)}
    genre_kw = global_kw.copy()
    for g, ks in vocab.GENRE_KEYWORDS.items():
        rows = np.flatnonzero(t.genre[movie] == vocab.GENRES.index(g))
        pool = np.array([index[k] for k in ks if k in index])
        if len(rows) and len(pool):
            genre_kw[rows] = pool[rng.integers(0, len(pool), len(rows))]
    keyword = np.where(rng.random(m) < 0.5, genre_kw, global_kw)
    # The heavy series' keywords are ones no query names (distinct while there are enough of them).
    generic = unmatched(pa.array(keywords, type=pa.string()), filters, "keyword", "keyword")
    for i in t.heavy:
        start, stop = np.searchsorted(movie, [i, i + 1])
        keyword[start:stop] = rng.choice(generic, size=stop - start, replace=stop - start > len(generic))
    if "sequel" in index:
        tagged = sequels[rng.random(len(sequels)) < 0.8]
        movie = np.concatenate([movie, tagged])
        keyword = np.concatenate([keyword, np.full(len(tagged), index["sequel"])])
    planted = [(i, index[k]) for i, f in t.facts.items() for k in f.keywords if k in index]
    if planted:
        movie = np.concatenate([movie, np.array([i for i, _ in planted])])
        keyword = np.concatenate([keyword, np.array([k for _, k in planted])])
    pairs = np.unique(movie.astype(np.int64) * len(keywords) + keyword)
    movie, keyword = pairs // len(keywords), pairs % len(keywords)
    return pa.table(
        {"id": ints(np.arange(1, len(pairs) + 1)), "movie_id": ints(movie + 1), "keyword_id": ints(keyword + 1)}
    )
