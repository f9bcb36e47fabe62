"""Out-of-core cleaning: the engine counts the violating groups, the process fetches only them (and a
bounded set of other rows), and the compiled program, run in the engine, leaves no FD violation."""

from __future__ import annotations

import numpy as np
import pytest

from rlqopt.cleaning import parse_spec
from rlqopt.cleaning.errors import CleaningError
from rlqopt.cleaning.evaluation import repair_scores
from rlqopt.cleaning.out_of_core import _others_sql, clean_large_table, count_violations
from rlqopt.cleaning.quality import parse_fd
from rlqopt.cleaning.synthetic import dirty_table
from rlqopt.connectors.base import Connector
from rlqopt.connectors.duckdb import DuckDBConnector


def test_duckdb_table_is_cleaned_holding_only_its_violating_groups() -> None:
    table = dirty_table(entities=400, rows_per_entity=10, attributes=3, error_rate=0.004, seed=5)
    spec = parse_spec({"constraints": [{"fd": f} for f in table.fds()], "derive_templates": True})
    duck = DuckDBConnector(":memory:")
    duck.load_df("big", table.dirty)
    before = count_violations(duck, "big", [parse_fd(f) for f in table.fds()])
    violating = sum(c.violating_rows for c in before)
    assert sum(c.violating_groups for c in before) > 5
    with pytest.raises(CleaningError, match="exceed max_rows"):
        clean_large_table(duck, "big", spec, max_rows=violating // 2, bind_rows=500)
    out = clean_large_table(duck, "big", spec, max_rows=10_000, bind_rows=500)
    assert out.rows == 4000 and out.counts == before
    assert 500 < out.fetched_rows <= violating + 500 < out.rows
    assert len(out.program) > 0 and out.statements
    assert all(c.violating_groups == 0 for c in out.violations_after)
    cleaned = duck.fetch_df("SELECT * FROM big ORDER BY id").astype(table.dirty.dtypes.to_dict())
    scores = repair_scores(table.dirty, cleaned, table.clean)["all"]
    assert scores.errors > 10 and scores.precision > 0.9 and scores.recall > 0.9
    duck.close()


@pytest.mark.parametrize("engine", ["duckdb", "postgres"])
def test_the_binding_rows_are_a_seeded_sample_of_the_whole_table(engine: str, request: pytest.FixtureRequest) -> None:
    """Drawn from everywhere in the table (not its first rows in storage order), the same on every run, and
    with the rows whose group key is missing: those are outside every violating group."""
    conn: Connector = DuckDBConnector(":memory:") if engine == "duckdb" else request.getfixturevalue("pg")
    conn.execute("DROP TABLE IF EXISTS ooc_sample")
    conn.execute(
        "CREATE TABLE ooc_sample AS SELECT g AS id, CASE WHEN g % 7 = 0 THEN NULL ELSE g % 50 END AS k "
        "FROM generate_series(1, 20000) AS t(g)"
    )
    where = "(k) IN (SELECT 3)"  # one violating group, as violating_predicate writes it
    sql = _others_sql(conn.dialect, "ooc_sample", where, 20000, 1000)
    first, again = (conn.fetch(sql).rows for _ in range(2))
    ids = sorted(int(r[0]) for r in first)
    assert ids == sorted(int(r[0]) for r in again)  # seeded: the same rows each run
    assert 500 < len(ids) <= 1000 and max(ids) > 15000 and min(ids) < 5000  # from the whole table
    assert all(r[1] != 3 for r in first) and any(r[1] is None for r in first)
    conn.execute("DROP TABLE ooc_sample")
    if isinstance(conn, DuckDBConnector):
        conn.close()


def test_labels_name_their_rows_by_key_and_those_not_fetched_are_left_out() -> None:
    """The process holds a sample whose rows are numbered anew, so a row position would label a different row
    (the table's row 93 was judged on the sample's row 93, the table's id 813): positions are refused, and a
    key label whose row was not fetched is left out, saying so, instead of failing the bind."""
    table = dirty_table(entities=400, rows_per_entity=10, attributes=3, error_rate=0.004, seed=5)
    dirty = np.flatnonzero((table.dirty["a0"] != table.clean["a0"]).to_numpy())[:2]
    base = {"constraints": [{"fd": f} for f in table.fds()], "derive_templates": True}
    duck = DuckDBConnector(":memory:")
    try:
        duck.load_df("big", table.dirty)
        by_row = [{"row": int(r), "a0": table.clean["a0"].iat[r]} for r in dirty]
        with pytest.raises(CleaningError, match="by the spec's key"):
            clean_large_table(duck, "big", parse_spec({**base, "labels": by_row}), bind_rows=500, apply=False)
        by_id = [{"id": int(table.dirty["id"].iat[r]), "a0": table.clean["a0"].iat[r]} for r in dirty]
        by_id.append({"id": 999_999, "a0": "x"})
        spec = parse_spec({**base, "key": "id", "labels": by_id})
        out = clean_large_table(duck, "big", spec, bind_rows=500, apply=False)
    finally:
        duck.close()
    assert out.calibration[0].startswith("labels: 1 of 3 labelled tuples name no fetched row"), out.calibration
    assert "labels: rule k ⇒ a0's repairs are right in 2 of 2 labelled cells: kept" in out.calibration
    repaired = out.program.apply(table.dirty)
    assert [repaired["a0"].iat[r] for r in dirty] == [table.clean["a0"].iat[r] for r in dirty]
