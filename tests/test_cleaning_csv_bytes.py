"""`rlqopt clean --csv` gives back the input's bytes except in the cells the program changed: padded codes,
`0.0` against `0`, leading spaces, quoting, line endings and untouched numeric columns stay as written."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rlqopt.cleaning.csvfile import LoadedCsv, field_spans, read_csv
from rlqopt.connectors.duckdb import DuckDBConnector
from rlqopt.server.cli import app

ROWS = [
    "id,k,v,code,amount,pad,note",
    '1,a,x,007,0.0, x,"hello, world"',
    '2,a,x,012,0,x ,"say ""hi"""',
    '3,a,y,,64,,"quoted"',
    "4,b,z,100,1e3,  ,plain",
    '5,b,z,007,-0.50,x,"multi\nline"',
    "6,c,w,,64,NULL,",
]


@pytest.mark.parametrize("text_mode", [False, True], ids=["inferred", "text"])
@pytest.mark.parametrize(
    ("newline", "tail"), [("\n", "\n"), ("\r\n", "\r\n\r\n"), ("\n", "")], ids=["lf", "crlf+blank", "no-final-newline"]
)
def test_only_the_repaired_cell_changes(tmp_path: Path, text_mode: bool, newline: str, tail: str) -> None:
    body = newline.join(ROWS) + tail
    data = tmp_path / "tricky.csv"
    data.write_bytes(body.encode())
    spec = tmp_path / "fds.txt"
    spec.write_text("k => v\n")
    out = tmp_path / "out.csv"
    args = ["clean", str(spec), "--csv", str(data), "--out", str(out), *(["--text"] if text_mode else [])]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert out.read_bytes() == body.replace('3,a,y,,64,,"quoted"', '3,a,x,,64,,"quoted"').encode()


def test_deleted_rows_go_and_changed_cells_are_quoted_only_where_they_must(tmp_path: Path) -> None:
    body = "\n".join(ROWS) + "\n"
    data = tmp_path / "tricky.csv"
    data.write_bytes(body.encode())
    conn = DuckDBConnector(":memory:")
    loaded = LoadedCsv.load(conn, "t", read_csv(data), infer_types=True)
    conn.execute("DELETE FROM t WHERE id = 2")
    conn.execute("""UPDATE t SET note = 'new, "q"', amount = 2.5 WHERE id = 5""")
    conn.execute("UPDATE t SET pad = NULL, code = 'ab' WHERE id = 1")
    out = tmp_path / "out.csv"
    loaded.write(conn, out)
    conn.close()
    expected = [ROWS[0], '1,a,x,ab,0.0,,"hello, world"', *ROWS[3:5], '5,b,z,007,2.5,x,"new, ""q"""', ROWS[6]]
    assert out.read_text() == "\n".join(expected) + "\n"


@pytest.mark.parametrize(
    "fields",
    [["a", "", "c"], ["", ""], ['x"y', "a,b", "\r\n"], ["only"], [""], ["  spaced ", "'single'"], ['"', '""', "end"]],
)
def test_field_spans_cover_each_field_exactly(fields: list[str]) -> None:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\r\n").writerow(fields)
    raw = buffer.getvalue()
    spans = field_spans(raw)
    assert len(spans) == len(fields)
    for (start, end), field in zip(spans, fields, strict=True):
        piece = raw[start:end]
        unquoted = piece[1:-1].replace('""', '"') if piece.startswith('"') else piece
        assert unquoted == field
