"""Cascaded PID baseline holding the load over the target, like an autopilot's position loop.

It produces the same setpoints as the NMPC (roll, pitch, yaw in ENU/FLU [rad], climb rate [m/s])
so the two can be swapped with ``[control] kind``. Horizontally: the load's position error over
the target (plus the target's velocity as feed-forward) gives a vehicle velocity command; a PI
loop on the vehicle's velocity, plus a damping term on the load's velocity relative to the
vehicle, gives a horizontal acceleration in I, which is turned into roll and pitch by inverting
the thrust direction of Eq. 7 at the current yaw. Vertically: a P loop keeps the load ``z_des``
above the target's box top. Yaw is held at ``psi_des``. Frames: ENU inertial I, body FLU.

Why the swing term matters: feeding back the load's position, one horizontal axis of the
linearised loop (vehicle double integrator, pendulum of frequency w, no attitude lag, no reaction
of the load on the vehicle) has the characteristic polynomial
s^4 + (kv + kd) s^3 + w^2 s^2 + kv w^2 s + kv kp w^2, which Routh's criterion makes stable only if
kd > 0 and kv kd w^2 > (kv + kd)^2 kp; with kd = 0 the pendulum mode is left undamped. The
defaults in config.toml were placed with the attitude lag included (slowest pole ~ -0.9 1/s,
damping ~ 0.5).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import constants

from uavdrop.config import Config
from uavdrop.control.limits import limit_norm
from uavdrop.state import LoadEstimate, Setpoint, TargetPrediction, TargetTrack, Vec, VehicleState

G_MPS2 = constants.g
"""standard gravity [m/s^2]"""

# A gap longer than this many control periods means the loop was not running: the integrator's
# memory is stale, so it is cleared instead of integrating across the gap.
_MAX_GAP_PERIODS = 5.0


def tilt_from_acceleration(a_I: Vec, yaw: float) -> tuple[float, float]:
    """Roll and pitch [rad] (ENU/FLU, Z-Y-X) whose thrust, holding height, gives ``a_I``.

    ``a_I`` is the desired horizontal acceleration (x east, y north) in I [m/s^2]. From
    R = Rz(yaw) Ry(pitch) Rx(roll), the thrust axis R e3 in the heading frame is
    (sin(pitch) cos(roll), -sin(roll), cos(pitch) cos(roll)); with its vertical component
    balancing gravity: a_fwd = g tan(pitch), a_left = -g tan(roll) / cos(pitch).
    """
    c, s = math.cos(yaw), math.sin(yaw)
    a_fwd = c * float(a_I[0]) + s * float(a_I[1])
    a_left = -s * float(a_I[0]) + c * float(a_I[1])
    pitch = math.atan(a_fwd / G_MPS2)
    roll = -math.atan(a_left * math.cos(pitch) / G_MPS2)
    return roll, pitch


class CascadedPid:
    """The baseline controller; call :meth:`update` once per control step.

    Gains come from ``config.control.pid``; limits from ``config.vehicle``; the height and yaw
    references from ``config.nmpc`` (``z_des_m``, ``psi_des_deg``) and ``config.target.height_m``
    (the box top, with the ground at z = 0 of I), or a given vehicle height.
    """

    def __init__(
        self,
        config: Config,
        max_speed_mps: float | None = None,
        max_accel_mps2: float | None = None,
        vehicle_alt_m: float | None = None,
    ) -> None:
        """``max_speed_mps``: the horizontal speed limit [m/s], default ``[control.pid]``'s;
        ``max_accel_mps2``: the horizontal acceleration limit [m/s^2], default the tilt limit's
        g tan(max_tilt) (a lower one caps the load's swing, about twice atan(a / g));
        ``vehicle_alt_m``: the vehicle height above ground to hold [m], default the one that
        hangs the load z_des above the box top."""
        self._pid = config.control.pid
        self._max_speed_mps = (
            config.control.pid.max_speed_mps if max_speed_mps is None else max_speed_mps
        )
        self._vehicle = config.vehicle
        self._l = config.load.cable_length_m
        self._z_load_des = (
            config.target.height_m + config.nmpc.z_des_m
            if vehicle_alt_m is None
            else vehicle_alt_m - self._l
        )
        self._yaw_des = math.radians(config.nmpc.psi_des_deg)
        self._a_max = G_MPS2 * math.tan(config.vehicle.max_tilt_rad)
        if max_accel_mps2 is not None:
            self._a_max = min(self._a_max, max_accel_mps2)
        self._max_gap_s = _MAX_GAP_PERIODS / config.control.rate_hz
        self._integral: Vec = np.zeros(2)
        self._t_last: float | None = None

    @property
    def integral(self) -> Vec:
        """Integrated horizontal velocity error (x east, y north) [m]; a copy."""
        return self._integral.copy()

    def reset(self) -> None:
        """Forget the integrator and the last call time (e.g. when this controller takes over)."""
        self._integral = np.zeros(2)
        self._t_last = None

    def update(
        self,
        t: float,
        vehicle: VehicleState,
        load: LoadEstimate | None,
        target: TargetTrack | TargetPrediction,
    ) -> Setpoint:
        """The setpoint for time ``t`` [s] from the newest vehicle, load and target states.

        Without a load estimate the load is taken to hang straight below the vehicle. A
        :class:`TargetPrediction` is evaluated at ``t`` (position and velocity feed-forward);
        a :class:`TargetTrack` gives the position only (no feed-forward).
        """
        dt = self._step(t)
        p_I, v_I = vehicle.p_I, vehicle.v_I
        if load is None:
            n_I, ndot_I = np.array([0.0, 0.0, -1.0]), np.zeros(3)
        else:
            n_I, ndot_I = load.n_I, load.ndot_I
        p_L = p_I + self._l * n_I
        v_rel = self._l * ndot_I
        if isinstance(target, TargetPrediction):
            p_T, v_T = target.at(t)
        else:
            p_T, v_T = target.p_T_I, np.zeros(3)

        v_des = limit_norm(self._pid.kp_pos * (p_T[:2] - p_L[:2]) + v_T[:2], self._max_speed_mps)
        e_v = v_des - v_I[:2]
        a_pd = self._pid.kp_vel * e_v + self._pid.kd_swing * v_rel[:2]
        a_raw = a_pd + self._pid.ki_vel * self._integral
        saturated = float(np.linalg.norm(a_raw)) > self._a_max
        a_cmd = limit_norm(a_raw, self._a_max)
        # Anti-windup (conditional integration): integrate only while the command is not
        # saturated, or when the error pulls the command back inside its limit.
        if dt > 0.0 and (not saturated or float(np.dot(e_v, a_raw)) < 0.0):
            self._integral = self._integral + e_v * dt
            if self._pid.ki_vel > 0.0:
                self._integral = limit_norm(self._integral, self._a_max / self._pid.ki_vel)
        roll, pitch = tilt_from_acceleration(a_cmd, vehicle.rpy[2])

        climb = self._pid.kp_z * (self._z_load_des - float(p_L[2]))
        climb = min(max(climb, -self._vehicle.max_descent_mps), self._vehicle.max_climb_mps)
        return Setpoint(t=t, roll=roll, pitch=pitch, yaw=self._yaw_des, climb_mps=climb)

    def _step(self, t: float) -> float:
        """Time since the previous call [s]; 0 on the first call, a non-advancing clock or a gap."""
        last, self._t_last = self._t_last, t
        if last is None or t <= last:
            return 0.0
        if t - last > self._max_gap_s:
            self._integral = np.zeros(2)
            return 0.0
        return t - last
