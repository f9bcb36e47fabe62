"""`company_name` (famous companies first, each with a home country) and `movie_companies` with its notes."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rlqopt.workloads.imdb import vocab
from rlqopt.workloads.imdb.countries import COUNTRY_CODE, COUNTRY_CODES, COUNTRY_NAMES, COUNTRY_SHARE
from rlqopt.workloads.imdb.entities import CAP, Titles, fan_out
from rlqopt.workloads.imdb.harvest import Filter
from rlqopt.workloads.imdb.literals import literals, unmatched
from rlqopt.workloads.imdb.sampling import append_rows, choice, codes, foreign_keys, hex32, ints, join, strings


def company_name(rng: np.random.Generator, n: int, filters: list[Filter]) -> tuple[pa.Table, np.ndarray]:
    """Companies (famous ones first, so they are the popular ones) and each one's country index."""
    famous = dict(vocab.FAMOUS_COMPANIES)
    by_code = {code: COUNTRY_CODES.index(code) for code in COUNTRY_CODES}
    for name in literals(filters, "company_name", "name"):
        famous.setdefault(name, "[us]")
    country = choice(rng, COUNTRY_SHARE, n)
    head = min(len(famous), n)
    country[:head] = [
        COUNTRY_CODE.tolist().index(by_code[c]) if c in by_code else 0 for c in list(famous.values())[:head]
    ]
    suffixes = list(vocab.COMPANY_SUFFIXES)
    base = join(
        strings(vocab.SURNAMES, rng.integers(0, len(vocab.SURNAMES), n)),
        " ",
        strings(suffixes, rng.integers(0, len(suffixes), n)),
    ).to_pylist()
    names = [*list(famous)[:head], *base[head:]]
    code = COUNTRY_CODE[country]
    table = pa.table(
        {
            "id": ints(np.arange(1, n + 1)),
            "name": pa.array(names, type=pa.string()),
            "country_code": strings(COUNTRY_CODES, code, (rng.random(n) < 0.08) & (np.arange(n) >= head)),
            "imdb_id": ints(np.zeros(n), np.ones(n, dtype=bool)),
            "name_pcode_nf": codes(rng, n),
            "name_pcode_sf": codes(rng, n),
            "md5sum": hex32(rng, n),
        }
    )
    return table, country


_MEDIA = ("theatrical", "TV", "VHS", "DVD", "Blu-ray", "video", "all media")
_PRODUCTION_NOTES = {
    "(co-production)": 6, "(presents)": 4, "(in association with)": 3, "(as Metro-Goldwyn-Mayer Pictures)": 0.5,
    "(uncredited)": 2, "(production)": 2, "(with the participation of)": 1, "(in co-production with)": 1,
}  # fmt: skip
_OTHER_NOTES = ("(uncredited)", "(visual effects)", "(special effects)", "(additional)", "(post-production)")


def movie_companies(
    rng: np.random.Generator,
    n: int,
    t: Titles,
    company_country: np.ndarray,
    company_weight: np.ndarray,
    companies: pa.Table,
    filters: list[Filter],
) -> pa.Table:
    movie = fan_out(rng, t, n, "movie_companies")
    m = len(movie)
    company = foreign_keys(company_weight, m, CAP["company_mc"], rng)
    # Most of a movie's companies come from its home country.
    home = t.country[movie]
    local = rng.random(m) < 0.6
    for c in range(len(COUNTRY_NAMES)):
        pool = np.flatnonzero(company_country == c)
        rows = np.flatnonzero(local & (home == c))
        if len(pool) and len(rows):
            w = company_weight[pool]
            company[rows] = pool[rng.choice(len(pool), size=len(rows), p=w / w.sum())]
    # The heavy series' companies are ones whose name and country no query names; their credits carry no note.
    names, country_codes = (companies[c].combine_chunks() for c in ("name", "country_code"))
    generic = np.intersect1d(
        unmatched(names, filters, "company_name", "name"),
        unmatched(country_codes, filters, "company_name", "country_code"),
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
        strings(COUNTRY_NAMES, where),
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
