"""PostgreSQL's session settings on the embedded DuckDB backend: the SET, SHOW and RESET clients send at start-up.

Drivers and GUI clients set and read settings DuckDB does not have (pgjdbc's first
statement is ``SET extra_float_digits = 3``; SQLAlchemy reads ``standard_conforming_strings``;
GUI clients read ``server_version_num``). Each such statement becomes a DuckDB statement on a
session variable (``SET VARIABLE rlqopt_setting_<name>``, per connection, as a PostgreSQL
setting is per session), so it goes through the session's ordinary path (ordered with the
client's other statements, described, answered with the tag PostgreSQL gives). A value the
backend cannot honour is refused instead of pretended: a DateStyle other than ISO (values are
always printed in ISO), an encoding other than UTF8, ``standard_conforming_strings = off``.
Settings that only report the server (``server_version``) are read-only, as in PostgreSQL.
``TimeZone`` is DuckDB's own setting and passes through; ``statement_timeout`` is kept by the
session itself (`interrupt`, `execute`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from sqlglot import exp

from rlqopt.connectors.quoting import quote_ident, quote_literal
from rlqopt.server.proxy.duckdb.errors import SQLFailure

SERVER_VERSION = "15.0"
SERVER_VERSION_NUM = "150000"
VARIABLE_PREFIX = "rlqopt_setting_"


@dataclass(frozen=True)
class Setting:
    name: str  # as SHOW names its column
    default: str
    allowed: re.Pattern[str] | None = None  # values accepted by SET; None: any
    refusal: str = ""  # why another value is refused

    @property
    def variable(self) -> str:
        return VARIABLE_PREFIX + self.name.lower()


_UTF8 = re.compile(r"utf-?8|unicode", re.I)
_KEPT = {s.name.lower(): s for s in (
    Setting("application_name", ""),
    Setting("extra_float_digits", "1", re.compile(r"-?\d+")),
    Setting("DateStyle", "ISO, MDY", re.compile(r"\s*iso\s*(,\s*(mdy|dmy|ymd|us|european)\s*)?", re.I),
            "the embedded DuckDB backend prints dates in ISO format only"),
    Setting("IntervalStyle", "postgres", re.compile(r"postgres", re.I),
            "the embedded DuckDB backend prints intervals in the postgres style only"),
    Setting("client_encoding", "UTF8", _UTF8, "the embedded DuckDB backend speaks UTF8 only"),
    Setting("standard_conforming_strings", "on", re.compile(r"on|true|1", re.I),
            "the embedded DuckDB backend has standard-conforming strings only"),
    Setting("bytea_output", "hex", re.compile(r"hex", re.I), "the embedded DuckDB backend prints bytea as hex only"),
    Setting("default_transaction_isolation", "repeatable read", re.compile(r"repeatable read|serializable", re.I),
            "DuckDB transactions are snapshot-isolated (repeatable read)"),
    Setting("lc_messages", "C"),
    Setting("lc_monetary", "C"),
    Setting("lc_numeric", "C"),
    Setting("lc_time", "C"),
    Setting("idle_in_transaction_session_timeout", "0", re.compile(r"\d+")),
    Setting("lock_timeout", "0", re.compile(r"\d+")),
)}  # fmt: skip
_READ_ONLY = {s.name.lower(): s for s in (
    Setting("server_version", f"{SERVER_VERSION} (rlqopt embedded DuckDB)"),
    Setting("server_version_num", SERVER_VERSION_NUM),
    Setting("server_encoding", "UTF8"),
    Setting("integer_datetimes", "on"),
    Setting("is_superuser", "on"),
    Setting("max_identifier_length", "63"),
    Setting("lc_collate", "C"),
    Setting("lc_ctype", "C"),
    Setting("transaction_isolation", "repeatable read"),
)}  # fmt: skip
# Reported to the client at start-up (ParameterStatus), as PostgreSQL reports its GUC_REPORT settings.
REPORTED = ("server_version", "server_encoding", "client_encoding", "DateStyle", "IntervalStyle",
            "integer_datetimes", "standard_conforming_strings", "is_superuser")  # fmt: skip
_PG_ONLY_SCHEMAS = frozenset({'"$user"', "$user", "public", "pg_catalog", "pg_temp"})

_COMMAND = re.compile(
    r"^\s*(?:(?P<set>SET)\s+(?:SESSION\s+)?(?P<set_name>[A-Za-z_][\w.]*)\s*(?:=|\bTO\b)\s*(?P<value>.*?)"
    r"|(?P<verb>SHOW|RESET)\s+(?P<name>[A-Za-z_][\w.]*|TRANSACTION\s+ISOLATION\s+LEVEL))\s*;?\s*$",
    re.I | re.S,
)


def value(name: str) -> Setting | None:
    """The setting PostgreSQL calls `name` (case-insensitive), if the proxy keeps or reports it."""
    key = name.lower()
    return _KEPT.get(key) or _READ_ONLY.get(key)


def initial(startup: dict[str, str]) -> dict[str, str]:
    """The kept settings a client's start-up packet gives (application_name, client_encoding, DateStyle ...)."""
    return {s.variable: startup[s.name] for s in _KEPT.values() if startup.get(s.name) is not None}


def reported(startup: dict[str, str]) -> list[tuple[str, str]]:
    """The ParameterStatus values sent after authentication."""
    given = {k.lower(): v for k, v in startup.items()}
    return [(n, given.get(n.lower(), value(n).default)) for n in REPORTED]  # type: ignore[union-attr]


def _text(raw: str) -> str:
    """A SET value as PostgreSQL reads it: quoted strings unquoted, lists joined with ', '."""
    parts = [m.group(1).replace("''", "'") if m.group(1) is not None else m.group(2)
             for m in re.finditer(r"'((?:[^']|'')*)'|([^,\s]+)", raw)]  # fmt: skip
    return ", ".join(parts)


def _shown(setting: Setting) -> str:
    default = quote_literal(setting.default)
    if setting.name.lower() in _READ_ONLY:
        return default
    return f"coalesce(getvariable({quote_literal(setting.variable)}), {default})"


def current_setting(name: str) -> exp.Expr | None:
    """`current_setting('name')` of a setting kept here, as a DuckDB expression; None for DuckDB's own settings."""
    setting = value(name)
    return None if setting is None else exp.maybe_parse(_shown(setting), dialect="duckdb")


def command(sql: str) -> str | None:
    """`sql` as a DuckDB statement when it is a SET, SHOW or RESET of a setting kept here; None otherwise."""
    found = _COMMAND.match(sql)
    if found is None:
        return None
    name = " ".join((found.group("set_name") or found.group("name")).lower().split())
    if name == "transaction isolation level":
        name = "transaction_isolation"
    verb = "SET" if found.group("set") else found.group("verb").upper()
    if name == "search_path" and verb != "SHOW":
        return _search_path(found.group("value") if verb == "SET" else None)
    setting = value(name)
    if setting is None:
        return None
    if verb == "SHOW":
        return f"SELECT {_shown(setting)} AS {quote_ident(setting.name)}"
    if name in _READ_ONLY:
        raise SQLFailure(f'parameter "{name}" cannot be changed', "55P02")
    raw = found.group("value")
    if verb == "RESET" or raw is None or raw.strip().upper() == "DEFAULT":
        return f"RESET VARIABLE {setting.variable}"
    text = _text(raw)
    if setting.allowed is not None and not setting.allowed.fullmatch(text):
        code = "0A000" if setting.refusal else "22023"
        raise SQLFailure(setting.refusal or f'invalid value for parameter "{name}": "{text}"', code)
    return f"SET VARIABLE {setting.variable} = {quote_literal(text)}"


def _search_path(raw: str | None) -> str:
    """PostgreSQL's search path as DuckDB's: without the schemas only PostgreSQL has (which it ignores when
    missing, as PostgreSQL ignores a schema that does not exist); empty, DuckDB's default."""
    names = [] if raw is None or raw.strip().upper() == "DEFAULT" else _text(raw).split(", ")
    kept = [n for n in names if n.strip() and n.lower() not in _PG_ONLY_SCHEMAS]
    return f"SET search_path = {quote_literal(','.join(kept))}" if kept else "RESET search_path"
