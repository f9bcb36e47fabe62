"""Exploration schedules: epsilon as a pure function of the step count."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class LinearSchedule:
    """Epsilon falls linearly from ``start`` to ``end`` over ``duration`` steps, then stays at ``end``."""

    start: float = 1.0
    end: float = 0.05
    duration: int = 1000

    def __post_init__(self) -> None:
        for name in ("start", "end"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"LinearSchedule.{name} must lie in [0, 1], got {value}")
        if self.duration < 1:
            raise ValueError(f"LinearSchedule.duration must be >= 1, got {self.duration}")

    def __call__(self, step: int) -> float:
        fraction = min(max(step, 0) / self.duration, 1.0)
        return self.start + fraction * (self.end - self.start)


@dataclass(frozen=True)
class ExponentialSchedule:
    """Epsilon decays by ``decay`` per step from ``start`` and never goes below ``end``."""

    start: float = 1.0
    end: float = 0.05
    decay: float = 0.995

    def __post_init__(self) -> None:
        if not 0.0 <= self.end <= self.start <= 1.0:
            raise ValueError(f"ExponentialSchedule needs 0 <= end <= start <= 1, got {self.end}, {self.start}")
        if not 0.0 < self.decay <= 1.0:
            raise ValueError(f"ExponentialSchedule.decay must lie in (0, 1], got {self.decay}")

    def __call__(self, step: int) -> float:
        return max(self.end, self.start * math.exp(max(step, 0) * math.log(self.decay)))
