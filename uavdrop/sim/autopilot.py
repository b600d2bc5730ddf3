"""A simulated ArduPilot Copter 4.x speaking MAVLink: the vehicle the application is tested on.

System 1, component 1, HEARTBEAT type QUADROTOR, autopilot ARDUPILOTMEGA, the server end of any
:class:`~uavdrop.links.transport.ByteStream`. It behaves like ArduCopter in GUIDED as measured on
SITL (``shared/notes/ardupilot-and-px4.md``), for the messages the application uses:

- SET_ATTITUDE_TARGET (GUIDED, GUIDED_NOGPS): type_mask with all or none of the body-rate bits,
  attitude and thrust used, a unit quaternion (within 1e-3), thrust read as a climb rate (0.5
  holds; (t - 0.5) 2 WPNAV_SPEED_UP above, (t - 0.5) 2 WPNAV_SPEED_DN below). After
  ``delay_tilt_s`` the attitude is shaped as AC_AttitudeControl does (ATC_INPUT_TC,
  ATC_ACCEL_x_MAX, ATC_RATE_x_MAX at SCHED_LOOP_RATE) and the vehicle follows the shaped target
  (:class:`~uavdrop.sim.attitude_loops.ArduAttitude`); after ``delay_climb_s`` the climb rate
  is shaped by WPNAV_ACCEL_Z and PSC_JERK_Z and flown by a vertical-speed loop with a
  hover-thrust integrator, so a load's weight is learnt
  (:class:`~uavdrop.sim.attitude_loops.ArduClimb`). Fitted to ArduCopter SITL's recordings
  (``tests/data/sitl/ardupilot``, ``uavdrop bench autopilot``). Anything else is dropped and
  the vehicle levels with zero climb, as after GUID_TIMEOUT without setpoints (levelling
  through the same shaping, yaw kept, drifting, still GUIDED and armed).
- Boot as on SITL: STABILIZE, HEARTBEAT system_status BOOT until ``boot_s``; a mode set before
  then is acknowledged and flown, and replaced by STABILIZE when the boot ends (ArduCopter sets
  INITIAL_MODE then; SITL: ~1 s after a mode set at its first HEARTBEAT). Then STANDBY, ACTIVE
  while armed off the ground.
- COMMAND_LONG: DO_SET_MODE (STABILIZE, GUIDED, GUIDED_NOGPS, LOITER, RTL, LAND), arming (needs
  STABILIZE, GUIDED, GUIDED_NOGPS or LOITER and the position estimate that exists
  ``ekf_ready_s`` after start, never before the boot ends; else DENIED with a STATUSTEXT; SITL
  armed in STABILIZE once its EKF was ready, the needs of STABILIZE alone are not modelled),
  NAV_TAKEOFF (climb at up to WPNAV_SPEED_UP, holding
  position), NAV_LAND, SET_MESSAGE_INTERVAL, DO_GRIPPER and DO_SET_SERVO (the gripper wired as
  ``[links] gripper*`` says, see :meth:`SimAutopilot._gripper_command`; opening it calls
  ``on_release``); each answered by a COMMAND_ACK.
- MAVLink 2 signing with ``signing_key``: its own messages signed, unsigned input dropped
  (counted in ``rejected_unsigned``), as ArduPilot does once SETUP_SIGNING stored a key.
- LAND descends at ``land_speed_mps`` holding position and disarms on touchdown; RTL returns to
  home at its height, then lands. GUIDED entered in the air and LOITER hold position.
- Streams HEARTBEAT at 1 Hz and ATTITUDE, LOCAL_POSITION_NED (once the EKF is ready),
  HIGHRES_IMU, SCALED_IMU, SYS_STATUS at the requested intervals (defaults before any request
  below), stamped with its own boot clock.

Internally everything is ENU/FLU; NED/FRD exists only in the messages. Physics advances in fixed
steps of 1/physics_hz: :meth:`SimAutopilot.run` catches up with the loop clock, and a lockstep
harness may call :meth:`SimAutopilot.handle_bytes` and :meth:`SimAutopilot.step` itself. The
translational motion is the :class:`~uavdrop.sim.airframe.Airframe`'s (vehicle alone, or the
world with the load).
"""

from __future__ import annotations

import asyncio
import collections
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import ClassVar

import numpy as np
import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config
from uavdrop.links.mavlink import AUTOPILOT_COMPONENT, COPTER_MODES, mode_name
from uavdrop.links.net import open_stream
from uavdrop.links.signing import enable_signing, is_signature_rejection
from uavdrop.links.transport import ByteStream, StreamClosedError
from uavdrop.model.frames import (
    T_FLU_FRD,
    enu_to_ned,
    euler_enu_to_ned,
    euler_from_quaternion,
    euler_ned_to_enu,
    euler_to_matrix,
)
from uavdrop.sim.airframe import Airframe, G, PointMassAirframe
from uavdrop.sim.attitude_loops import ArduAttitude, ArduClimb, Px4Attitude
from uavdrop.state import Vec

log = structlog.get_logger(__name__)

SYSTEM_ID = 1
ACCEPTED: int = mavlink2.MAV_RESULT_ACCEPTED
DENIED: int = mavlink2.MAV_RESULT_DENIED
FAILED: int = mavlink2.MAV_RESULT_FAILED
UNSUPPORTED: int = mavlink2.MAV_RESULT_UNSUPPORTED
HEARTBEAT_PERIOD_S = 1.0
DEFAULT_INTERVALS_S: dict[int, float] = {
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU: 0.0,
    mavlink2.MAVLINK_MSG_ID_SCALED_IMU: 0.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
}
"""streamed messages and their intervals before any SET_MESSAGE_INTERVAL [s] (0 = off)"""
QUATERNION_TOLERANCE = 1e-3
"""largest | |q| - 1 | of an accepted SET_ATTITUDE_TARGET quaternion"""
RATE_BITS = 0b0000_0111
ARMABLE_MODES = ("STABILIZE", "GUIDED", "GUIDED_NOGPS", "LOITER")
SIMULATED_MODES = ("STABILIZE", "GUIDED", "GUIDED_NOGPS", "LOITER", "RTL", "LAND")
FORCE_DISARM = 21196
"""COMPONENT_ARM_DISARM param2 that disarms in flight"""
LANDED_HEIGHT_M = 0.02
LANDED_SPEED_MPS = 0.1
BOOT_MODE = "STABILIZE"
"""ArduCopter's INITIAL_MODE default: the mode at boot and when the boot ends"""
BATTERY_V = 16.8
"""reported battery voltage: a full 4S pack, not drained [V]"""

# The position controller of the position-holding modes; design values of this simulation.
KP_POS = 1.0
"""position error to velocity [1/s]"""
KP_VEL = 2.0
"""velocity error to acceleration [1/s]"""
KP_ALT = 1.0
"""height error to climb rate [1/s]"""
WPNAV_SPEED_MPS = 5.0
"""horizontal speed limit of the position-holding modes (ArduPilot WPNAV_SPEED default) [m/s]"""
WPNAV_ACCEL_Z_MPS2 = 1.0
"""vertical acceleration of the height controller (ArduPilot WPNAV_ACCEL_Z default) [m/s^2]"""
RTL_ARRIVED_M = 1.0
"""horizontal distance from home at which RTL starts landing [m]"""
WAKE_PERIOD_S = 0.005
"""longest wait of :meth:`SimAutopilot.run` between catching physics up with the clock [s]"""


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else float(x)


def _sqrt_controller(error: float, kp: float, accel: float) -> float:
    """ArduPilot's sqrt_controller: speed kp*error near the target, sqrt(2 a d) far from it."""
    linear = accel / (kp * kp)
    if abs(error) <= linear:
        return kp * error
    return math.copysign(math.sqrt(2.0 * accel * (abs(error) - linear / 2.0)), error)


class Guidance(StrEnum):
    """What the simulated flight controller is flying."""

    IDLE = "idle"
    """on the ground, motors at idle"""
    POSITION = "position"
    """hold or fly to a position target (take-off, GUIDED in the air, LOITER)"""
    ATTITUDE = "attitude"
    """follow SET_ATTITUDE_TARGET setpoints"""
    LEVEL = "level"
    """level, zero climb, yaw kept (GUID_TIMEOUT or a rejected setpoint)"""
    LAND = "land"
    """descend holding position, disarm on touchdown"""
    RETURN = "return"
    """RTL: fly home at the current height"""


@dataclass(frozen=True)
class _Attitude:
    """A received setpoint, ENU/FLU [rad], climb up [m/s], at the sim time it arrived [s]."""

    t: float
    roll: float
    pitch: float
    yaw: float
    climb: float


class SimAutopilot:
    """The simulated ArduCopter on ``stream``, flying ``airframe``; truth exposed read-only."""

    FOREIGN_PERIODS_S: ClassVar[Mapping[int, float]] = {}
    """ids of messages outside the ``ardupilotmega`` dialect it streams, and their periods [s]"""

    def __init__(
        self,
        stream: ByteStream,
        cfg: Config,
        airframe: Airframe,
        yaw0_rad: float = math.pi / 2,
        *,
        on_release: Callable[[], None] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.stream = stream
        self.cfg = cfg
        self.ap = cfg.sim.autopilot
        self._airframe = airframe
        self._dt = 1.0 / cfg.sim.physics_hz
        self._wake_steps = max(1, round(WAKE_PERIOD_S / self._dt))
        self._mav = mavlink2.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=AUTOPILOT_COMPONENT)
        self._mav.robust_parsing = True
        if signing_key is not None:
            enable_signing(self._mav, signing_key)
        self._on_release = on_release
        self._t = 0.0
        self._mode = BOOT_MODE
        self._booted = self.ap.boot_s <= 0.0
        self._armed = False
        self._guidance = Guidance.IDLE
        self._loop = self._attitude_loop()
        self._loop.reset((0.0, 0.0, yaw0_rad))
        self._angle_max = math.radians(self.ap.angle_max_deg)
        self._yaw_hold = yaw0_rad
        self._p_target: Vec = np.zeros(3)
        self._setpoints: collections.deque[_Attitude] = collections.deque()
        self._climb = ArduClimb(self.ap)
        self._climb.reset(0.0, 0.0, G)
        self._thrust = 0.0
        self._intervals = dict(DEFAULT_INTERVALS_S)
        self._due = dict.fromkeys(self._intervals, 0.0)
        self._heartbeat_due = 0.0
        self._heartbeat_period = HEARTBEAT_PERIOD_S
        self._foreign_due = dict.fromkeys(self.FOREIGN_PERIODS_S, 0.0)
        self._next_due = 0.0  # earliest of the dues above (enabled streams only)
        self._ground_z_ned = 0.0
        """LOCAL_POSITION_NED z of the ground, down positive [m]"""
        self.rejected_setpoints = 0
        """SET_ATTITUDE_TARGET messages dropped as invalid"""
        self.bad_messages = 0
        """undecodable bytes received"""
        self.rejected_unsigned = 0
        """unsigned or badly signed messages dropped in signed mode"""
        self.gripper_open = False
        """whether the autopilot's gripper output was commanded open"""

    # ------------------------------------------------------------------ truth

    @property
    def airframe(self) -> Airframe:
        """The translational physics flown."""
        return self._airframe

    @property
    def time_s(self) -> float:
        """Time since boot, the clock of time_boot_ms [s]."""
        return self._t

    @property
    def rpy(self) -> tuple[float, float, float]:
        """True roll, pitch, yaw, ENU/FLU Z-Y-X [rad]."""
        return self._loop.rpy

    @property
    def R_I_B(self) -> Vec:
        """True attitude ^I R_B (ENU/FLU)."""
        return euler_to_matrix(*self.rpy)

    @property
    def thrust_accel_mps2(self) -> float:
        """Thrust per vehicle mass F along body z [m/s^2]."""
        return self._thrust

    @property
    def mode(self) -> str:
        """Flight-mode name."""
        return self._mode

    @property
    def armed(self) -> bool:
        """Whether the motors are armed."""
        return self._armed

    @property
    def guidance(self) -> Guidance:
        """What the flight controller is flying now."""
        return self._guidance

    @property
    def booted(self) -> bool:
        """Whether the boot has ended (``boot_s`` after start)."""
        return self._booted

    @property
    def ekf_ready(self) -> bool:
        """Whether the position estimate exists (LOCAL_POSITION_NED is sent, arming possible):
        ``ekf_ready_s`` after start, and never before the boot ends."""
        return self._booted and self._t >= self.ap.ekf_ready_s

    @property
    def landed(self) -> bool:
        """Whether the vehicle rests on the ground."""
        return bool(
            self._airframe.p_I[2] <= LANDED_HEIGHT_M
            and abs(self._airframe.v_I[2]) < LANDED_SPEED_MPS
        )

    # ---------------------------------------------------------------- running

    async def run(self) -> None:
        """Receive commands and step physics in real (loop) time forever, streaming telemetry.

        Sim time continues from :attr:`time_s`; physics catches up with the loop clock in fixed
        steps. Ends by cancellation, or with StreamClosedError when the stream closes.
        """
        loop = asyncio.get_running_loop()
        t0 = loop.time() - self._t
        receiver = asyncio.create_task(self._receive(loop, t0))
        try:
            while not receiver.done():
                self.advance_to(loop.time() - t0)
                await asyncio.sleep(max(0.0, t0 + self._next_wake() - loop.time()))
            receiver.result()
        finally:
            receiver.cancel()

    async def _receive(self, loop: asyncio.AbstractEventLoop, t0: float) -> None:
        while True:
            data = await self.stream.read()
            now = loop.time() - t0
            self.advance_to(now)
            self.handle_bytes(data, max(now, self._t))

    def advance_to(self, t_s: float) -> None:
        """Step physics in fixed steps of 1/physics_hz while the next one ends by ``t_s`` [s]."""
        while self._t + self._dt <= t_s + 1e-9:
            self.step(self._dt)

    def _next_wake(self) -> float:
        """Sim time [s] by which :meth:`run` must have stepped again: the end of the step that
        sends the next telemetry, or ``WAKE_PERIOD_S`` from now if that comes first.

        Between wake-ups nothing is sent, and received bytes wake the receiver, which catches
        physics up first; only readers of the truth see it up to ``WAKE_PERIOD_S`` old.
        """
        # rounded towards waking early: an early wake-up only costs a wake-up
        steps = math.ceil((self._next_due - self._t) / self._dt - 1e-6)
        return self._t + self._dt * min(self._wake_steps, max(1, steps))

    def step(self, dt: float) -> None:
        """Advance the vehicle ``dt`` [s] and send the telemetry that has come due."""
        if not self._booted and self._t >= self.ap.boot_s:
            self._booted = True
            self._boot_ended()
        af = self._airframe
        landed = self.landed
        roll_c, pitch_c, yaw_c, climb_c = self._command(landed)
        fly = self._armed and not (landed and climb_c <= 0.0)
        if not fly:
            roll_c, pitch_c, climb_c = 0.0, 0.0, 0.0
        lim = self._angle_max
        roll_c, pitch_c = _clamp(roll_c, -lim, lim), _clamp(pitch_c, -lim, lim)
        R_I_B = euler_to_matrix(*self._loop.step((roll_c, pitch_c, yaw_c), dt))
        if fly:
            self._thrust = self._vertical(dt, climb_c, R_I_B)
        else:
            self._thrust = 0.0
            self._climb.reset(float(af.p_I[2]), 0.0, self._climb.hover)
        af.step(dt, R_I_B, self._thrust)
        self._t += dt
        if self._armed and self._guidance is Guidance.LAND and self.landed:
            self._disarm("landed")
        self._emit()

    def _boot_ended(self) -> None:
        """ArduCopter's end of boot: INITIAL_MODE replaces any mode set meanwhile."""
        if self._mode != BOOT_MODE:
            log.info("sim autopilot: boot ended, mode set back", mode=BOOT_MODE, was=self._mode)
            self._mode = BOOT_MODE
            self._guidance = Guidance.IDLE  # not armed: arming waits for the boot's end

    # ------------------------------------------------------------- guidance

    def _attitude_loop(self) -> ArduAttitude | Px4Attitude:
        """The attitude loop this autopilot flies."""
        return ArduAttitude(self.ap)

    def _command(self, landed: bool) -> tuple[float, float, float, float]:
        """Roll, pitch, yaw [rad, ENU/FLU] and climb [m/s] commands."""
        af = self._airframe
        g = self._guidance
        if g is Guidance.ATTITUDE and self._t - self._setpoints[-1].t > self.ap.guid_timeout_s:
            log.info("sim autopilot: GUID_TIMEOUT, levelling")
            self._level()
            g = self._guidance
        if g is Guidance.ATTITUDE:
            tilt = self._delayed(self.ap.delay_tilt_s)
            climb = self._delayed(self.ap.delay_climb_s).climb
            return tilt.roll, tilt.pitch, tilt.yaw, climb
        if g in (Guidance.LEVEL, Guidance.IDLE):
            return 0.0, 0.0, self._yaw_hold, 0.0
        px, py, pz = af.p_I.tolist()
        tx, ty, tz = self._p_target.tolist()
        if g is Guidance.RETURN and math.hypot(px - tx, py - ty) < RTL_ARRIVED_M:
            self._guidance = g = Guidance.LAND
        roll, pitch = self._tilt_towards(self._p_target)
        if g is Guidance.LAND:
            return roll, pitch, self._yaw_hold, -self.ap.land_speed_mps
        climb = _clamp(
            _sqrt_controller(tz - pz, KP_ALT, WPNAV_ACCEL_Z_MPS2),
            -self.cfg.vehicle.wpnav_speed_dn_mps,
            self.cfg.vehicle.wpnav_speed_up_mps,
        )
        return roll, pitch, self._yaw_hold, climb

    def _delayed(self, delay_s: float) -> _Attitude:
        """The newest setpoint that arrived at least ``delay_s`` ago."""
        t_seen = self._t - delay_s
        newest = self._setpoints[0]
        for sp in self._setpoints:
            if sp.t > t_seen:
                break
            newest = sp
        return newest

    def _tilt_towards(self, p_target: Vec) -> tuple[float, float]:
        """Roll and pitch [rad] of a position controller flying horizontally to ``p_target``."""
        af = self._airframe
        px, py, _ = af.p_I.tolist()
        vx, vy, _ = af.v_I.tolist()
        vx_des = KP_POS * (float(p_target[0]) - px)
        vy_des = KP_POS * (float(p_target[1]) - py)
        speed = math.hypot(vx_des, vy_des)
        if speed > WPNAV_SPEED_MPS:
            vx_des *= WPNAV_SPEED_MPS / speed
            vy_des *= WPNAV_SPEED_MPS / speed
        ax, ay = KP_VEL * (vx_des - vx), KP_VEL * (vy_des - vy)
        c, s = math.cos(self.rpy[2]), math.sin(self.rpy[2])
        a_fwd = c * ax + s * ay
        a_left = -s * ax + c * ay
        pitch = math.atan2(a_fwd, G)
        roll = -math.atan2(a_left * math.cos(pitch), G)
        return roll, pitch

    def _vertical(self, dt: float, climb_c: float, R_I_B: Vec) -> float:
        """Thrust per mass [m/s^2] from the vertical-speed loop following ``climb_c`` [m/s]."""
        af = self._airframe
        thrust = self._climb.step(climb_c, float(af.p_I[2]), float(af.v_I[2]), dt)
        tilt_cos = max(float(R_I_B[2, 2]), 0.5)
        return _clamp(thrust / tilt_cos, 0.0, self.ap.thrust_to_weight * G)

    def _level(self) -> None:
        self._guidance = Guidance.LEVEL
        self._yaw_hold = self.rpy[2]

    def _hold_here(self) -> None:
        self._guidance = Guidance.POSITION
        self._p_target = np.array(self._airframe.p_I, dtype=float)
        self._yaw_hold = self.rpy[2]

    def _disarm(self, why: str) -> None:
        self._armed = False
        self._guidance = Guidance.IDLE
        self._yaw_hold = self.rpy[2]
        log.info("sim autopilot: disarmed", why=why)
        self._statustext(mavlink2.MAV_SEVERITY_INFO, self._disarm_text(why))

    def _disarm_text(self, why: str) -> str:
        """The STATUSTEXT of a disarm for ``why`` ("landed", "command")."""
        return "Disarming motors"

    # ------------------------------------------------------------- receiving

    def handle_bytes(self, data: bytes, t_rx: float | None = None) -> None:
        """Decode and act on received bytes; ``t_rx`` is their arrival in sim time [s]."""
        t = self._t if t_rx is None else t_rx
        try:
            messages = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on hostile input
            self.bad_messages += 1
            return
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA" and is_signature_rejection(msg):
                self.rejected_unsigned += 1
            elif kind == "BAD_DATA":
                self.bad_messages += 1
            elif kind == "COMMAND_LONG" and self._for_me(msg):
                result = self._command_long(msg)
                self._send(
                    self._mav.command_ack_encode(
                        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
            elif kind == "SET_ATTITUDE_TARGET" and self._for_me(msg):
                self._set_attitude_target(msg, t)
            elif kind == "HEARTBEAT":
                self._heard_heartbeat(msg, t)

    def _heard_heartbeat(self, msg: mavlink2.MAVLink_message, t_rx: float) -> None:
        """A peer's HEARTBEAT arrived at ``t_rx`` [s]: ArduPilot needs none of them."""

    @staticmethod
    def _for_me(msg: mavlink2.MAVLink_message) -> bool:
        return bool(
            msg.target_system in (0, SYSTEM_ID) and msg.target_component in (0, AUTOPILOT_COMPONENT)
        )

    def _set_attitude_target(self, msg: mavlink2.MAVLink_message, t_rx: float) -> None:
        if self._mode not in ("GUIDED", "GUIDED_NOGPS"):
            return
        mask = int(msg.type_mask)
        q = (float(msg.q[0]), float(msg.q[1]), float(msg.q[2]), float(msg.q[3]))
        norm = math.sqrt(sum(x * x for x in q))
        why = ""
        if mask & RATE_BITS not in (0, RATE_BITS):
            why = "partial body-rate mask"
        elif mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            why = "thrust ignored"
        elif mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            why = "attitude ignored (rate control is not simulated)"
        elif not abs(norm - 1.0) <= QUATERNION_TOLERANCE:
            why = f"quaternion norm {norm:.4f}"
        if why:
            self.rejected_setpoints += 1
            if self._guidance is not Guidance.LEVEL:  # log once per run of bad setpoints
                log.info("sim autopilot: setpoint dropped, levelling", why=why)
            self._level()
            return
        roll, pitch, yaw = euler_ned_to_enu(*euler_from_quaternion(q))
        thrust = min(1.0, max(0.0, float(msg.thrust)))
        vehicle = self.cfg.vehicle
        speed = vehicle.wpnav_speed_up_mps if thrust > 0.5 else vehicle.wpnav_speed_dn_mps
        climb = (thrust - 0.5) * 2.0 * speed
        if self._guidance is not Guidance.ATTITUDE:
            # What it flew until now, as the setpoint still inside the dead time.
            self._setpoints.clear()
            self._setpoints.append(
                _Attitude(-math.inf, *self.rpy[:2], self._yaw_hold, self._climb.velocity_ref)
            )
            self._guidance = Guidance.ATTITUDE
        self._setpoints.append(_Attitude(t_rx, roll, pitch, yaw, climb))
        horizon = t_rx - max(self.ap.delay_tilt_s, self.ap.delay_climb_s)
        while len(self._setpoints) > 1 and self._setpoints[1].t <= horizon:
            self._setpoints.popleft()

    def _command_long(self, msg: mavlink2.MAVLink_message) -> int:
        cmd = int(msg.command)
        if cmd == mavlink2.MAV_CMD_DO_SET_MODE:
            return self._set_mode(mode_name(int(msg.param2)))
        if cmd == mavlink2.MAV_CMD_NAV_LAND:
            return self._set_mode("LAND")
        if cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                return self._arm()
            if not self.landed and int(msg.param2) != FORCE_DISARM:
                self._statustext(mavlink2.MAV_SEVERITY_WARNING, "Disarm: vehicle is flying")
                return DENIED
            if self._armed:
                self._disarm("command")
            return ACCEPTED
        if cmd == mavlink2.MAV_CMD_NAV_TAKEOFF:
            if self._mode != "GUIDED" or not self._armed or not self.landed or msg.param7 <= 0:
                return FAILED
            self._hold_here()
            self._p_target[2] = float(msg.param7)
            return ACCEPTED
        if cmd == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), float(msg.param2)
            if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT and interval_us > 0:
                self._heartbeat_period = interval_us / 1e6
                return ACCEPTED
            if msg_id not in self._intervals:
                return FAILED
            if interval_us == 0:
                self._intervals[msg_id] = DEFAULT_INTERVALS_S[msg_id]
            else:
                self._intervals[msg_id] = max(interval_us, 0.0) / 1e6
            self._due[msg_id] = self._t
            self._schedule()
            return ACCEPTED
        if cmd in (mavlink2.MAV_CMD_DO_GRIPPER, mavlink2.MAV_CMD_DO_SET_SERVO):
            return self._gripper_command(cmd, float(msg.param1), float(msg.param2))
        return UNSUPPORTED

    def _gripper_command(self, cmd: int, param1: float, param2: float) -> int:
        """DO_GRIPPER / DO_SET_SERVO on a vehicle wired as ``[links] gripper*`` says.

        With ``gripper = "autopilot"`` and ``gripper_method = "do_gripper"`` the gripper is
        ArduPilot's (GRIP_ENABLE = 1, its servo's function 28): DO_GRIPPER param2 RELEASE (0) /
        GRAB (1) works, param1 ignored as ArduPilot does, and DO_SET_SERVO on that channel is
        refused ("already in use"). With ``gripper_method = "do_set_servo"`` the gripper is a
        plain servo on ``gripper_servo``: a pulse nearer ``gripper_release_pwm`` than
        ``gripper_grab_pwm`` opens it; DO_GRIPPER fails (no gripper enabled). Other channels
        accept any pulse to no effect.
        """
        links = self.cfg.links
        on_autopilot = links.gripper == "autopilot"
        grip_function = on_autopilot and links.gripper_method == "do_gripper"
        if cmd == mavlink2.MAV_CMD_DO_GRIPPER:
            if not grip_function:
                return FAILED
            if int(param2) == mavlink2.GRIPPER_ACTION_RELEASE:
                self._set_gripper(True)
            elif int(param2) == mavlink2.GRIPPER_ACTION_GRAB:
                self._set_gripper(False)
            else:
                return FAILED
            return ACCEPTED
        channel, pwm = int(param1), float(param2)
        if channel != links.gripper_servo or not on_autopilot:
            return ACCEPTED
        if grip_function:
            self._statustext(
                mavlink2.MAV_SEVERITY_INFO, f"ServoRelayEvent: Channel {channel} is already in use"
            )
            return FAILED
        release, grab = links.gripper_release_pwm, links.gripper_grab_pwm
        self._set_gripper(abs(pwm - release) < abs(pwm - grab))
        return ACCEPTED

    def _set_gripper(self, open_: bool) -> None:
        if open_ and not self.gripper_open:
            log.info("sim autopilot: gripper released")
            if self._on_release is not None:
                self._on_release()
        self.gripper_open = open_

    def _set_mode(self, name: str) -> int:
        if name not in SIMULATED_MODES or (name == "STABILIZE" and self._armed):
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, f"Mode change to {name} failed")
            return DENIED
        self._mode = name
        in_air = self._armed and not self.landed
        if name == "LAND":
            self._hold_here()
            self._guidance = Guidance.LAND
        elif name == "RTL":
            self._hold_here()
            self._p_target[:2] = 0.0
            self._guidance = Guidance.RETURN if in_air else Guidance.LAND
        elif name == "GUIDED_NOGPS" and in_air:
            self._level()
        elif name in ("GUIDED", "LOITER") and in_air:
            self._hold_here()
        else:
            self._guidance = Guidance.IDLE
            self._yaw_hold = self.rpy[2]
        log.info("sim autopilot: mode", mode=name)
        return ACCEPTED

    def _arm(self) -> int:
        if self._armed:
            return ACCEPTED
        if self._mode not in ARMABLE_MODES:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
            return DENIED
        if not self.ekf_ready:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")
            return DENIED
        self._armed = True
        self._climb.reset(float(self._airframe.p_I[2]), 0.0, G)
        self._yaw_hold = self.rpy[2]
        log.info("sim autopilot: armed", mode=self._mode)
        return ACCEPTED

    # --------------------------------------------------------------- sending

    def _send(self, msg: mavlink2.MAVLink_message) -> None:
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        try:
            self.stream.write(buf)
        except StreamClosedError:
            log.debug("sim autopilot: stream closed, message dropped", message=msg.get_type())

    def _statustext(self, severity: int, text: str) -> None:
        self._send(self._mav.statustext_encode(severity, text.encode("ascii")[:50]))

    def _emit(self) -> None:
        """Send HEARTBEAT and every stream whose interval has come due."""
        t = self._t
        if t + 1e-9 < self._next_due:
            return
        if t >= self._heartbeat_due:
            self._heartbeat_due = t + self._heartbeat_period
            self._send(self._heartbeat())
        for msg_id, interval in self._intervals.items():
            if interval <= 0 or t + 1e-9 < self._due[msg_id]:
                continue
            self._due[msg_id] = max(self._due[msg_id] + interval, t)
            msg = self._telemetry(msg_id)
            if msg is not None:
                self._send(msg)
        for msg_id, period in self.FOREIGN_PERIODS_S.items():
            if t + 1e-9 >= self._foreign_due[msg_id]:
                self._foreign_due[msg_id] = max(self._foreign_due[msg_id] + period, t)
                self._send_foreign(msg_id)
        self._schedule()

    def _send_foreign(self, msg_id: int) -> None:
        """A well-framed MAVLink 2 message of id ``msg_id``, unknown to ``ardupilotmega``: eight
        zero bytes of payload, the checksum over them without a CRC_EXTRA (the receiver cannot
        check it without the definition either)."""
        payload = bytes(8)
        header = bytes(
            [len(payload), 0, 0, self._mav.seq, SYSTEM_ID, AUTOPILOT_COMPONENT]
        ) + msg_id.to_bytes(3, "little")
        crc = mavlink2.x25crc(header + payload).crc
        self._mav.seq = (self._mav.seq + 1) % 256
        frame = bytes([mavlink2.PROTOCOL_MARKER_V2]) + header + payload + struct.pack("<H", crc)
        try:
            self.stream.write(frame)
        except StreamClosedError:
            log.debug("sim autopilot: stream closed, message dropped", message=msg_id)

    def _schedule(self) -> None:
        """Note when :meth:`_emit` next has something to send."""
        dues = [d for m, d in self._due.items() if self._intervals[m] > 0]
        self._next_due = min(self._heartbeat_due, *dues, *self._foreign_due.values())

    def _heartbeat(self) -> mavlink2.MAVLink_message:
        base = (
            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        if self._armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        return self._mav.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR,
            mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base,
            COPTER_MODES[self._mode],
            self._system_status(),
        )

    def _system_status(self) -> int:
        """HEARTBEAT system_status: BOOT, then ACTIVE while armed off the ground, else STANDBY."""
        if not self._booted:
            return int(mavlink2.MAV_STATE_BOOT)
        if self._armed and not self.landed:
            return int(mavlink2.MAV_STATE_ACTIVE)
        return int(mavlink2.MAV_STATE_STANDBY)

    def _telemetry(self, msg_id: int) -> mavlink2.MAVLink_message | None:
        af = self._airframe
        ms = int(self._t * 1000.0 + 1e-6) % (1 << 32)
        # Euler rates in NED/FRD: roll keeps its sign, pitch and yaw flip (small-tilt rates).
        roll_rate, pitch_rate, yaw_rate = self._loop.rates
        rates = (roll_rate, -pitch_rate, -yaw_rate)
        if msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            return self._mav.attitude_encode(ms, *euler_enu_to_ned(*self.rpy), *rates)
        if msg_id == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if not self.ekf_ready:
                return None
            p, v = enu_to_ned(af.p_I), enu_to_ned(af.v_I)
            p[2] += self._ground_z_ned
            return self._mav.local_position_ned_encode(ms, *map(float, p), *map(float, v))
        if msg_id == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            return self._mav.sys_status_encode(
                0, 0, 0, 0, int(BATTERY_V * 1000), -1, -1, 0, 0, 0, 0, 0, 0
            )
        f_FRD = self._specific_force_frd()
        if msg_id == mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU:
            return self._mav.highres_imu_encode(
                int(self._t * 1e6), *map(float, f_FRD), *rates, 0, 0, 0, 0, 0, 0, 0, 0b111111
            )
        mg = [int(np.clip(round(float(f) * 1000.0 / G), -32768, 32767)) for f in f_FRD]
        mrad = [int(np.clip(round(r * 1000.0), -32768, 32767)) for r in rates]
        return self._mav.scaled_imu_encode(ms, *mg, *mrad, 0, 0, 0)

    def _specific_force_frd(self) -> Vec:
        """What the accelerometer reads, body FRD [m/s^2]: R^T (a_I + g e3), then FLU -> FRD."""
        f_I: Vec = self._airframe.a_I + np.array([0.0, 0.0, G])
        f_FRD: Vec = T_FLU_FRD @ (self.R_I_B.T @ f_I)
        return f_FRD


async def serve_autopilot(url: str, cfg: Config) -> None:
    """Serve a simulated autopilot flying the vehicle alone on ``url`` (e.g. udpin:...) forever."""
    stream = await open_stream(url, cfg.links.mavlink_baud)
    airframe = PointMassAirframe(cfg.vehicle.mass_kg, cfg.sim.drag_vehicle_nspm)
    log.info("simulated autopilot serving", url=url, address=stream.local_address)
    try:
        await SimAutopilot(stream, cfg, airframe).run()
    finally:
        stream.close()
