"""A synthetic IMDB with the JOB schema, generated with numpy so that JOB keeps its character.

What makes join ordering matter on the real IMDB, and what this generator reproduces:

* **Skew with a ceiling.** Every foreign key is Zipf-distributed over a popularity order (popular
  titles have many cast, info, keyword and company rows; popular people play in many titles), but
  each parent's fan-out is capped (`CAP`), so the popular titles the queries' literals select stay
  cheap to join. Raising the caps does not widen the join-order spread: those popular titles get the
  extra fan-out too, so the good plans slow down about as much as the bad ones.
* **A few heavy series** (`HEAVY`, `HEAVY_SHARE`). Where the real IMDB's fan-out runs to thousands is
  long-running TV series, which most JOB filters exclude. A small share of obscure 'tv series' titles
  (2 at sf 0.01, started 2000-2015, mostly animated, so their casts are voice credits) get thousands
  of cast_info, movie_info, movie_keyword and movie_companies rows each, whatever the scale, drawn so
  that no query literal selects them: keywords and companies no query names, companies from countries
  no query names, company credits without notes, info rows past the leading genre/country/date rows
  of free-text kinds (plot, trivia, quotes …). A plan that applies the filters first never touches
  them; a join order that joins two of those fact tables on movie_id before the filter that excludes
  the series pays the product of their fan-outs (docs/workloads.md has the measurements; DuckDB
  pushes join keys from the later hash-join build sides into the first table's scan, which blunts
  most bad orders there).
* **Correlation.** A title's kind drives its production year, popularity and kind of links; its main
  genre drives its keywords; its home country drives its countries, languages, release dates,
  company notes and companies. Independent columns would make every estimator look good.
* **Real lookup tables** (`vocab`) and **the JOB literals** (`harvest`): the strings the 113 queries
  filter on occur at plausible frequencies, the most specific ones (``'Shrek 2'``,
  ``'%Downey%Robert%'``) on the most popular entities, where the real ones sit too.

Row counts are the real database's times `sf` (cast_info about 36M at sf 1). Everything is drawn
from generators seeded by (seed, table), so a seed gives identical data whatever else changes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from rich.progress import Progress

from connectors.base import Connector
from workloads.imdb import vocab
from workloads.imdb.harvest import Filter, load_filters
from workloads.imdb.sampling import (
    append_rows,
    assortative,
    bounded_counts,
    choice,
    codes,
    foreign_keys,
    group_position,
    hex32,
    ints,
    join,
    rank_of,
    rng_for,
    strings,
    zipf,
)
from workloads.job.imdb_csv import schema
from workloads.loading import LoadReport, load

# Bump when the generator changes, so cached files from an older version are not reused.
GENERATOR_VERSION = 2

REAL_ROWS = {
    "aka_name": 901_343, "aka_title": 361_472, "cast_info": 36_244_344, "char_name": 3_140_339,
    "company_name": 234_997, "complete_cast": 135_086, "keyword": 134_170, "movie_companies": 2_609_129,
    "movie_info": 14_835_720, "movie_info_idx": 1_380_035, "movie_keyword": 4_523_930, "movie_link": 29_997,
    "name": 4_167_491, "person_info": 2_963_664, "title": 2_528_312,
}  # fmt: skip
MIN_ROWS = {"keyword": 400, "company_name": 300, "movie_link": 100, "complete_cast": 100}
# Tables kept denser than the real ratio. The link queries (JOB 7, 11, 21, 27, 33) need a followed-by
# chain through several other filters; at the real 1.2% of titles almost none survive at small scale.
DENSER = {"movie_link": 4.0}

# Per-parent fan-out ceilings (see the module docstring).
CAP = {
    "cast_info": 60, "movie_info": 30, "movie_keyword": 25, "movie_companies": 12, "aka_title": 4,
    "person_cast": 80, "person_info": 15, "aka_name": 4, "char_cast": 120, "company_mc": 150, "keyword_mk": 400,
}  # fmt: skip
# The long-running TV series (see the module docstring): this share of the titles, with this many rows each
# in the fact tables, whatever the scale.
HEAVY_SHARE = 0.00008
HEAVY = {"cast_info": 15000, "movie_info": 6000, "movie_keyword": 1200, "movie_companies": 900}


def rows_at(sf: float) -> dict[str, int]:
    """Target row count of each generated table at scale `sf`."""
    return {t: max(MIN_ROWS.get(t, 1), round(n * sf * DENSER.get(t, 1.0))) for t, n in REAL_ROWS.items()}


def _witness(pattern: str) -> str:
    """A readable string matching a LIKE pattern: inner wildcards become spaces, outer ones vanish."""
    return " ".join(pattern.replace("_", "x").replace("%", " ").split())


def _literals(filters: list[Filter], table: str, column: str, *, context: str | None = None) -> list[str]:
    """Distinct positive literals (= and IN values, LIKE witnesses) the JOB queries use on table.column."""
    found: dict[str, None] = {}
    for f in filters:
        if f.table != table or f.column != column or f.op.startswith("not") or f.op == "<>":
            continue
        if context is not None and context not in (f.context or []):
            continue
        for v in f.values:
            found[_witness(v) if f.op == "like" else v] = None
    return list(found)


def _unmatched(values: pa.Array, filters: list[Filter], table: str, column: str) -> np.ndarray:
    """Indices of the `values` that no JOB filter on table.column (=, IN or LIKE) selects."""
    hit = np.zeros(len(values), dtype=bool)
    for f in filters:
        if f.table == table and f.column == column and f.op in ("=", "in", "like"):
            for v in f.values:
                match = pc.match_like(values, v) if f.op == "like" else pc.equal(values, v)
                hit |= pc.fill_null(match, False).to_numpy(zero_copy_only=False)
    return np.flatnonzero(~hit)


# -- the generator -------------------------------------------------------------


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


def _fan_out(rng: np.random.Generator, t: Titles, n: int, table: str) -> np.ndarray:
    """The 0-based title of each of about `n` rows of a fact table, sorted: `HEAVY[table]` for each heavy series,
    the rest in proportion to popularity, at most `CAP[table]` per title."""
    weight = t.weight.copy()
    weight[t.heavy] = 0.0
    counts = bounded_counts(weight, max(0, n - HEAVY[table] * len(t.heavy)), CAP[table], rng)
    counts[t.heavy] = HEAVY[table]
    return np.repeat(np.arange(len(t.kind)), counts)


_COUNTRY_NAMES = list(vocab.COUNTRIES)
_COUNTRY_SHARE = np.array([v[2] for v in vocab.COUNTRIES.values()])
_LANGUAGES = list(dict.fromkeys(v[0] for v in vocab.COUNTRIES.values()))
_COUNTRY_LANGUAGE = np.array([_LANGUAGES.index(v[0]) for v in vocab.COUNTRIES.values()])
_COUNTRY_CODES = list(dict.fromkeys(v[1] for v in vocab.COUNTRIES.values()))
_COUNTRY_CODE = np.array([_COUNTRY_CODES.index(v[1]) for v in vocab.COUNTRIES.values()])


def _lookup_tables() -> dict[str, pa.Table]:
    def table(labels: tuple[str, ...], column: str) -> pa.Table:
        return pa.table({"id": ints(np.arange(1, len(labels) + 1)), column: pa.array(labels, type=pa.string())})

    return {
        "kind_type": table(vocab.KIND_TYPE, "kind"),
        "company_type": table(vocab.COMPANY_TYPE, "kind"),
        "role_type": table(vocab.ROLE_TYPE, "role"),
        "link_type": table(vocab.LINK_TYPE, "link"),
        "comp_cast_type": table(vocab.COMP_CAST_TYPE, "kind"),
        "info_type": table(vocab.INFO_TYPE, "info"),
    }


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


def _titles(rng: np.random.Generator, n: int, filters: list[Filter]) -> tuple[pa.Table, Titles]:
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
    country = choice(rng, _COUNTRY_SHARE, n)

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
    for witness in _literals(filters, "title", "title"):
        specials += [(f.title, f) for f in vocab.TITLE_FACTS.get(witness, ())] or [(witness, None)]
    for witness in _literals(filters, "name", "name"):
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
                _COUNTRY_NAMES.index(fact.country),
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


def _given_names(gender: np.ndarray, given: np.ndarray) -> pa.Array:
    female, male = vocab.GIVEN_FEMALE, vocab.GIVEN_MALE
    return pc.if_else(pa.array(gender == 1), strings(female, given % len(female)), strings(male, given % len(male)))


def _like(pattern: str, text: str) -> bool:
    """SQL LIKE, for checking generated names against the queries' patterns."""
    regex = "".join(".*" if c == "%" else "." if c == "_" else re.escape(c) for c in pattern)
    return re.fullmatch(regex, text, flags=re.DOTALL) is not None


def _people(
    rng: np.random.Generator, n: int, filters: list[Filter], facts: dict[int, vocab.TitleFact]
) -> tuple[pa.Table, People]:
    gender = choice(rng, [0.55, 0.32, 0.13], n)
    rank = rank_of(rng.random(n))
    weight = zipf(rank, 0.8)
    surname = rng.integers(0, len(vocab.SURNAMES), n)
    male, female = list(vocab.GIVEN_MALE), list(vocab.GIVEN_FEMALE)
    given = np.where(gender == 1, rng.integers(0, len(female), n), rng.integers(0, len(male), n))
    surnames = strings(vocab.SURNAMES, surname)
    given_names = _given_names(gender, given)
    names = join(surnames, ", ", given_names).to_pylist()
    # The famous people of `facts` are the most popular of their gender; other multi-word JOB patterns
    # ('%Downey%Robert%') name the next most popular men ("Downey, Robert").
    famous = dict.fromkeys((person, sex) for f in facts.values() for person, sex, *_ in f.cast)
    patterns = [f"%{w.replace(' ', '%')}%" for w in _literals(filters, "name", "name") if " " in w]
    unmatched = [p for p in patterns if not any(_like(p, person) for person, _ in famous)]
    wanted = [*famous, *((p.strip("%").replace("%", ", ", 1).replace("%", " "), "m") for p in unmatched)]
    by_rank = np.argsort(rank, kind="stable")
    named: dict[str, int] = {}
    for person, sex in wanted:
        free = by_rank[(gender[by_rank] == (1 if sex == "f" else 0)) & ~np.isin(by_rank, list(named.values()))]
        if len(free) == 0:
            break
        names[int(free[0])] = person
        named[person] = int(free[0])
    letters = np.array([ord(s[0]) - 65 for s in vocab.SURNAMES])[surname]
    table = pa.table(
        {
            "id": ints(np.arange(1, n + 1)),
            "name": pa.array(names, type=pa.string()),
            "imdb_index": strings(["I", "II", "III"], rng.integers(0, 3, n), rng.random(n) > 0.05),
            "imdb_id": ints(np.zeros(n), np.ones(n, dtype=bool)),
            "gender": strings(["m", "f", "m"], gender, gender == 2),
            "name_pcode_cf": codes(rng, n, letters),
            "name_pcode_nf": codes(rng, n),
            "surname_pcode": codes(rng, n, letters),
            "md5sum": hex32(rng, n),
        }
    )
    return table, People(gender, weight, surname, given, named)


def _char_names(rng: np.random.Generator, n: int, filters: list[Filter], facts: dict[int, vocab.TitleFact]) -> pa.Table:
    """Character names, most popular first: the stock characters, then "Given Surname" combinations."""
    played = [c[4] for f in facts.values() for c in f.cast]
    stock = list(dict.fromkeys([*vocab.CHARACTERS, *_literals(filters, "char_name", "name"), *played]))
    given = list(vocab.GIVEN_MALE + vocab.GIVEN_FEMALE)
    generated = join(
        strings(given, rng.integers(0, len(given), n)),
        " ",
        strings(vocab.SURNAMES, rng.integers(0, len(vocab.SURNAMES), n)),
    ).to_pylist()
    names = (stock + generated)[:n]
    return pa.table(
        {
            "id": ints(np.arange(1, n + 1)),
            "name": pa.array(names, type=pa.string()),
            "imdb_index": pa.nulls(n, pa.string()),
            "imdb_id": ints(np.zeros(n), np.ones(n, dtype=bool)),
            "name_pcode_nf": codes(rng, n),
            "surname_pcode": codes(rng, n),
            "md5sum": hex32(rng, n),
        }
    )


def _companies(rng: np.random.Generator, n: int, filters: list[Filter]) -> tuple[pa.Table, np.ndarray]:
    """Companies (famous ones first, so they are the popular ones) and each one's country index."""
    famous = dict(vocab.FAMOUS_COMPANIES)
    by_code = {code: _COUNTRY_CODES.index(code) for code in _COUNTRY_CODES}
    for name in _literals(filters, "company_name", "name"):
        famous.setdefault(name, "[us]")
    country = choice(rng, _COUNTRY_SHARE, n)
    head = min(len(famous), n)
    country[:head] = [
        _COUNTRY_CODE.tolist().index(by_code[c]) if c in by_code else 0 for c in list(famous.values())[:head]
    ]
    suffixes = list(vocab.COMPANY_SUFFIXES)
    base = join(
        strings(vocab.SURNAMES, rng.integers(0, len(vocab.SURNAMES), n)),
        " ",
        strings(suffixes, rng.integers(0, len(suffixes), n)),
    ).to_pylist()
    names = [*list(famous)[:head], *base[head:]]
    code = _COUNTRY_CODE[country]
    table = pa.table(
        {
            "id": ints(np.arange(1, n + 1)),
            "name": pa.array(names, type=pa.string()),
            "country_code": strings(_COUNTRY_CODES, code, (rng.random(n) < 0.08) & (np.arange(n) >= head)),
            "imdb_id": ints(np.zeros(n), np.ones(n, dtype=bool)),
            "name_pcode_nf": codes(rng, n),
            "name_pcode_sf": codes(rng, n),
            "md5sum": hex32(rng, n),
        }
    )
    return table, country


def _keywords(rng: np.random.Generator, n: int, filters: list[Filter]) -> tuple[pa.Table, list[str]]:
    """Keywords, most popular first: the common ones and the ones the queries name, then generated pairs."""
    head = [*vocab.COMMON_KEYWORDS, *(k for ks in vocab.GENRE_KEYWORDS.values() for k in ks)]
    head += _literals(filters, "keyword", "keyword")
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


def _movie_keyword(
    rng: np.random.Generator, n: int, t: Titles, keywords: list[str], sequels: np.ndarray, filters: list[Filter]
) -> pa.Table:
    """Keywords per movie; `sequels` (0-based title indices in a follows link) also get 'sequel'."""
    movie = _fan_out(rng, t, n, "movie_keyword")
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
    generic = _unmatched(pa.array(keywords, type=pa.string()), filters, "keyword", "keyword")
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


_MOVIE_INFO_TYPES = {
    "release dates": 14, "genres": 6, "countries": 5, "languages": 5, "runtimes": 7, "color info": 5,
    "sound mix": 4, "certificates": 6, "locations": 5, "plot": 5, "taglines": 2, "trivia": 4, "goofs": 3,
    "quotes": 3, "tech info": 5, "budget": 1.5, "production dates": 1, "filming dates": 1, "gross": 1,
    "opening weekend": 0.5, "copyright holder": 0.5, "mpaa": 1, "crazy credits": 0.5, "alternate versions": 1,
    "soundtrack": 2,
}  # fmt: skip
# How much likelier (or rarer) each info type is for the title kinds other than movies.
_INFO_BY_KIND: dict[str, dict[str, float]] = {
    "episode": {"budget": 0.05, "gross": 0.05, "opening weekend": 0.0, "mpaa": 0.05, "certificates": 0.3,
                "plot": 3.0, "locations": 0.5, "production dates": 0.3, "filming dates": 0.3, "taglines": 0.2},
    "tv series": {"budget": 0.2, "gross": 0.1, "opening weekend": 0.0, "mpaa": 0.1, "plot": 2.0, "taglines": 0.3},
    "video game": {"budget": 0.3, "gross": 0.2, "opening weekend": 0.0, "tech info": 3.0, "certificates": 2.0,
                   "locations": 0.1, "soundtrack": 0.3, "filming dates": 0.0},
}  # fmt: skip
# A movie's first info rows are always these, so genre, country and language are known for most movies.
_LEADING_INFO = ("genres", "countries", "release dates", "languages", "genres", "release dates")
# The heavy series' other info rows: free text of the kinds an episode guide piles up.
_CHATTER = {"plot": 5, "trivia": 4, "quotes": 3, "goofs": 2, "crazy credits": 1, "alternate versions": 1,
            "soundtrack": 2, "taglines": 1}  # fmt: skip
_TEXT = [
    f"{a} {b.lower()} {c.lower()}."
    for a in vocab.TITLE_WORDS[:20]
    for b in vocab.TITLE_WORDS[20:30]
    for c in vocab.TITLE_WORDS[30:35]
]


def _release_dates(rng: np.random.Generator, country: np.ndarray, year: np.ndarray) -> pa.Array:
    n = len(country)
    day = pa.array(rng.integers(1, 29, n).astype(str))
    month = strings(vocab.MONTHS, rng.integers(0, 12, n))
    when = pa.array(np.where(year > 0, year, 2005).astype(str))
    full = join(strings(_COUNTRY_NAMES, country), ":", day, " ", month, " ", when)
    return pc.if_else(pa.array(rng.random(n) < 0.85), full, join(strings(_COUNTRY_NAMES, country), ":", when))


def _with_literals(
    rng: np.random.Generator, base: pa.Array, extra: list[str], share: float, rows: np.ndarray
) -> pa.Array:
    """Replace a `share` of the `rows` of `base` by the query literals in `extra` (uniformly among them)."""
    if not extra or not len(rows):
        return base
    pick = rows[rng.random(len(rows)) < share]
    values = base.to_numpy(zero_copy_only=False).astype(object)
    values[pick] = np.array(extra, dtype=object)[rng.integers(0, len(extra), len(pick))]
    return pa.array(values, type=pa.string())


def _movie_info(rng: np.random.Generator, n: int, t: Titles, filters: list[Filter]) -> pa.Table:
    movie = _fan_out(rng, t, n, "movie_info")
    m = len(movie)
    pos = group_position(movie)
    names = np.array(list(_MOVIE_INFO_TYPES), dtype=object)
    kind = np.empty(m, dtype=object)
    title_kind = t.kind[movie]
    for label, kind_id in vocab.KIND_ID.items():
        rows = np.flatnonzero(title_kind == kind_id)
        scale = _INFO_BY_KIND.get(label, {})
        weights = [w * scale.get(name, 1.0) for name, w in _MOVIE_INFO_TYPES.items()]
        kind[rows] = names[choice(rng, weights, len(rows))]
    for k, label in enumerate(_LEADING_INFO):
        kind[pos == k] = label
    chatter = np.flatnonzero(np.isin(movie, t.heavy) & (pos >= len(_LEADING_INFO)))
    kind[chatter] = np.array(list(_CHATTER), dtype=object)[choice(rng, _CHATTER, len(chatter))]
    home = t.country[movie]
    other = choice(rng, _COUNTRY_SHARE, m)
    country = np.where((pos < 3) | (rng.random(m) < 0.4), home, other)
    year = t.year[movie] + (rng.random(m) < 0.3)
    genre = np.where(
        pos == 0, t.genre[movie], choice(rng, [5 if g in ("Drama", "Comedy") else 1 for g in vocab.GENRES], m)
    )
    language = np.where(rng.random(m) < 0.8, _COUNTRY_LANGUAGE[home], _COUNTRY_LANGUAGE[other])
    runtime = pa.array(np.clip(rng.normal(95, 25, m), 3, 300).astype(int).astype(str))
    candidates = {
        "genres": strings(vocab.GENRES, genre),
        "countries": strings(_COUNTRY_NAMES, country),
        "languages": strings(_LANGUAGES, language),
        "release dates": _release_dates(rng, country, year),
        "runtimes": pc.if_else(pa.array(rng.random(m) < 0.5), join("USA:", runtime), runtime),
        "budget": join("$", pa.array((rng.integers(1, 200, m) * 100_000).astype(str))),
        # black and white until the 1950s, colour after the 1960s
        "color info": strings(
            ["Color", "Black and White"],
            (rng.random(m) < np.clip((1965 - np.where(year > 0, year, 2000)) / 30, 0.02, 1.0)).astype(int),
        ),
    }
    info = strings(_TEXT, rng.integers(0, len(_TEXT), m))
    for label, values in candidates.items():
        info = pc.if_else(pa.array(kind == label), values, info)
    # Literals the queries look for under a type ('Denish' as a country) that the lists above lack.
    known = set(vocab.GENRES) | set(_COUNTRY_NAMES) | set(_LANGUAGES)
    for label in ("genres", "countries", "languages"):
        extra = [v for v in _literals(filters, "movie_info", "info", context=label) if v not in known]
        info = _with_literals(rng, info, extra, 0.03, np.flatnonzero(kind == label))
    untyped = [f for f in filters if f.table == "movie_info" and f.context is None]
    extra = [v for v in _literals(untyped, "movie_info", "info") if v not in known]
    info = _with_literals(rng, info, extra, 0.02, np.flatnonzero(kind == "countries"))
    notes = ["(internet)", "(premiere)", "(limited)", "(DVD premiere)", "(festival)", "(TV premiere)"]
    release = kind == "release dates"
    note_null = np.where(release, rng.random(m) < 0.45, rng.random(m) < 0.9)
    note_idx = np.where(release, choice(rng, [5, 2, 1, 1, 1, 1], m), rng.integers(0, len(notes), m))
    table = pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "movie_id": ints(movie + 1),
            "info_type_id": ints(np.array([vocab.INFO_ID[k] for k in kind])),
            "info": info,
            "note": strings(notes, note_idx, note_null),
        }
    )
    budgets = [
        {"movie_id": i + 1, "info_type_id": vocab.INFO_ID["budget"], "info": f.budget, "note": None}
        for i, f in t.facts.items()
        if f.budget is not None
    ]
    return append_rows(table, budgets)


def _movie_info_idx(rng: np.random.Generator, n: int, t: Titles, sf: float) -> pa.Table:
    """Ratings: rating, votes and votes distribution for the rated movies; top 250 and bottom 10 ranks."""
    n_movies = len(t.kind)
    rated = rng.choice(n_movies, size=min(n // 3, n_movies), replace=False, p=t.weight / t.weight.sum())
    known = {i: f.rating for i, f in t.facts.items() if f.rating is not None}
    rated = np.unique(np.concatenate([rated, np.array(list(known), dtype=np.int64)]))
    k = len(rated)
    # Popular titles rate higher; a minority of ratings is spread over the whole scale (the flops).
    percentile = 1.0 - t.rank[rated] / n_movies
    rating = np.where(rng.random(k) < 0.12, rng.uniform(1.0, 9.9, k), rng.normal(5.6 + 1.6 * percentile, 1.1))
    rating = np.round(np.clip(rating, 1.0, 9.9), 1)
    for i, value in known.items():
        rating[np.searchsorted(rated, i)] = value
    votes = (5 + t.weight[rated] / t.weight.max() * 500_000 * rng.lognormal(0, 0.5, k)).astype(np.int64)
    movies_rated = t.kind[rated] == vocab.KIND_ID["movie"]
    by_quality = np.argsort(-(rating + np.log10(votes)) * np.where(movies_rated, 1, 0.0), kind="stable")
    top = by_quality[: min(max(25, round(250 * sf)), int(movies_rated.sum()) // 2)]
    recent = (t.year[rated] >= 2000) & (t.year[rated] <= 2012)  # the real bottom 10 are 2000s releases
    well_known = votes >= np.median(votes)  # the chart needs enough votes, so obscure flops do not count
    bottom = np.argsort(np.where(movies_rated & recent & well_known, rating, 99), kind="stable")[:10]
    rating[top] = np.maximum(rating[top], 8.0)
    rating[bottom] = np.minimum(rating[bottom], 2.9)
    distribution = strings(
        [f"{a}{b}000{c}1{a}{b}" for a in "0123456789" for b in "01234" for c in ".*12"], rng.integers(0, 200, k)
    )
    movie = np.concatenate([rated, rated, rated, rated[top], rated[bottom]])
    info_type = np.concatenate(
        [np.full(k, vocab.INFO_ID[label]) for label in ("votes distribution", "votes", "rating")]
        + [np.full(len(top), vocab.INFO_ID["top 250 rank"]), np.full(len(bottom), vocab.INFO_ID["bottom 10 rank"])]
    )
    info = pa.concat_arrays(
        [
            distribution,
            pa.array(votes.astype(str)),
            pa.array(np.char.mod("%.1f", rating)),
            pa.array(np.arange(1, len(top) + 1).astype(str)),
            pa.array(np.arange(1, len(bottom) + 1).astype(str)),
        ]
    )
    order = np.argsort(movie, kind="stable")
    m = len(movie)
    return pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "movie_id": ints(movie[order] + 1),
            "info_type_id": ints(info_type[order]),
            "info": info.take(pa.array(order)),
            "note": pa.nulls(m, pa.string()),
        }
    )


_MEDIA = ("theatrical", "TV", "VHS", "DVD", "Blu-ray", "video", "all media")
_PRODUCTION_NOTES = {
    "(co-production)": 6, "(presents)": 4, "(in association with)": 3, "(as Metro-Goldwyn-Mayer Pictures)": 0.5,
    "(uncredited)": 2, "(production)": 2, "(with the participation of)": 1, "(in co-production with)": 1,
}  # fmt: skip
_OTHER_NOTES = ("(uncredited)", "(visual effects)", "(special effects)", "(additional)", "(post-production)")


def _movie_companies(
    rng: np.random.Generator,
    n: int,
    t: Titles,
    company_country: np.ndarray,
    company_weight: np.ndarray,
    companies: pa.Table,
    filters: list[Filter],
) -> pa.Table:
    movie = _fan_out(rng, t, n, "movie_companies")
    m = len(movie)
    company = foreign_keys(company_weight, m, CAP["company_mc"], rng)
    # Most of a movie's companies come from its home country.
    home = t.country[movie]
    local = rng.random(m) < 0.6
    for c in range(len(_COUNTRY_NAMES)):
        pool = np.flatnonzero(company_country == c)
        rows = np.flatnonzero(local & (home == c))
        if len(pool) and len(rows):
            w = company_weight[pool]
            company[rows] = pool[rng.choice(len(pool), size=len(rows), p=w / w.sum())]
    # The heavy series' companies are ones whose name and country no query names; their credits carry no note.
    names, country_codes = (companies[c].combine_chunks() for c in ("name", "country_code"))
    generic = np.intersect1d(
        _unmatched(names, filters, "company_name", "name"),
        _unmatched(country_codes, filters, "company_name", "country_code"),
    )
    heavy = np.isin(movie, t.heavy)
    company[heavy] = generic[rng.integers(0, len(generic), int(heavy.sum()))]
    ctype = 1 + choice(rng, [0.45, 0.42, 0.04, 0.09], m)
    # Distributor-style notes: "(2006) (USA) (theatrical)", or "(worldwide) (all media)".
    # The release a note dates is mostly the production year or soon after, now and then the year before.
    offset = np.array([-1, 0, 0, 0, 1, 1, 2, 3, 5])[rng.integers(0, 9, m)]
    year = np.where(t.year[movie] > 0, t.year[movie], 2005) + offset
    where = np.where(rng.random(m) < 0.6, home, company_country[company])
    dated = join(
        "(",
        pa.array(year.astype(str)),
        ") (",
        strings(_COUNTRY_NAMES, where),
        ") (",
        strings(_MEDIA, choice(rng, [4, 3, 2, 3, 1, 1, 1], m)),
        ")",
    )
    worldwide = join("(", pa.array(year.astype(str)), ") (worldwide) (all media)")
    dated = pc.if_else(pa.array(rng.random(m) < 0.12), worldwide, dated)
    tags = strings(list(_PRODUCTION_NOTES), choice(rng, _PRODUCTION_NOTES, m))
    other = strings(_OTHER_NOTES, rng.integers(0, len(_OTHER_NOTES), m))
    producer = ctype == 2
    use_dated = np.where(ctype == 1, rng.random(m) < 0.9, np.where(producer, rng.random(m) < 0.4, False))
    note = pc.if_else(pa.array(use_dated), dated, pc.if_else(pa.array(producer), tags, other))
    null = np.where(ctype == 1, rng.random(m) < 0.15, np.where(producer, rng.random(m) < 0.35, rng.random(m) < 0.6))
    null |= heavy
    table = pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "movie_id": ints(movie + 1),
            "company_id": ints(company + 1),
            "company_type_id": ints(ctype),
            "note": pc.if_else(pa.array(null), pa.nulls(m, pa.string()), note),
        }
    )
    company_id = {name: i + 1 for i, name in reversed(list(enumerate(names.to_pylist())))}
    famous = [
        {
            "movie_id": movie_idx + 1,
            "company_id": company_id[name],
            "company_type_id": vocab.COMPANY_TYPE.index(kind) + 1,
            "note": note_text,
        }
        for movie_idx, fact in t.facts.items()
        for name, kind, note_text in fact.companies
        if name in company_id
    ]
    return append_rows(table, famous)


_ROLE_BY_GENDER: tuple[dict[str, float], ...] = (
    # male
    {"actor": 62, "producer": 7, "writer": 8, "director": 6, "cinematographer": 3, "composer": 3, "editor": 3,
     "miscellaneous crew": 5, "production designer": 1, "guest": 2},
    # female
    {"actress": 62, "producer": 7, "writer": 7, "director": 3, "costume designer": 5, "editor": 3,
     "miscellaneous crew": 8, "composer": 1, "guest": 2, "production designer": 2},
    # unknown
    {"miscellaneous crew": 30, "producer": 15, "writer": 15, "director": 10, "cinematographer": 10,
     "composer": 10, "editor": 5, "costume designer": 3, "production designer": 2},
)  # fmt: skip
_CAST_NOTES: dict[str, dict[str | None, float]] = {
    "acting": {None: 60, "(uncredited)": 12, "(voice)": 5, "(voice: English version)": 2,
               "(voice: Japanese version)": 1.5, "(voice) (uncredited)": 1.5, "(archive footage)": 5,
               "(credit only)": 2, "(singing voice)": 2, "(as a child)": 2, "(producer)": 1},
    "producer": {"(producer)": 35, "(executive producer)": 30, "(co-producer)": 10, "(associate producer)": 10,
                 "(line producer)": 5, None: 10},
    "writer": {"(writer)": 25, "(written by)": 15, "(story)": 10, "(head writer)": 5, "(story editor)": 5,
               "(screenplay)": 10, "(novel)": 5, "(teleplay)": 5, "(characters)": 5, None: 15},
    "crew": {None: 70, "(uncredited)": 15, "(assistant)": 8, "(second unit)": 7},
    # actors of animated titles mostly lend their voice
    "voice": {"(voice)": 60, "(voice: English version)": 15, "(voice: Japanese version)": 10,
              "(voice) (uncredited)": 10, "(singing voice)": 5},
}  # fmt: skip


def _cast_info(rng: np.random.Generator, n: int, t: Titles, p: People, characters: list[str]) -> pa.Table:
    n_chars = len(characters)
    movie = _fan_out(rng, t, n, "cast_info")
    m = len(movie)
    person = assortative(movie, t.weight, foreign_keys(p.weight, m, CAP["person_cast"], rng), p.weight, 1.0, rng)
    gender = p.gender[person]
    role = np.zeros(m, dtype=np.int64)
    for g, table in enumerate(_ROLE_BY_GENDER):
        rows = np.flatnonzero(gender == g)
        role[rows] = np.array([vocab.ROLE_ID[r] for r in table])[choice(rng, table, len(rows))]
    acting = np.isin(role, [vocab.ROLE_ID["actor"], vocab.ROLE_ID["actress"]])
    group = np.where(
        acting,
        "acting",
        np.where(
            role == vocab.ROLE_ID["producer"], "producer", np.where(role == vocab.ROLE_ID["writer"], "writer", "crew")
        ),
    )
    animated = t.genre[movie] == vocab.GENRES.index("Animation")
    group = np.where(acting & animated & (rng.random(m) < 0.6), "voice", group)
    note = pa.nulls(m, pa.string())
    for name, notes in _CAST_NOTES.items():
        labels = [k or "" for k in notes]
        idx = choice(rng, list(notes.values()), m)
        values = strings(labels, idx, np.array([k is None for k in notes])[idx])
        note = pc.if_else(pa.array(group == name), values, note)
    char_weight = zipf(np.arange(n_chars), 0.9)
    character = foreign_keys(char_weight, m, CAP["char_cast"], rng) + 1
    order = group_position(movie) + 1
    table = pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "person_id": ints(person + 1),
            "movie_id": ints(movie + 1),
            "person_role_id": ints(character, ~acting | (rng.random(m) < 0.25)),
            "note": note,
            "nr_order": ints(order, ~acting),
            "role_id": ints(role),
        }
    )
    char_id = {name: i + 1 for i, name in reversed(list(enumerate(characters)))}
    famous = [
        {
            "person_id": p.named[person] + 1,
            "movie_id": movie_idx + 1,
            "person_role_id": char_id.get(character),
            "note": note_text,
            "nr_order": 1,
            "role_id": vocab.ROLE_ID[role_name],
        }
        for movie_idx, fact in t.facts.items()
        for person, _, role_name, note_text, character in fact.cast
        if person in p.named
    ]
    return append_rows(table, famous)


_PERSON_INFO_TYPES = {
    "mini biography": 15, "birth date": 10, "birth notes": 8, "height": 8, "trivia": 15, "other works": 8,
    "spouse": 5, "death date": 3, "birth name": 4, "nick names": 3, "trade mark": 4, "quotes": 5,
    "salary history": 2, "where now": 2, "interviews": 2, "article": 2, "biographical movies": 1,
    "portrayed in": 1, "books": 1, "magazine cover photo": 1, "pictorial": 1, "death notes": 1,
}  # fmt: skip


def _person_info(rng: np.random.Generator, n: int, p: People, filters: list[Filter]) -> pa.Table:
    person = np.repeat(np.arange(len(p.gender)), bounded_counts(p.weight, n, CAP["person_info"], rng))
    m = len(person)
    kind = np.array(list(_PERSON_INFO_TYPES), dtype=object)[choice(rng, _PERSON_INFO_TYPES, m)]
    height = join(pa.array(np.clip(rng.normal(172, 10, m), 140, 210).astype(int).astype(str)), " cm")
    born = join(
        pa.array(rng.integers(1, 29, m).astype(str)),
        " ",
        strings(vocab.MONTHS, rng.integers(0, 12, m)),
        " ",
        pa.array(rng.integers(1900, 2000, m).astype(str)),
    )
    info = strings(_TEXT, rng.integers(0, len(_TEXT), m))
    info = pc.if_else(pa.array(kind == "height"), height, info)
    info = pc.if_else(pa.array(np.isin(kind, ["birth date", "death date"])), born, info)
    # Biographies and trivia carry their author in the note; the queries ask for one of them by name.
    authors = [*_literals(filters, "person_info", "note"), "Anonymous", "IMDb Staff"]
    authors += [f"{g} {s}" for g, s in zip(vocab.GIVEN_MALE[:40], vocab.SURNAMES[:40], strict=True)]
    weights = np.r_[np.full(len(authors) - 40, 10.0), np.ones(40)]
    authored = np.isin(kind, ["mini biography", "trivia", "other works", "quotes"])
    return pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "person_id": ints(person + 1),
            "info_type_id": ints(np.array([vocab.INFO_ID[k] for k in kind])),
            "info": info,
            "note": strings(authors, choice(rng, weights, m), ~authored | (rng.random(m) < 0.3)),
        }
    )


def _aka_name(rng: np.random.Generator, n: int, p: People) -> pa.Table:
    person = np.repeat(np.arange(len(p.gender)), bounded_counts(p.weight, n, CAP["aka_name"], rng))
    m = len(person)
    given_idx = p.given[person]
    given = _given_names(p.gender[person], given_idx)
    surname = strings(vocab.SURNAMES, p.surname[person])
    initial = pc.utf8_slice_codeunits(given, 0, 1)
    name = pc.if_else(pa.array(rng.random(m) < 0.5), join(given, " ", surname), join(surname, ", ", initial, "."))
    return pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "person_id": ints(person + 1),
            "name": name,
            "imdb_index": pa.nulls(m, pa.string()),
            "name_pcode_cf": codes(rng, m),
            "name_pcode_nf": codes(rng, m),
            "surname_pcode": codes(rng, m),
            "md5sum": hex32(rng, m),
        }
    )


def _aka_title(rng: np.random.Generator, n: int, t: Titles, title: pa.Table) -> pa.Table:
    movie = np.repeat(np.arange(len(t.kind)), bounded_counts(t.weight, n, CAP["aka_title"], rng))
    m = len(movie)
    take = pa.array(movie)
    country = strings(_COUNTRY_NAMES, choice(rng, _COUNTRY_SHARE, m))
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


def _complete_cast(rng: np.random.Generator, n: int, t: Titles) -> pa.Table:
    """Cast (and often crew) completeness records for popular titles."""
    k = min(len(t.kind), max(1, round(n / 1.6)))
    movie = np.sort(rng.choice(len(t.kind), size=k, replace=False, p=t.weight / t.weight.sum()))
    crew = movie[rng.random(k) < 0.6]
    movies = np.concatenate([movie, crew])
    subject = np.concatenate([np.full(k, 1), np.full(len(crew), 2)])
    # The more popular the title, the likelier its cast list has been verified.
    percentile = 1.0 - t.rank[movies] / len(t.kind)
    status = np.where(rng.random(len(movies)) < 0.2 + 0.7 * percentile**4, 4, 3)
    order = np.argsort(movies, kind="stable")
    m = len(movies)
    return pa.table(
        {
            "id": ints(np.arange(1, m + 1)),
            "movie_id": ints(movies[order] + 1),
            "subject_id": ints(subject[order]),
            "status_id": ints(status[order]),
        }
    )


_LINK_SHARE = {
    "follows": 25, "followed by": 25, "features": 10, "featured in": 10, "references": 8, "referenced in": 8,
    "remake of": 3, "remade as": 3, "spoofs": 2, "spoofed in": 2, "version of": 2, "spin off from": 1,
    "spin off": 1,
}  # fmt: skip


def _movie_link(rng: np.random.Generator, n: int, t: Titles) -> pa.Table:
    """Links between popular titles of the same kind (sequels of movies are movies)."""
    w = t.weight / t.weight.sum()
    source = rng.choice(len(t.kind), size=n, p=w)
    target = np.empty(n, dtype=np.int64)
    for kind in np.unique(t.kind[source]):
        rows = np.flatnonzero(t.kind[source] == kind)
        pool = np.flatnonzero(t.kind == kind)
        pw = t.weight[pool]
        target[rows] = pool[rng.choice(len(pool), size=len(rows), p=pw / pw.sum())]
    target = np.where(target == source, (source + 1) % len(t.kind), target)
    link = np.array([vocab.LINK_TYPE.index(k) + 1 for k in _LINK_SHARE])[choice(rng, _LINK_SHARE, n)]
    order = np.argsort(source, kind="stable")
    return pa.table(
        {
            "id": ints(np.arange(1, n + 1)),
            "movie_id": ints(source[order] + 1),
            "linked_movie_id": ints(target[order] + 1),
            "link_type_id": ints(link[order]),
        }
    )


def generate(sf: float, seed: int = 0, *, show_progress: bool = True) -> dict[str, pa.Table]:
    """All 21 tables at scale `sf`, as Arrow tables in the JOB schema's column order."""
    if not sf > 0:
        raise ValueError(f"scale factor must be > 0, got {sf}")
    n = rows_at(sf)
    filters = load_filters()
    out: dict[str, pa.Table] = _lookup_tables()
    steps = [
        "title", "name", "char_name", "company_name", "keyword", "movie_keyword", "movie_info", "movie_info_idx",
        "movie_companies", "cast_info", "person_info", "aka_name", "aka_title", "complete_cast", "movie_link",
    ]  # fmt: skip
    with Progress(disable=not show_progress, transient=True) as progress:
        task = progress.add_task(f"imdb-synth sf={sf:g}", total=len(steps))

        def step(table: str) -> np.random.Generator:
            progress.update(task, description=f"imdb-synth sf={sf:g}: {table}")
            return rng_for(seed, table)

        out["title"], titles = _titles(step("title"), n["title"], filters)
        progress.advance(task)
        out["name"], people = _people(step("name"), n["name"], filters, titles.facts)
        progress.advance(task)
        out["char_name"] = _char_names(step("char_name"), n["char_name"], filters, titles.facts)
        progress.advance(task)
        out["company_name"], company_country = _companies(step("company_name"), n["company_name"], filters)
        company_weight = zipf(np.arange(n["company_name"]), 1.0)
        progress.advance(task)
        out["keyword"], keywords = _keywords(step("keyword"), n["keyword"], filters)
        progress.advance(task)
        out["movie_link"] = _movie_link(step("movie_link"), n["movie_link"], titles)
        follows = pc.is_in(out["movie_link"]["link_type_id"], pa.array([1, 2], pa.int32())).to_numpy(
            zero_copy_only=False
        )
        linked = np.concatenate([out["movie_link"][c].to_numpy()[follows] - 1 for c in ("movie_id", "linked_movie_id")])
        out["movie_keyword"] = _movie_keyword(
            step("movie_keyword"), n["movie_keyword"], titles, keywords, np.unique(linked), filters
        )
        progress.advance(task)
        out["movie_info"] = _movie_info(step("movie_info"), n["movie_info"], titles, filters)
        progress.advance(task)
        out["movie_info_idx"] = _movie_info_idx(step("movie_info_idx"), n["movie_info_idx"], titles, sf)
        progress.advance(task)
        out["movie_companies"] = _movie_companies(
            step("movie_companies"),
            n["movie_companies"],
            titles,
            company_country,
            company_weight,
            out["company_name"],
            filters,
        )
        progress.advance(task)
        out["cast_info"] = _cast_info(
            step("cast_info"), n["cast_info"], titles, people, out["char_name"]["name"].to_pylist()
        )
        progress.advance(task)
        out["person_info"] = _person_info(step("person_info"), n["person_info"], people, filters)
        progress.advance(task)
        out["aka_name"] = _aka_name(step("aka_name"), n["aka_name"], people)
        progress.advance(task)
        out["aka_title"] = _aka_title(step("aka_title"), n["aka_title"], titles, out["title"])
        progress.advance(task)
        out["complete_cast"] = _complete_cast(step("complete_cast"), n["complete_cast"], titles)
        progress.advance(task)
        progress.advance(task)
    return {t: out[t] for t in schema().tables}


def write(tables: dict[str, pa.Table], out_dir: Path) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, table in tables.items():
        paths[name] = out_dir / f"{name}.parquet"
        pq.write_table(table, paths[name])
    return paths


def generate_files(sf: float, seed: int, out_dir: Path, *, show_progress: bool = True) -> dict[str, Path]:
    """Parquet files for `sf` and `seed` under `out_dir`, reusing ones a previous call left there."""
    out_dir = Path(out_dir)
    stamp = f"sf={sf!r} seed={seed} version={GENERATOR_VERSION}"
    marker = out_dir / "GENERATED"
    files = {t: out_dir / f"{t}.parquet" for t in schema().tables}
    if marker.exists() and marker.read_text().strip() == stamp and all(p.exists() for p in files.values()):
        return files
    files = write(generate(sf, seed, show_progress=show_progress), out_dir)
    marker.write_text(stamp)
    return files


def load_imdb_synth(conn: Connector, files: dict[str, Path], *, show_progress: bool = True) -> LoadReport:
    return load(conn, schema(), files, show_progress=show_progress)
