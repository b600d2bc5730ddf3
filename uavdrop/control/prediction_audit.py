"""How well the target predictions have come true: a release interlock.

Eq. 18 trusts the Bézier prediction over the fall (~0.9 s). A prediction made that long ago and
evaluated now, against where the target is now, shows the error such a prediction had on the
target's recent motion: small while the driver holds the stick, large through a turn or a change
of speed. The release waits while it is large (``[release] max_realised_error_m``): a target that
was not predictable over the last fall time is not trusted over the next.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from uavdrop.state import TargetPrediction


class PredictionAudit:
    """The target predictions of the last ``span_s`` seconds, one per newest sample."""

    def __init__(self, span_s: float = 3.0) -> None:
        self.span_s = span_s
        self._held: deque[TargetPrediction] = deque()

    def add(self, prediction: TargetPrediction) -> None:
        """Keep ``prediction`` (ignored when not newer than the newest held)."""
        if self._held and prediction.t <= self._held[-1].t:
            return
        self._held.append(prediction)
        while self._held and self._held[0].t < prediction.t - self.span_s:
            self._held.popleft()

    def reset(self) -> None:
        """Forget every held prediction (a new track)."""
        self._held.clear()

    def realised_error(self, current: TargetPrediction, lookback_s: float) -> float | None:
        """Horizontal distance [m] between where the newest prediction made at least
        ``lookback_s`` before ``current`` put the target at ``current.t`` and where ``current``
        has it then (its fit at its newest sample); None when no held prediction is that old and
        still reaches ``current.t``."""
        cutoff = current.t - lookback_s
        for old in reversed(self._held):
            if old.t <= cutoff:
                if float(old.times[-1]) < current.t:
                    return None
                then = old.at(current.t)[0]
                return float(np.hypot(*(then[:2] - current.p_T_I[0, :2])))
        return None
