"""How far the autopilot's position estimate strays from its own velocity: the estimate's
inconsistency, which the release cannot see otherwise.

The release geometry (Eq. 17-18) uses the autopilot's velocity for the load's and the target's
positions geo-referenced with its position. An estimate whose position moves otherwise than its
velocity says (a filter correcting its position in steps: PX4 SIH's EKF2 in SITL, 0.2-0.3 m over
1 s at the median, against ArduCopter's 0.02 m; docs/sitl.md) errs in both by that much, and
a release on it misses by as much (0.68 m, measured). Over the last WINDOW_S of positions, the
residual is |Delta p - integral of v dt|, horizontal, by the trapezoidal rule over the samples.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from uavdrop.state import Vec

WINDOW_S = 1.0
"""span the residual is measured over [s]"""
MAX_GAP_S = 0.25
"""a silence longer than this between two positions starts the window anew [s]"""


class NavConsistency:
    """The position estimate's residual against its own velocity over WINDOW_S [m]."""

    def __init__(self) -> None:
        # (t, p_xy, v_xy, integral of v_xy from the window's first sample to t)
        self._samples: collections.deque[tuple[float, Vec, Vec, Vec]] = collections.deque()

    def add(self, t: float, p_I: Vec, v_I: Vec) -> float:
        """Take the estimate's position [m] and velocity [m/s] in I stamped ``t`` [s]; the
        residual over the last WINDOW_S [m] (0 until a whole window has been seen)."""
        p, v = np.asarray(p_I, dtype=float)[:2], np.asarray(v_I, dtype=float)[:2]
        if not (math.isfinite(t) and np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return 0.0
        if self._samples and t <= self._samples[-1][0]:
            return self.residual()
        if self._samples and t - self._samples[-1][0] > MAX_GAP_S:
            self._samples.clear()
        if not self._samples:
            self._samples.append((t, p, v, np.zeros(2)))
            return 0.0
        t_last, _, v_last, integral = self._samples[-1]
        self._samples.append((t, p, v, integral + 0.5 * (v + v_last) * (t - t_last)))
        while len(self._samples) > 2 and t - self._samples[1][0] >= WINDOW_S:
            self._samples.popleft()
        return self.residual()

    def residual(self) -> float:
        """The newest residual [m] (0 before a whole window)."""
        if len(self._samples) < 2:
            return 0.0
        t0, p0, _, i0 = self._samples[0]
        t1, p1, _, i1 = self._samples[-1]
        if t1 - t0 < WINDOW_S:
            return 0.0
        return float(np.hypot(*((p1 - p0) - (i1 - i0))))
