"""Out-of-core cleaning: the engine counts the violating groups, the process fetches only them (and a
bounded set of other rows), and the compiled program, run in the engine, leaves no FD violation."""

from __future__ import annotations

import pytest

from rlqopt.cleaning import parse_spec
from rlqopt.cleaning.errors import CleaningError
from rlqopt.cleaning.evaluation import repair_scores
from rlqopt.cleaning.out_of_core import clean_large_table, count_violations
from rlqopt.cleaning.quality import parse_fd
from rlqopt.cleaning.synthetic import dirty_table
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
