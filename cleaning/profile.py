"""Column profiles learned from a column's own values: the few ways its values are written.

A format error (a unit suffix where the column has none, a code that lost its
padding zeros, a date in another layout, another case, stray outer spaces) is
visible only against how the *rest* of the column is written, so the profile
is read from the data and nothing is assumed about any particular dataset.
Outer spaces count as stray only where the column's content puts spaces at its
ends at another rate than inside (`_ends_differ`).

A value is cut into tokens: runs of digits, runs of ASCII letters, runs of
spaces, and single other characters. A *form* is a token sequence with the
digit runs generalised, and, where the column's letters vary too much to be
literal, the letter runs generalised to their case class. One rule decides
everything that is "usual": a variant seen in at least `min_share` of the
present cells is part of the column's format, a rarer one is a deviation. So
a form is accepted when its share reaches `min_share`; a digit run keeps a
fixed width when exactly one width reaches it; and a column has a profile
only when its accepted forms cover `coverage` of its present cells (free text
has none, and then only its case and outer whitespace are profiled).

Missing cells (NULL or '', `cleaning.expr.missing`) are ignored. Everything
here is a pure function of the values; regular expressions are written in the
subset Python, PostgreSQL and DuckDB read alike (bracket classes, `{n}`,
`+`, `*`, `?`, `(?:)`, alternation, and metacharacters escaped by a backslash).
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import pandas as pd
from scipy.stats import binom

from rlqopt.cleaning.expr import missing

TokenKind = Literal["digits", "letters", "space", "other"]
Case = Literal["lower", "upper", "capital", "mixed"]

_TOKEN = re.compile(r"[0-9]+|[A-Za-z]+| +|[^0-9A-Za-z ]")
_CASE_CLASS: dict[Case, str] = {
    "lower": "[a-z]+",
    "upper": "[A-Z]+",
    "capital": "[A-Z][a-z]*",
    "mixed": "[A-Za-z]+",
}


def tokens(value: str) -> tuple[str, ...]:
    """The runs a value is made of; joined they give the value back."""
    return tuple(_TOKEN.findall(value))


def kind_of(run: str) -> TokenKind:
    if run[0].isdigit() and run.isascii():
        return "digits"
    if run[0].isascii() and run[0].isalpha():
        return "letters"
    return "space" if run[0] == " " else "other"


def case_of(letters: str) -> Case:
    if letters.islower():
        return "lower"
    if letters.isupper():
        return "upper"
    return "capital" if letters[0].isupper() and letters[1:].islower() else "mixed"


_META = frozenset("\\.^$|?*+()[]{}")


def escape(text: str) -> str:
    """`text` as a literal in every engine's regex dialect: metacharacters behind a backslash, the rest as is."""
    return "".join(f"\\{c}" if c in _META else c for c in text)


@dataclass(frozen=True)
class Form:
    """One accepted way of writing the column's values.

    `widths` holds, per digit run, its fixed width or 0 when its width varies;
    `share` is the share of present cells that conform to it.
    """

    key: tuple[str, ...]  # per token: 'D' for digits, 'L:<case>' for generalised letters, else the literal
    widths: tuple[int, ...]
    share: float

    def regex(self) -> str:
        return "".join(regex for regex, _ in self.parts())

    def parts(self, any_width: bool = False) -> list[tuple[str, bool]]:
        """Per token, its regex and whether it is literal (text written as is) rather than a class; with
        `any_width`, a digit run of any width."""
        out: list[tuple[str, bool]] = []
        widths = iter(self.widths)
        for part in self.key:
            if part == "D":
                width = 0 if any_width else next(widths)
                out.append((f"[0-9]{{{width}}}" if width else "[0-9]+", False))
            elif part.startswith("L:"):
                out.append((_CASE_CLASS[part[2:]], False))  # type: ignore[index]
            else:
                out.append((escape(part), True))
        return out

    def is_number(self) -> bool:
        """Only an optional sign, digits and at most one decimal part, before any non-digit suffix."""
        body = self.number_part()
        return bool(body) and "D" not in self.key[len(body) :]

    def number_part(self) -> tuple[str, ...]:
        key = self.key[1:] if self.key[:1] == ("-",) else self.key
        sign = self.key[: len(self.key) - len(key)]
        if key[:3] == ("D", ".", "D"):
            return (*sign, "D", ".", "D")
        return (*sign, "D") if key[:1] == ("D",) else ()

    def suffix(self) -> str:
        """The literal text after the number (a unit), '' when none; only meaningful for `is_number` forms."""
        rest = self.key[len(self.number_part()) :]
        return "" if any(p.startswith("L:") for p in rest) else "".join(rest)

    def decimals(self) -> int:
        """The fixed number of decimals of a decimal number form (0 for integers or varying decimals)."""
        return self.widths[1] if self.number_part()[-3:] == ("D", ".", "D") else 0


@dataclass(frozen=True)
class ColumnProfile:
    """How a column's present values are written.

    `forms` is empty when no few forms cover the column; `case` is the one
    letter case (lower or upper) of nearly all its letters, if any; `trimmed`
    says nearly no value has outer spaces. `conform` is the regex a value must
    fully match to be in the column's format; None when nothing was learned.
    """

    forms: tuple[Form, ...]
    case: Literal["lower", "upper"] | None
    trimmed: bool
    pad_width: int  # the width of a fixed-width all-digit form with leading zeros (codes, not numbers); 0: none

    @property
    def conform(self) -> str | None:
        if self.forms:
            return "|".join(f"(?:{f.regex()})" for f in self.forms)
        if not self.case and not self.trimmed:
            return None
        chars = "[^A-Z ]" if self.case == "lower" else "[^a-z ]" if self.case == "upper" else "[^ ]"
        if not self.trimmed:
            return chars.replace(" ", "") + "*"
        return f"{chars}+(?: +{chars}+)*"


def _forms(counts: Counter[tuple[str, ...]], present: int, generalise: bool, min_share: float) -> list[Form]:
    """The accepted forms at one level of generalisation (letters literal, or by case class)."""
    grouped: dict[tuple[str, ...], list[tuple[tuple[str, ...], int]]] = {}
    for runs, n in counts.items():
        key = tuple(
            "D" if kind_of(r) == "digits" else f"L:{case_of(r)}" if generalise and kind_of(r) == "letters" else r
            for r in runs
        )
        grouped.setdefault(key, []).append((runs, n))
    out: list[Form] = []
    for key, members in grouped.items():
        total = sum(n for _, n in members)
        if total < min_share * present:
            continue
        digit_at = [i for i, p in enumerate(key) if p == "D"]
        widths = []
        for i in digit_at:
            per_width = Counter[int]()
            for runs, n in members:
                per_width[len(runs[i])] += n
            usual = [w for w, n in per_width.items() if n >= min_share * total]
            widths.append(usual[0] if len(usual) == 1 else 0)
        conforming = sum(
            n for runs, n in members if all(w == 0 or len(runs[i]) == w for i, w in zip(digit_at, widths, strict=True))
        )
        if conforming >= min_share * present:
            out.append(Form(key, tuple(widths), conforming / present))
    return sorted(out, key=lambda f: (-f.share, f.key))


def _share(values: list[tuple[str, int]], test: Callable[[str], bool]) -> float:
    total = sum(n for _, n in values)
    return sum(n for v, n in values if test(v)) / total if total else 0.0


def _ends_differ(values: list[tuple[str, int]], significance: float = 0.01) -> bool:
    """Whether a value's first and last characters are spaces at another rate than its inner characters.

    Stray outer spaces are an error only where the column's content does not put spaces at its ends by
    itself: in free text of random characters (an address, a comment) a value starts or ends with a space
    as often as any position holds one, and trimming it would change content. So the outer positions'
    space count is tested against the rate of the inner ones (binomial, two-sided): a column of words
    (many inner spaces, next to no outer ones) or of codes (no inner spaces, a few outer ones) differs;
    a column whose spaces fall anywhere does not, and gets no trim. A column with no outer space at all
    has nothing to trim and keeps the no-outer-spaces format; one with no inner space has no spaces in its
    content, so its outer ones are stray however few."""
    long = [(v, n) for v, n in values if len(v) > 2]
    outer = sum(n * ((v[0] == " ") + (v[-1] == " ")) for v, n in long)
    if outer == 0:
        return True
    inner = sum(n * v[1:-1].count(" ") for v, n in long)
    if inner == 0:
        return True  # no value holds a space inside: spaces are not this column's content
    ends, middles = 2 * sum(n for _, n in long), sum(n * (len(v) - 2) for v, n in long)
    rate = (outer + inner) / (ends + middles)
    tail = min(binom.cdf(outer, ends, rate), binom.sf(outer - 1, ends, rate))
    return bool(2 * tail < significance)


def profile_column(values: pd.Series, min_share: float = 0.05, coverage: float = 0.9) -> ColumnProfile | None:
    """The profile of a text column's present values, or None when nothing about their format is usual."""
    present = values[~missing(values)]
    if present.empty or not all(isinstance(v, str) for v in present.head(64)):
        return None
    counted = [(str(v), int(n)) for v, n in present.value_counts(sort=False).items()]
    total = sum(n for _, n in counted)
    runs = Counter[tuple[str, ...]]()
    for v, n in counted:
        runs[tokens(v)] += n
    forms: list[Form] = []
    for generalise in (False, True):
        found = _forms(runs, total, generalise, min_share)
        if sum(f.share for f in found) >= coverage:
            forms = found
            break
    lettered = [(v, n) for v, n in counted if any(c.isascii() and c.isalpha() for c in v)]
    case: Literal["lower", "upper"] | None = None
    if lettered and _share(lettered, lambda v: not any("A" <= c <= "Z" for c in v)) >= 1 - min_share:
        case = "lower"
    elif lettered and _share(lettered, lambda v: not any("a" <= c <= "z" for c in v)) >= 1 - min_share:
        case = "upper"
    trimmed = _share(counted, lambda v: v == v.strip(" ")) >= 1 - min_share and _ends_differ(counted)
    conform_forms = [f for f in forms if f.key == ("D",) and f.widths[0] > 1]
    width = conform_forms[0].widths[0] if conform_forms else 0
    padded = width > 0 and any(v.startswith("0") and len(v) == width and v.isdigit() for v, _ in counted)
    profile = ColumnProfile(tuple(forms), case, trimmed, width if padded else 0)
    return profile if profile.conform is not None else None


__all__ = ["ColumnProfile", "Form", "case_of", "escape", "kind_of", "profile_column", "tokens"]
