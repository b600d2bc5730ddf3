"""The autopilots' input shaping (ArduCopter's AC_AttitudeControl and AC_PosControl): what a
setpoint becomes before the vehicle follows it, for the emulated autopilot and the controller's
reference model alike. One axis at a time; angles [rad], rates [rad/s], climb [m/s] up.

The desired angle pulls a *target* angle through the square-root controller (gain 1/ATC_INPUT_TC,
deceleration ATC_ACCEL_x_MAX), whose rate may change by at most that acceleration per loop and
is capped at ATC_RATE_x_MAX (0: none). A step within ``accel * input_tc^2`` (25 deg with the
defaults) moves the target like a first-order lag of ATC_INPUT_TC once its rate has ramped up;
fast reversals of large setpoints are cut short (SITL: +-25 deg every 0.25 s peaked at 18.5 deg).
"""

from __future__ import annotations

import math


def sqrt_controller(error: float, p: float, second_limit: float, dt: float) -> float:
    """ArduPilot's square-root controller: ``p * error`` near zero, ``sqrt(2 a (|e| - a/2p^2))``
    beyond ``a/p^2`` (so the output's own derivative stays within ``a``); ``a <= 0`` leaves it
    linear. The output never overshoots the error within one step ``dt`` [s]."""
    if second_limit <= 0.0:
        out = p * error
    else:
        linear = second_limit / (p * p)
        if abs(error) <= linear:
            out = p * error
        else:
            out = math.copysign(math.sqrt(2.0 * second_limit * (abs(error) - linear / 2.0)), error)
    bound = abs(error) / dt
    return -bound if out < -bound else bound if out > bound else out


def _towards(value: float, goal: float, step: float) -> float:
    """``goal`` if within ``step`` of ``value``, else ``value`` moved by ``step`` towards it."""
    if step <= 0.0:
        return goal
    return value + max(-step, min(step, goal - value))


class ShapedAxis:
    """ArduCopter's input shaping of one angle: the target it flies towards a desired angle.

    ``input_tc_s`` ATC_INPUT_TC [s], ``accel_max`` ATC_ACCEL_x_MAX [rad/s^2] (0: unlimited),
    ``rate_max`` ATC_RATE_x_MAX [rad/s] (0: unlimited); ``wrap`` takes the error the short way
    round (yaw). With ``shaping`` off (ATC_RATE_FF_ENAB 0) the target is the desired angle.
    """

    def __init__(
        self,
        input_tc_s: float,
        accel_max: float,
        rate_max: float,
        *,
        wrap: bool = False,
        shaping: bool = True,
    ) -> None:
        self._p = 1.0 / max(input_tc_s, 0.01)
        self._accel = accel_max
        self._rate_max = rate_max
        self._wrap = wrap
        self._shaping = shaping
        self.angle = 0.0
        """the target angle [rad]"""
        self.rate = 0.0
        """the target's rate [rad/s]"""

    def reset(self, angle: float, rate: float = 0.0) -> None:
        """Start the target at ``angle`` [rad] moving at ``rate`` [rad/s]."""
        self.angle, self.rate = angle, rate

    def step(self, desired: float, dt: float) -> float:
        """Advance one loop of ``dt`` [s] towards ``desired`` [rad]; the new target [rad]."""
        error = desired - self.angle
        if self._wrap:
            error = math.remainder(error, math.tau)
        if not self._shaping:
            self.rate = error / dt
            self.angle += error
            return self.angle
        rate = sqrt_controller(error, self._p, self._accel, dt)
        if self._rate_max > 0.0:
            rate = max(-self._rate_max, min(self._rate_max, rate))
        self.rate = _towards(self.rate, rate, self._accel * dt)
        self.angle += self.rate * dt
        return self.angle


class ClimbShaper:
    """AC_PosControl's vertical reference for a climb-rate setpoint: the velocity moves towards it
    with acceleration within ``accel_max`` [m/s^2] (WPNAV_ACCEL_Z) changing at ``jerk_max``
    [m/s^3] (PSC_JERK_Z), the square-root controller of gain jerk/accel in between; the
    reference height integrates it. ``accel_max`` or ``jerk_max`` 0: the velocity jumps."""

    def __init__(self, accel_max: float, jerk_max: float) -> None:
        self._accel, self._jerk = accel_max, jerk_max
        self.velocity = 0.0
        """reference climb rate [m/s]"""
        self.accel = 0.0
        """its acceleration [m/s^2]"""
        self.height = 0.0
        """reference height [m] (relative: its origin is the caller's)"""

    def reset(self, height: float, velocity: float) -> None:
        """Start at ``height`` [m] climbing at ``velocity`` [m/s], unaccelerated."""
        self.height, self.velocity, self.accel = height, velocity, 0.0

    def step(self, climb: float, dt: float) -> float:
        """Advance ``dt`` [s] towards the climb rate ``climb`` [m/s]; the reference's rate."""
        a, j = self._accel, self._jerk
        if a <= 0.0 or j <= 0.0:
            self.accel = (climb - self.velocity) / dt
            self.velocity = climb
        else:
            want = sqrt_controller(climb - self.velocity, j / a, j, dt)
            want = max(-a, min(a, want))
            self.accel = _towards(self.accel, want, j * dt)
            self.velocity += self.accel * dt
        self.height += self.velocity * dt
        return self.velocity
