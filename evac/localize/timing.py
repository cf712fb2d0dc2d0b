"""Per-stage wall-clock timings of one frame (milliseconds)."""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator


@dataclass
class StageTimer:
    """Accumulates elapsed milliseconds per named stage."""

    stages: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the enclosed block and add it to ``name``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.stages[name] = self.stages.get(name, 0.0) + 1000.0 * (time.perf_counter() - start)

    @property
    def total_ms(self) -> float:
        """Sum over the stages."""
        return sum(self.stages.values())
