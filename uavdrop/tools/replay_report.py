"""What ``uavdrop replay`` reports: per stage and quantity, how far the replayed stage's output
lies from what the flight logged, and what could not be replayed."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Difference:
    """How far the replayed values of one quantity lie from the recorded ones."""

    stage: str
    """perception, prediction, release or load_ukf"""
    quantity: str
    """what is compared"""
    unit: str
    """unit of ``rms`` and ``max``"""
    samples: int
    """values compared"""
    rms: float
    """root mean square of the differences (vector norms for vectors)"""
    max: float
    """largest difference"""


@dataclass
class ReplayReport:
    """The differences per quantity, and what could not be replayed and why."""

    differences: list[Difference] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """one line per stage skipped or partly replayed"""
    facts: dict[str, Any] = field(default_factory=dict)
    """other figures (firing times, counts)"""

    def add(self, stage: str, quantity: str, unit: str, diffs: list[float]) -> None:
        """Summarise the differences ``diffs`` of one quantity."""
        values = np.asarray([d for d in diffs if math.isfinite(d)], dtype=float)
        if values.size == 0:
            return
        self.differences.append(
            Difference(
                stage=stage,
                quantity=quantity,
                unit=unit,
                samples=int(values.size),
                rms=float(np.sqrt(np.mean(values**2))),
                max=float(np.max(np.abs(values))),
            )
        )

    def get(self, stage: str, quantity: str) -> Difference | None:
        """The difference of ``quantity`` in ``stage``, None when it was not compared."""
        return next(
            (d for d in self.differences if d.stage == stage and d.quantity == quantity), None
        )

    def as_dict(self) -> dict[str, Any]:
        """The JSON object of ``uavdrop replay --json``."""
        return {
            "differences": [asdict(d) for d in self.differences],
            "notes": list(self.notes),
            **self.facts,
        }

    def lines(self) -> list[str]:
        """The human-readable table."""
        out = [f"{'stage':<10} {'quantity':<28} {'samples':>7} {'rms':>12} {'max':>12}  unit"]
        for d in self.differences:
            out.append(
                f"{d.stage:<10} {d.quantity:<28} {d.samples:>7} {d.rms:>12.4g} {d.max:>12.4g}"
                f"  {d.unit}"
            )
        out += [f"{k}: {v}" for k, v in self.facts.items()]
        out += [f"note: {n}" for n in self.notes]
        return out
