"""Cleaning specs: what clean means (constraints) and which fixes are allowed (templates), from YAML/JSON.

Parsing happens in two steps so an HTTP handler can reject a bad spec before
touching any data: `parse_spec` checks the structure and parses FDs and
denial constraints; `CleaningSpec.bind` checks every named column and type
against the actual table and builds the quality function (whose edit penalty
is measured against that table). Every error is a `SpecError` whose `where`
names the offending part, such as ``constraints[3].fd`` or ``templates[1].clip_gt.attr``.

A spec may also be a plain text file of FDs, one ``A ⇒ B`` per line.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import yaml

from rlqopt.cleaning.calibrate import rule_verdict, value_thresholds
from rlqopt.cleaning.confidence import RuleConfidence, rule_confidence
from rlqopt.cleaning.determinants import LhsRepairs, lhs_repairs, reliability
from rlqopt.cleaning.errors import SpecError
from rlqopt.cleaning.expr import Cond, conjunction
from rlqopt.cleaning.formats import format_template
from rlqopt.cleaning.labels import Labels, parse_labels
from rlqopt.cleaning.profile import profile_column
from rlqopt.cleaning.quality.base import QualityFunction
from rlqopt.cleaning.quality.cells import Domain, NumericRange, Pattern, type_check
from rlqopt.cleaning.quality.combine import Product, WeightedSum
from rlqopt.cleaning.quality.denial import fd_of, parse_dc
from rlqopt.cleaning.quality.edit import EditPenalty
from rlqopt.cleaning.quality.fd import FunctionalDependency, parse_fd
from rlqopt.cleaning.quality.formats import FormatConformance
from rlqopt.cleaning.quality.misplaced import Misplaced
from rlqopt.cleaning.quality.model import ModelAccuracy
from rlqopt.cleaning.quality.stats import Correlation, MADOutlier, ZScoreOutlier
from rlqopt.cleaning.search import SearchConfig
from rlqopt.cleaning.templates import (
    ClipTemplate,
    ConditionalAssignTemplate,
    DefaultTemplate,
    DeleteRowTemplate,
    FindReplaceTemplate,
    FoundRepairTemplate,
    MergeTemplate,
    RegexNormaliseTemplate,
    RowWeights,
    Template,
    ambiguous_pairs,
    group_truth,
)
from rlqopt.cleaning.transformations import ConditionalAssign
from rlqopt.cleaning.valuemodel import ValueRepairs, chosen, suspects, value_repairs

Kind = Literal["text", "int", "float", "other"]


def column_kinds(df: pd.DataFrame) -> dict[str, Kind]:
    kinds: dict[str, Kind] = {}
    for col in df.columns:
        dtype = df[col].dtype
        if pd.api.types.is_bool_dtype(dtype):
            kinds[str(col)] = "other"
        elif pd.api.types.is_integer_dtype(dtype):
            kinds[str(col)] = "int"
        elif pd.api.types.is_float_dtype(dtype):
            kinds[str(col)] = "float"
        elif pd.api.types.is_string_dtype(dtype) or pd.api.types.is_object_dtype(dtype):
            kinds[str(col)] = "text"
        else:
            kinds[str(col)] = "other"
    return kinds


# -- small typed readers that name the bad field -----------------------------


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise SpecError(where, f"expected a mapping, got {type(value).__name__}")
    return value


def _str(raw: Mapping[str, Any], key: str, where: str, default: str | None = None) -> str:
    value = raw.get(key, default)
    if not isinstance(value, str) or not value:
        raise SpecError(f"{where}.{key}", f"expected a non-empty string, got {value!r}")
    return value


def _strs(raw: Mapping[str, Any], key: str, where: str) -> tuple[str, ...]:
    value = raw.get(key)
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise SpecError(f"{where}.{key}", f"expected a list of column names, got {value!r}")
    return tuple(value)


def _num(raw: Mapping[str, Any], key: str, where: str, default: float | None = None) -> float | None:
    value = raw.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpecError(f"{where}.{key}", f"expected a number, got {value!r}")
    return float(value)


def _regex(raw: Mapping[str, Any], key: str, where: str) -> str:
    pattern = _str(raw, key, where)
    try:
        re.compile(pattern)
    except re.error as exc:
        raise SpecError(f"{where}.{key}", f"invalid regular expression {pattern!r}: {exc}") from None
    return pattern


# -- the parsed spec ----------------------------------------------------------


@dataclass(frozen=True)
class ConstraintSpec:
    where: str
    kind: str
    quality: QualityFunction
    weight: float


@dataclass(frozen=True)
class TemplateSpec:
    where: str
    template: Template


@dataclass(frozen=True)
class BoundSpec:
    """A spec checked against one table. `quality` is what search maximises; `constraints` is the same
    without the edit penalty, which can be measured in the engine (the penalty needs the original table)."""

    quality: QualityFunction
    templates: tuple[Template, ...]
    config: SearchConfig
    constraints: QualityFunction
    rules: tuple[RuleConfidence, ...] = ()  # every FD's confidence on this table (`cleaning.confidence`)
    calibration: tuple[str, ...] = ()  # what the labels set (`cleaning.calibrate`), one line each

    @property
    def soft_rules(self) -> tuple[RuleConfidence, ...]:
        """The rules the table does not support well enough to obey as written: what the user is told."""
        return tuple(r for r in self.rules if r.soft)


@dataclass(frozen=True)
class FormatsSpec:
    """Learn each text column's format from its own values (`cleaning.profile`): a conformance constraint
    of `weight` and the format changes it admits (`cleaning.formats`), for each column where some change
    applies. A column whose deviations no format change can bring into its format gets neither: those are
    typos or rare legitimate values, and a conformance term would only push other repairs onto them."""

    attrs: tuple[str, ...] | None = None  # None: every text column
    min_share: float = 0.05
    coverage: float = 0.9
    weight: float = 1.0

    def learn(self, df: pd.DataFrame, kinds: Mapping[str, Kind]) -> tuple[list[ConstraintSpec], list[TemplateSpec]]:
        if self.attrs is not None:
            _check_columns("formats.attrs", self.attrs, kinds)
            for attr in self.attrs:
                _need("formats.attrs", attr, kinds, ("text",), "a learned format")
        attrs = self.attrs if self.attrs is not None else tuple(c for c, k in kinds.items() if k == "text")
        constraints: list[ConstraintSpec] = []
        templates: list[TemplateSpec] = []
        for attr in attrs:
            profile = profile_column(df[attr], self.min_share, self.coverage)
            if profile is None or profile.conform is None:
                continue
            template = format_template(attr, df[attr], profile)
            if template is None or not any(c.touched_rows(df).any() for c in template.changes):
                continue  # deviations no format change explains are typos or rare values, not format errors
            where = f"formats.{attr}"
            constraints.append(ConstraintSpec(where, "format", FormatConformance(attr, profile.conform), self.weight))
            templates.append(TemplateSpec(where, template))
        return constraints, templates


@dataclass(frozen=True)
class LhsRepairSpec:
    """Repair an FD's left-hand side where the row fits another group better (`cleaning.determinants`): a
    `Misplaced` constraint of `weight` and the key repairs, and the FD repairs told to leave those rows'
    right-hand values alone. Off by default for now: on hospital with the DCs it sends the block search down
    a path with 62 more false changes (F1 0.925 -> 0.839), though every key repair it finds there is right."""

    min_similarity: float = 0.5
    significance: float = 0.05
    weight: float = 1.0

    def learn(self, df: pd.DataFrame, constraints: list[ConstraintSpec]) -> list[LhsRepairs]:
        return lhs_repairs(df, _fds(constraints), self.min_similarity, self.significance)


@dataclass(frozen=True)
class ValueModelSpec:
    """Repair rare values that the rest of their tuple identifies (`cleaning.valuemodel`): per column with
    such cells, a `Misplaced`-style term of `weight` counting the rows still holding them, and their
    repairs as a template. In an FD's block the search weighs them against the group's values."""

    min_posterior: float = 0.99
    min_similarity: float = 0.5
    weight: float = 1.0

    def learn(self, df: pd.DataFrame, weight: np.ndarray) -> list[ValueRepairs]:
        return value_repairs(df, chosen(suspects(df, weight), self.min_posterior, self.min_similarity), weight)


@dataclass(frozen=True)
class CleaningSpec:
    constraints: tuple[ConstraintSpec, ...]
    templates: tuple[TemplateSpec, ...] | None
    config: SearchConfig
    edit_penalty: float = 0.1
    combine: Literal["sum", "product"] = "sum"
    table: str | None = None
    key: str | None = None
    derive_templates: bool = False
    soft_below: float = 0.9
    drop_below: float = 0.5
    formats: FormatsSpec | None = None
    lhs_repair: LhsRepairSpec | None = None
    value_model: ValueModelSpec | None = None
    labels: Labels | None = None

    def bind(self, df: pd.DataFrame) -> BoundSpec:
        """Check the spec against `df` and build the quality function and templates for it."""
        kinds = column_kinds(df)
        for c in self.constraints:
            _check_constraint(c, kinds)
        if self.labels is not None:
            calibrated, notes = self.calibrated(df)
            return replace(calibrated.bind(df), calibration=notes)
        rules = [rule_confidence(c.where, c.quality, df, self.soft_below, self.drop_below) for c in self.constraints]
        kept = [(c, r) for c, r in zip(self.constraints, rules, strict=True) if r is None or not r.dropped]
        misplaced = self.lhs_repair.learn(df, [c for c, _ in kept]) if self.lhs_repair is not None else []
        trust = reliability(df, _fds(c for c, _ in kept))  # each row's, for truth discovery
        templates = self.templates or ()
        if self.templates is None or self.derive_templates:
            rows = RowWeights(pd.Series(trust, index=df.index))
            templates = _derived_templates(tuple(c for c, _ in kept), misplaced, rows, df) + templates
        for f in misplaced:
            where = f"lhs_repair.{','.join(f.lhs)}"
            conds = tuple(r.rule().cond for r in f.repairs)
            weight = self.lhs_repair.weight if self.lhs_repair is not None else 1.0
            misfit = Misplaced(f.lhs, conds, tuple(_both_groups(r, len(f.lhs)) for r in f.repairs))
            kept.append((ConstraintSpec(where, "misplaced", misfit, weight), None))
            templates = (*templates, TemplateSpec(where, FoundRepairTemplate(f.lhs, f.repairs)))
        modelled = self.value_model.learn(df, trust) if self.value_model is not None else []
        if modelled and self.value_model is not None:
            repairs = tuple(r for v in modelled for r in v.repairs)
            conds = tuple(r.rule().cond for r in repairs)
            attrs = tuple(v.attr for v in modelled)
            implausible = Misplaced(attrs, conds, (), "implausible", tuple(r.target for r in repairs))
            kept.append((ConstraintSpec("value_model", "value_model", implausible, self.value_model.weight), None))
            templates = (*templates, TemplateSpec("value_model", FoundRepairTemplate(attrs, repairs, "value_model")))
        if self.formats is not None:
            learned, learned_templates = self.formats.learn(df, kinds)
            kept += [(c, None) for c in learned]
            templates = (*templates, *learned_templates)
        for t in templates:
            _check_template(t, kinds)
        if self.config.block_by is not None and self.config.block_by not in kinds:
            raise SpecError("search.block_by", _unknown(self.config.block_by, kinds))
        if self.key is not None and self.key not in kinds:
            raise SpecError("key", _unknown(self.key, kinds))
        parts = tuple((c.weight * (r.support.share if r is not None and r.soft else 1.0), c.quality) for c, r in kept)
        base = Product(tuple(q for _, q in parts)) if self.combine == "product" else WeightedSum(parts)
        quality = with_edit_penalty(base, self.edit_penalty, df)
        found = tuple(r for r in rules if r is not None)
        return BoundSpec(quality, tuple(t.template for t in templates), self.config, base, found)

    def calibrated(self, df: pd.DataFrame) -> tuple[CleaningSpec, tuple[str, ...]]:
        """This spec with what the labels say (`cleaning.calibrate`), and without them: the rules whose
        repairs they find mostly wrong left out, and the value model's thresholds (and whether it runs) set
        by them. Binding it gives what `bind` gives this spec, less the notes."""
        assert self.labels is not None
        cells = self.labels.cells(df)
        fds = [(c, fd) for c in self.constraints if (fd := fd_of(c.quality)) is not None]
        weight = reliability(df, [fd for _, fd in fds])
        verdicts = [rule_verdict(c.where, fd, df, cells, weight) for c, fd in fds]
        dropped = {v.where for v in verdicts if v.dropped}
        notes = [v.message() for v in verdicts if v.right + v.wrong]
        model = self.value_model or ValueModelSpec()
        start = (model.min_posterior, model.min_similarity)
        p, s, net = value_thresholds(suspects(df, weight), cells, start)
        use = self.value_model is not None or net > 0
        if use:
            notes.append(f"labels: value model min_posterior {p:g}, min_similarity {s:g} ({net:+d} net right repairs)")
        return (
            replace(
                self,
                constraints=tuple(c for c in self.constraints if c.where not in dropped),
                value_model=replace(model, min_posterior=p, min_similarity=s) if use else None,
                labels=None,
            ),
            tuple(notes),
        )


def with_edit_penalty(base: WeightedSum | Product, penalty: float, reference: pd.DataFrame) -> QualityFunction:
    """`base` with an `EditPenalty` against `reference` at `penalty` times the weight of its heaviest part.

    Every term, like the penalty, scores 1 minus a count over the table's rows (or its present cells), so
    repairing one row of a term of weight w gains w per row and rewriting one cell costs the penalty's
    weight per row, both divided by the same sum of weights. Whether a repair pays is decided by w against
    the penalty's weight alone, and that must not move when the spec gains terms the repair does not touch
    (each learned format, value-model or misplaced-key term): at `penalty` times the *total* weight the
    price grows with every term, until ten terms at 0.1 cancel a one-cell FD repair exactly and the tie
    keeps the error. The heaviest part is the unit instead: adding lighter or equal terms leaves it as it
    is, it scales with the weights (multiplying every weight leaves every decision as it was), and for a
    spec of one term it is that term's weight, as the total was. A repair of a term of weight w is thus
    made when it fixes more than ``penalty * max_weight / w`` rows per unit of edit cost.

    A `Product` has no weights, and one row repaired in any of its factors moves it by about one row's
    share (the other factors are near 1), as a single part of weight 1 would: its unit is 1."""
    if penalty <= 0:
        return base
    if isinstance(base, Product):
        return WeightedSum(((1.0, base), (penalty, EditPenalty(reference))))
    unit = max((w for w, _ in base.parts), default=0.0)
    return WeightedSum((*base.parts, (penalty * unit, EditPenalty(reference))))


def _fds(constraints: Iterable[ConstraintSpec]) -> list[FunctionalDependency]:
    return [fd for c in constraints if (fd := fd_of(c.quality)) is not None]


def _both_groups(repair: ConditionalAssign, width: int) -> tuple[Cond, Cond]:
    """The group a left-hand-side repair moves its row out of and the one it moves it into (`width`: how many
    of its `when` pairs are the key)."""
    key = repair.when[:width]
    moved = tuple((a, repair.value if a == repair.target else v) for a, v in key)
    return conjunction(key), conjunction(moved)


def _unknown(column: str, kinds: Mapping[str, Kind]) -> str:
    return f"unknown column {column!r} (table has: {', '.join(kinds)})"


def _check_columns(where: str, columns: tuple[str, ...], kinds: Mapping[str, Kind]) -> None:
    for col in columns:
        if col not in kinds:
            raise SpecError(where, _unknown(col, kinds))


def _need(where: str, col: str, kinds: Mapping[str, Kind], allowed: tuple[Kind, ...], what: str) -> None:
    if kinds[col] not in allowed:
        raise SpecError(where, f"impossible: {what} needs a {'/'.join(allowed)} column, but {col!r} is {kinds[col]}")


def _check_constraint(c: ConstraintSpec, kinds: Mapping[str, Kind]) -> None:
    q = c.quality
    _check_columns(c.where, q.attributes(), kinds)
    if isinstance(q, NumericRange | ZScoreOutlier | MADOutlier):
        _need(c.where, q.attr, kinds, ("int", "float"), c.kind)
    elif isinstance(q, Correlation):
        for col in (q.x, q.y):
            _need(c.where, col, kinds, ("int", "float"), c.kind)
    elif isinstance(q, Pattern):
        _need(c.where, q.attr, kinds, ("text",), c.kind)


def _check_template(t: TemplateSpec, kinds: Mapping[str, Kind]) -> None:
    tpl = t.template
    _check_columns(t.where, tpl.attributes(), kinds)
    if isinstance(tpl, ClipTemplate):
        _need(t.where, tpl.attr, kinds, ("int", "float"), f"clip_{tpl.side}")
    elif isinstance(tpl, RegexNormaliseTemplate):
        _need(t.where, tpl.attr, kinds, ("text",), "regex_normalise")
    elif isinstance(tpl, DefaultTemplate) and tpl.stat == "mean":
        _need(t.where, tpl.attr, kinds, ("float",), "default with stat=mean")


def _derived_templates(
    constraints: tuple[ConstraintSpec, ...],
    misplaced: Sequence[LhsRepairs] = (),
    rows: RowWeights | None = None,
    frame: pd.DataFrame | None = None,
) -> tuple[TemplateSpec, ...]:
    """Templates implied by the constraints when the spec lists none: a repair for each kind of violation.
    An FD's repair leaves alone the rows whose left-hand side is to be repaired instead (`misplaced`), and
    proposes its group's values in the order of the rows' reliability-weighted votes (`rows`), only the
    group's weighted majority over the table (`frame`) where the block holds it."""
    out: list[TemplateSpec] = []
    fds = [f for f in (fd_of(c.quality) for c in constraints) if f is not None]
    for c in constraints:
        q = c.quality
        fd = fd_of(q)
        if fd is not None:
            protect = tuple(r.rule().cond for m in misplaced if m.lhs == fd.lhs and fd.rhs in m.rhs for r in m.repairs)
            truth = group_truth(frame, fd.lhs, fd.rhs, rows) if rows is not None and frame is not None else None
            converse = [g for g in fds if g.lhs == (fd.rhs,) and (g.rhs,) == fd.lhs]
            if truth is not None and converse and rows is not None and frame is not None:
                reverse = group_truth(frame, converse[0].lhs, converse[0].rhs, rows)
                truth = replace(truth, ambiguous=ambiguous_pairs(frame, fd.lhs[0], fd.rhs, truth, reverse))
            out.append(TemplateSpec(c.where, ConditionalAssignTemplate(fd.rhs, fd.lhs, protect, rows, truth)))
        elif isinstance(q, Domain):
            out.append(TemplateSpec(c.where, FindReplaceTemplate(q.attr)))
        elif isinstance(q, NumericRange | ZScoreOutlier | MADOutlier):
            out.extend(TemplateSpec(c.where, ClipTemplate(q.attr, side)) for side in ("gt", "lt"))
    return tuple(out)


# -- parsing -----------------------------------------------------------------


def _parsed_text(body: Any, where: str, parse: Callable[[str], QualityFunction], expected: str) -> QualityFunction:
    """A constraint written as text: the parser's ValueError becomes a SpecError naming `where`."""
    if not isinstance(body, str):
        raise SpecError(where, f"expected {expected}, got {body!r}")
    try:
        return parse(body)
    except ValueError as exc:
        raise SpecError(where, str(exc)) from None


def _fd(body: Any, where: str) -> QualityFunction:
    return _parsed_text(body, where, parse_fd, "an FD string like 'A ⇒ B'")


def _dc(body: Any, where: str) -> QualityFunction:
    return _parsed_text(body, where, parse_dc, "a denial constraint string")


def _domain(body: Any, where: str) -> QualityFunction:
    raw = _mapping(body, where)
    values = raw.get("values")
    if not isinstance(values, list) or not values:
        raise SpecError(f"{where}.values", f"expected a non-empty list of allowed values, got {values!r}")
    return Domain(_str(raw, "attr", where), tuple(values))


def _ignore(raw: Mapping[str, Any], where: str) -> tuple[str, ...]:
    ignore = raw.get("ignore", [])
    if not isinstance(ignore, list) or not all(isinstance(v, str) for v in ignore):
        raise SpecError(f"{where}.ignore", f"expected a list of strings, got {ignore!r}")
    return tuple(ignore)


def _pattern(body: Any, where: str) -> QualityFunction:
    raw = _mapping(body, where)
    return Pattern(_str(raw, "attr", where), _regex(raw, "regex", where), _ignore(raw, where))


def _type(body: Any, where: str) -> QualityFunction:
    raw = _mapping(body, where)
    try:
        return type_check(_str(raw, "attr", where), _str(raw, "type", where), _ignore(raw, where))
    except ValueError as exc:
        raise SpecError(f"{where}.type", str(exc)) from None


def _range(body: Any, where: str) -> QualityFunction:
    raw = _mapping(body, where)
    low, high = _num(raw, "min", where), _num(raw, "max", where)
    if low is None and high is None:
        raise SpecError(where, "a range needs min, max or both")
    if low is not None and high is not None and low > high:
        raise SpecError(where, f"impossible range: min {low:g} > max {high:g}")
    return NumericRange(_str(raw, "attr", where), low, high)


def _outlier(cls: type[ZScoreOutlier] | type[MADOutlier]) -> Callable[[Any, str], QualityFunction]:
    def build(body: Any, where: str) -> QualityFunction:
        raw = _mapping(body, where)
        threshold = _num(raw, "threshold", where, 3.0)
        if threshold is None or threshold <= 0:
            raise SpecError(f"{where}.threshold", f"must be positive, got {threshold!r}")
        return cls(_str(raw, "attr", where), threshold)

    return build


def _correlation(body: Any, where: str) -> QualityFunction:
    raw = _mapping(body, where)
    min_abs = _num(raw, "min_abs", where, 0.8)
    if min_abs is None or not 0 < min_abs <= 1:
        raise SpecError(f"{where}.min_abs", f"must be in (0, 1], got {min_abs!r}")
    return Correlation(_str(raw, "x", where), _str(raw, "y", where), min_abs)


def _model(body: Any, where: str) -> QualityFunction:
    raw = _mapping(body, where)
    model = raw.get("model", "tree")
    if model not in ("tree", "logistic"):
        raise SpecError(f"{where}.model", f"expected 'tree' or 'logistic', got {model!r}")
    return ModelAccuracy(_str(raw, "label", where), _strs(raw, "features", where), model)


_CONSTRAINTS: dict[str, Callable[[Any, str], QualityFunction]] = {
    "fd": _fd,
    "dc": _dc,
    "domain": _domain,
    "pattern": _pattern,
    "type": _type,
    "range": _range,
    "zscore": _outlier(ZScoreOutlier),
    "mad": _outlier(MADOutlier),
    "correlation": _correlation,
    "model_accuracy": _model,
}


def _template(kind: str, body: Any, where: str, key: str | None) -> Template:
    raw = _mapping(body, where)
    if kind == "find_replace":
        max_values = _num(raw, "max_values", where, 8)
        return FindReplaceTemplate(_str(raw, "attr", where), int(max_values or 8))
    if kind == "conditional_assign":
        target, when = _str(raw, "target", where), _strs(raw, "when", where)
        if len(when) > 3:
            raise SpecError(f"{where}.when", f"a predicate may use 1 to 3 attributes, got {len(when)}")
        if target in when:
            raise SpecError(where, f"impossible: target {target!r} is also in the predicate")
        return ConditionalAssignTemplate(target, when)
    if kind in ("clip_gt", "clip_lt"):
        return ClipTemplate(_str(raw, "attr", where), "gt" if kind == "clip_gt" else "lt")
    if kind == "default":
        stat = raw.get("stat", "mode")
        if stat not in ("mean", "mode"):
            raise SpecError(f"{where}.stat", f"expected 'mean' or 'mode', got {stat!r}")
        return DefaultTemplate(_str(raw, "attr", where), stat, raw.get("badval"), "badval" in raw)
    if kind == "regex_normalise":
        pattern = _regex(raw, "pattern", where)
        replacement = _str(raw, "replacement", where)
        groups = re.compile(pattern).groups
        for ref in re.findall(r"\\(\d)", replacement):
            if int(ref) > groups:
                raise SpecError(f"{where}.replacement", f"impossible: refers to group \\{ref}, pattern has {groups}")
        return RegexNormaliseTemplate(_str(raw, "attr", where), pattern, replacement)
    if kind == "delete_row":
        return DeleteRowTemplate(_strs(raw, "when", where))
    if kind == "merge_duplicates":
        merge_key = raw.get("key", key)
        if not isinstance(merge_key, str) or not merge_key:
            raise SpecError(where, "impossible: merging duplicates needs a key column (set 'key' in the spec)")
        thresholds = raw.get("thresholds", [0.9])
        if not isinstance(thresholds, list) or not all(isinstance(t, int | float) and 0 < t <= 1 for t in thresholds):
            raise SpecError(f"{where}.thresholds", f"expected similarities in (0, 1], got {thresholds!r}")
        return MergeTemplate(
            merge_key, _str(raw, "block_on", where), _strs(raw, "compare", where), tuple(float(t) for t in thresholds)
        )
    known = "find_replace, conditional_assign, clip_gt, clip_lt, default, regex_normalise, delete_row, merge_duplicates"
    raise SpecError(where, f"unknown template {kind!r} (known: {known})")


def _single_entry(item: Any, where: str, what: str) -> tuple[str, Any, Mapping[str, Any]]:
    """An entry is ``{kind: body}`` plus optional extra keys such as ``weight``."""
    raw = _mapping(item, where)
    kinds = [k for k in raw if k != "weight"]
    if len(kinds) != 1:
        raise SpecError(where, f"expected exactly one {what} kind per entry, got {kinds or 'none'}")
    return kinds[0], raw[kinds[0]], raw


def _lines(path_value: Any, where: str, base: Path | None) -> list[str]:
    if not isinstance(path_value, str):
        raise SpecError(where, f"expected a file path, got {path_value!r}")
    path = Path(path_value)
    if not path.is_absolute() and base is not None:
        path = base / path
    if not path.is_file():
        raise SpecError(where, f"file not found: {path}")
    return [line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _search_config(raw: Any) -> SearchConfig:
    if raw is None:
        return SearchConfig()
    raw = _mapping(raw, "search")
    allowed = {f.name: f for f in fields(SearchConfig)}
    values: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in allowed:
            raise SpecError(f"search.{key}", f"unknown search option (known: {', '.join(allowed)})")
        default = allowed[key].default
        if isinstance(default, bool) and not isinstance(value, bool):
            raise SpecError(f"search.{key}", f"expected true or false, got {value!r}")
        if isinstance(default, int | float) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise SpecError(f"search.{key}", f"expected a number, got {value!r}")
            value = type(default)(value)
        values[key] = value
    try:
        return SearchConfig(**values)
    except ValueError as exc:
        raise SpecError("search", str(exc)) from None


def _confidence(raw: Any) -> tuple[float, float]:
    """(soft_below, drop_below): the FD confidences under which a rule is soft, and drives no repairs."""
    raw = _mapping({} if raw is None else raw, "confidence")
    defaults = {"soft_below": CleaningSpec.soft_below, "drop_below": CleaningSpec.drop_below}
    for key in raw:
        if key not in defaults:
            raise SpecError(f"confidence.{key}", f"unknown option (known: {', '.join(defaults)})")
    values: dict[str, float] = {}
    for key, default in defaults.items():
        value = _num(raw, key, "confidence", default)
        if value is None or not 0 <= value <= 1:
            raise SpecError(f"confidence.{key}", f"must be a share between 0 and 1, got {value!r}")
        values[key] = value
    if values["drop_below"] > values["soft_below"]:
        raise SpecError("confidence", "impossible: drop_below is above soft_below")
    return values["soft_below"], values["drop_below"]


def _formats(raw: Any) -> FormatsSpec | None:
    """``formats: true`` learns every text column's format; a mapping picks `attrs` and tunes the profiler."""
    if isinstance(raw, bool):
        return FormatsSpec() if raw else None
    raw = _mapping(raw, "formats")
    known = {"attrs", "min_share", "coverage", "weight"}
    for key in raw:
        if key not in known:
            raise SpecError(f"formats.{key}", f"unknown option (known: {', '.join(sorted(known))})")
    attrs = _strs(raw, "attrs", "formats") if "attrs" in raw else None
    shares = {}
    for key, default in (("min_share", FormatsSpec.min_share), ("coverage", FormatsSpec.coverage)):
        value = _num(raw, key, "formats", default)
        if value is None or not 0 < value <= 1:
            raise SpecError(f"formats.{key}", f"must be a share in (0, 1], got {value!r}")
        shares[key] = value
    weight = _num(raw, "weight", "formats", FormatsSpec.weight)
    if weight is None or weight <= 0:
        raise SpecError("formats.weight", f"must be positive, got {weight!r}")
    return FormatsSpec(attrs, shares["min_share"], shares["coverage"], weight)


def _lhs_repair(raw: Any) -> LhsRepairSpec | None:
    """``lhs_repair: true`` turns the left-hand-side repair on; a mapping turns it on and tunes it."""
    if isinstance(raw, bool):
        return LhsRepairSpec() if raw else None
    raw = _mapping(raw, "lhs_repair")
    defaults = {f.name: getattr(LhsRepairSpec, f.name) for f in fields(LhsRepairSpec)}
    values: dict[str, float] = {}
    for key in raw:
        if key not in defaults:
            raise SpecError(f"lhs_repair.{key}", f"unknown option (known: {', '.join(sorted(defaults))})")
    for key, default in defaults.items():
        value = _num(raw, key, "lhs_repair", default)
        if value is None or not (value > 0 if key == "weight" else 0 < value <= 1):
            what = "positive" if key == "weight" else "in (0, 1]"
            raise SpecError(f"lhs_repair.{key}", f"must be {what}, got {value!r}")
        values[key] = value
    return LhsRepairSpec(**values)


def _value_model(raw: Any) -> ValueModelSpec | None:
    """``value_model: true`` repairs rare values from their tuples (`cleaning.valuemodel`); a mapping tunes it."""
    if isinstance(raw, bool):
        return ValueModelSpec() if raw else None
    raw = _mapping(raw, "value_model")
    defaults = {f.name: getattr(ValueModelSpec, f.name) for f in fields(ValueModelSpec)}
    values: dict[str, float] = {}
    for key in raw:
        if key not in defaults:
            raise SpecError(f"value_model.{key}", f"unknown option (known: {', '.join(sorted(defaults))})")
    for key, default in defaults.items():
        value = _num(raw, key, "value_model", default)
        if value is None or not (value > 0 if key == "weight" else 0 <= value <= 1):
            what = "positive" if key == "weight" else "in [0, 1]"
            raise SpecError(f"value_model.{key}", f"must be {what}, got {value!r}")
        values[key] = value
    return ValueModelSpec(**values)


def parse_spec(data: Mapping[str, Any], *, base_dir: Path | None = None) -> CleaningSpec:
    """Validate the structure of a spec dict (as loaded from YAML/JSON) and parse its constraints."""
    data = _mapping(data, "spec")
    known = {
        "table",
        "key",
        "constraints",
        "fd_file",
        "dc_file",
        "templates",
        "derive_templates",
        "search",
        "edit_penalty",
        "combine",
        "confidence",
        "formats",
        "lhs_repair",
        "value_model",
        "labels",
    }
    for key in data:
        if key not in known:
            raise SpecError(str(key), f"unknown spec field (known: {', '.join(sorted(known))})")
    constraints: list[ConstraintSpec] = []
    raw_constraints = data.get("constraints", [])
    if not isinstance(raw_constraints, list):
        raise SpecError("constraints", "expected a list")
    for i, item in enumerate(raw_constraints):
        where = f"constraints[{i}]"
        kind, body, raw = _single_entry(item, where, "constraint")
        if kind not in _CONSTRAINTS:
            raise SpecError(where, f"unknown constraint {kind!r} (known: {', '.join(_CONSTRAINTS)})")
        weight = _num(raw, "weight", where, 1.0)
        if weight is None or weight <= 0:
            raise SpecError(f"{where}.weight", f"must be positive, got {weight!r}")
        constraints.append(ConstraintSpec(f"{where}.{kind}", kind, _CONSTRAINTS[kind](body, f"{where}.{kind}"), weight))
    for field_name, kind in (("fd_file", "fd"), ("dc_file", "dc")):
        if field_name in data:
            for n, line in enumerate(_lines(data[field_name], field_name, base_dir), 1):
                where = f"{field_name} line {n}"
                constraints.append(ConstraintSpec(where, kind, _CONSTRAINTS[kind](line, where), 1.0))
    formats = _formats(data.get("formats", False))
    if not constraints and formats is None:
        raise SpecError(
            "constraints", "a spec needs at least one constraint (constraints, fd_file, dc_file or formats)"
        )
    templates: tuple[TemplateSpec, ...] | None = None
    row_key = data.get("key")
    if row_key is not None and (not isinstance(row_key, str) or not row_key):
        raise SpecError("key", f"expected a column name, got {row_key!r}")
    if "templates" in data:
        raw_templates = data["templates"]
        if not isinstance(raw_templates, list) or not raw_templates:
            raise SpecError("templates", "expected a non-empty list")
        parsed = []
        for i, item in enumerate(raw_templates):
            kind, body, _ = _single_entry(item, f"templates[{i}]", "template")
            where = f"templates[{i}].{kind}"
            parsed.append(TemplateSpec(where, _template(kind, body, where, row_key)))
        templates = tuple(parsed)
    edit = _num(data, "edit_penalty", "spec", 0.1)
    if edit is None or edit < 0:
        raise SpecError("edit_penalty", f"must be >= 0, got {edit!r}")
    combine = data.get("combine", "sum")
    if combine not in ("sum", "product"):
        raise SpecError("combine", f"expected 'sum' or 'product', got {combine!r}")
    table = data.get("table")
    if table is not None and not isinstance(table, str):
        raise SpecError("table", f"expected a table name, got {table!r}")
    derive = data.get("derive_templates", False)
    if not isinstance(derive, bool):
        raise SpecError("derive_templates", f"expected true or false, got {derive!r}")
    config = _search_config(data.get("search"))
    soft_below, drop_below = _confidence(data.get("confidence"))
    return CleaningSpec(
        tuple(constraints),
        templates,
        config,
        edit,
        combine,
        table,
        row_key,
        derive,
        soft_below,
        drop_below,
        formats,
        _lhs_repair(data.get("lhs_repair", False)),
        _value_model(data.get("value_model", False)),
        parse_labels(data["labels"], row_key) if "labels" in data else None,
    )


def load_spec(path: Path) -> CleaningSpec:
    """Read a YAML/JSON spec, or a text file of ``A ⇒ B`` FD lines."""
    path = Path(path)
    if not path.is_file():
        raise SpecError("spec", f"file not found: {path}")
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".txt":
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        return parse_spec({"constraints": [{"fd": line} for line in lines]})
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise SpecError("spec", f"cannot parse {path.name}: {exc}") from None
    return parse_spec(data, base_dir=path.parent)
