"""Candidate repairs from truth discovery and a value model, and their calibration by labels (issue 14 items 3
and 5): a rare value that the rest of its tuple identifies is repaired where no FD group can; a row that
disagrees with its groups counts less; labels move the thresholds the way they demand; the repairs compile to
SQL that leaves what the pandas executor leaves, on DuckDB and PostgreSQL."""

from __future__ import annotations

import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rlqopt.cleaning import Program, SpecError, clean_table, compile_sql, optimise, parse_spec, search
from rlqopt.cleaning.calibrate import RuleVerdict, value_thresholds
from rlqopt.cleaning.determinants import reliability
from rlqopt.cleaning.labels import parse_labels
from rlqopt.cleaning.quality.fd import FunctionalDependency
from rlqopt.cleaning.run import labelled_search
from rlqopt.cleaning.templates import ConditionalAssignTemplate, RowWeights
from rlqopt.cleaning.transformations import ConditionalAssign
from rlqopt.cleaning.valuemodel import Suspect, chosen, suspects
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.connectors.postgres import PostgresConnector
from rlqopt.server.cli import app
from tests.test_cleaning_equivalence import rows, run_sql

CITIES = {"z1": ("springfield", "north"), "z2": ("shelbyville", "south"), "z3": ("ogdenville", "east"),
          "z4": ("capital city", "west")}  # fmt: skip


def towns(per_zip: int = 15) -> pd.DataFrame:
    """zip ⇒ city ⇒ county ⇒ area, with a unique `code` per row: ``code ⇒ city`` has a group of one per row."""
    out = [(f"c{i:03d}", z, city, county, county[:2]) for i, (z, (city, county)) in
           enumerate((z, v) for z, v in CITIES.items() for _ in range(per_zip))]  # fmt: skip
    return pd.DataFrame(out, columns=["code", "zip", "city", "county", "area"]).astype(object)


def cleaned(df: pd.DataFrame, spec: Mapping[str, Any]) -> pd.DataFrame:
    bound = parse_spec(spec).bind(df)
    return search(df, bound.quality, bound.templates, bound.config).program.apply(df)


def test_value_model_repairs_a_typo_no_fd_group_reaches() -> None:
    df = towns()
    df.loc[7, "city"] = "springfxeld"  # its only rule groups it alone: code ⇒ city
    rule = {"constraints": [{"fd": "code ⇒ city"}]}
    assert cleaned(df, rule).equals(df), "the FD alone has nothing to repair"
    out = cleaned(df, {**rule, "value_model": True})
    assert out.loc[7, "city"] == "springfield"
    assert (out != df).to_numpy().sum() == 1, "nothing else changes"


def test_value_model_leaves_a_common_value_and_a_far_one() -> None:
    df = towns()
    df.loc[3, "city"] = "shelbyville"  # a common value out of context: may be a legitimate rare combination
    df.loc[9, "city"] = "qqqqqqqqqqq"  # a rare value near nothing the context names
    assert not chosen(suspects(df), 0.99, 0.5)


def shipments(n: int = 120) -> pd.DataFrame:
    """A box column and a year column that nothing else in the row predicts (seeded, independent draws): the
    context posterior is the prior there, so only the value itself can say a cell is mistyped."""
    rng = np.random.default_rng(3)
    boxes = ["SM BOX", "LG CASE", "MED PACK", "JUMBO JAR"]
    return pd.DataFrame({
        "code": [f"s{i:03d}" for i in range(n)],
        "box": [boxes[k] for k in rng.integers(len(boxes), size=n)],
        "year": [str(y) for y in rng.integers(1990, 2000, size=n)],
        "depot": [f"d{k}" for k in rng.integers(3, size=n)],
        "shelf": [str(k) for k in rng.integers(1, 10, size=n)],
    }).astype(object)  # fmt: skip


def test_value_model_repairs_a_typo_the_rest_of_the_row_cannot_name() -> None:
    df = shipments()
    df.loc[4, "box"] = "SM BXO"  # two letters swapped: one edit from SM BOX only
    df.loc[9, "year"] = "1995x"  # not written as the years are, one edit from 1995 only
    found = {(s.row, s.attr): s.new for s in chosen(suspects(df), 0.99, 0.5)}
    assert found == {(4, "box"): "SM BOX", (9, "year"): "1995"}
    out = cleaned(df, {"constraints": [{"fd": "code ⇒ box"}], "value_model": True})
    assert out.loc[4, "box"] == "SM BOX" and out.loc[9, "year"] == "1995"
    assert (out != df).to_numpy().sum() == 2, "nothing else changes"


def test_a_rare_value_well_written_in_a_dense_domain_stays() -> None:
    """1970 is one edit from 1990, a common year, but years are one edit from each other: a legitimate rare
    year looks like that, and is kept; so is a rare year one edit from several common ones, and a number
    wider than the column's others."""
    df = shipments()
    df.loc[5, "year"] = "1970"
    df.loc[6, "year"] = "199"  # one deletion from each of 1990-1999: the context cannot choose
    df.loc[7, "shelf"] = "11"  # two digits where the shelves have one: a wider number, not a typo of shelf 1
    assert not [s for s in chosen(suspects(df), 0.99, 0.5) if s.attr in ("year", "shelf")]


def test_a_typo_repeated_in_several_rows_is_rare_beside_its_value_and_a_small_state_is_not() -> None:
    """400 rows of 20 hospitals, one of them (20 rows) in state ak, the rest in al. A typo `xl` repeated in 8
    al rows is held by too many rows to be rare by count, but it is rare beside al's 372, and the rest of each
    row names al: repaired. The ak rows are as rare beside al, but their hospital names ak: kept."""
    df = pd.DataFrame({"hospital": [f"h{i // 20}" for i in range(400)], "zip": [f"3{i // 20:04d}" for i in range(400)],
                       "city": [f"c{i // 40}" for i in range(400)], "county": [f"k{i // 80}" for i in range(400)],
                       "state": ["ak" if i < 20 else "al" for i in range(400)]}).astype(object)  # fmt: skip
    typos = [95, 130, 170, 210, 260, 300, 330, 390]  # rows outside the ak hospital's city and county
    df.loc[typos, "state"] = "xl"
    found = {(s.row, s.new) for s in chosen(suspects(df), 0.99, 0.5) if s.attr == "state"}
    assert found == {(row, "al") for row in typos}


def test_values_written_in_one_form_are_compared_on_what_varies() -> None:
    """A sample size written `N patients`: measure m0 nearly always has 0 patients, so the context names
    `0 patients` for a row of m0 holding a rare `61 patients`. The two share ` patients`, the unit, and not
    the number: they are not near, and the count stays."""
    measure = [f"m{i % 4}" for i in range(200)]
    sample = ["0 patients" if m == "m0" else f"{10 + i % 7} patients" for i, m in enumerate(measure)]
    sample[8] = "61 patients"
    condition = [f"c{m}" for m in measure]  # each measure's condition and name say the same again
    df = pd.DataFrame({"measure": measure, "condition": condition, "name": condition, "sample": sample}).astype(object)
    found = [s for s in suspects(df) if s.row == 8 and s.attr == "sample"]
    assert found and found[0].new == "0 patients" and found[0].posterior >= 0.99, "the context names 0 patients"
    assert found[0].similarity == 0.0
    assert not chosen(found, 0.99, 0.5)


def test_truth_discovery_down_weights_a_row_that_disagrees_elsewhere() -> None:
    """Rows 0 and 1 tie in A ⇒ B's group k; row 1 also breaks A ⇒ C's and A ⇒ D's majorities, so it is less
    reliable, and its B value is proposed after row 0's (the search keeps the first of equal programs)."""
    data = [("k", "v", "x", "y"), ("k", "u", "c", "d")] + [("k", None, "c", "d")] * 3 + [("j", "b", "c", "d")] * 4
    df = pd.DataFrame(data, columns=list("ABCD")).astype(object)
    weight = reliability(df, [FunctionalDependency(("A",), c) for c in "BCD"])
    assert weight[0] < weight[1], weight
    focus = {"B": np.ones(len(df), dtype=bool)}
    plain = ConditionalAssignTemplate("B", ("A",))
    assert _first_value(plain, df, focus) == "v", "without weights, a tie goes to the first seen"
    weighted = ConditionalAssignTemplate("B", ("A",), reliability=RowWeights(pd.Series(weight, index=df.index)))
    assert _first_value(weighted, df, focus) == "u"
    bound = parse_spec({"constraints": [{"fd": f"A ⇒ {c}"} for c in "BCD"], "edit_penalty": 0}).bind(df)
    out = search(df, bound.quality, bound.templates, bound.config).program.apply(df)
    assert out.loc[0, "B"] == "u" and out.loc[1, "B"] == "u"


def _first_value(template: ConditionalAssignTemplate, df: pd.DataFrame, focus: dict[str, np.ndarray]) -> object:
    first = template.candidates(df, focus)[0]
    assert isinstance(first, ConditionalAssign)
    return first.value


def _suspect(row: int, posterior: float, new: str = "right") -> Suspect:
    return Suspect(row, "a", "wrnog", new, posterior, 0.6, 0.0)


def test_labels_move_the_posterior_threshold_the_way_they_demand() -> None:
    found = [_suspect(0, 0.995), _suspect(1, 0.995), _suspect(2, 0.95)]
    start = (0.99, 0.5)
    # no labelled suspect: the default stays
    assert value_thresholds(found, {(9, "a"): "x"}, start)[:2] == start
    # the labels say the default's repairs are wrong: a threshold rises until they are not made
    p, s, net = value_thresholds(found, {(0, "a"): "wrnog", (1, "a"): "wrnog"}, start)
    assert (p > 0.995 or s > 0.6) and p >= 0.99 and s >= 0.5 and net == 0 and not chosen(found[:2], p, s)
    # the labels say a repair below the default is right: the threshold falls to take it
    p, _, net = value_thresholds(found, {(2, "a"): "right"}, start)
    assert p <= 0.95 and net == 1


def test_labels_drop_a_rule_whose_repairs_they_find_wrong_and_turn_on_the_value_model() -> None:
    df = towns()
    df["city"] = df["city"].astype(object)
    df.loc[[0, 1], "county"] = "south"  # city ⇒ county's majority says north for rows 0, 1: and it is right
    df.loc[30:39, "county"] = "west"  # ... and says west for the other ogdenville rows, where the labels say east
    df.loc[7, "city"] = "springfxeld"
    spec = {
        "constraints": [{"fd": "city ⇒ county"}, {"fd": "code ⇒ city"}],
        "confidence": {"soft_below": 0, "drop_below": 0},
    }
    labels = [{"row": r, "county": "east"} for r in (40, 41, 42)] + [{"row": 7, "city": "springfield"}]
    bound = parse_spec({**spec, "labels": labels}).bind(df)
    assert any("city ⇒ county" in line and "dropped" in line for line in bound.calibration), bound.calibration
    assert "city ⇒ county" not in {t.name for t in bound.constraints.terms()}
    assert any("value model" in line for line in bound.calibration)
    assert "implausible" in {t.name for t in bound.constraints.terms()}


def test_a_rule_is_dropped_only_when_the_labels_support_it() -> None:
    """One wrong repair in one labelled cell is no evidence against a rule (adult's 20 labels dropped
    education-num ⇒ education so, and its precision fell from 0.99 to 0.78)."""
    assert not RuleVerdict("c", "a ⇒ b", 0, 1).dropped
    assert not RuleVerdict("c", "a ⇒ b", 1, 2).dropped
    assert RuleVerdict("c", "a ⇒ b", 0, 3).dropped
    assert RuleVerdict("c", "a ⇒ b", 1, 5).dropped
    assert not RuleVerdict("c", "a ⇒ b", 3, 3).dropped


def _ogdenville() -> pd.DataFrame:
    """city ⇔ county; 20 of ogdenville's 100 rows say west, so west's group (20 ogdenville, 15 capital city)
    would vote ogdenville for the capital city rows, but the search repairs the 20 instead; row 3's city is
    shelbyville where its county says north (springfield)."""
    pairs = ([("springfield", "north")] * 15 + [("shelbyville", "south")] * 15 + [("ogdenville", "east")] * 100
             + [("capital city", "west")] * 15)  # fmt: skip
    df = pd.DataFrame(pairs, columns=["city", "county"]).astype(object)
    df.loc[30:49, "county"] = "west"
    df.loc[3, "city"] = "shelbyville"
    return df


def test_labels_never_make_the_labelled_cells_worse() -> None:
    """Five capital city rows and row 3 labelled: county ⇒ city's lone group repair is wrong on five, so the
    labels drop it, and city ⇒ county alone then sets row 3's (right) county to south. The search with both
    rules leaves row 3, so the program without labels is kept."""
    df = _ogdenville()
    spec = {"constraints": [{"fd": "city ⇒ county"}, {"fd": "county ⇒ city"}],
            "confidence": {"soft_below": 0, "drop_below": 0}}  # fmt: skip
    labels = [{"row": 3, "city": "springfield", "county": "north"}]
    labels += [{"row": r, "city": "capital city", "county": "west"} for r in range(130, 135)]
    nets, notes = {}, ()
    for name, s in (("plain", spec), ("labelled", {**spec, "labels": labels})):
        conn = DuckDBConnector(":memory:")
        conn.load_df("t", df)
        outcome = clean_table(conn, "t", parse_spec(s), apply=False)
        conn.close()
        assert len(outcome.searches) == (2 if name == "labelled" else 1)
        out = outcome.program.apply(df)
        changed = [(r, c, label) for r, c, label in _cells(labels) if out.loc[r, c] != df.loc[r, c]]
        nets[name] = sum(1 if out.loc[r, c] == label else -1 for r, c, label in changed)
        notes = outcome.calibration
    assert nets["labelled"] >= nets["plain"], (nets, notes)
    assert any("dropped" in line for line in notes) and any("without labels is kept" in line for line in notes)


def _cells(labels: list[dict[str, Any]]) -> list[tuple[int, str, str]]:
    return [(t["row"], c, v) for t in labels for c, v in t.items() if c != "row"]


def test_labels_are_checked() -> None:
    with pytest.raises(SpecError, match="labels"):
        parse_spec({"constraints": [{"fd": "a ⇒ b"}], "labels": [{"city": "x"}]})
    labels = parse_labels([{"row": 99, "city": "x"}], None)
    with pytest.raises(SpecError, match="no row"):
        labels.cells(towns())


def test_value_model_repairs_compile_to_sql_that_matches_pandas(pg: PostgresConnector) -> None:
    """Named as the equivalence tests type them: a (text) ⇐ b (text), n (bigint); a typo and a missing cell."""
    df = towns(30).rename(columns={"city": "a", "county": "b"}).drop(columns=["code", "area"])
    df = df.assign(n=df["zip"].str[1:].astype(int), id=range(1, len(df) + 1)).drop(columns=["zip"])
    df.loc[7, "a"] = "springfxeld"
    df.loc[40, "a"] = "shelbyvile"
    df.loc[21, "b"] = None
    df.loc[22, "a"] = ""
    bound = parse_spec({"constraints": [{"fd": "id ⇒ a"}], "value_model": {"min_posterior": 0.9}}).bind(df)
    program = optimise(search(df, bound.quality, bound.templates, bound.config).program, df)
    expected = program.apply(df)
    assert expected.loc[7, "a"] == "springfield" and expected.loc[40, "a"] == "shelbyville"
    assert expected.loc[22, "a"] == "", "a missing cell is not a value to repair"
    duck = DuckDBConnector(":memory:")
    try:
        for conn in (duck, pg):
            table = f"vm_{uuid.uuid4().hex[:8]}"
            got = run_sql(conn, df, compile_sql(program, conn.dialect, table=table), table)
            assert rows(got) == rows(expected), conn.dialect
    finally:
        duck.close()


def test_program_round_trips() -> None:
    df = towns()
    df.loc[7, "city"] = "springfxeld"
    bound = parse_spec({"constraints": [{"fd": "code ⇒ city"}], "value_model": True}).bind(df)
    program = search(df, bound.quality, bound.templates, bound.config).program
    assert Program.from_json(program.to_json()).steps == program.steps


def test_clean_command_takes_a_labels_file(tmp_path: Path) -> None:
    df = towns()
    df.loc[7, "city"] = "springfxeld"
    data, spec, labels, out = (tmp_path / n for n in ("towns.csv", "spec.yaml", "labels.csv", "out.csv"))
    df.to_csv(data, index=False)
    spec.write_text("constraints:\n  - fd: code ⇒ city\n")
    labels.write_text("row,city,county\n7,springfield,north\n3,springfield,north\n")
    result = CliRunner().invoke(app, ["clean", str(spec), "--csv", str(data), "--text", "--out", str(out),
                                      "--labels", str(labels)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "labels: value model" in result.output, "the labels turn the value model on"
    assert pd.read_csv(out, dtype=str).loc[7, "city"] == "springfield"
    # Both the calibrated spec and the spec as written were searched: the line says so, and sums the work.
    line = " ".join(result.output.split())  # the console wraps long lines
    assert "2 searches" in line and "calibration and searches" in line


def test_a_stop_after_the_calibrated_search_skips_the_second() -> None:
    df = _ogdenville()
    spec = parse_spec({"constraints": [{"fd": "city ⇒ county"}, {"fd": "county ⇒ city"}],
                       "confidence": {"soft_below": 0, "drop_below": 0},
                       "labels": [{"row": r, "city": "capital city"} for r in range(130, 135)]})  # fmt: skip
    bounds: list[Any] = []

    def searched(bound: Any) -> Any:
        bounds.append(bound)
        result = search(df, bound.quality, bound.templates, bound.config)
        return bound, result, optimise(result.program, df)

    choice = labelled_search(df, spec, searched, should_stop=lambda: True)
    assert len(bounds) == 1 and choice.calibrated and len(choice.searches) == 1
    assert "the calibrated program is kept unchecked" in choice.bound.calibration[-1]
    again = labelled_search(df, spec, searched)
    assert len(bounds) == 3 and len(again.searches) == 2
