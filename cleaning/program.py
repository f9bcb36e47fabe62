"""`Program`: an ordered, printable, JSON-serialisable list of transformations.

Programs are immutable so that search nodes can share prefixes safely.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pandas as pd

from rlqopt.cleaning.errors import SpecError
from rlqopt.cleaning.transformations import Transformation


@dataclass(frozen=True)
class Program:
    steps: tuple[Transformation, ...] = ()

    def then(self, step: Transformation) -> Program:
        return Program((*self.steps, step))

    def __add__(self, other: Program) -> Program:
        return Program(self.steps + other.steps)

    def __len__(self) -> int:
        return len(self.steps)

    def __iter__(self) -> Iterator[Transformation]:
        return iter(self.steps)

    def __str__(self) -> str:
        if not self.steps:
            return "NOOP"
        return "\n".join(f"{i:>3}. {step.describe()}" for i, step in enumerate(self.steps, 1))

    def to_json(self) -> str:
        return json.dumps({"steps": [s.to_dict() for s in self.steps]}, ensure_ascii=False)

    @staticmethod
    def from_json(text: str | dict[str, Any]) -> Program:
        data = json.loads(text) if isinstance(text, str) else text
        if not isinstance(data, dict) or not isinstance(data.get("steps"), list):
            raise SpecError("program", "expected an object with a 'steps' list")
        steps = []
        for i, raw in enumerate(data["steps"]):
            try:
                steps.append(Transformation.from_dict(raw))
            except (TypeError, SpecError) as exc:
                raise SpecError(f"program.steps[{i}]", str(exc)) from None
        return Program(tuple(steps))

    def apply(self, df: pd.DataFrame) -> pd.DataFrame:
        """The in-memory pandas executor: each step in order, exactly as written (no fusion)."""
        for step in self.steps:
            df = step.apply(df)
        return df
