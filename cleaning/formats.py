"""Format changes learned from a column's profile: the repairs a format error admits.

Each change rewrites a value into the column's dominant format and is only
ever applied to a cell outside that format which the rewrite brings inside it
(`cleaning.expr.Reformable`), so a conforming cell or a missing one is never
touched. Which of them a block needs is left to the search, under the
quality function, as for every other template.

- unit: a number with another unit word, or none, gets the form's unit, or
  loses its unit where the form has none (``95x`` and ``95`` to ``95%``,
  ``12 kg`` to ``12``); a value that already ends in the form's unit has a wrong number,
  not a wrong unit, and is kept;
- number: ``12.0`` as ``12`` in an integer column, ``12`` as ``12.00`` in one
  written with two decimals;
- pad: a code that lost its leading zeros gets them back;
- date: a date in another layout (ISO, ``M/D/Y``, ``D.M.Y``, ``YYYYMMDD``,
  ``Y/M/D``) rewritten into the dominant one, only when its month and day are valid;
- clock: a 12-hour time as the column's 24-hour ``H:MM``;
- case: a value whose literal words are in another case (``CUSTOMER#12`` in a column of ``Customer#12``)
  gets them as the form writes them;
- lower / upper, trim: the column's letter case (only for a value written wholly in the other case:
  one that mixes both is content, ``Tiresias`` in lower-case text) and no outer spaces.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from rlqopt.cleaning.expr import FullMatch, missing
from rlqopt.cleaning.profile import ColumnProfile, Form, escape, kind_of
from rlqopt.cleaning.templates import FormatTemplate
from rlqopt.cleaning.transformations import Reformat

_NUMBER = r"(-?[0-9]+(?:\.[0-9]+)?)"
_PART = {"y": "([0-9]{4})", "m": "(0[1-9]|1[0-2])", "d": "(0[1-9]|[12][0-9]|3[01])"}


@dataclass(frozen=True)
class DateLayout:
    order: str  # the parts in writing order, e.g. "mdy"
    sep: str  # between the parts ('' for none)

    @property
    def key(self) -> tuple[tuple[str, ...], tuple[int, ...]]:
        """The profile form (token key, digit widths) a column in this layout shows."""
        widths = tuple(4 if p == "y" else 2 for p in self.order)
        if not self.sep:
            return ("D",), (sum(widths),)
        return ("D", self.sep, "D", self.sep, "D"), widths

    def regex(self) -> str:
        return escape(self.sep).join(_PART[p] for p in self.order)

    def written_from(self, source: DateLayout) -> str:
        """The replacement writing a match of `source.regex()` in this layout."""
        return self.sep.join(f"\\{source.order.index(p) + 1}" for p in self.order)


LAYOUTS = (
    DateLayout("ymd", "-"),
    DateLayout("mdy", "/"),
    DateLayout("dmy", "."),
    DateLayout("ymd", ""),
    DateLayout("ymd", "/"),
)


def _replacement(text: str) -> str:
    """`text` as literal replacement text: only the backslash is special in every engine."""
    return text.replace("\\", "\\\\")


def _all_match(values: pd.Series, form: Form, strict: str) -> bool:
    """Every value written in `form` also fully matches `strict` (a date's month and day are valid, ...)."""
    frame = values.to_frame("v")
    mine = FullMatch("v", form.regex()).evaluate(frame)
    return bool(mine.any()) and bool(FullMatch("v", strict).evaluate(frame)[mine].all())


def _number_changes(attr: str, conform: str, form: Form) -> list[Reformat]:
    suffix = form.suffix()
    keep = f"(?:[^ ]| )*{escape(suffix)}" if suffix else ""
    out = [Reformat(attr, "unit", conform, f"{_NUMBER}(?: ?[^0-9 ]+)?", f"\\1{_replacement(suffix)}", keep=keep)]
    if suffix or any(p.startswith("L:") for p in form.key):
        return out
    if form.number_part()[-1:] == ("D",) and "." not in form.key:
        out.append(Reformat(attr, "number", conform, r"(-?[0-9]+)\.0+", r"\1"))
    elif form.decimals():
        out.append(Reformat(attr, "number", conform, r"(-?[0-9]+)", r"\1." + "0" * form.decimals()))
    return out


def _date_changes(attr: str, conform: str, form: Form, values: pd.Series) -> list[Reformat]:
    for target in LAYOUTS:
        if (form.key, form.widths) == target.key and _all_match(values, form, target.regex()):
            return [
                Reformat(attr, "date", conform, source.regex(), target.written_from(source))
                for source in LAYOUTS
                if source != target
            ]
    return []


def _clock_changes(attr: str, conform: str, form: Form, values: pd.Series) -> list[Reformat]:
    if form.key != ("D", ":", "D") or form.widths[1] != 2 or form.widths[0] not in (0, 2):
        return []
    if not _all_match(values, form, "([01]?[0-9]|2[0-3]):[0-5][0-9]"):
        return []
    return [Reformat(attr, "clock", conform, width=form.widths[0] or 1)]


def _literal_case_changes(attr: str, conform: str, form: Form) -> list[Reformat]:
    """A form whose words are literal (``Customer#`` and digits) gets a rewrite of a value that has those
    words wholly in upper or lower case (``CUSTOMER#000012``) back to the literal: its other parts are kept
    as written. A word in a case of its own (``the Red fox``) is content, as for `lower`/`upper`."""
    pattern: list[str] = []
    replacement: list[str] = []
    groups, worded = 0, False
    for part, (regex, literal) in zip(form.key, form.parts(), strict=True):
        if not literal:
            groups += 1
            pattern.append(f"({regex})")
            replacement.append(f"\\{groups}")
        elif kind_of(part) == "letters":
            worded = True
            pattern.append("(?:" + "|".join(dict.fromkeys((part, part.upper(), part.lower()))) + ")")
            replacement.append(part)
        else:
            pattern.append(regex)
            replacement.append(_replacement(part))
    if groups > 9 or not worded:
        return []
    return [Reformat(attr, "case", conform, "".join(pattern), "".join(replacement))]


def format_changes(attr: str, values: pd.Series, profile: ColumnProfile) -> tuple[Reformat, ...]:
    """Every change that can bring a value of `attr` into its profile's format, deduplicated, in a fixed order."""
    conform = profile.conform
    if conform is None:
        return ()
    present = values[~missing(values)].astype(str)
    out: list[Reformat] = []
    for form in profile.forms:
        if form.is_number():
            out.extend(_number_changes(attr, conform, form))
        out.extend(_date_changes(attr, conform, form, present))
        out.extend(_clock_changes(attr, conform, form, present))
        out.extend(_literal_case_changes(attr, conform, form))
    if profile.pad_width:  # the all-digit form's width, which need not be the most common form's
        out.append(Reformat(attr, "pad", conform, width=profile.pad_width))
    if profile.case:  # a case error writes the whole value in the other case: a mixed-case value is content
        same = "a-z" if profile.case == "lower" else "A-Z"  # a value holding a letter of the column's own case
        out.append(Reformat(attr, profile.case, conform, keep=f"[^{same}]*[{same}](?:[{same}]|[^{same}])*"))
    if profile.trimmed:
        out.append(Reformat(attr, "trim", conform, " *([^ ]+(?: +[^ ]+)*) *", r"\1"))
    return tuple(dict.fromkeys(out))


def format_template(attr: str, values: pd.Series, profile: ColumnProfile) -> FormatTemplate | None:
    changes = format_changes(attr, values, profile)
    return FormatTemplate(attr, changes) if changes else None
