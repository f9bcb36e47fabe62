"""Hint sets and arms: what a statement may be run as, each with the per-statement settings that make it so.

A `Proposal` is one arm of one statement, ready to run: training measures the proposals of its queries
(to learn the arm model) and serving offers them to the guard (which runs one); both build them with
`proposals`, so the guard chooses among exactly the arms the model learned about.

The hint sets are the planner switches whose misuse explains most bad PostgreSQL plans (Leis et al.: nested
loops over underestimated inputs; Bao's arms): one operator family switched off at a time. DuckDB has no
such switches, so its only arms are the two join orders.
"""

from __future__ import annotations

from dataclasses import dataclass

from rlqopt.connectors.base import Dialect

Settings = tuple[tuple[str, str], ...]

FORCED_ORDER: dict[str, Settings] = {
    "postgres": (("join_collapse_limit", "1"), ("from_collapse_limit", "1")),
    # DuckDB's connector and proxy force the written order themselves (disabled_optimizers is global state).
    "duckdb": (),
}
# The DuckDB optimizers the proxy turns off (`disabled_optimizers`) to run a forced order as written.
DUCKDB_FORCED_OPTIMIZERS = ("join_order", "build_side_probe_side")


@dataclass(frozen=True)
class HintSet:
    name: str
    settings: Settings


DEFAULT_HINTS = HintSet("default", ())
POSTGRES_HINT_SETS: tuple[HintSet, ...] = (
    DEFAULT_HINTS,
    HintSet("no_nestloop", (("enable_nestloop", "off"),)),
    HintSet("no_hashjoin", (("enable_hashjoin", "off"),)),
    HintSet("no_mergejoin", (("enable_mergejoin", "off"),)),
    HintSet("no_seqscan", (("enable_seqscan", "off"),)),
    HintSet(
        "no_indexscan", (("enable_indexscan", "off"), ("enable_indexonlyscan", "off"), ("enable_bitmapscan", "off"))
    ),
)
# Every setting a PostgreSQL arm may change, so a session can save and restore them all with one helper statement.
ARM_GUCS: tuple[str, ...] = tuple(
    dict.fromkeys([k for k, _ in FORCED_ORDER["postgres"]] + [k for h in POSTGRES_HINT_SETS for k, _ in h.settings])
)

ORDERS = ("native", "learned")
NATIVE = "native"


@dataclass(frozen=True)
class Arm:
    """A join order ("native": the engine's; "learned": the planner's, forced) under a hint set."""

    order: str
    hints: HintSet = DEFAULT_HINTS

    def __post_init__(self) -> None:
        if self.order not in ORDERS:
            raise ValueError(f"arm order must be one of {ORDERS}, got {self.order!r}")

    @property
    def label(self) -> str:
        return self.order if self.hints is DEFAULT_HINTS else f"{self.order}+{self.hints.name}"

    @property
    def is_native(self) -> bool:
        return self.order == NATIVE and not self.hints.settings

    def settings(self, dialect: Dialect) -> Settings:
        """The per-statement settings this arm runs under on `dialect`."""
        forced = FORCED_ORDER[dialect] if self.order == "learned" else ()
        return forced + self.hints.settings


def hint_sets(dialect: Dialect) -> tuple[HintSet, ...]:
    return POSTGRES_HINT_SETS if dialect == "postgres" else (DEFAULT_HINTS,)


def arms(dialect: Dialect, *, learned: bool = True) -> tuple[Arm, ...]:
    """Every arm on `dialect`, native first; without a learned order, only the native order's hint sets."""
    orders = ORDERS if learned else (NATIVE,)
    return tuple(Arm(order, h) for order in orders for h in hint_sets(dialect))


def arm_by_label(label: str, dialect: Dialect) -> Arm:
    for arm in arms(dialect):
        if arm.label == label:
            return arm
    raise ValueError(f"unknown arm {label!r} on {dialect}")


@dataclass(frozen=True)
class Proposal:
    arm: Arm
    sql: str  # the native text, or the learned order's rewrite
    settings: Settings
    predicted: float | None = None  # log(latency / native latency); None without a model
    uncertainty: float | None = None  # how much slower than `predicted` it may run (log-latency; inf: no idea)

    @property
    def label(self) -> str:
        return self.arm.label


def proposals(dialect: Dialect, native_sql: str, learned_sql: str | None) -> list[Proposal]:
    """Every arm of a statement on `dialect`, native first (without a rewrite: the native order's only)."""
    return [
        Proposal(arm, learned_sql if arm.order == "learned" and learned_sql else native_sql, arm.settings(dialect))
        for arm in arms(dialect, learned=learned_sql is not None)
    ]
