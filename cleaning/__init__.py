"""AlphaClean: search for a short cleaning program that maximises a quality function, then compile it to SQL.

The pieces, in the order data flows through them: `quality` (what clean
means), `templates` (which fixes are allowed), `search` (best-first, block by
block, with static/dynamic/learned pruning), `program` (the result, printable
and JSON-serialisable, with the in-memory pandas executor), `optimise`
(inline data-dependent literals) and `compile` (fused SQL for PostgreSQL and
DuckDB). `spec` reads YAML/JSON specs and `run` ties it all to a connector.
"""

from rlqopt.cleaning.compile import compile_sql, compile_unfused
from rlqopt.cleaning.errors import CleaningError, CompileError, SpecError
from rlqopt.cleaning.optimise import optimise
from rlqopt.cleaning.program import Program
from rlqopt.cleaning.quality.base import QualityFunction
from rlqopt.cleaning.run import CleaningOutcome, clean_table
from rlqopt.cleaning.search import SearchConfig, SearchProgress, SearchResult, search
from rlqopt.cleaning.spec import CleaningSpec, load_spec, parse_spec
from rlqopt.cleaning.templates import Template
from rlqopt.cleaning.transformations import Transformation

__all__ = [
    "CleaningError",
    "CleaningOutcome",
    "CleaningSpec",
    "CompileError",
    "Program",
    "QualityFunction",
    "SearchConfig",
    "SearchProgress",
    "SearchResult",
    "SpecError",
    "Template",
    "Transformation",
    "clean_table",
    "compile_sql",
    "compile_unfused",
    "load_spec",
    "optimise",
    "parse_spec",
    "search",
]
