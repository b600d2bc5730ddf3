"""Integral action for the NMPC: the load's steady horizontal offset from the target, removed.

The model of Eq. 7-8 knows no drag, wind on the vehicle or thrust-gain error, so following a
target at a steady 1.5 m/s the NMPC settles with the load about 0.15 m behind it: the position
cost of Eq. 15 then balances the extra tilt that the unmodelled force needs. That lag is as
large as the release radius d, so Eq. 18 waits for noise to carry the landing point inside d.

This is the classic remedy (offset-free tracking by integral action on the output): the
horizontal error of the load against the target predicted at the first stage, ``p_L - p_T``
(in I), is integrated into a bias b, and the whole reference horizon is shifted by -b, so a load
that lags is asked to lead by b until it sits on the target, where b stops changing.

The offsets to learn live in two frames, so b has two parts, b = b_I + b_P:

- b_I stays fixed in the inertial frame I: the wind's push on the vehicle and load;
- b_P turns with the target's path: the drag of the ground speed (along the path) and, in a
  turn, the centripetal force the NMPC balances against its tilt cost (across it, outside the
  curve). It is integrated in the path frame P (x along the target's horizontal velocity, y to
  its left, the ENU yaw psi_T of that velocity) and rotated with psi_T into I, which is the same
  as rotating its I components by the heading change between two calls.

Each integrates its share of the error, ``[nmpc] integral_path_share`` = s of the gain k_i,

    d/dt b_I = (1 - s) k_i (p_L - p_T),    d/dt b_P|_P = s k_i (p_L - p_T)|_P,    |b| <= b_max

(b_P's derivative taken in P). On a straight path the two act as one integrator of gain k_i. In
a steady turn at rate omega an I-frame integrator alone cannot hold an offset that turns with the
target: to turn b it must keep integrating, so the load settles omega |b| / k_i off the target
(0.13 m at 1.8 m/s and 15 deg/s: with the approach reference's own steady offset outside the
curve, 0.25 m), while b_P holds it with no error. Where the target is slower than
``MIN_HEADING_SPEED_MPS`` its heading is noise, and b_P holds its direction in I.

The error is taken against the target, not against the approach reference (the target plus the
approach offset e): in a turn the predicted target's acceleration falls short of the true
centripetal one (the Bezier fit smooths it), and e settles ~0.1 m outside the curve; integrated
against the reference, that offset would stay. It integrates only while the load is within
``integral_band_m`` of the target and the approach reference has closed in (|e| below
``integral_settle_m``), and holds b otherwise: an approach, a catch-up or a gust is the
approach reference's business. Integrating the NMPC's lag behind a reference that still closes
in winds b up: b then drives the load past the target, and the brake swings it. b is a
difference of positions, so a jump of the position estimate (which moves load and target
alike) leaves it unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from uavdrop.config import Config
from uavdrop.model.frames import rot_z, wrap_pi
from uavdrop.state import Vec

MIN_HEADING_SPEED_MPS = 0.3
"""below this horizontal target speed [m/s] its heading is not trusted: b_P turns no further"""


def _turned(v: Vec, angle_rad: float) -> Vec:
    """The horizontal vector ``v`` (2,) turned by ``angle_rad`` [rad] about I's up axis."""
    turned: Vec = rot_z(angle_rad)[:2, :2] @ v
    return turned


class TrackingIntegral:
    """b = b_I + b_P of the module doc; settings from ``[nmpc] integral_*`` (a gain of 0 turns
    it off; a path share of 0 leaves b_P at zero, the integrator of I alone)."""

    def __init__(self, cfg: Config) -> None:
        n = cfg.nmpc
        self.gain_ps = n.integral_gain_ps
        self.path_share = n.integral_path_share
        self.limit_m = n.integral_limit_m
        self.band_m = n.integral_band_m
        self.settle_m = n.integral_settle_m
        self._b_I = np.zeros(2)
        self._b_P = np.zeros(2)
        """b_P's components in I [m] (turned with the target's heading at each call)"""
        self._heading: float | None = None
        """the target's heading psi_T at the previous call with a trusted one [rad, ENU]"""
        self._t: float | None = None

    @property
    def bias(self) -> Vec:
        """The current bias b = b_I + b_P, horizontal, in I [m] (a copy)."""
        b: Vec = self._b_I + self._b_P
        return b

    @property
    def path_bias(self) -> Vec:
        """b_P in the path frame of the last trusted heading: along, left of the target's
        velocity [m] (in I while no heading was ever trusted)."""
        return _turned(self._b_P, -(self._heading or 0.0))

    def reset(self) -> None:
        """Forget b (a new track: the offset to learn may differ)."""
        self._b_I = np.zeros(2)
        self._b_P = np.zeros(2)
        self._heading = None
        self._t = None

    def update(
        self,
        t: float,
        p_L_I: Vec,
        p_T_I: Vec,
        approach_offset_m: float,
        v_T_I: Vec | None = None,
    ) -> Vec:
        """Integrate the load's error ``p_L_I - p_T_I`` (their horizontal parts, I [m]) from the
        previous call to ``t`` [s], while the approach reference is ``approach_offset_m`` [m] off
        the target, after turning b_P with the heading of the target's velocity ``v_T_I`` (I
        [m/s]; None or slow: no turn); returns b [m], to subtract from the reference."""
        if v_T_I is not None:
            vx, vy = float(v_T_I[0]), float(v_T_I[1])
            if math.hypot(vx, vy) >= MIN_HEADING_SPEED_MPS:  # False if not finite
                heading = math.atan2(vy, vx)
                if self._heading is not None:
                    self._b_P = _turned(self._b_P, wrap_pi(heading - self._heading))
                self._heading = heading
        error = np.asarray(p_L_I, dtype=float)[:2] - np.asarray(p_T_I, dtype=float)[:2]
        dt = 0.0 if self._t is None else t - self._t
        self._t = t
        settled = approach_offset_m < self.settle_m
        if settled and math.hypot(*error) <= self.band_m and dt > 0.0:  # False if not finite
            step = (self.gain_ps * dt) * error
            b_I = self._b_I + (1.0 - self.path_share) * step
            b_P = self._b_P + self.path_share * step
            norm = math.hypot(*(b_I + b_P))
            scale = self.limit_m / norm if norm > self.limit_m else 1.0
            self._b_I, self._b_P = b_I * scale, b_P * scale
        return self.bias
