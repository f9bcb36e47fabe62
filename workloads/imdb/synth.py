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

This module draws the tables in order and writes them; each table is drawn in the module named for what
it holds: `titles` (title, aka_title), `people` (name, char_name, aka_name), `companies`, `keywords`,
`info` (movie_info, movie_info_idx, person_info), `cast` (cast_info, complete_cast) and `links`, over
`entities` (what later tables depend on, the caps and the heavy series), `countries` and `literals`
(what the JOB filters select).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from rich.progress import Progress

from rlqopt.connectors.base import Connector
from rlqopt.workloads.imdb import cast, companies, info, keywords, links, people, titles, vocab
from rlqopt.workloads.imdb.entities import CAP, HEAVY, HEAVY_SHARE
from rlqopt.workloads.imdb.harvest import load_filters
from rlqopt.workloads.imdb.sampling import ints, rng_for, zipf
from rlqopt.workloads.job.imdb_csv import schema
from rlqopt.workloads.loading import LoadReport, load

__all__ = [
    "CAP", "GENERATOR_VERSION", "HEAVY", "HEAVY_SHARE", "generate", "generate_files", "load_imdb_synth",
    "rows_at", "schema", "write",
]  # fmt: skip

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


def rows_at(sf: float) -> dict[str, int]:
    """Target row count of each generated table at scale `sf`."""
    return {t: max(MIN_ROWS.get(t, 1), round(n * sf * DENSER.get(t, 1.0))) for t, n in REAL_ROWS.items()}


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

        out["title"], t = titles.title(step("title"), n["title"], filters)
        progress.advance(task)
        out["name"], p = people.name(step("name"), n["name"], filters, t.facts)
        progress.advance(task)
        out["char_name"] = people.char_name(step("char_name"), n["char_name"], filters, t.facts)
        progress.advance(task)
        out["company_name"], company_country = companies.company_name(step("company_name"), n["company_name"], filters)
        company_weight = zipf(np.arange(n["company_name"]), 1.0)
        progress.advance(task)
        out["keyword"], keyword_names = keywords.keyword(step("keyword"), n["keyword"], filters)
        progress.advance(task)
        out["movie_link"] = links.movie_link(step("movie_link"), n["movie_link"], t)
        follows = pc.is_in(out["movie_link"]["link_type_id"], pa.array([1, 2], pa.int32())).to_numpy(
            zero_copy_only=False
        )
        linked = np.concatenate([out["movie_link"][c].to_numpy()[follows] - 1 for c in ("movie_id", "linked_movie_id")])
        out["movie_keyword"] = keywords.movie_keyword(
            step("movie_keyword"), n["movie_keyword"], t, keyword_names, np.unique(linked), filters
        )
        progress.advance(task)
        out["movie_info"] = info.movie_info(step("movie_info"), n["movie_info"], t, filters)
        progress.advance(task)
        out["movie_info_idx"] = info.movie_info_idx(step("movie_info_idx"), n["movie_info_idx"], t, sf)
        progress.advance(task)
        out["movie_companies"] = companies.movie_companies(
            step("movie_companies"),
            n["movie_companies"],
            t,
            company_country,
            company_weight,
            out["company_name"],
            filters,
        )
        progress.advance(task)
        out["cast_info"] = cast.cast_info(step("cast_info"), n["cast_info"], t, p, out["char_name"]["name"].to_pylist())
        progress.advance(task)
        out["person_info"] = info.person_info(step("person_info"), n["person_info"], p, filters)
        progress.advance(task)
        out["aka_name"] = people.aka_name(step("aka_name"), n["aka_name"], p)
        progress.advance(task)
        out["aka_title"] = titles.aka_title(step("aka_title"), n["aka_title"], t, out["title"])
        progress.advance(task)
        out["complete_cast"] = cast.complete_cast(step("complete_cast"), n["complete_cast"], t)
        progress.advance(task)
        progress.advance(task)
    return {table: out[table] for table in schema().tables}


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
