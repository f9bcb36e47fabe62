"""`rlqopt clean --csv` on files that are not one readable table: each is refused with one `error:` line on
stderr naming the file and the line, exit status 2, and no output file; `--encoding` reads the file it names."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner, Result

from rlqopt.cleaning.csvfile import CsvError, read_csv
from rlqopt.server.cli import app

GOOD = "k,v,n\na,x,1\na,x,2\na,y,3\nb,z,4\n"


def _clean(tmp_path: Path, body: bytes, *extra: str) -> tuple[Result, Path]:
    spec = tmp_path / "fds.txt"
    spec.write_text("k => v\n")
    data = tmp_path / "input data.csv"
    data.write_bytes(body)
    out = tmp_path / "cleaned.csv"
    result = CliRunner().invoke(app, ["clean", str(spec), "--csv", str(data), "--out", str(out), *extra])
    return result, out


def _refused(result: Result, out: Path, *fragments: str) -> str:
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and "input data.csv" in lines[0], lines[0]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert not out.exists()
    assert not list(out.parent.glob("*.partial"))
    return lines[0]


@pytest.mark.parametrize(
    ("body", "fragments"),
    [
        (b"k,v,n\na,x,1\na,x\nb,z,4\n", ("line 3:", "short row: 2 fields where the header has 3")),
        (b"k,v,n\na,x,1\nb,z,4,extra\n", ("line 3:", "long row: 4 fields where the header has 3")),
        (b"k,v,n\na,x,1\n\nb,z,4\n", ("line 3:", "short row: 0 fields")),
        (b'k,v,n\na,"two\nlines",1\nb,z\n', ("line 4:", "short row")),
        (b'k,v,n\na,"x"y,1\n', ("line 2:", "malformed CSV")),
        (b"", ("line 1:", "empty file")),
        (b"\n\n", ("line 1:", "empty file")),
        (b"k,v,K\na,x,1\n", ("line 1:", "'K' appears twice")),
        ("k,v,n\na,x,1\nb,caf\u00e9,2\n".encode("latin-1"), ("line 3:", "byte 0xe9 is not valid utf-8", "--encoding")),
    ],
    ids=[
        "short",
        "long",
        "blank-line",
        "short-after-multiline",
        "bad-quote",
        "empty",
        "blank",
        "twice",
        "latin-1",
    ],
)
def test_unreadable_files_are_refused(tmp_path: Path, body: bytes, fragments: tuple[str, ...]) -> None:
    result, out = _clean(tmp_path, body)
    _refused(result, out, *fragments)


def test_a_short_row_is_refused_not_padded_in_text_mode_too(tmp_path: Path) -> None:
    result, out = _clean(tmp_path, b"k,v,n\na,x,1\na,x,2\na,y\n", "--text")
    _refused(result, out, "line 4:", "short row")


def test_unknown_encoding_is_refused(tmp_path: Path) -> None:
    result, out = _clean(tmp_path, GOOD.encode(), "--encoding", "no-such-codec")
    _refused(result, out, "unknown encoding 'no-such-codec'")


def test_latin1_file_reads_with_its_encoding_and_is_written_back_in_it(tmp_path: Path) -> None:
    body = "k,v,n\nzo\u00e9,caf\u00e9,1\nzo\u00e9,caf\u00e9,2\nzo\u00e9,cafe,3\nb,z,4\n".encode("latin-1")
    result, out = _clean(tmp_path, body, "--encoding", "latin-1")
    assert result.exit_code == 0, result.output
    written = out.read_bytes()
    assert written == body.replace(b"cafe,3", "caf\u00e9,3".encode("latin-1")), written


def test_header_only_is_an_empty_table_not_an_error(tmp_path: Path) -> None:
    result, out = _clean(tmp_path, b"k,v,n\n")
    assert result.exit_code == 0, result.output
    assert out.read_bytes() == b"k,v,n\n"


def test_missing_file_is_refused(tmp_path: Path) -> None:
    spec = tmp_path / "fds.txt"
    spec.write_text("k => v\n")
    result = CliRunner().invoke(app, ["clean", str(spec), "--csv", str(tmp_path / "input data.csv")])
    assert result.exit_code == 2
    assert "input data.csv: file not found" in result.stderr


def test_reader_keeps_each_record_exact_and_counts_physical_lines(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    body = '\ufeffk,v\r\n"a, b","x\r\ny"\r\nc,\r\n\r\n'
    path.write_bytes(body.encode("utf-8"))
    table = read_csv(path)
    assert table.columns == ("k", "v")
    assert table.cells == (("a, b", "x\r\ny"), ("c", ""))
    assert "".join(table.raw) + table.trailer == body
    path.write_bytes((body + "d\r\n").encode("utf-8"))
    with pytest.raises(CsvError, match=r"line 5: short row: 0 fields"):
        read_csv(path)
    path.write_bytes((body.removesuffix("\r\n") + "d\r\n").encode("utf-8"))
    with pytest.raises(CsvError, match=r"line 5: short row: 1 fields"):
        read_csv(path)


def test_an_unnamed_header_column_is_named_and_written_back_as_it_was(tmp_path: Path) -> None:
    """An index column exported without a name (pandas' to_csv) is data like any other, not a bad file."""
    body = b",k,v\n0,a,x\n1,a,x\n2,a,y\n3,a,x\n"
    result, out = _clean(tmp_path, body, "--text")
    assert result.exit_code == 0, result.output
    assert out.read_bytes() == body.replace(b"2,a,y", b"2,a,x")  # the header's empty name and every other byte kept
