"""Query parameters for the 22 TPC-H templates: the validation set, a seeded generator and a domain check.

The generator follows the substitution rules of the TPC-H specification (clause 2.4.x.3), so a training
workload of any size is made of queries a TPC-H run could have issued. The domain check is written
independently of the generator, from the same clauses, so that each can catch a slip in the other.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import date
from decimal import Decimal
from typing import Any

import numpy as np

from rlqopt.workloads.tpch import spec

Params = dict[str, Any]

# Clause 2.4.x.2 of each query: the parameters used for validation runs (Q11's FRACTION is for SF 1).
VALIDATION: dict[int, Params] = {
    1: {"DELTA": 90},
    2: {"SIZE": 15, "TYPE": "BRASS", "REGION": "EUROPE"},
    3: {"SEGMENT": "BUILDING", "DATE": date(1995, 3, 15)},
    4: {"DATE": date(1993, 7, 1)},
    5: {"REGION": "ASIA", "DATE": date(1994, 1, 1)},
    6: {"DATE": date(1994, 1, 1), "DISCOUNT": Decimal("0.06"), "QUANTITY": 24},
    7: {"NATION1": "FRANCE", "NATION2": "GERMANY"},
    8: {"NATION": "BRAZIL", "REGION": "AMERICA", "TYPE": "ECONOMY ANODIZED STEEL"},
    9: {"COLOR": "green"},
    10: {"DATE": date(1993, 10, 1)},
    11: {"NATION": "GERMANY", "FRACTION": Decimal("0.0001")},
    12: {"SHIPMODE1": "MAIL", "SHIPMODE2": "SHIP", "DATE": date(1994, 1, 1)},
    13: {"WORD1": "special", "WORD2": "requests"},
    14: {"DATE": date(1995, 9, 1)},
    15: {"DATE": date(1996, 1, 1)},
    16: {
        "BRAND": "Brand#45",
        "TYPE": "MEDIUM POLISHED",
        **{f"SIZE{i + 1}": s for i, s in enumerate((49, 14, 23, 45, 19, 3, 36, 9))},
    },
    17: {"BRAND": "Brand#23", "CONTAINER": "MED BOX"},
    18: {"QUANTITY": 300},
    19: {
        "QUANTITY1": 1,
        "QUANTITY2": 10,
        "QUANTITY3": 20,
        "BRAND1": "Brand#12",
        "BRAND2": "Brand#23",
        "BRAND3": "Brand#34",
    },
    20: {"COLOR": "forest", "DATE": date(1994, 1, 1), "NATION": "CANADA"},
    21: {"NATION": "SAUDI ARABIA"},
    22: {f"I{i + 1}": c for i, c in enumerate(("13", "31", "23", "29", "30", "18", "17"))},
}


class ParameterError(ValueError):
    """A parameter set does not fit its template's specified domain."""


def fraction_for(sf: float) -> Decimal:
    """Q11's FRACTION is 0.0001 / SF so the result size stays roughly constant across scales."""
    return (Decimal("0.0001") / Decimal(str(sf))).normalize()


# -- generator ------------------------------------------------------------------


def _pick(rng: np.random.Generator, values: tuple[str, ...]) -> str:
    return values[int(rng.integers(len(values)))]


def _month(rng: np.random.Generator, first: tuple[int, int], last: tuple[int, int]) -> date:
    """First day of a month drawn uniformly from `first` to `last` inclusive (year, month)."""
    start = first[0] * 12 + first[1] - 1
    k = int(rng.integers(start, last[0] * 12 + last[1]))
    return date(k // 12, k % 12 + 1, 1)


def _year(rng: np.random.Generator) -> date:
    return date(int(rng.integers(1993, 1998)), 1, 1)


def _brand(rng: np.random.Generator) -> str:
    return f"Brand#{int(rng.integers(1, 6))}{int(rng.integers(1, 6))}"


def _type3(rng: np.random.Generator) -> str:
    return " ".join(_pick(rng, s) for s in (spec.TYPE_SYLLABLE_1, spec.TYPE_SYLLABLE_2, spec.TYPE_SYLLABLE_3))


def _distinct(rng: np.random.Generator, values: tuple[str, ...], k: int) -> list[str]:
    return [values[i] for i in rng.choice(len(values), size=k, replace=False)]


def _q8(rng: np.random.Generator) -> Params:
    nation = _pick(rng, tuple(spec.NATIONS))
    return {"NATION": nation, "REGION": spec.NATIONS[nation], "TYPE": _type3(rng)}


def _q16(rng: np.random.Generator) -> Params:
    sizes = rng.choice(np.arange(1, 51), size=8, replace=False)
    return {
        "BRAND": _brand(rng),
        "TYPE": f"{_pick(rng, spec.TYPE_SYLLABLE_1)} {_pick(rng, spec.TYPE_SYLLABLE_2)}",
        **{f"SIZE{i + 1}": int(s) for i, s in enumerate(sizes)},
    }


_GENERATORS: dict[int, Callable[[np.random.Generator], Params]] = {
    1: lambda r: {"DELTA": int(r.integers(60, 121))},
    2: lambda r: {
        "SIZE": int(r.integers(1, 51)),
        "TYPE": _pick(r, spec.TYPE_SYLLABLE_3),
        "REGION": _pick(r, spec.REGIONS),
    },
    3: lambda r: {"SEGMENT": _pick(r, spec.SEGMENTS), "DATE": date(1995, 3, int(r.integers(1, 32)))},
    4: lambda r: {"DATE": _month(r, (1993, 1), (1997, 10))},
    5: lambda r: {"REGION": _pick(r, spec.REGIONS), "DATE": _year(r)},
    6: lambda r: {
        "DATE": _year(r),
        "DISCOUNT": Decimal(int(r.integers(2, 10))) / 100,
        "QUANTITY": int(r.integers(24, 26)),
    },
    7: lambda r: dict(zip(("NATION1", "NATION2"), _distinct(r, tuple(spec.NATIONS), 2), strict=True)),
    8: _q8,
    9: lambda r: {"COLOR": _pick(r, spec.COLORS)},
    10: lambda r: {"DATE": _month(r, (1993, 2), (1995, 1))},
    11: lambda r: {"NATION": _pick(r, tuple(spec.NATIONS))},
    12: lambda r: {
        **dict(zip(("SHIPMODE1", "SHIPMODE2"), _distinct(r, spec.SHIP_MODES, 2), strict=True)),
        "DATE": _year(r),
    },
    13: lambda r: {"WORD1": _pick(r, spec.Q13_WORD1), "WORD2": _pick(r, spec.Q13_WORD2)},
    14: lambda r: {"DATE": _month(r, (1993, 1), (1997, 12))},
    15: lambda r: {"DATE": _month(r, (1993, 1), (1997, 10))},
    16: _q16,
    17: lambda r: {
        "BRAND": _brand(r),
        "CONTAINER": f"{_pick(r, spec.CONTAINER_SYLLABLE_1)} {_pick(r, spec.CONTAINER_SYLLABLE_2)}",
    },
    18: lambda r: {"QUANTITY": int(r.integers(312, 316))},
    19: lambda r: {
        "QUANTITY1": int(r.integers(1, 11)),
        "QUANTITY2": int(r.integers(10, 21)),
        "QUANTITY3": int(r.integers(20, 31)),
        "BRAND1": _brand(r),
        "BRAND2": _brand(r),
        "BRAND3": _brand(r),
    },
    20: lambda r: {"COLOR": _pick(r, spec.COLORS), "DATE": _year(r), "NATION": _pick(r, tuple(spec.NATIONS))},
    21: lambda r: {"NATION": _pick(r, tuple(spec.NATIONS))},
    22: lambda r: {f"I{i + 1}": c for i, c in enumerate(_distinct(r, spec.COUNTRY_CODES, 7))},
}


def generate(template: int, rng: np.random.Generator, sf: float = 1.0) -> Params:
    """One random parameter set for `template` (1..22), drawn by the specification's rules."""
    if template not in _GENERATORS:
        raise ParameterError(f"TPC-H has templates 1..22, not {template!r}")
    params = _GENERATORS[template](rng)
    if template == 11:
        params["FRACTION"] = fraction_for(sf)
    return params


def validation(template: int, sf: float = 1.0) -> Params:
    """The specification's validation parameters, with Q11's FRACTION scaled to `sf`."""
    if template not in VALIDATION:
        raise ParameterError(f"TPC-H has templates 1..22, not {template!r}")
    params = dict(VALIDATION[template])
    if template == 11:
        params["FRACTION"] = fraction_for(sf)
    return params


# -- domain check ----------------------------------------------------------------


def _month_in(value: object, first: date, last: date) -> bool:
    return isinstance(value, date) and value.day == 1 and first <= value <= last


def _year_in(value: object) -> bool:
    return isinstance(value, date) and (value.month, value.day) == (1, 1) and 1993 <= value.year <= 1997


def _int_in(value: object, low: int, high: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


def _brand_ok(value: object) -> bool:
    return isinstance(value, str) and len(value) == 8 and value[:6] == "Brand#" and all(c in "12345" for c in value[6:])


def _type_ok(value: object, syllables: int) -> bool:
    parts = value.split(" ") if isinstance(value, str) else []
    lists = (spec.TYPE_SYLLABLE_1, spec.TYPE_SYLLABLE_2, spec.TYPE_SYLLABLE_3)[:syllables]
    return len(parts) == syllables and all(p in options for p, options in zip(parts, lists, strict=True))


def _container_ok(value: object) -> bool:
    parts = value.split(" ") if isinstance(value, str) else []
    return len(parts) == 2 and parts[0] in spec.CONTAINER_SYLLABLE_1 and parts[1] in spec.CONTAINER_SYLLABLE_2


def _distinct_in(values: list[object], domain: tuple[str, ...]) -> bool:
    return len(set(values)) == len(values) and all(v in domain for v in values)


def _rules(template: int, p: Params, sf: float) -> dict[str, bool]:
    """Parameter name -> whether its value lies in the domain clause 2.4.<template>.3 specifies."""
    nations = tuple(spec.NATIONS)
    if template == 1:
        return {"DELTA": _int_in(p["DELTA"], 60, 120)}
    if template == 2:
        return {
            "SIZE": _int_in(p["SIZE"], 1, 50),
            "TYPE": p["TYPE"] in spec.TYPE_SYLLABLE_3,
            "REGION": p["REGION"] in spec.REGIONS,
        }
    if template == 3:
        return {
            "SEGMENT": p["SEGMENT"] in spec.SEGMENTS,
            "DATE": isinstance(p["DATE"], date) and date(1995, 3, 1) <= p["DATE"] <= date(1995, 3, 31),
        }
    if template in (4, 15):
        return {"DATE": _month_in(p["DATE"], date(1993, 1, 1), date(1997, 10, 1))}
    if template == 5:
        return {"REGION": p["REGION"] in spec.REGIONS, "DATE": _year_in(p["DATE"])}
    if template == 6:
        d = p["DISCOUNT"]
        return {
            "DATE": _year_in(p["DATE"]),
            "DISCOUNT": isinstance(d, Decimal)
            and Decimal("0.02") <= d <= Decimal("0.09")
            and d == d.quantize(Decimal("0.01")),
            "QUANTITY": _int_in(p["QUANTITY"], 24, 25),
        }
    if template == 7:
        return {"NATION1": p["NATION1"] in nations, "NATION2": _distinct_in([p["NATION1"], p["NATION2"]], nations)}
    if template == 8:
        return {
            "NATION": p["NATION"] in nations,
            "REGION": spec.NATIONS.get(p["NATION"]) == p["REGION"],
            "TYPE": _type_ok(p["TYPE"], 3),
        }
    if template == 9:
        return {"COLOR": p["COLOR"] in spec.COLORS}
    if template == 10:
        return {"DATE": _month_in(p["DATE"], date(1993, 2, 1), date(1995, 1, 1))}
    if template == 11:
        return {"NATION": p["NATION"] in nations, "FRACTION": p["FRACTION"] == fraction_for(sf)}
    if template == 12:
        modes = [p["SHIPMODE1"], p["SHIPMODE2"]]
        return {"SHIPMODE1": _distinct_in(modes, spec.SHIP_MODES), "DATE": _year_in(p["DATE"])}
    if template == 13:
        return {"WORD1": p["WORD1"] in spec.Q13_WORD1, "WORD2": p["WORD2"] in spec.Q13_WORD2}
    if template == 14:
        return {"DATE": _month_in(p["DATE"], date(1993, 1, 1), date(1997, 12, 1))}
    if template == 16:
        sizes = [p[f"SIZE{i}"] for i in range(1, 9)]
        return {
            "BRAND": _brand_ok(p["BRAND"]),
            "TYPE": _type_ok(p["TYPE"], 2),
            "SIZE1..8": len(set(sizes)) == 8 and all(_int_in(s, 1, 50) for s in sizes),
        }
    if template == 17:
        return {"BRAND": _brand_ok(p["BRAND"]), "CONTAINER": _container_ok(p["CONTAINER"])}
    if template == 18:
        return {"QUANTITY": _int_in(p["QUANTITY"], 312, 315)}
    if template == 19:
        return {
            "QUANTITY1": _int_in(p["QUANTITY1"], 1, 10),
            "QUANTITY2": _int_in(p["QUANTITY2"], 10, 20),
            "QUANTITY3": _int_in(p["QUANTITY3"], 20, 30),
            **{f"BRAND{i}": _brand_ok(p[f"BRAND{i}"]) for i in (1, 2, 3)},
        }
    if template == 20:
        return {"COLOR": p["COLOR"] in spec.COLORS, "DATE": _year_in(p["DATE"]), "NATION": p["NATION"] in nations}
    if template == 21:
        return {"NATION": p["NATION"] in nations}
    if template == 22:
        return {"I1..I7": _distinct_in([p[f"I{i}"] for i in range(1, 8)], spec.COUNTRY_CODES)}
    raise ParameterError(f"TPC-H has templates 1..22, not {template!r}")


def violations(template: int, params: Params, sf: float = 1.0) -> list[str]:
    """Names of the parameters of `params` that lie outside the domain the specification gives them."""
    expected = set(VALIDATION.get(template, {}))
    if not expected:
        raise ParameterError(f"TPC-H has templates 1..22, not {template!r}")
    missing = sorted(expected - set(params))
    if missing:
        return [f"missing {name}" for name in missing]
    return [name for name, ok in _rules(template, params, sf).items() if not ok]
