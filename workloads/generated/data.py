"""Seeded numpy data for a generated schema: skewed foreign keys and correlated, skewed attributes.

What breaks an optimizer's independence and uniformity assumptions, and how each is drawn:

* **Every row has a latent popularity** (a standard normal), and a child row's latent follows the
  one of the parent its first foreign key picks (correlation `Table.inherit`). Every attribute is a
  noisy function of the latent (`Column.coupling`), so a table's columns predict one another and a
  child's attributes predict its parent's: a predicate on one table changes the selectivity of a join.
* **Fan-out is Zipf-skewed** (`ForeignKey.skew`, capped at `ForeignKey.cap` times the mean) over
  the parents ranked by their latent: the popular parents, which also carry the rare category values
  (they are dealt to the highest latents), have the most children.
* **Category values are Zipf-distributed** (`Column.skew`); a *derived* column is a function of
  another category column but for `Column.noise` of its rows (a city determines its country).
* **References agree along cycles**: a key with `ForeignKey.via` copies, for `ForeignKey.agreement`
  of the rows, the reference of the row its other key points to, so the triangle of three tables
  joins far more rows than the product of the two key selectivities predicts.

Every table's data is drawn from a generator seeded by (seed, table name), in parents-first order,
so a (schema, seed, scale) gives identical files. Parquet columns carry the names PostgreSQL's catalog
holds (an unquoted ``userId`` as ``userid``): its COPY names columns exactly, and DuckDB's
``INSERT ... BY NAME`` matches them case-insensitively.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from datetime import date
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rlqopt.connectors.base import Connector
from rlqopt.workloads import loading
from rlqopt.workloads.generated import names
from rlqopt.workloads.generated.schema import Column, Schema, Table
from rlqopt.workloads.imdb.sampling import foreign_keys, join, rank_of, rng_for, strings, zipf

# Bump when the generator (schema, data or queries) changes, so cached files from an older version are not reused.
GENERATOR_VERSION = 1

_FIRST_DAY, _LAST_DAY = date(2005, 1, 1), date(2024, 12, 31)
_EPOCH = date(1970, 1, 1)


@dataclass(frozen=True)
class _Drawn:
    """A table drawn so far: what its children's draws depend on."""

    latent: np.ndarray
    parent_rows: dict[str, np.ndarray]  # foreign-key column -> 0-based parent row, -1 for NULL


def _dealt(rng: np.random.Generator, score: np.ndarray, shares: np.ndarray) -> np.ndarray:
    """Value ranks (0 = the commonest) with frequencies drawn from `shares`, the rarest dealt to the top scores."""
    counts = rng.multinomial(len(score), shares / shares.sum())
    ranks = np.repeat(np.arange(len(shares))[::-1], counts[::-1])
    out = np.empty(len(score), dtype=np.int64)
    out[np.argsort(-score, kind="stable")] = ranks
    return out


def _score(rng: np.random.Generator, latent: np.ndarray, coupling: float) -> np.ndarray:
    """The latent blended with fresh noise, standardised: `coupling` 0 is pure noise, large is the latent."""
    return (coupling * latent + rng.normal(size=len(latent))) / np.sqrt(1.0 + coupling**2)


def _categories(rng: np.random.Generator, column: Column, rank: np.ndarray) -> pa.Array:
    """The values of ranks `rank` of a category column: shuffled words, or shuffled integers."""
    if column.type == "int":
        values = rng.permutation(np.arange(1, 4 * column.cardinality + 1))[: column.cardinality]
        return pa.array(values[rank].astype(np.int32), type=pa.int32())
    words = [names.CATEGORY_WORDS[i] for i in rng.permutation(len(names.CATEGORY_WORDS))]
    words += [f"{w}{r}" for r in range(2, 2 + column.cardinality // len(words)) for w in words]
    return strings(words[: column.cardinality], rank)


def _attribute(
    rng: np.random.Generator,
    table: Table,
    column: Column,
    latent: np.ndarray,
    ranks: dict[str, np.ndarray],
    nulls: dict[str, np.ndarray],
) -> pa.Array:
    """One attribute column. `ranks` and `nulls` hold the category ranks and the NULL masks of the columns drawn
    so far: a derived column reads its source's, and is NULL where it is (an unknown city has an unknown country)."""
    n = len(latent)
    score = _score(rng, latent, column.coupling)
    if column.kind == "category":
        ranks[column.name.text] = _dealt(rng, score, zipf(np.arange(column.cardinality), column.skew))
        values = _categories(rng, column, ranks[column.name.text])
    elif column.kind == "derived":
        assert column.source is not None
        source = table.column(column.source)
        mapping = rng.permutation(np.arange(source.cardinality) % column.cardinality)
        random = rng.integers(0, column.cardinality, n)
        ranks[column.name.text] = np.where(rng.random(n) < column.noise, random, mapping[ranks[column.source]])
        values = _categories(rng, column, ranks[column.name.text])
    elif column.kind == "label":
        words = _dealt(rng, score, zipf(np.arange(len(names.LABEL_WORDS)), column.skew))
        values = join(strings(names.LABEL_WORDS, words), pa.array(rng.integers(1, 1000, n).astype(str)))
    elif column.kind == "count":
        counts = np.floor(np.exp(rng.uniform(1.0, 4.0) + 1.6 * column.skew * score)).astype(np.int64)
        values = pa.array(counts, type=pa.int64() if column.type == "bigint" else pa.int32())
    elif column.kind == "measure":
        values = pa.array(np.round(np.exp(rng.uniform(1.0, 5.0) + 0.8 * score), 2), type=pa.float64())
    elif column.kind == "moment":
        span = (_LAST_DAY - _FIRST_DAY).days
        age = np.minimum(rng.exponential(span / 6, n) * np.exp(0.6 * score), span).astype(np.int64)
        values = pa.array(((_LAST_DAY - _EPOCH).days - age).astype(np.int32), type=pa.date32())
    else:
        chance = 1.0 / (1.0 + np.exp(-(rng.uniform(-2.0, 2.0) + 2.0 * score)))
        values = pa.array(rng.random(n) < chance, type=pa.bool_())
    null = rng.random(n) < column.null_frac
    if column.source is not None:
        null |= nulls[column.source]
    nulls[column.name.text] = null
    return pc.if_else(pa.array(null), pa.nulls(n, values.type), values) if null.any() else values


def _references(
    rng: np.random.Generator, schema: Schema, table: Table, n: int, done: dict[str, _Drawn]
) -> dict[str, np.ndarray]:
    """The 0-based parent row of each row for each foreign key (-1 for NULL)."""
    out: dict[str, np.ndarray] = {}
    # A key that copies another's reference (`via`) needs that one drawn first: its parent comes later in the schema.
    for fk in sorted(table.foreign_keys, key=lambda fk: -schema.position(fk.parent)):
        parent = done[fk.parent]
        m = len(parent.latent)
        weight = zipf(rank_of(parent.latent + rng.normal(0, 0.5, m)), fk.skew)
        rows = foreign_keys(weight, n, max(2, int(np.ceil(fk.cap * n / m))), rng)
        if fk.via is not None:
            middle = schema.table(table.parent_of(fk.via))
            through = done[middle.name.text].parent_rows[middle.reference_to(fk.parent)]
            via = out[fk.via]
            copied = np.where(via >= 0, through[np.maximum(via, 0)], -1)
            rows = np.where((rng.random(n) < fk.agreement) & (copied >= 0), copied, rows)
        out[fk.column] = np.where(rng.random(n) < table.column(fk.column).null_frac, -1, rows)
    return out


def _table(rng: np.random.Generator, schema: Schema, table: Table, scale: float, done: dict[str, _Drawn]) -> pa.Table:
    n = table.rows_at(scale)
    latent = rng.normal(size=n)
    parent_rows = _references(rng, schema, table, n, done)
    if table.foreign_keys:
        first = table.foreign_keys[0]
        rows = parent_rows[first.column]
        inherited = np.where(rows >= 0, done[first.parent].latent[np.maximum(rows, 0)], latent)
        latent = table.inherit * inherited + np.sqrt(1.0 - table.inherit**2) * latent
    done[table.name.text] = _Drawn(latent, parent_rows)
    arrays: dict[str, pa.Array] = {}
    ranks: dict[str, np.ndarray] = {}
    nulls: dict[str, np.ndarray] = {}
    for column in table.columns:
        if column.kind in ("key", "ref"):
            rows = np.arange(n) if column.kind == "key" else parent_rows[column.name.text]
            values = pa.array(rows + 1, type=pa.int64() if column.type == "bigint" else pa.int32(), mask=rows < 0)
        else:
            values = _attribute(rng, table, column, latent, ranks, nulls)
        arrays[column.name.catalog("postgres")] = values
    return pa.table(arrays)


def generate(schema: Schema, seed: int, scale: float) -> dict[str, pa.Table]:
    """Every table of `schema` at `scale` (rows = the schema's rows times `scale`, at least 20), by table name."""
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    done: dict[str, _Drawn] = {}
    return {t.name.text: _table(rng_for(seed, t.name.text), schema, t, scale, done) for t in schema.tables}


# -- files and loading ------------------------------------------------------------


def _stamp(schema: Schema, seed: int, scale: float) -> str:
    digest = hashlib.sha256(repr(schema).encode()).hexdigest()[:16]
    return f"seed={seed} scale={scale!r} version={GENERATOR_VERSION} schema={digest}"


def generate_files(schema: Schema, seed: int, scale: float, directory: Path) -> dict[str, Path]:
    """Parquet files of `schema`'s tables under `directory`, reusing ones a call with the same stamp left there."""
    directory = Path(directory)
    files = {t.name.text: directory / f"{t.name.text}.parquet" for t in schema.tables}
    marker = directory / "GENERATED"
    stamp = _stamp(schema, seed, scale)
    if marker.exists() and marker.read_text().strip() == stamp and all(p.exists() for p in files.values()):
        return files
    directory.mkdir(parents=True, exist_ok=True)
    marker.unlink(missing_ok=True)
    for name, arrow in generate(schema, seed, scale).items():
        pq.write_table(arrow, files[name])
    marker.write_text(stamp)
    return files


def read_files(files: dict[str, Path]) -> dict[str, pa.Table]:
    return {name: pq.read_table(path) for name, path in files.items()}


def load_generated(
    conn: Connector, schema: Schema, files: dict[str, Path], *, show_progress: bool = False
) -> loading.LoadReport:
    """Create `schema`'s tables on `conn` (replacing them), fill them from `files`, add keys, indexes, ANALYZE."""
    by_catalog = {t.name.catalog(conn.dialect): files[t.name.text] for t in schema.tables}
    return loading.load(conn, schema.ddl(conn.dialect), by_catalog, show_progress=show_progress)
