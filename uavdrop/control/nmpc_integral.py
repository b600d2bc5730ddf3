"""Integral action for the NMPC: the load's steady horizontal lag behind its reference, removed.

The model of Eq. 7-8 knows no drag, wind on the vehicle or thrust-gain error, so following a
target at a steady 1.5 m/s the NMPC settles with the load about 0.15 m behind it: the position
cost of Eq. 15 then balances the extra tilt that the unmodelled force needs. That lag is as
large as the release radius d, so Eq. 18 waits for noise to carry the landing point inside d.

This is the classic remedy (offset-free tracking by integral action on the output): the
horizontal error of the load against the NMPC's reference at the first stage, ``p_L - p_ref``
(in I), is integrated into a bias b,

    b_dot = k_i (p_L - p_ref),   |b| <= b_max,

and the whole reference horizon is shifted by -b, so a load that lags is asked to lead by b
until it sits on the reference, where b stops changing. It integrates only while the load is
within ``integral_band_m`` of the reference and the approach reference has closed in (its
offset from the target below ``integral_settle_m``), and holds b otherwise: an approach, a
catch-up or a gust is the approach reference's business. Integrating the NMPC's lag behind a
reference that still closes in winds b up: b then drives the load past the target, and the
brake swings it. b is a difference of positions, so a jump of the position estimate (which
moves load and target alike) leaves it unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from uavdrop.config import Config
from uavdrop.control.limits import limit_norm
from uavdrop.state import Vec


class TrackingIntegral:
    """b of the module doc; settings from ``[nmpc] integral_*`` (a gain of 0 turns it off)."""

    def __init__(self, cfg: Config) -> None:
        n = cfg.nmpc
        self.gain_ps = n.integral_gain_ps
        self.limit_m = n.integral_limit_m
        self.band_m = n.integral_band_m
        self.settle_m = n.integral_settle_m
        self._b = np.zeros(2)
        self._t: float | None = None

    @property
    def bias(self) -> Vec:
        """The current bias b, horizontal, in I [m] (a copy)."""
        return self._b.copy()

    def reset(self) -> None:
        """Forget b (a new track: the lag to learn may differ)."""
        self._b = np.zeros(2)
        self._t = None

    def update(self, t: float, p_L_I: Vec, p_ref_I: Vec, approach_offset_m: float) -> Vec:
        """Integrate the load's error ``p_L_I - p_ref_I`` (their horizontal parts, I [m]) from
        the previous call to ``t`` [s], while the approach reference is ``approach_offset_m``
        [m] off the target; returns b [m], to subtract from the reference."""
        error = np.asarray(p_L_I, dtype=float)[:2] - np.asarray(p_ref_I, dtype=float)[:2]
        dt = 0.0 if self._t is None else t - self._t
        self._t = t
        settled = approach_offset_m < self.settle_m
        if settled and math.hypot(*error) <= self.band_m and dt > 0.0:  # False if not finite
            self._b = limit_norm(self._b + (self.gain_ps * dt) * error, self.limit_m)
        return self._b.copy()
