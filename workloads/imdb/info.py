"""The info tables: `movie_info` (typed by title kind, leading genre/country/date rows), `movie_info_idx`
(ratings, votes, the top 250 and bottom 10) and `person_info`.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rlqopt.workloads.imdb import vocab
from rlqopt.workloads.imdb.countries import COUNTRY_LANGUAGE, COUNTRY_NAMES, COUNTRY_SHARE, LANGUAGES
from rlqopt.workloads.imdb.entities import CAP, People, Titles, fan_out
from rlqopt.workloads.imdb.harvest import Filter
from rlqopt.workloads.imdb.literals import literals
from rlqopt.workloads.imdb.sampling import append_rows, bounded_counts, choice, group_position, ints, join, strings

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
    full = join(strings(COUNTRY_NAMES, country), ":", day, " ", month, " ", when)
    return pc.if_else(pa.array(rng.random(n) < 0.85), full, join(strings(COUNTRY_NAMES, country), ":", when))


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


def movie_info(rng: np.random.Generator, n: int, t: Titles, filters: list[Filter]) -> pa.Table:
    movie = fan_out(rng, t, n, "movie_info")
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
    other = choice(rng, COUNTRY_SHARE, m)
    country = np.where((pos < 3) | (rng.random(m) < 0.4), home, other)
    year = t.year[movie] + (rng.random(m) < 0.3)
    genre = np.where(
        pos == 0, t.genre[movie], choice(rng, [5 if g in ("Drama", "Comedy") else 1 for g in vocab.GENRES], m)
    )
    language = np.where(rng.random(m) < 0.8, COUNTRY_LANGUAGE[home], COUNTRY_LANGUAGE[other])
    runtime = pa.array(np.clip(rng.normal(95, 25, m), 3, 300).astype(int).astype(str))
    candidates = {
        "genres": strings(vocab.GENRES, genre),
        "countries": strings(COUNTRY_NAMES, country),
        "languages": strings(LANGUAGES, language),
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
    known = set(vocab.GENRES) | set(COUNTRY_NAMES) | set(LANGUAGES)
    for label in ("genres", "countries", "languages"):
        extra = [v for v in literals(filters, "movie_info", "info", context=label) if v not in known]
        info = _with_literals(rng, info, extra, 0.03, np.flatnonzero(kind == label))
    untyped = [f for f in filters if f.table == "movie_info" and f.context is None]
    extra = [v for v in literals(untyped, "movie_info", "info") if v not in known]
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


def movie_info_idx(rng: np.random.Generator, n: int, t: Titles, sf: float) -> pa.Table:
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


_PERSON_INFO_TYPES = {
    "mini biography": 15, "birth date": 10, "birth notes": 8, "height": 8, "trivia": 15, "other works": 8,
    "spouse": 5, "death date": 3, "birth name": 4, "nick names": 3, "trade mark": 4, "quotes": 5,
    "salary history": 2, "where now": 2, "interviews": 2, "article": 2, "biographical movies": 1,
    "portrayed in": 1, "books": 1, "magazine cover photo": 1, "pictorial": 1, "death notes": 1,
}  # fmt: skip


def person_info(rng: np.random.Generator, n: int, p: People, filters: list[Filter]) -> pa.Table:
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
    authors = [*literals(filters, "person_info", "note"), "Anonymous", "IMDb Staff"]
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
