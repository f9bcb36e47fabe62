"""Quoting rules shared by both engines."""

from __future__ import annotations

from datetime import date
from decimal import Decimal

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rlqopt.connectors import ConnectorError, quote_ident, quote_literal, quote_qualified
from rlqopt.connectors.duckdb import DuckDBConnector


def test_identifiers_double_embedded_quotes() -> None:
    assert quote_ident('a"b') == '"a""b"'
    assert quote_qualified("public.t") == '"public"."t"'


def test_literals() -> None:
    assert quote_literal("it's") == "'it''s'"
    assert quote_literal(None) == "NULL"
    assert quote_literal(True) == "TRUE"
    assert quote_literal(3) == "3"
    assert quote_literal(Decimal("1.50")) == "1.50"
    assert quote_literal(date(2020, 1, 2)) == "DATE '2020-01-02'"


@pytest.mark.parametrize("bad", ["", "a\x00b"])
def test_bad_identifiers_rejected(bad: str) -> None:
    with pytest.raises(ConnectorError):
        quote_ident(bad)


def test_unquotable_values_rejected() -> None:
    with pytest.raises(ConnectorError):
        quote_literal(float("nan"))
    with pytest.raises(ConnectorError):
        quote_literal(object())


@given(st.text(alphabet=st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=30))
def test_any_string_round_trips_through_duckdb(value: str) -> None:
    with DuckDBConnector() as duck:
        assert duck.fetch(f"SELECT {quote_literal(value)} AS {quote_ident(value or 'x')}").rows == [(value,)]
