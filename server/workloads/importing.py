"""Reading a workload from files (its schema fingerprint is `connectors.fingerprint`).

A folder of ``.sql`` files gives one query per file (named after the file); one file of ``;``-separated
statements gives one query per statement (named ``q0001``, ...). Statements are split on the SQL tokenizer's
semicolons, so a ``;`` inside a string literal or a comment does not cut a query in two.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import sqlglot
from sqlglot import exp
from sqlglot.errors import TokenError
from sqlglot.tokens import TokenType

from rlqopt.connectors import Connector
from rlqopt.optimizer.templates import template_id


class WorkloadFileError(ValueError):
    """The queries could not be read: the path, the file and the reason."""


@dataclass(frozen=True)
class ImportedQuery:
    name: str
    sql: str
    template: str


def split_statements(text: str, dialect: str) -> list[str]:
    """The statements of `text`, each without its terminating ``;``; empty statements are dropped."""
    try:
        tokens = sqlglot.tokenize(text, read=dialect)
    except TokenError as exc:
        raise WorkloadFileError(f"cannot tokenize: {exc}") from None
    out: list[str] = []
    start, seen = 0, False
    for token in tokens:
        if token.token_type == TokenType.SEMICOLON:
            if seen:
                out.append(text[start : token.start].strip())
            start, seen = token.end + 1, False
        else:
            seen = True
    if seen:
        out.append(text[start:].strip())
    return out


def _read(path: Path, encoding: str) -> str:
    try:
        return path.read_text(encoding=encoding)
    except UnicodeDecodeError as exc:
        raise WorkloadFileError(f"{path}: not {encoding} text (byte {exc.start}): pass --encoding") from None
    except OSError as exc:
        raise WorkloadFileError(f"{path}: {exc.strerror}") from None


def read_queries(path: Path, dialect: str, *, encoding: str = "utf-8") -> list[ImportedQuery]:
    """The queries at `path` (a folder of .sql files or one file of statements), in a stable order."""
    if path.is_dir():
        files = sorted(path.glob("*.sql"))
        if not files:
            raise WorkloadFileError(f"{path}: no .sql files in this folder")
        out = []
        for file in files:
            statements = split_statements(_read(file, encoding), dialect)
            if len(statements) != 1:
                raise WorkloadFileError(f"{file}: expected one statement per file in a folder, got {len(statements)}")
            out.append(ImportedQuery(file.stem, statements[0], template_id(statements[0])))
        return out
    if not path.is_file():
        raise WorkloadFileError(f"{path}: no such file or folder")
    statements = split_statements(_read(path, encoding), dialect)
    if not statements:
        raise WorkloadFileError(f"{path}: no statements in this file")
    return numbered(statements)


def numbered(statements: list[str]) -> list[ImportedQuery]:
    """Statements without names of their own, named q0001, q0002, ... in order."""
    width = max(4, len(str(len(statements))))
    return [ImportedQuery(f"q{k + 1:0{width}d}", sql, template_id(sql)) for k, sql in enumerate(statements)]


def database_label(connector: Connector) -> str:
    """Which database a connector reads, for the record: the PostgreSQL database name or the DuckDB file, no DSN."""
    dsn = getattr(connector, "dsn", None)
    if dsn:
        from psycopg.conninfo import conninfo_to_dict

        return str(conninfo_to_dict(dsn).get("dbname") or "postgres")
    return str(getattr(connector, "path", "") or "")


def inline_params(sql: str, params: list[str | None], dialect: str) -> str:
    """A captured statement with its ``$n`` parameters written in as literals, so it can be planned and trained on.

    Text-format values go in as string literals (NULL for None): both engines coerce an untyped string
    literal to the column's type, as they do a bound text parameter.
    """
    tree = sqlglot.parse_one(sql, read=dialect)
    for node in list(tree.find_all(exp.Parameter)):
        index = int(str(node.this.this if isinstance(node.this, exp.Literal) else node.this)) - 1
        if not 0 <= index < len(params):
            raise ValueError(f"parameter ${index + 1} has no value ({len(params)} given)")
        value = params[index]
        node.replace(exp.null() if value is None else exp.Literal.string(value))
    return tree.sql(dialect)
