"""A short history of time-stamped vectors, interpolated linearly (the SITL coupling's states)."""

from __future__ import annotations

import bisect
import math

from uavdrop.state import Vec

HISTORY_S = 2.0
"""how much history a track keeps [s]"""


class TimedTrack:
    """Time-stamped samples of one vector, interpolated linearly; ``angles``: each sample is
    unwrapped to within pi of the one before, so yaw interpolates across +-pi."""

    def __init__(self, *, angles: bool = False) -> None:
        self.angles = angles
        self.t: list[float] = []
        self.values: list[Vec] = []

    def add(self, t: float, value: Vec) -> None:
        """Add ``value`` at time ``t`` [s]; a stamp not newer than the newest adds nothing."""
        if self.t and t <= self.t[-1]:
            return
        if self.angles and self.values:
            prev = self.values[-1]
            value = prev + (value - prev + math.pi) % (2 * math.pi) - math.pi
        self.t.append(t)
        self.values.append(value)
        while self.t[-1] - self.t[0] > HISTORY_S:
            del self.t[0], self.values[0]

    def at(self, t: float) -> tuple[Vec, float] | None:
        """The value at ``t`` and how far past the newest sample ``t`` lies [s] (0 inside)."""
        if not self.t:
            return None
        i = bisect.bisect_right(self.t, t)
        if i == 0:
            return self.values[0], 0.0
        if i == len(self.t):
            return self.values[-1], t - self.t[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        w = (t - t0) / (t1 - t0)
        return (1 - w) * self.values[i - 1] + w * self.values[i], 0.0

    @property
    def newest_t(self) -> float:
        """Stamp of the newest sample [s] (-inf when empty)."""
        return self.t[-1] if self.t else -math.inf
