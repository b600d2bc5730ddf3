"""A short history of the vehicle's pose, to look up where the camera was when a frame was taken.

Frames arrive tens of milliseconds after their capture; the load and target geometry needs the
vehicle's position and attitude at the capture instant, interpolated between telemetry samples.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from uavdrop.model.frames import euler_to_matrix, wrap_pi
from uavdrop.state import Vec, VehicleState


class PoseHistory:
    """The vehicle's recent (t, p_I, rpy) samples, oldest first; ``span_s`` of them are kept."""

    def __init__(self, span_s: float = 1.0) -> None:
        self.span_s = span_s
        self._t: deque[float] = deque()
        self._p: deque[Vec] = deque()
        self._rpy: deque[tuple[float, float, float]] = deque()

    @property
    def newest_t(self) -> float | None:
        """Time of the newest sample [s] (None: no sample yet)."""
        return self._t[-1] if self._t else None

    def add(self, v: VehicleState) -> None:
        """Record ``v`` if it carries a newer attitude than the last sample."""
        t = v.t_attitude
        if not math.isfinite(t) or (self._t and t <= self._t[-1]):
            return
        self._t.append(t)
        self._p.append(np.asarray(v.p_I, dtype=float).copy())
        self._rpy.append(v.rpy)
        while self._t and self._t[0] < t - self.span_s:
            self._t.popleft()
            self._p.popleft()
            self._rpy.popleft()

    def shift(self, offset_I: Vec) -> None:
        """Move every held position by ``offset_I`` [m]: the position estimate jumped."""
        for k in range(len(self._p)):
            self._p[k] = self._p[k] + offset_I

    def at(self, t: float) -> tuple[Vec, Vec] | None:
        """(p_I [m], R_I_B) at ``t`` by linear interpolation; None outside the history."""
        if not self._t or t < self._t[0] - 0.05 or t > self._t[-1] + 0.1:
            return None
        times = list(self._t)
        i = bisect.bisect_left(times, t)
        if i <= 0 or i >= len(times):
            j = 0 if i <= 0 else len(times) - 1
            return self._p[j], euler_to_matrix(*self._rpy[j])
        t0, t1 = times[i - 1], times[i]
        w = (t - t0) / (t1 - t0)
        p = (1 - w) * self._p[i - 1] + w * self._p[i]
        a, b = self._rpy[i - 1], self._rpy[i]
        rpy = tuple(x + w * wrap_pi(y - x) for x, y in zip(a, b, strict=True))
        return p, euler_to_matrix(*rpy)
