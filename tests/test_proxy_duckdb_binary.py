"""Binary and text formats, type OIDs and parameter types on the embedded DuckDB backend.

The codecs are checked three ways: round trips of generated values (decode(encode(v)) == v),
byte for byte against what PostgreSQL itself sends for the same value in each format,
and end to end through the proxy with psycopg 3 (binary cursors and raw libpq calls) and
asyncpg, which reads and binds everything in binary.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import socket
import struct
from collections.abc import Iterator
from decimal import Decimal
from typing import Any

import asyncpg
import duckdb
import psycopg
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from psycopg import pq

from rlqopt.server.proxy import ProxyConfig, ProxyServer, running_in_thread, wire
from rlqopt.server.proxy.duckdb import binary as duck_binary
from rlqopt.server.proxy.duckdb import params as duck_params
from rlqopt.server.proxy.duckdb import types as duck_types
from rlqopt.server.proxy.duckdb import values as duck_values
from rlqopt.server.proxy.duckdb.auth import DuckAuth
from rlqopt.server.proxy.duckdb.types import PgType

# -- value strategies: the Python values DuckDB returns for each type --------------------------

_OFFSETS = st.integers(-15 * 60, 15 * 60).map(lambda m: dt.timezone(dt.timedelta(minutes=m)))
_DECIMALS = st.builds(
    lambda sign, digits, exponent: Decimal((sign, tuple(int(c) for c in str(digits)), exponent)),
    st.integers(0, 1),
    st.integers(0, 10**40),
    st.integers(-40, 20),
)
_TEXT = st.text(st.characters(exclude_categories=["Cs"], exclude_characters="\x00"), max_size=40)
_INTERVALS = st.timedeltas(min_value=dt.timedelta(days=-(10**6)), max_value=dt.timedelta(days=10**6))
_TIMESTAMPTZ = st.datetimes(
    min_value=dt.datetime(1, 1, 2), max_value=dt.datetime(9999, 12, 30), timezones=st.just(dt.UTC)
)
# (PostgreSQL type name, OID, values); every value is also sent to PostgreSQL as text to compare.
TYPES: list[tuple[str, int, st.SearchStrategy[Any]]] = [
    ("bool", duck_types.BOOL, st.booleans()),
    ("int2", duck_types.INT2, st.integers(-(2**15), 2**15 - 1)),
    ("int4", duck_types.INT4, st.integers(-(2**31), 2**31 - 1)),
    ("int8", duck_types.INT8, st.integers(-(2**63), 2**63 - 1)),
    ("float4", duck_types.FLOAT4, st.floats(width=32)),
    ("float8", duck_types.FLOAT8, st.floats()),
    ("numeric", duck_types.NUMERIC, _DECIMALS | st.sampled_from([Decimal("NaN"), Decimal("-0.00"), Decimal(0)])),
    ("text", duck_types.TEXT, _TEXT),
    ("date", duck_types.DATE, st.dates()),
    ("time", duck_types.TIME, st.times()),
    ("timetz", duck_types.TIMETZ, st.times(timezones=_OFFSETS)),
    ("timestamp", duck_types.TIMESTAMP, st.datetimes()),
    ("timestamptz", duck_types.TIMESTAMPTZ, _TIMESTAMPTZ),
    ("interval", duck_types.INTERVAL, _INTERVALS),
    ("uuid", duck_types.UUID, st.uuids()),
    ("bytea", duck_types.BYTEA, st.binary(max_size=40)),
    ("int4[]", 1007, st.lists(st.none() | st.integers(-(2**31), 2**31 - 1), max_size=6)),
    ("text[]", 1009, st.lists(st.none() | _TEXT, max_size=6)),
    ("numeric[]", 1231, st.lists(st.none() | _DECIMALS, max_size=4)),
    ("date[]", 1182, st.lists(st.none() | st.dates(), max_size=4)),
]


def _pg_type(oid: int) -> PgType:
    return PgType(oid, element=duck_types.ELEMENT_OF.get(oid, 0))


def _same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN, and a float -0.0 apart from 0.0 (they are different bytes)."""
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("!d", a) == struct.pack("!d", b) or (a != a and b != b)
    if isinstance(a, Decimal) and isinstance(b, Decimal) and a.is_nan():
        return b.is_nan()
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b) and type(a) is type(b)


@pytest.mark.parametrize(("name", "oid", "values"), TYPES, ids=[t[0] for t in TYPES])
def test_binary_round_trip(name: str, oid: int, values: st.SearchStrategy[Any]) -> None:
    encode = duck_binary.encoder(_pg_type(oid))

    @settings(max_examples=60, deadline=None)
    @given(values)
    def check(value: Any) -> None:
        decoded = duck_binary.decode(encode(value), oid)
        if isinstance(value, Decimal) and not value.is_nan():
            assert decoded == value and decoded.as_tuple().exponent == min(value.as_tuple().exponent, 0)
        else:
            assert _same(decoded, value), (value, decoded)

    check()


@pytest.fixture(scope="module")
def pg(pg_server_dsn: str) -> Iterator[pq.abc.PGconn]:
    with psycopg.connect(pg_server_dsn, autocommit=True) as conn:
        conn.execute("SET TimeZone = 'UTC'")
        conn.execute("SET IntervalStyle = 'postgres'")
        yield conn.pgconn


def _pg_value(pg: pq.abc.PGconn, sql: bytes, params: list[bytes | None], result_format: int) -> bytes | None:
    res = pg.exec_params(sql, params, result_format=result_format)
    assert res.status == pq.ExecStatus.TUPLES_OK, res.error_message
    return res.get_value(0, 0)


@pytest.mark.parametrize(("name", "oid", "values"), TYPES, ids=[t[0] for t in TYPES])
def test_formats_equal_postgresqls(pg: pq.abc.PGconn, name: str, oid: int, values: st.SearchStrategy[Any]) -> None:
    """Our text of a value, read by PostgreSQL, comes back from it as the same text and the same binary bytes."""
    pg_type = _pg_type(oid)
    text, binary = duck_values.text_encoder(pg_type), duck_binary.encoder(pg_type)
    sql = f"SELECT $1::{name}".encode()

    @settings(max_examples=40, deadline=None)
    @given(values)
    def check(value: Any) -> None:
        ours = text(value)
        assert _pg_value(pg, sql, [ours], 0) == ours
        assert _pg_value(pg, sql, [ours], 1) == binary(value)

    check()


@pytest.mark.parametrize(
    ("text", "oid", "value"),
    [
        ("1994-01-01 +00", duck_types.DATE, dt.date(1994, 1, 1)),  # pgjdbc's setDate
        ("2020-02-03 10:11:12.5+05:30", duck_types.DATE, dt.date(2020, 2, 3)),
        ("2020-02-03T10:11:12.123456789+00", duck_types.TIMESTAMP, dt.datetime(2020, 2, 3, 10, 11, 12, 123457)),
        ("infinity", duck_types.DATE, "infinity"),  # DuckDB's own cast reads it
        ("of", duck_types.BOOL, False),
        ("YES", duck_types.BOOL, True),
        ("\\x00ff", duck_types.BYTEA, b"\x00\xff"),
        ("a\\\\b\\001", duck_types.BYTEA, b"a\\b\x01"),
        ('{1,NULL," 3 "}', 1007, [1, None, 3]),
        ('{{"a b",NULL},{"","x\\"y"}}', 1009, [["a b", None], ["", 'x"y']]),
        ("{}", 1182, []),
    ],
)
def test_text_parameters_read_as_postgresql_reads_them(pg: pq.abc.PGconn, text: str, oid: int, value: Any) -> None:
    assert duck_values.from_text(text, oid) == value
    if isinstance(value, str):
        return
    name = {duck_types.DATE: "date", duck_types.TIMESTAMP: "timestamp", duck_types.BOOL: "bool",
            duck_types.BYTEA: "bytea", 1007: "int4[]", 1009: "text[]", 1182: "date[]"}[oid]  # fmt: skip
    if not isinstance(value, list) or not value or not isinstance(value[0], list):  # one dimension: encodable
        assert _pg_value(pg, f"SELECT $1::{name}".encode(), [text.encode()], 1) == duck_binary.encoder(_pg_type(oid))(
            value
        )


@pytest.mark.parametrize("text", ["on", "o", "", "maybe"])
def test_bad_booleans_and_arrays_are_refused(text: str) -> None:
    if text == "on":
        assert duck_values.from_text(text, duck_types.BOOL) is True
        return
    with pytest.raises(ValueError, match="boolean"):
        duck_values.from_text(text, duck_types.BOOL)
    with pytest.raises(ValueError, match="array"):
        duck_values.from_text("{1,2" + text, 1007)


def test_numeric_binary_is_postgresqls_for_edge_values(pg: pq.abc.PGconn) -> None:
    for text in ["0", "-0.00", "0.0001", "0.00001", "10000", "-12345678.9", "1E+30", "1e-30", "NaN", "Infinity"]:
        raw = duck_binary.encode_numeric(Decimal(text))
        assert _pg_value(pg, b"SELECT $1::numeric", [text.encode()], 1) == raw, text
        decoded = duck_binary.decode(raw, duck_types.NUMERIC)  # and it reads back as PostgreSQL prints it
        assert duck_values.text_encoder(PgType(duck_types.NUMERIC))(decoded) == _pg_value(
            pg, b"SELECT $1::numeric", [text.encode()], 0
        )


def test_type_oids_and_modifiers() -> None:
    assert duck_types.pg_type("DECIMAL(15,2)") == PgType(1700, (15 << 16 | 2) + 4)
    assert duck_types.pg_type("DECIMAL(15,2)[]") == PgType(1231, (15 << 16 | 2) + 4, 1700)
    assert duck_types.pg_type("INTEGER[3]") == PgType(1007, -1, 23)
    assert duck_types.pg_type("TIMESTAMP_MS") == PgType(1114, 3)
    assert duck_types.pg_type("TIME WITH TIME ZONE").oid == 1266
    assert duck_types.pg_type("INTEGER[][]").oid == duck_types.TEXT  # not a one-dimensional PostgreSQL array
    assert duck_types.pg_type("HUGEINT").oid == duck_types.NUMERIC


def test_parameter_types_from_duckdbs_plan() -> None:
    conn = duckdb.connect()
    conn.execute("CREATE TABLE t (a INTEGER, d DATE, n DECIMAL(15,2), s VARCHAR, l BIGINT[])")

    def serialize(sql: str) -> str:
        return str(conn.execute("SELECT json_serialize_plan(?)", [sql]).fetchone()[0])  # type: ignore[index]

    sql = "SELECT * FROM t WHERE a = $1 AND d > $2 AND n < $3 AND s = $4 AND l = $5"
    assert duck_params.infer(sql, 5, serialize) == (23, 1082, 1700, 25, 1016)
    assert duck_params.infer("INSERT INTO t (d, a) VALUES ($1, $2)", 2, serialize) == (1082, 23)
    # DuckDB cannot type $2 at all, so it plans nothing: each parameter is typed alone, $2 as PostgreSQL's text.
    assert duck_params.infer("SELECT $1::INTEGER, $2", 2, serialize) == (23, 25)
    assert duck_params.infer("SELECT $1", 1, serialize) == (25,)


# -- through the proxy -----------------------------------------------------------------------------

# Each value as an expression both engines read, and the PostgreSQL type a client must see.
EXPRESSIONS = [
    ("true", "true"),
    ("CAST(2 AS SMALLINT)", "CAST(2 AS SMALLINT)"),
    ("CAST(-3 AS INTEGER)", "CAST(-3 AS INTEGER)"),
    ("CAST(4000000000 AS BIGINT)", "CAST(4000000000 AS BIGINT)"),
    ("CAST(1.5 AS REAL)", "CAST(1.5 AS REAL)"),
    ("CAST(0.1 AS DOUBLE PRECISION)", "CAST(0.1 AS DOUBLE PRECISION)"),
    ("CAST('-12.345' AS DECIMAL(12,3))", "CAST('-12.345' AS DECIMAL(12,3))"),
    ("CAST('héllo' AS TEXT)", "CAST('héllo' AS TEXT)"),
    ("DATE '1994-01-01'", "DATE '1994-01-01'"),
    ("TIME '10:11:12.5'", "TIME '10:11:12.5'"),
    ("TIMESTAMP '2020-01-02 03:04:05.123456'", "TIMESTAMP '2020-01-02 03:04:05.123456'"),
    ("CAST('2020-01-02 03:04:05+02' AS TIMESTAMPTZ)", "CAST('2020-01-02 03:04:05+02' AS TIMESTAMPTZ)"),
    ("INTERVAL '1 day 02:03:04'", "INTERVAL '1 day 02:03:04'"),
    ("CAST('12345678-1234-5678-1234-567812345678' AS UUID)", "CAST('12345678-1234-5678-1234-567812345678' AS UUID)"),
    ("decode('00ff', 'hex')", "from_hex('00ff')"),
    ("ARRAY[1, NULL, 3]", "[1, NULL, 3]"),
    ("ARRAY['a b', NULL, '', 'x,\"y']", "['a b', NULL, '', 'x,\"y']"),
    ("ARRAY[CAST(1.50 AS DECIMAL(6,2))]", "[CAST(1.50 AS DECIMAL(6,2))]"),
]


@pytest.fixture(scope="module")
def proxy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ProxyServer]:
    path = tmp_path_factory.mktemp("duckbin") / "served.duckdb"
    conn = duckdb.connect(str(path))
    conn.execute("""
        CREATE TABLE region AS SELECT i AS r_id, 'r' || i AS r_name FROM range(1, 6) t(i);
        CREATE TABLE nation AS SELECT i AS n_id, 1 + i % 5 AS n_region, 'n' || i AS n_name FROM range(1, 26) t(i);
        CREATE TABLE cust AS SELECT i::INTEGER AS c_id, (1 + i % 25)::INTEGER AS c_nation,
            (i % 100)::INTEGER AS c_score, (i / 7.0)::DECIMAL(10,2) AS c_bal,
            DATE '2020-01-01' + (i % 30)::INTEGER AS c_day FROM range(1, 2001) t(i);
        CREATE TABLE typed (b BOOLEAN, s SMALLINT, i INTEGER, l BIGINT, f REAL, d DOUBLE, n DECIMAL(12,3),
            t VARCHAR, dd DATE, tm TIME, ts TIMESTAMP, tz TIMESTAMPTZ, iv INTERVAL, u UUID, bl BLOB,
            ai INTEGER[], av VARCHAR[]);
        INSERT INTO typed VALUES (true, 2, 3, 4, 1.5, 2.25, 12.345, 'héllo', DATE '1994-01-01', TIME '10:11:12.5',
            TIMESTAMP '2020-01-02 03:04:05.123456', TIMESTAMPTZ '2020-01-02 03:04:05+00', INTERVAL '1 day 2 hours',
            '12345678-1234-5678-1234-567812345678', '\\x00\\xFF'::BLOB, [1, NULL, 3], ['a b', NULL, '']);
    """)
    conn.close()
    config = ProxyConfig(backend="duckdb", duckdb_path=path, listen_port=0, guard=False, duck_auth=DuckAuth(trust=True))
    with running_in_thread(ProxyServer(config)) as server:
        yield server


@pytest.fixture
def dsn(proxy: ProxyServer) -> str:
    return f"host=127.0.0.1 port={proxy.port} user=demo dbname=served"


@pytest.mark.parametrize("result_format", [0, 1])
def test_results_are_byte_for_byte_postgresqls(pg: pq.abc.PGconn, dsn: str, result_format: int) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        duck = conn.pgconn
        for pg_sql, duck_sql in EXPRESSIONS:
            want = pg.exec_params(f"SELECT {pg_sql} AS v".encode(), [], result_format=result_format)
            got = duck.exec_params(f"SELECT {duck_sql} AS v".encode(), [], result_format=result_format)
            assert got.status == pq.ExecStatus.TUPLES_OK, got.error_message
            seen = (got.ftype(0), got.fmod(0), got.fformat(0), got.get_value(0, 0))
            assert seen == (want.ftype(0), want.fmod(0), want.fformat(0), want.get_value(0, 0)), pg_sql


def test_one_result_format_for_all_columns(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        pgconn = conn.pgconn
        pgconn.prepare(b"two", b"SELECT CAST(7 AS INTEGER) AS a, 'x' AS b")
        res = pgconn.exec_prepared(b"two", [], result_format=1)
        assert (res.fformat(0), res.fformat(1)) == (1, 1)
        assert res.get_value(0, 0) == struct.pack("!i", 7) and res.get_value(0, 1) == b"x"


def _exchange(sock: socket.socket, *messages: bytes) -> list[tuple[bytes, bytes]]:
    """Send `messages`, then read the answers up to ReadyForQuery, as (type, body)."""
    sock.sendall(b"".join(messages))
    buffer, out = wire.FrameBuffer(max_length=None), list[tuple[bytes, bytes]]()
    while not out or out[-1][0] != b"Z":
        data = sock.recv(65536)
        assert data, "the proxy closed the session"
        buffer.feed(data)
        out += [(f.type, f.body) for f in buffer.frames()]
    return out


def _bind(result_formats: list[int]) -> bytes:
    body = (
        b"\0\0"
        + struct.pack("!hhh", 0, 0, len(result_formats))
        + struct.pack(f"!{len(result_formats)}h", *result_formats)
    )
    return wire.message(b"B", body)


def test_per_column_formats_row_limits_and_a_wrong_format_count(proxy: ProxyServer) -> None:
    with socket.create_connection(("127.0.0.1", proxy.port), timeout=10) as sock:
        _exchange(sock, wire.startup_message({"user": "demo", "database": "served"}))
        parse = wire.parse(
            "", "SELECT CAST(c_id AS INTEGER) AS a, 'x' || c_id AS b FROM cust WHERE c_id <= 5 ORDER BY 1"
        )
        got = _exchange(sock, parse, _bind([1, 0]), wire.describe("P", ""), wire.execute("", 2), wire.SYNC)
        kinds = [k for k, _ in got]
        assert kinds == [b"1", b"2", b"T", b"D", b"D", b"s", b"Z"]  # two rows, then the portal is suspended
        assert [
            f for *_, f in struct.iter_unpack("!IhIhih", got[2][1][2:].replace(b"a\0", b"").replace(b"b\0", b""))
        ] == [1, 0]
        assert got[3][1] == struct.pack("!hi", 2, 4) + struct.pack("!i", 1) + struct.pack("!i", 2) + b"x1"
        rest = _exchange(sock, wire.execute("", 0), wire.SYNC)
        assert [k for k, _ in rest] == [b"D", b"D", b"D", b"C", b"Z"] and wire.command_tag(rest[3][1]) == "SELECT 3"
        # PostgreSQL refuses three codes for two columns at Bind; here the columns are known when it runs.
        refused = _exchange(sock, parse, _bind([1, 0, 1]), wire.execute("", 0), wire.SYNC)
        assert [k for k, _ in refused] == [b"1", b"2", b"E", b"Z"]
        assert wire.error_fields(refused[2][1])["C"] == "08P01"
        assert [k for k, _ in _exchange(sock, wire.message(b"Q", b"SELECT 1\0"))] == [b"T", b"D", b"C", b"Z"]


def test_psycopg_binary_cursor_reads_and_binds_every_type(dsn: str) -> None:
    with psycopg.connect(dsn, autocommit=True) as conn:
        cur = conn.cursor(binary=True)
        row = cur.execute("SELECT * FROM typed").fetchone()
        assert cur.description is not None
        assert [d.type_code for d in cur.description] == [
            16, 21, 23, 20, 700, 701, 1700, 25, 1082, 1083, 1114, 1184, 1186, 2950, 17, 1007, 1009,
        ]  # fmt: skip
        assert (cur.description[6].precision, cur.description[6].scale) == (12, 3)  # numeric(12,3)'s typmod
        assert row is not None
        for column, value in zip([d.name for d in cur.description], row, strict=True):
            found = cur.execute(f"SELECT count(*) FROM typed WHERE {column} = %b", (value,)).fetchone()
            assert found == (1,), (column, value)


def _parameter_types(sock: socket.socket, sql: str, declared: tuple[int, ...] = ()) -> list[int]:
    """ParameterDescription's OIDs for `sql` (raw messages: psycopg_c's describe_prepared holds the GIL that the
    proxy's thread in this process needs)."""
    got = dict(_exchange(sock, wire.parse("", sql, declared), wire.describe("S", ""), wire.SYNC))
    count = struct.unpack_from("!h", got[b"t"])[0]
    return list(struct.unpack_from(f"!{count}I", got[b"t"], 2))


def test_parameter_description_has_duckdbs_types(proxy: ProxyServer) -> None:
    with socket.create_connection(("127.0.0.1", proxy.port), timeout=10) as sock:
        _exchange(sock, wire.startup_message({"user": "demo", "database": "served"}))
        sql = "SELECT c_id FROM cust WHERE c_id = $1 AND c_day >= $2 AND c_bal < $3 AND $4::text = 'x' LIMIT $5"
        assert _parameter_types(sock, sql) == [23, 1082, 1700, 25, 20]
        assert _parameter_types(sock, "SELECT $1", (duck_types.INT8,)) == [20]  # what Parse declared wins
        assert _parameter_types(sock, "INSERT INTO typed (ai, tz) VALUES ($1, $2)") == [1007, 1184]


def test_pgjdbc_style_statements(dsn: str) -> None:
    """pgjdbc: setDate's `1994-01-01 +00` in text with no type, a binary numeric, then binary results from the
    6th execution of a server-prepared statement on (its prepareThreshold is 5)."""
    with psycopg.connect(dsn, autocommit=True) as conn:
        pgconn = conn.pgconn
        pgconn.prepare(b"S_1", b"SELECT count(*) FROM cust WHERE c_day = $1 AND c_bal > $2", [0, duck_types.NUMERIC])
        numeric = duck_binary.encode_numeric(Decimal("100.5"))
        counts = []
        for run in range(8):
            res = pgconn.exec_prepared(
                b"S_1", [b"2020-01-05 +00", numeric], param_formats=[0, 1], result_format=int(run >= 5)
            )
            assert res.status == pq.ExecStatus.TUPLES_OK, res.error_message
            raw = res.get_value(0, 0)
            assert raw is not None
            counts.append(struct.unpack("!q", raw)[0] if run >= 5 else int(raw))
    want = sum(1 for i in range(1, 2001) if i % 30 == 4 and round(i / 7.0, 2) > 100.5)
    assert counts == [want] * 8 and want > 0


JOIN = (
    "SELECT r.r_name, count(*) AS n, sum(c.c_bal) AS bal FROM cust c, nation n, region r "
    "WHERE c.c_nation = n.n_id AND n.n_region = r.r_id AND c.c_score < $1 AND c.c_day >= $2 "
    "GROUP BY r.r_name ORDER BY r.r_name"
)


def test_asyncpg(dsn: str, proxy: ProxyServer) -> None:
    """asyncpg asks for binary everywhere: a typed row, a parameter of each type, a prepared multi-join run 10
    times, a cursor read a page at a time (Execute with a row limit) and arrays (its type introspection)."""
    with psycopg.connect(dsn, autocommit=True) as conn:
        row = conn.execute("SELECT * FROM typed").fetchone()
        assert row is not None
        expected = [
            tuple(r) for r in conn.execute(JOIN.replace("$1", "%s").replace("$2", "%s"), (50, dt.date(2020, 1, 5)))
        ]

    async def run() -> None:
        conn = await asyncpg.connect(host="127.0.0.1", port=proxy.port, user="demo", database="served")
        try:
            record = await conn.fetchrow("SELECT * FROM typed")
            assert record is not None and tuple(record) == row
            for column, value in record.items():
                assert await conn.fetchval(f"SELECT count(*) FROM typed WHERE {column} = $1", value) == 1, column
            statement = await conn.prepare(JOIN)
            for _ in range(10):
                assert [tuple(r) for r in await statement.fetch(50, dt.date(2020, 1, 5))] == expected
            async with conn.transaction():
                ids = [r["c_id"] async for r in conn.cursor("SELECT c_id FROM cust WHERE c_id < $1", 250, prefetch=60)]
            assert ids == list(range(1, 250))
            assert await conn.fetchval("SELECT $1::int + 1", 41) == 42
            assert await conn.fetchval("SELECT $1", "untyped") == "untyped"  # text, as PostgreSQL resolves it
        finally:
            await conn.close()

    asyncio.run(run())
