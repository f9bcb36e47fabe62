"""Specs: good ones load from YAML/JSON/FD text; bad ones fail with an error naming the bad part;
`rlqopt clean` runs one end to end on a CSV and on an engine table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from typer.testing import CliRunner

from rlqopt.cleaning import SpecError, clean_table, load_spec, parse_spec, search
from rlqopt.cleaning.synthetic import dirty_table
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.server.cli import app

FRAME = pd.DataFrame({"k": ["a", "a", "b"], "city": ["x", "y", "z"], "n": [1, 2, 3], "v": [1.0, 2.0, 3.0]}).astype(
    {"k": object, "city": object}
)


def _error(spec: dict[str, Any], frame: pd.DataFrame = FRAME) -> SpecError:
    with pytest.raises(SpecError) as info:
        parse_spec(spec).bind(frame)
    return info.value


@pytest.mark.parametrize(
    ("spec", "where", "fragment"),
    [
        ({"constraints": [{"fd": "k ⇒ town"}]}, "constraints[0].fd", "unknown column 'town'"),
        ({"constraints": [{"fd": "k city"}]}, "constraints[0].fd", "malformed FD 'k city'"),
        ({"constraints": [{"fd": "k ⇒ city"}, {"fd": "⇒ city"}]}, "constraints[1].fd", "malformed FD"),
        (
            {"constraints": [{"dc": "t1&t2&EQ(t1.k,t2.k)&NE(t1.city,t2.city)"}]},
            "constraints[0].dc",
            "malformed predicate",
        ),
        ({"constraints": [{"range": {"attr": "city", "min": 0}}]}, "constraints[0].range", "needs a int/float column"),
        ({"constraints": [{"range": {"attr": "n", "min": 5, "max": 1}}]}, "constraints[0].range", "min 5 > max 1"),
        (
            {"constraints": [{"pattern": {"attr": "k", "regex": "(["}}]},
            "constraints[0].pattern.regex",
            "invalid regular",
        ),
        ({"constraints": [{"teleport": {}}]}, "constraints[0]", "unknown constraint 'teleport'"),
        ({"constraints": []}, "constraints", "at least one constraint"),
        (
            {"constraints": [{"fd": "k ⇒ city"}], "templates": [{"clip_gt": {"attr": "city"}}]},
            "templates[0].clip_gt",
            "impossible: clip_gt needs a int/float column, but 'city' is text",
        ),
        (
            {
                "constraints": [{"fd": "k ⇒ city"}],
                "templates": [{"conditional_assign": {"target": "city", "when": ["city"]}}],
            },
            "templates[0].conditional_assign",
            "impossible: target 'city' is also in the predicate",
        ),
        (
            {"constraints": [{"fd": "k ⇒ city"}], "templates": [{"default": {"attr": "n", "stat": "mean"}}]},
            "templates[0].default",
            "impossible: default with stat=mean needs a float column, but 'n' is int",
        ),
        (
            {
                "constraints": [{"fd": "k ⇒ city"}],
                "templates": [{"merge_duplicates": {"block_on": "k", "compare": ["city"]}}],
            },
            "templates[0].merge_duplicates",
            "needs a key column",
        ),
        (
            {
                "constraints": [{"fd": "k ⇒ city"}],
                "templates": [{"regex_normalise": {"attr": "city", "pattern": "(a)", "replacement": "\\2"}}],
            },
            "templates[0].regex_normalise.replacement",
            "group \\2",
        ),
        (
            {"constraints": [{"fd": "k ⇒ city"}], "templates": [{"find_replace": {"attr": "nope"}}]},
            "templates[0].find_replace",
            "unknown column 'nope'",
        ),
        ({"constraints": [{"fd": "k ⇒ city"}], "search": {"k": "three"}}, "search.k", "expected a number"),
        ({"constraints": [{"fd": "k ⇒ city"}], "search": {"gamma": 2}}, "search", "gamma must be in (0, 1]"),
        ({"constraints": [{"fd": "k ⇒ city"}], "search": {"beam": 2}}, "search.beam", "unknown search option"),
        ({"constraints": [{"fd": "k ⇒ city"}], "search": {"max_frontier": 0}}, "search", "max_frontier must be >= 1"),
        ({"constraints": [{"fd": "k ⇒ city"}], "search": {"block_by": "zz"}}, "search.block_by", "unknown column 'zz'"),
        ({"constraints": [{"fd": "k ⇒ city"}], "colour": 1}, "colour", "unknown spec field"),
    ],
)
def test_bad_specs_name_the_bad_part(spec: dict[str, Any], where: str, fragment: str) -> None:
    error = _error(spec)
    assert error.where == where
    assert fragment in str(error)


def test_fd_file_errors_name_the_line(tmp_path: Path) -> None:
    rules = tmp_path / "rules.txt"
    rules.write_text("k ⇒ city\nk => \n")
    error = _error({"fd_file": str(rules)})
    assert error.where == "fd_file line 2" and "malformed FD" in str(error)
    with pytest.raises(SpecError, match="file not found"):
        parse_spec({"fd_file": str(tmp_path / "missing.txt")})


def test_spec_formats(tmp_path: Path) -> None:
    (tmp_path / "fds.txt").write_text("k ⇒ city\n\nk, n ⇒ v\n")
    assert [c.quality.name for c in load_spec(tmp_path / "fds.txt").constraints] == ["k ⇒ city", "k,n ⇒ v"]
    yaml_spec = tmp_path / "spec.yaml"
    yaml_spec.write_text("table: t\nconstraints:\n  - fd: k ⇒ city\n    weight: 2\nsearch:\n  k: 2\n")
    spec = load_spec(yaml_spec)
    assert spec.table == "t" and spec.config.k == 2 and spec.constraints[0].weight == 2.0
    json_spec = tmp_path / "spec.json"
    json_spec.write_text(json.dumps({"constraints": [{"domain": {"attr": "city", "values": ["x"]}}]}))
    bound = load_spec(json_spec).bind(FRAME)
    assert [t.name for t in bound.templates] == ["find_replace"]
    (tmp_path / "broken.yaml").write_text("constraints: [\n")
    with pytest.raises(SpecError, match=r"cannot parse broken\.yaml"):
        load_spec(tmp_path / "broken.yaml")


def _write_table(tmp_path: Path) -> tuple[Path, Path, pd.DataFrame]:
    table = dirty_table(entities=12, rows_per_entity=6, attributes=2, error_rate=0.1, seed=1)
    csv_path = tmp_path / "dirty.csv"
    table.dirty.to_csv(csv_path, index=False)
    spec = tmp_path / "fds.txt"
    spec.write_text("\n".join(table.fds()))
    return csv_path, spec, table.clean


def test_cli_cleans_a_csv(tmp_path: Path) -> None:
    csv_path, spec, clean = _write_table(tmp_path)
    out = tmp_path / "clean.csv"
    result = CliRunner().invoke(app, ["clean", str(spec), "--csv", str(csv_path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "UPDATE" in result.output and "k = 'k0" in result.output
    cleaned = pd.read_csv(out).sort_values("id").reset_index(drop=True)
    pd.testing.assert_frame_equal(cleaned[clean.columns].astype(str), clean.reset_index(drop=True).astype(str))


def test_cli_reports_bad_specs(tmp_path: Path) -> None:
    csv_path, _, _ = _write_table(tmp_path)
    bad = tmp_path / "bad.txt"
    bad.write_text("k ⇒ nowhere\n")
    result = CliRunner().invoke(app, ["clean", str(bad), "--csv", str(csv_path)])
    assert result.exit_code == 2
    assert "constraints[0].fd: unknown column 'nowhere'" in result.output


def test_clean_table_applies_in_the_engine() -> None:
    table = dirty_table(entities=10, rows_per_entity=5, attributes=2, error_rate=0.1, seed=2)
    conn = DuckDBConnector(":memory:")
    conn.load_df("t", table.dirty)
    spec = parse_spec({"constraints": [{"fd": f} for f in table.fds()]})
    outcome = clean_table(conn, "t", spec)
    assert outcome.sql_constraints_before is not None and outcome.sql_constraints_before < 1.0
    assert outcome.sql_constraints_after == pytest.approx(1.0)
    assert outcome.constraints_after == pytest.approx(1.0)
    got = conn.fetch_df("SELECT * FROM t ORDER BY id")
    assert (
        got[list(table.attributes)].astype(str).values.tolist() == table.clean[list(table.attributes)].values.tolist()
    )
    conn.close()


@pytest.mark.parametrize("combine", ["sum", "product"])
@pytest.mark.parametrize("extra", [0, 9, 20])
def test_a_one_cell_fd_repair_is_made_however_many_terms_the_spec_has(combine: str, extra: int) -> None:
    """One cell breaks k ⇒ city; `extra` other columns each have a domain that already holds (as learned
    format terms do on their columns). Fixing the cell is worth one row of the FD and costs one rewritten
    cell, whatever else the spec counts: the terms it does not touch must not price the repair out."""
    rows = 20
    df = pd.DataFrame({"k": [f"k{i % 4}" for i in range(rows)], "city": [f"c{i % 4}" for i in range(rows)]})
    df.loc[5, "city"] = "zz"  # group k1's minority: 'c1' -> 'zz' is a full rewrite (edit cost 1)
    for j in range(extra):
        df[f"x{j}"] = "v"
    domains = [{"domain": {"attr": f"x{j}", "values": ["v"]}} for j in range(extra)]
    bound = parse_spec({"constraints": [{"fd": "k ⇒ city"}, *domains], "combine": combine}).bind(df.astype(object))
    out = search(df, bound.quality, bound.templates, bound.config).program.apply(df)
    assert out.loc[5, "city"] == "c1"
    assert (out.drop(index=5) == df.drop(index=5)).all().all()
