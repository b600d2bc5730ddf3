"""The autopilot's roll and pitch loops as the controller models them: what a tilt setpoint
becomes (``[vehicle.ardupilot]`` / ``[vehicle.px4]``, :class:`~uavdrop.config.TiltLoopConfig`).

One axis, three states: the *target* angle, its *rate* and the vehicle's *angle* [rad, rad/s],
in whichever frame the caller steps them. Each sub-step of h [s]:

1. the square-root controller asks a rate from the error ``desired - reference`` (ArduPilot's
   ``sqrt_controller``: ``p e`` within ``a/p^2``, ``sqrt(2 a (|e| - a/2p^2))`` beyond; linear
   without an acceleration limit), capped at ``rate_max``;
2. the rate moves towards it, behind the lag ``tau_rate`` (PX4's rate loop), by at most
   ``a h`` (ArduCopter's ``ATC_ACCEL_x_MAX``);
3. with ``tau_tilt`` > 0 (ArduCopter) the rate moves the shaped target, which the vehicle
   follows behind that lag, and the reference of step 1 is the target; with ``tau_tilt`` = 0
   (PX4) the rate moves the vehicle's angle, the target is that angle, and the reference too.

It is discrete on purpose: the shaping's time scales (an acceleration limit binding within one
loop, a 20 ms lag) are far shorter than the NMPC's step, so the loop is sub-stepped at
``h <= TILT_STEP_S`` inside each step (:func:`uavdrop.model.dynamics.step_numpy`). The
limits are the firmware's, their corners rounded over 5 % of the limit
(:func:`~uavdrop.model.scalar_ops.clip`) so that the optimiser's derivatives exist everywhere.
One formula serves CasADi and NumPy through :class:`~uavdrop.model.scalar_ops.Ops` (the
square root's argument is kept positive, as CasADi's ``if_else`` evaluates both branches).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavdrop.config import TiltLoopConfig
from uavdrop.model.held_input import cell_average
from uavdrop.model.scalar_ops import FLOAT_OPS, Ops, clip

TILT_STEP_S = 0.01
"""largest sub-step of the loop [s] (the SITL traces fit to 95 % at 10 ms, 37 % at 50 ms)"""


@dataclass(frozen=True)
class TiltLoop:
    """The loop's parameters in SI units (see the module doc; 0 turns a limit or lag off)."""

    gain_ps: float
    """p: rate asked per radian of error [1/s]"""
    accel_max_radps2: float
    """a: the rate's largest change and the square-root controller's deceleration [rad/s^2]"""
    rate_max_radps: float
    """the asked rate's cap [rad/s]"""
    tau_rate_s: float
    """the rate's lag behind the asked rate [s]"""
    tau_tilt_s: float
    """the angle's lag behind the target [s]"""

    @classmethod
    def from_config(cls, c: TiltLoopConfig) -> TiltLoop:
        """The loop of one ``[vehicle.<autopilot>]`` table."""
        return cls(
            gain_ps=c.tilt_gain_ps,
            accel_max_radps2=c.tilt_accel_max_radps2,
            rate_max_radps=c.tilt_rate_max_radps,
            tau_rate_s=c.tau_tilt_rate_s,
            tau_tilt_s=c.tau_tilt_s,
        )

    def target_at_rest(self, angle: float, rate: float) -> float:
        """The target [rad] that explains a vehicle at ``angle`` [rad] turning at ``rate``
        [rad/s]: ``angle + tau_tilt rate`` (the lag's own equation)."""
        return angle + self.tau_tilt_s * rate


def asked_rate(error: Any, loop: TiltLoop, ops: Ops) -> Any:
    """Step 1 of the module doc: the rate [rad/s] the loop asks for an angle error [rad]."""
    p, a = loop.gain_ps, loop.accel_max_radps2
    if a > 0.0:
        linear = a / (p * p)
        magnitude = ops.fabs(error)
        curved = ops.sign(error) * ops.sqrt(
            2.0 * a * ops.fmax(magnitude - linear / 2.0, linear / 2.0)
        )
        rate = ops.if_else(magnitude <= linear, p * error, curved)
    else:
        rate = p * error
    if loop.rate_max_radps > 0.0:
        rate = clip(rate, loop.rate_max_radps, ops)
    return rate


def substep(
    target: Any, rate: Any, angle: Any, desired: Any, *, loop: TiltLoop, h: float, ops: Ops
) -> tuple[Any, Any, Any]:
    """One sub-step of ``h`` [s] towards ``desired`` [rad]: the new (target, rate, angle)."""
    reference = target if loop.tau_tilt_s > 0.0 else angle
    change = asked_rate(desired - reference, loop, ops) - rate
    if loop.tau_rate_s > 0.0:
        change = change * (1.0 - math.exp(-h / loop.tau_rate_s))
    if loop.accel_max_radps2 > 0.0:
        change = clip(change, loop.accel_max_radps2 * h, ops)
    # the target moves at the new rate, as the firmware steps it (semi-implicit Euler; the
    # saturated reversals of the SITL traces depend on it); the angle follows the target's
    # and the rate's mean across the sub-step
    new_rate = rate + change
    if loop.tau_tilt_s > 0.0:
        new_target = target + new_rate * h
        pull = 0.5 * (target + new_target) - angle
        angle = angle + pull * (1.0 - math.exp(-h / loop.tau_tilt_s))
        target = new_target
    else:
        angle = angle + 0.5 * (rate + new_rate) * h
        target = angle
    return target, new_rate, angle


def substeps(dt: float) -> tuple[int, float]:
    """The even number of sub-steps M of at most ``TILT_STEP_S`` that span ``dt`` [s], and
    their length h = dt/M [s] (even: the RK4 step around it reads the loop at dt/2)."""
    m = 2 * max(1, math.ceil(dt / (2.0 * TILT_STEP_S)))
    return m, dt / m


def response(
    t_u: NDArray[np.float64],
    u: NDArray[np.float64],
    t_y: NDArray[np.float64],
    y0: float,
    *,
    loop: TiltLoop,
    gain: float,
    delay_s: float,
) -> NDArray[np.float64]:
    """The loop's angle [rad] at the times ``t_y`` [s] for setpoints ``u`` [rad] held from
    their ticks ``t_u`` [s], scaled by ``gain`` (K) and delayed by ``delay_s`` [s]; from rest
    at ``y0`` [rad] at ``t_y[0]``, sub-stepped at ``TILT_STEP_S`` on the setpoint averaged over each
    sub-step (:func:`~uavdrop.model.held_input.cell_average`)."""
    n = max(1, math.ceil((float(t_y[-1]) - float(t_y[0])) / TILT_STEP_S))
    h = (float(t_y[-1]) - float(t_y[0])) / n if t_y[-1] > t_y[0] else TILT_STEP_S
    t_g = float(t_y[0]) + h * np.arange(n + 1)
    desired = gain * cell_average(t_u, u, delay_s, t_g)
    target, rate, angle = y0, 0.0, y0
    out = np.empty(n + 1)
    out[0] = angle
    for i in range(n):
        target, rate, angle = substep(
            target, rate, angle, float(desired[i]), loop=loop, h=h, ops=FLOAT_OPS
        )
        out[i + 1] = angle
    return np.interp(t_y, t_g, out)
