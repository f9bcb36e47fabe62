"""Cheap checks on a statement's text that run on every statement the proxy relays, before any parse.

`is_candidate` decides whether a statement could be a multi-join SELECT worth planning (a false positive
costs a parse, a false negative a missed rewrite); `session_switch` reads the per-session
``rlqopt.enabled`` setting. (A statement's shape in logs is its `optimizer.templates.template_id`.)
"""

from __future__ import annotations

import re

_LEADING_COMMENTS = re.compile(r"^(?:\s+|--[^\n]*\n?|/\*.*?\*/|\()*", re.S)
_POSITIONAL = re.compile(r"\$\d")


def is_candidate(sql: str, *, allow_params: bool) -> bool:
    """Could this be a SELECT over several relations? False negatives are fine, false positives cost a parse.

    It runs on every statement the proxy relays, so it sticks to C-speed string methods
    (a regular expression only when the text starts with a comment). Simple-protocol text
    never legitimately holds ``$n`` parameters, so those are left to the server to reject
    exactly as it would without the proxy.
    """
    text = sql.lower()
    if "," not in text and "join" not in text:  # no second relation anywhere: most statements stop here
        return False
    text = text.lstrip(" \t\r\n(")
    if text.startswith(("--", "/*")):
        text = _LEADING_COMMENTS.sub("", text, count=1)
    if not text.startswith(("select", "with")):
        return False
    at = text.find("from")
    if at < 0 or (text.find(",", at) < 0 and text.find("join", at) < 0):
        return False
    if ";" in text.rstrip().rstrip(";") or "pg_catalog." in text or "information_schema." in text:
        return False  # one statement only; catalog queries (psql's \d commands) are never worth planning
    return allow_params or _POSITIONAL.search(text) is None


_SWITCH = re.compile(
    r"^\s*(?:SET\s+(?:SESSION\s+)?rlqopt\.enabled\s*(?:=|\bTO\b)\s*'?(\w+)'?|RESET\s+rlqopt\.enabled)\s*;?\s*$", re.I
)
_TRUE = {"on", "true", "yes", "1", "default"}
_FALSE = {"off", "false", "no", "0"}


def session_switch(sql: str) -> bool | None:
    """The new value of the per-session ``rlqopt.enabled`` switch if `sql` sets it, else None."""
    found = _SWITCH.match(sql)
    if found is None:
        return None
    value = (found.group(1) or "default").lower()
    if value in _TRUE:
        return True
    if value in _FALSE:
        return False
    return None

