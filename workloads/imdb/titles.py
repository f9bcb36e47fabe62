"""The `title` table (kinds, years, genres, countries, the named and the heavy titles) and `aka_title`."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rlqopt.workloads.imdb import vocab
from rlqopt.workloads.imdb.countries import COUNTRY_NAMES, COUNTRY_SHARE
from rlqopt.workloads.imdb.entities import CAP, HEAVY_SHARE, Titles
from rlqopt.workloads.imdb.harvest import Filter
from rlqopt.workloads.imdb.literals import literals
from rlqopt.workloads.imdb.sampling import bounded_counts, choice, codes, hex32, ints, join, rank_of, strings, zipf

_KIND_POPULARITY = {"movie": 4.0, "tv series": 3.0, "tv mini series": 2.0, "video game": 1.0, "tv movie": 1.5}
_KIND_YEAR_SCALE = {"episode": 6.0, "movie": 22.0, "tv series": 10.0, "video game": 6.0, "video movie": 9.0}
_KIND_GENRES: dict[str, dict[str, float]] = {
    "movie": {"Drama": 5, "Comedy": 4, "Horror": 2, "Action": 2, "Thriller": 2, "Crime": 1, "Romance": 1,
              "Documentary": 2, "Animation": 1, "Sci-Fi": 1, "Adventure": 1, "Family": 1, "War": 0.5,
              "Western": 0.5, "Fantasy": 0.7, "Mystery": 0.5},
    "episode": {"Comedy": 4, "Drama": 4, "Reality-TV": 2, "Talk-Show": 2, "News": 1, "Documentary": 2,
                "Animation": 1, "Crime": 1, "Game-Show": 1, "Family": 1},
    "video game": {"Action": 4, "Adventure": 3, "Sci-Fi": 2, "Fantasy": 2, "Family": 1},
}  # fmt: skip
_DEFAULT_GENRES: dict[str, float] = {
    "Drama": 3,
    "Comedy": 3,
    "Documentary": 2,
    "Action": 1,
    "Thriller": 1,
    "Horror": 1,
    "Family": 1,
}


def title(rng: np.random.Generator, n: int, filters: list[Filter]) -> tuple[pa.Table, Titles]:
    kinds = list(vocab.KIND_SHARE)
    kind_idx = choice(rng, vocab.KIND_SHARE, n)
    kind = np.array([vocab.KIND_ID[k] for k in kinds])[kind_idx]
    boost = np.array([_KIND_POPULARITY.get(k, 0.6) for k in kinds])[kind_idx]
    rank = rank_of(rng.exponential(size=n) * boost)
    weight = zipf(rank, 0.9)
    scale = np.array([_KIND_YEAR_SCALE.get(k, 14.0) for k in kinds])[kind_idx]
    year = np.clip(2016 - np.floor(rng.exponential(scale)), 1880, 2019).astype(np.int32)
    announced = rng.random(n) < 0.02  # titles in production, with years after the 2013 snapshot as on IMDB
    year = np.where(announced, rng.integers(2014, 2020, n), year).astype(np.int32)
    year_null = (rng.random(n) < 0.03) & (rank > n // 10)
    year = np.where(year_null, 0, year)

    genre = np.empty(n, dtype=np.int64)
    for i, k in enumerate(kinds):
        rows = np.flatnonzero(kind_idx == i)
        table = _KIND_GENRES.get(k, _DEFAULT_GENRES)
        genre[rows] = np.array([vocab.GENRES.index(g) for g in table])[choice(rng, table, len(rows))]
    country = choice(rng, COUNTRY_SHARE, n)

    # Titles: "<Word> <Word>" or "The <Word> of <Word>"; episodes are "Episode #<season>.<episode>".
    words = list(vocab.TITLE_WORDS)
    w1, w2 = (strings(words, rng.integers(0, len(words), n)) for _ in range(2))
    shape = rng.random(n)
    plain = pc.if_else(pa.array(shape < 0.5), join(w1, " ", w2), join("The ", w1, " of ", w2))
    plain = pc.if_else(pa.array(shape > 0.85), w1, plain)
    episode = kind == vocab.KIND_ID["episode"]
    season = np.where(episode, 1 + np.floor(rng.exponential(2.0, n)), 0).astype(np.int64)
    episode_nr = np.where(episode, 1 + np.floor(rng.exponential(25.0, n)), 0).astype(np.int64)
    ep_title = join("Episode #", pa.array(season.astype(str)), ".", pa.array(episode_nr.astype(str)))
    title = pc.if_else(pa.array(episode), ep_title, plain)
    # The titles the JOB literals name go to the most popular movies, where the real ones are, with
    # the real ones' year, genre and country when vocab knows them.
    specials: list[tuple[str, vocab.TitleFact | None]] = []
    for witness in literals(filters, "title", "title"):
        specials += [(f.title, f) for f in vocab.TITLE_FACTS.get(witness, ())] or [(witness, None)]
    for witness in literals(filters, "name", "name"):
        specials += [(f.title, f) for f in vocab.PERSON_FACTS.get(witness, ())]
    movies_by_rank = np.flatnonzero(kind == vocab.KIND_ID["movie"])
    movies_by_rank = movies_by_rank[np.argsort(rank[movies_by_rank])][: len(specials)]
    title_list = title.to_pylist()
    facts: dict[int, vocab.TitleFact] = {}
    for j, (text, fact) in zip(movies_by_rank, specials, strict=False):
        title_list[j] = text
        if fact is not None:
            facts[int(j)] = fact
            year[j], genre[j], country[j] = (
                fact.year,
                vocab.GENRES.index(fact.genre),
                COUNTRY_NAMES.index(fact.country),
            )
        elif year[j] < 2001:  # the other named titles are 2000s films in the queries' year ranges
            year[j] = 2001 + rng.integers(0, 10)
    title = pa.array(title_list, type=pa.string())

    series = np.flatnonzero(kind == vocab.KIND_ID["tv series"])
    # The heavy series: away from the popular titles the literals name, started 2000-2015, mostly animated
    # sitcoms (voice casts) and talk shows.
    obscure = series[rank[series] >= n // 10]
    heavy = np.sort(rng.choice(obscure, size=min(len(obscure), max(1, round(n * HEAVY_SHARE))), replace=False))
    year[heavy] = rng.integers(2000, 2016, len(heavy))
    heavy_genres = {"Animation": 3, "Comedy": 1, "Talk-Show": 1}
    genre[heavy] = np.array([vocab.GENRES.index(g) for g in heavy_genres])[choice(rng, heavy_genres, len(heavy))]
    has_series = episode & (len(series) > 0)
    episode_of = series[rng.integers(0, max(len(series), 1), n) % max(len(series), 1)] + 1 if len(series) else None
    series_start = np.where(year > 0, year, 2000)
    is_series = kind == vocab.KIND_ID["tv series"]
    series_years = join(
        pa.array(series_start.astype(str)),
        "-",
        pa.array(np.minimum(series_start + rng.integers(0, 9, n), 2015).astype(str)),
    )
    ids = np.arange(1, n + 1)
    table = pa.table(
        {
            "id": ints(ids),
            "title": title,
            "imdb_index": strings(["I", "II"], rng.integers(0, 2, n), rng.random(n) > 0.03),
            "kind_id": ints(kind),
            "production_year": ints(year, year == 0),
            "imdb_id": ints(np.zeros(n), np.ones(n, dtype=bool)),
            "phonetic_code": codes(rng, n),
            "episode_of_id": ints(episode_of if episode_of is not None else np.zeros(n), ~has_series),
            "season_nr": ints(season, ~episode),
            "episode_nr": ints(episode_nr, ~episode),
            "series_years": pc.if_else(pa.array(is_series), series_years, pa.nulls(n, pa.string())),
            "md5sum": hex32(rng, n),
        }
    )
    return table, Titles(kind, year, weight, rank, genre, country, title, facts, heavy)


def aka_title(rng: np.random.Generator, n: int, t: Titles, title: pa.Table) -> pa.Table:
    movie = np.repeat(np.arange(len(t.kind)), bounded_counts(t.weight, n, CAP["aka_title"], rng))
    m = len(movie)
    take = pa.array(movie)
    country = strings(COUNTRY_NAMES, choice(rng, COUNTRY_SHARE, m))
    return pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "movie_id": ints(movie + 1),
            "title": join(t.title.take(take), " (", country, ")"),
            "imdb_index": pa.nulls(m, pa.string()),
            "kind_id": ints(t.kind[movie]),
            "production_year": title["production_year"].combine_chunks().take(take),
            "phonetic_code": codes(rng, m),
            "episode_of_id": title["episode_of_id"].combine_chunks().take(take),
            "season_nr": title["season_nr"].combine_chunks().take(take),
            "episode_nr": title["episode_nr"].combine_chunks().take(take),
            "note": join("(", country, ") (alternative title)"),
            "md5sum": hex32(rng, m),
        }
    )
