"""The emulated autopilots' inner loops, one axis at a time: what they make of a setpoint.

Pure state machines stepped by the emulators (:mod:`uavdrop.sim.autopilot`, :mod:`uavdrop.sim.px4`)
and replayed open loop against the SITL recordings (``tests/test_autopilot_fidelity.py``,
``uavdrop bench autopilot``). Angles in rad, rates in rad/s, in whichever frame the caller steps
them (each axis is independent); climb in m/s, up positive.

- **ArduCopter** (AC_AttitudeControl, rate feed-forward on): the setpoint is the *desired* angle;
  a *target* angle moves towards it at a rate from the square-root controller (gain
  1/ATC_INPUT_TC, deceleration ATC_ACCEL_x_MAX), whose change per loop is limited by the same
  acceleration, the rate capped at ATC_RATE_x_MAX (0: none), at SCHED_LOOP_RATE. The vehicle
  follows the target behind a lag (:class:`~uavdrop.model.shaping.ShapedAxis` then
  :class:`Lag1` or :class:`Lag2`); the climb's shaping is
  :class:`~uavdrop.model.shaping.ClimbShaper`.
- **PX4** (mc_att_control): a P controller on the angle error whose rate is capped at
  MC_xRATE_MAX, followed by the rate loop's lag (:class:`Px4Axis`).
"""

from __future__ import annotations

import math

from uavdrop.config import SimAutopilotConfig, SimPx4Config
from uavdrop.model.shaping import ClimbShaper, ShapedAxis

Rpy = tuple[float, float, float]


class Lag1:
    """A first-order lag of time constant ``tau_s`` [s] (exact discretisation)."""

    def __init__(self, tau_s: float) -> None:
        self._tau = tau_s
        self._alphas: dict[float, float] = {}
        self.value = 0.0
        """the output"""
        self.rate = 0.0
        """the output's rate over the last step [1/s]"""

    def reset(self, value: float) -> None:
        """Rest at ``value``."""
        self.value, self.rate = value, 0.0

    def step(self, goal: float, dt: float) -> float:
        """Advance ``dt`` [s] towards ``goal``; the new output."""
        alpha = self._alphas.get(dt)
        if alpha is None:
            alpha = self._alphas[dt] = 1.0 - math.exp(-dt / self._tau)
        change = (goal - self.value) * alpha
        self.value += change
        self.rate = change / dt
        return self.value


class Lag2:
    """A second-order lag (natural frequency ``wn`` [rad/s], damping ``zeta`` [-]), semi-implicit
    Euler; ``wrap`` follows the goal the short way round (yaw)."""

    def __init__(self, wn: float, zeta: float, *, wrap: bool = False) -> None:
        self._wn, self._zeta, self._wrap = wn, zeta, wrap
        self.value = 0.0
        """the output"""
        self.rate = 0.0
        """its rate [1/s]"""

    def reset(self, value: float) -> None:
        """Rest at ``value``."""
        self.value, self.rate = value, 0.0

    def step(self, goal: float, dt: float) -> float:
        """Advance ``dt`` [s] towards ``goal``; the new output."""
        error = goal - self.value
        if self._wrap:
            error = math.remainder(error, math.tau)
        wn = self._wn
        self.rate += (wn * wn * error - 2.0 * self._zeta * wn * self.rate) * dt
        self.value += self.rate * dt
        if self._wrap:
            self.value = math.remainder(self.value, math.tau)
        return self.value


class Px4Axis:
    """PX4's attitude P controller on one axis (gain ``p`` [1/s], rate capped at ``rate_max``
    [rad/s]) and its rate loop as a first-order lag ``tau_rate_s`` [s]; ``wrap`` for yaw."""

    def __init__(self, p: float, rate_max: float, tau_rate_s: float, *, wrap: bool = False) -> None:
        self._p, self._rate_max, self._wrap = p, rate_max, wrap
        self._rate = Lag1(tau_rate_s)
        self.angle = 0.0
        """the vehicle's angle [rad]"""

    @property
    def rate(self) -> float:
        """The vehicle's rate [rad/s]."""
        return self._rate.value

    def reset(self, angle: float) -> None:
        """Rest at ``angle`` [rad]."""
        self.angle = angle
        self._rate.reset(0.0)

    def step(self, desired: float, dt: float) -> float:
        """Advance ``dt`` [s] towards ``desired`` [rad]; the new angle [rad]."""
        error = desired - self.angle
        if self._wrap:
            error = math.remainder(error, math.tau)
        rate = max(-self._rate_max, min(self._rate_max, self._p * error))
        self.angle += self._rate.step(rate, dt) * dt
        if self._wrap:
            self.angle = math.remainder(self.angle, math.tau)
        return self.angle


class ArduAttitude:
    """ArduCopter's three attitude axes: the shaped targets at ``loop_rate_hz``, roll and pitch
    following them behind :class:`Lag1` (``tau_tilt_s``), yaw behind :class:`Lag2`.

    Each Euler axis is shaped on its own (AC_AttitudeControl shapes body axes; the two agree for
    one axis at a time and to first order in the tilt otherwise).
    """

    def __init__(self, ap: SimAutopilotConfig) -> None:
        shaping = ap.rate_ff_enab
        rate_rp = math.radians(ap.rate_rp_max_dps)
        self._loop_dt = 1.0 / ap.loop_rate_hz
        self._targets = (
            ShapedAxis(ap.input_tc_s, math.radians(ap.accel_r_max_dps2), rate_rp, shaping=shaping),
            ShapedAxis(ap.input_tc_s, math.radians(ap.accel_p_max_dps2), rate_rp, shaping=shaping),
            ShapedAxis(
                ap.input_tc_s,
                math.radians(ap.accel_y_max_dps2),
                math.radians(ap.yaw_rate_max_dps),
                wrap=True,
                shaping=shaping,
            ),
        )
        self._roll, self._pitch = Lag1(ap.tau_tilt_s), Lag1(ap.tau_tilt_s)
        self._yaw = Lag2(ap.yaw_wn_rps, ap.yaw_zeta, wrap=True)

    @property
    def target(self) -> Rpy:
        """The shaped target roll, pitch, yaw [rad] (ATTITUDE_TARGET)."""
        r, p, y = self._targets
        return r.angle, p.angle, y.angle

    @property
    def rpy(self) -> Rpy:
        """The vehicle's roll, pitch, yaw [rad]."""
        return self._roll.value, self._pitch.value, self._yaw.value

    @property
    def rates(self) -> Rpy:
        """The vehicle's Euler rates [rad/s]."""
        return self._roll.rate, self._pitch.rate, self._yaw.rate

    def reset(self, rpy: Rpy) -> None:
        """Rest at ``rpy`` [rad], targets there too."""
        for target, angle in zip(self._targets, rpy, strict=True):
            target.reset(angle)
        self._roll.reset(rpy[0])
        self._pitch.reset(rpy[1])
        self._yaw.reset(rpy[2])

    def step(self, desired: Rpy, dt: float) -> Rpy:
        """Advance ``dt`` [s] towards the ``desired`` roll, pitch, yaw [rad]; the new attitude."""
        loops = max(1, round(dt / self._loop_dt))
        h = dt / loops
        for _ in range(loops):
            for target, angle in zip(self._targets, desired, strict=True):
                target.step(angle, h)
            r, p, y = self.target
            self._roll.step(r, h)
            self._pitch.step(p, h)
            self._yaw.step(y, h)
        return self.rpy


class Px4Attitude:
    """PX4's three attitude axes, each a :class:`Px4Axis`."""

    def __init__(self, px4: SimPx4Config) -> None:
        rate = math.radians(px4.rate_max_dps)
        self._axes = (
            Px4Axis(px4.roll_p, rate, px4.tau_rate_s),
            Px4Axis(px4.roll_p, rate, px4.tau_rate_s),
            Px4Axis(px4.yaw_p, math.radians(px4.yaw_rate_max_dps), px4.tau_yaw_rate_s, wrap=True),
        )

    @property
    def rpy(self) -> Rpy:
        """The vehicle's roll, pitch, yaw [rad]."""
        r, p, y = self._axes
        return r.angle, p.angle, y.angle

    @property
    def rates(self) -> Rpy:
        """The vehicle's Euler rates [rad/s]."""
        r, p, y = self._axes
        return r.rate, p.rate, y.rate

    def reset(self, rpy: Rpy) -> None:
        """Rest at ``rpy`` [rad]."""
        for axis, angle in zip(self._axes, rpy, strict=True):
            axis.reset(angle)

    def step(self, desired: Rpy, dt: float) -> Rpy:
        """Advance ``dt`` [s] towards the ``desired`` roll, pitch, yaw [rad]; the new attitude."""
        for axis, angle in zip(self._axes, desired, strict=True):
            axis.step(angle, dt)
        return self.rpy


class ArduClimb:
    """ArduCopter's vertical-speed loop for a climb-rate setpoint (GUIDED, SET_ATTITUDE_TARGET
    thrust): the shaped reference (:class:`~uavdrop.model.shaping.ClimbShaper`), PSC_POSZ_P on
    the reference height, ``vel_z_p`` on the climb-rate error with the reference's acceleration
    fed forward, that acceleration behind a ``thrust_tau_s`` lag, and a hover-thrust integrator
    (so a load's weight is learnt). Heights [m] and rates [m/s] up positive."""

    def __init__(self, ap: SimAutopilotConfig) -> None:
        self._shaper = ClimbShaper(ap.accel_z_mps2, ap.jerk_z_mps3)
        self._pos_p, self._vel_p = ap.pos_z_p, ap.vel_z_p
        self._learn = ap.vel_z_p * ap.vel_z_p / 4.0  # critically damped with vel_z_p
        self._lag = Lag1(ap.thrust_tau_s)
        self.hover = 0.0
        """learnt specific hover thrust [m/s^2]"""

    @property
    def velocity_ref(self) -> float:
        """The shaped climb-rate reference [m/s]."""
        return self._shaper.velocity

    def reset(self, height: float, climb: float, hover: float) -> None:
        """Start at ``height`` [m] climbing at ``climb`` [m/s], hover thrust ``hover`` [m/s^2]."""
        self._shaper.reset(height, climb)
        self._lag.reset(0.0)
        self.hover = hover

    def step(self, climb: float, height: float, velocity: float, dt: float) -> float:
        """Advance ``dt`` [s] towards the climb rate ``climb`` [m/s] with the vehicle at ``height``
        [m] climbing at ``velocity`` [m/s]; the specific vertical thrust to fly [m/s^2]."""
        shaper = self._shaper
        shaper.step(climb, dt)
        error = shaper.velocity + self._pos_p * (shaper.height - height) - velocity
        self.hover += self._learn * error * dt
        return self.hover + self._lag.step(shaper.accel + self._vel_p * error, dt)
