"""Statement templates: a query's text with its literals taken out, so executions of one shape group together.

A workload's queries are split into training and held-out sets by template (fresh parameters of a trained
template are not unseen queries), and the serving guard keeps its latency statistics per template. Both need
the grouping on every statement the proxy sees, so it is a few regular expressions, not a parse.
"""

from __future__ import annotations

import functools
import hashlib
import re

_LITERALS = re.compile(r"'(?:[^']|'')*'|(?<![\w$.])\d+(?:\.\d+)?(?:e[+-]?\d+)?\b", re.I)
_LISTS = re.compile(r"\?(?:\s*,\s*\?)+")  # IN-lists of any length are one shape
_SPACE = re.compile(r"\s+")


def normalise(sql: str) -> str:
    """The text with string and number literals replaced by ``?``, spacing collapsed and lower-cased.

    Positional parameters ($1) and digits inside names (t1) are kept: they are part of the shape.
    """
    text = _LISTS.sub("?, ...", _LITERALS.sub("?", sql))
    return _SPACE.sub(" ", text).strip().rstrip(";").strip().lower()


# The proxy asks for the template of every statement it intercepts (to decide it, then to log it), and a workload's
# texts recur: a memo of the latest texts turns those into one dictionary lookup each, off the relay's hot path.
TEMPLATE_MEMO = 4096
MEMO_MAX_CHARS = 65536  # longer texts (a huge IN list) are not kept: the memo must stay small in a long-lived proxy


def template_id(sql: str) -> str:
    """A short stable id of `sql`'s template."""
    return _memoised_id(sql) if len(sql) <= MEMO_MAX_CHARS else _id(sql)


def _id(sql: str) -> str:
    return hashlib.sha1(normalise(sql).encode()).hexdigest()[:12]


_memoised_id = functools.lru_cache(maxsize=TEMPLATE_MEMO)(_id)
