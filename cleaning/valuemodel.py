"""A value model learned from the table itself: which value the rest of a tuple says a cell should hold.

An FD repairs a cell only through its group, and a cell in a column no rule names, or in a group of one,
has none. The rest of its tuple still says much about it: a City typo co-occurs with the right ZipCode,
County and State. So, as HoloClean does with its co-occurrence features, each cell's value is predicted
from the other attributes of its row by naive Bayes,

    P(A = v | t) ∝ P(v) · Π_B P(t[B] | A = v),

with Laplace smoothing, counted over the table *with the row itself left out*: a value is not its own
evidence, so a value seen only in this row has no support, and the model says what the other rows imply.
Counts are weighted by each row's reliability (`cleaning.determinants.reliability`, its agreement with its
FD groups: the truth-discovery weight), so rows that disagree with their groups elsewhere teach less.

Only *categorical* columns take part, as targets and as features: those whose present values mostly repeat
(a value seen in a handful of rows says little about another row). Missing cells are neither evidence nor targets.

A cell is repaired when its value is *rare* (fewer than `MIN_SUPPORT` other rows hold it, or fewer than a
`RARE` share of those holding v), another value v
has posterior at least ``min_posterior``, and v is near the cell's own value (normalised edit similarity at
least ``min_similarity``): the noise that makes a new wrong value out of a right one is mostly a typo or a
variant. A common value that the context disfavours is as often a rare but legitimate combination as an
error (adult's injected errors are all common values: repairing them from co-occurrence alone was right in
a quarter of the cells), so the model leaves those to the rules. The two thresholds are the ones labels
calibrate (`cleaning.calibrate`).

Each suspect becomes a conditional assignment keyed by the cell's value and its row's values in the (up to
two) features that predict the column best, ``if A = x AND B = b AND C = c: A := v``, so it compiles to SQL
like any step; a key that would also select rows the model does not suspect is not used.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from rlqopt.cleaning.expr import missing, plain
from rlqopt.cleaning.profile import kind_of, profile_column, tokens
from rlqopt.cleaning.textdist import one_edit, similarity
from rlqopt.cleaning.transformations import ConditionalAssign

ALPHA = 1.0  # Laplace smoothing: one pseudo-row per value
_CHUNK_CELLS = 1 << 21  # posterior rows are computed in chunks of at most this many (row, value) cells
MIN_SUPPORT = 5  # rows a value needs for its co-occurrences to be estimated at all
RARE = 0.05  # a value held by fewer rows than this share of the value the context names is rare too
MAX_VALUES = 2048  # a column with more distinct values is not modelled (the posterior is rows x values)
_CONTEXT = 2  # features naming a repair's rows, besides the cell's own value


@dataclass(frozen=True)
class Suspect:
    """One cell the model would change: row position, column, its value, the model's value, that value's
    posterior (own row left out) and its edit similarity to the old value."""

    row: int
    attr: str
    old: Any
    new: Any
    posterior: float
    similarity: float
    support: float  # the weight of the other rows holding the old value
    rival: float = 0.0  # the weight of the rows holding the new value


@dataclass(frozen=True)
class ValueRepairs:
    """The repairs the value model proposes for `attr`, each a conditional assignment on that column."""

    attr: str
    repairs: tuple[ConditionalAssign, ...]


def _coded(values: pd.Series) -> tuple[np.ndarray, list[Any]]:
    """Per row its value's code (-1: missing), and the values."""
    out = np.full(len(values), -1, dtype=np.int64)
    known = ~missing(values)
    uniques: list[Any] = []
    if known.any():
        codes, index = pd.factorize(values[known])
        out[known] = codes
        uniques = [plain(v) for v in index]
    return out, uniques


def categorical(codes: np.ndarray) -> bool:
    """Whether most present cells hold a value that `MIN_SUPPORT` rows hold (so its co-occurrences can be
    estimated), over at most `MAX_VALUES` values (which bounds the posterior's size) and two at least."""
    known = codes[codes >= 0]
    if len(known) == 0:
        return False
    counts = np.bincount(known)
    supported = counts >= MIN_SUPPORT
    return 2 <= len(counts) <= MAX_VALUES and int(supported.sum()) >= 2 and float(supported[known].mean()) >= 0.5


def _predictiveness(a: np.ndarray, b: np.ndarray, ka: int, kb: int, weight: np.ndarray) -> float:
    """How much of A's uncertainty B removes (the share of H(A) that H(A | B) saves), over rows with both."""
    both = (a >= 0) & (b >= 0)
    if not both.any():
        return 0.0
    joint = np.bincount(b[both] * ka + a[both], weights=weight[both], minlength=ka * kb).reshape(kb, ka)
    total = joint.sum()
    pa = joint.sum(axis=0) / total
    h_a = -float(np.sum(pa[pa > 0] * np.log(pa[pa > 0])))
    if h_a <= 0:
        return 0.0
    pb = joint.sum(axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(joint > 0, joint / total * np.log(np.where(joint > 0, joint / pb, 1.0)), 0.0)
    return 1.0 + float(cond.sum()) / h_a


def suspects(
    df: pd.DataFrame,
    weight: np.ndarray | None = None,
    attrs: Sequence[str] | None = None,
    floor: float = 0.5,
) -> list[Suspect]:
    """Every cell whose best other value has posterior at least `floor` (no similarity asked yet): the
    thresholds are applied after, so calibration can try several on one fit. The weights count relative to
    their mean: a table whose rows are all equally reliable is counted as it is."""
    w = np.ones(len(df)) if weight is None else np.asarray(weight, dtype=float)
    w = w / w.mean() if len(w) and w.mean() > 0 else np.ones(len(df))
    coded = {str(c): _coded(df[c]) for c in df.columns}
    usable = [c for c, (codes, _) in coded.items() if categorical(codes)]
    targets = [c for c in (attrs if attrs is not None else usable) if c in usable]
    out: list[Suspect] = []
    for attr in targets:
        out.extend(_column_suspects(attr, coded, [c for c in usable if c != attr], w, floor))
    return out


def _column_suspects(
    attr: str, coded: dict[str, tuple[np.ndarray, list[Any]]], features: list[str], w: np.ndarray, floor: float
) -> list[Suspect]:
    a, values = coded[attr]
    ka = len(values)
    rows = np.flatnonzero(a >= 0)
    own = a[rows]
    wr = w[rows]
    count = np.bincount(a[rows], weights=wr, minlength=ka)
    n = float(count.sum())
    log_post = np.empty((len(rows), ka))
    log_post[:] = np.log(count + ALPHA) - np.log(n + ALPHA * ka)
    at = np.arange(len(rows))
    log_post[at, own] = np.log(count[own] - wr + ALPHA) - np.log(n + ALPHA * ka)
    for feature in features:
        b_all, b_values = coded[feature]
        kb = len(b_values)
        b = b_all[rows]
        has = b >= 0
        joint = np.bincount(b[has] * ka + own[has], weights=wr[has], minlength=ka * kb).reshape(kb, ka)
        per_value = joint.sum(axis=0)
        table = np.log(joint + ALPHA) - np.log(per_value + ALPHA * kb)
        idx = np.flatnonzero(has)
        step = max(1, _CHUNK_CELLS // max(ka, 1))
        for start in range(0, len(idx), step):
            chunk = idx[start : start + step]
            log_post[chunk] += table[b[chunk]]
        # leave the row out: its own (feature value, value) pair and its value's count lose its weight
        bo, oo, wo = b[idx], own[idx], wr[idx]
        log_post[idx, oo] += (
            np.log(joint[bo, oo] - wo + ALPHA)
            - np.log(joint[bo, oo] + ALPHA)
            - np.log(per_value[oo] - wo + ALPHA * kb)
            + np.log(per_value[oo] + ALPHA * kb)
        )
    log_post -= log_post.max(axis=1, keepdims=True)
    post = np.exp(log_post)
    post /= post.sum(axis=1, keepdims=True)
    texts = [str(v) for v in values]
    written = _Written.learn(
        np.array(texts, dtype=object)[own], [texts[u] for u in np.flatnonzero(count >= MIN_SUPPORT)]
    )
    typo_best, typo_p = _typo_channel(post, own, count, wr, texts, written)
    mine = post[at, own]
    post[at, own] = -1.0
    best = post.argmax(axis=1)
    best_p = post[at, best]
    best_p = np.where(best_p > mine, best_p, 0.0)
    by_typo = typo_p > best_p  # the channel's reading where it is the surer one
    best = np.where(by_typo, typo_best, best)
    best_p = np.where(by_typo, typo_p, best_p)
    hit = np.flatnonzero(best_p >= floor)
    return [
        Suspect(
            int(rows[i]),
            attr,
            values[own[i]],
            values[best[i]],
            float(best_p[i]),
            written.similarity(values[own[i]], values[best[i]]),
            float(count[own[i]] - wr[i]),
            float(count[best[i]]),
        )
        for i in hit
    ]


def _typo_channel(
    post: np.ndarray, own: np.ndarray, count: np.ndarray, wr: np.ndarray, texts: list[str], written: _Written
) -> tuple[np.ndarray, np.ndarray]:
    """A noisy channel for rare values: per row, the best of the supported values one edit away from its own
    (`one_edit`) and its posterior among them, P(v | t) renormalised over those values (0 where none).

    The context posterior alone cannot name a typo's value in a column the other attributes do not predict
    (a container, a market segment): every value is as likely there. The channel adds what the cell itself
    says, that a rare value one keystroke from exactly one common value is that value mistyped; where it is
    one edit from several, the context decides between them, or the posterior stays below the threshold.

    A dense domain (years, codes, counts) has legitimate rare values one edit from common ones: 1970 beside
    1990. There a rare value is taken for a typo only when it is not written as the column's values are
    (`_Written.usual`); a value v that no other supported value is one edit from is a sparse
    neighbourhood, where a legitimate value so close to it would be a coincidence."""
    best = np.zeros(len(own), dtype=np.int64)
    best_p = np.zeros(len(own))
    supported = np.flatnonzero(count >= MIN_SUPPORT)
    rare = np.flatnonzero(_rare(count[own] - wr, count.max(initial=0.0)))
    if not len(rare) or not len(supported):
        return best, best_p
    by_length: dict[int, list[int]] = {}
    for u in map(int, supported):
        by_length.setdefault(len(texts[u]), []).append(u)

    def one_edit_from(x: int) -> set[int]:
        n = len(texts[x])
        return {u for k in (n - 1, n, n + 1) for u in by_length.get(k, ()) if u != x and one_edit(texts[x], texts[u])}

    neighbours: dict[int, set[int]] = {}  # per supported value, the supported values one edit from it
    for x in map(int, np.unique(own[rare])):
        rows = rare[own[rare] == x]
        held = count[x] - wr[rows]  # per row, the other rows holding x
        near = sorted(u for u in one_edit_from(x) if _rare(held.max(), count[u]))
        if not near:
            continue
        for u in near:
            if u not in neighbours:
                neighbours[u] = one_edit_from(u)
        malformed = not written.usual(texts[x])
        p = post[np.ix_(rows, near)]
        j = p.argmax(axis=1)
        ok = np.array([malformed or not neighbours[u] for u in near])[j]  # x itself, if supported, makes u dense
        best[rows] = np.asarray(near)[j]
        # a value held by enough rows to be estimated is a reading too: where the context names it (a
        # legitimate rare value, a state's few rows beside another's many), the channel defers
        own_p = np.where(held >= MIN_SUPPORT, post[rows, x], 0.0)
        best_p[rows] = np.where(ok, p[np.arange(len(rows)), j] / (p.sum(axis=1) + own_p), 0.0)
    return best, best_p


def _rare(support: Any, rival: Any) -> Any:
    """Whether a value held by `support` other rows is rare beside one held by `rival` rows: fewer than
    `MIN_SUPPORT`, or fewer than a `RARE` share of them (a typo repeated)."""
    return (support < MIN_SUPPORT) | (support < RARE * rival)


@dataclass(frozen=True)
class _Written:
    """How a column's values are written: its learned forms (`profile_column`), each with its variable parts
    (digit and letter runs) as groups and digit runs of any width, or, where none is learned, the shapes of
    its supported values (runs of digits, letters and spaces by kind, other characters as they are)."""

    forms: tuple[re.Pattern[str], ...]
    shapes: frozenset[tuple[str, ...]]

    @classmethod
    def learn(cls, present: np.ndarray, supported: list[str]) -> _Written:
        profile = profile_column(pd.Series(present))
        forms = tuple(
            re.compile("".join(regex if literal else f"({regex})" for regex, literal in f.parts(any_width=True)))
            for f in (profile.forms if profile is not None else ())
        )
        return cls(forms, frozenset() if forms else frozenset(_shape(v) for v in supported))

    def usual(self, text: str) -> bool:
        """Written as the column's values are; a digit run of another width is (a season 11 among 1 to 9)."""
        if self.forms:
            return any(form.fullmatch(text) for form in self.forms)
        return _shape(text) in self.shapes

    def similarity(self, a: Any, b: Any) -> float:
        """Edit similarity, over the variable parts where both values are written in one form: ``61 patients``
        and ``0 patients`` share their unit, not their number."""
        if isinstance(a, str) and isinstance(b, str):
            for form in self.forms:
                if (ma := form.fullmatch(a)) and (mb := form.fullmatch(b)):
                    return similarity("\x00".join(ma.groups()), "\x00".join(mb.groups()))
        return similarity(a, b)


def _shape(text: str) -> tuple[str, ...]:
    return tuple(kind if (kind := kind_of(run)) != "other" else run for run in tokens(text))


def chosen(found: Sequence[Suspect], min_posterior: float, min_similarity: float) -> list[Suspect]:
    """The suspects to repair: a rare value (fewer than `MIN_SUPPORT` other rows hold it, or fewer than
    `RARE` times as many as hold the new value: a typo repeated), near a value the rest of the tuple makes at
    least `min_posterior` likely. A common value the context disfavours is as
    likely a legitimate rare combination as an error, and the model leaves it to the rules."""
    return [
        s
        for s in found
        if _rare(s.support, s.rival) and s.posterior >= min_posterior and s.similarity >= min_similarity
    ]


def value_repairs(df: pd.DataFrame, found: Sequence[Suspect], weight: np.ndarray | None = None) -> list[ValueRepairs]:
    """The suspects as conditional assignments keyed by the cell's value and its row's best predictors'
    values. A key that also selects a row not suspected of the same repair is left out, and so is one two
    suspects would give different values."""
    w = np.ones(len(df)) if weight is None else np.asarray(weight, dtype=float)
    by_attr: dict[str, list[Suspect]] = {}
    for s in found:
        by_attr.setdefault(s.attr, []).append(s)
    coded = {str(c): _coded(df[c]) for c in df.columns}
    usable = [c for c, (codes, _) in coded.items() if categorical(codes)]
    out = []
    for attr, cells in by_attr.items():
        a, values = coded[attr]
        ranked = sorted(
            (c for c in usable if c != attr),
            key=lambda c: -_predictiveness(a, coded[c][0], len(values), len(coded[c][1]), w),
        )
        repairs = _keyed(df, coded, attr, cells, ranked)
        if repairs:
            out.append(ValueRepairs(attr, tuple(repairs)))
    return out


def _keyed(
    df: pd.DataFrame, coded: dict[str, tuple[np.ndarray, list[Any]]], attr: str, cells: list[Suspect], ranked: list[str]
) -> list[ConditionalAssign]:
    target_of = {s.row: s.new for s in cells}
    a = coded[attr][0]
    found: dict[tuple[tuple[str, Any], ...], tuple[Any, list[int]]] = {}
    clash: set[tuple[tuple[str, Any], ...]] = set()
    for s in cells:
        context = [c for c in ranked if coded[c][0][s.row] >= 0][:_CONTEXT]
        when = ((attr, s.old), *((c, plain(df[c].iat[s.row])) for c in context))
        if when in found and found[when][0] != s.new:
            clash.add(when)
        same = np.flatnonzero(a == a[s.row])  # the rows holding the same value: the key can select no other
        for c in context:
            same = same[coded[c][0][same] == coded[c][0][s.row]]
        found[when] = (s.new, same.tolist())
    return [
        ConditionalAssign(when, attr, new)
        for when, (new, selected) in found.items()
        if when not in clash and all(target_of.get(r) == new for r in selected)
    ]
