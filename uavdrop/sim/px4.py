"""A simulated PX4 multicopter's offboard interface: the peer the PX4 link is tested against.

The :class:`~uavdrop.sim.autopilot.SimAutopilot` vehicle (physics, telemetry, message
intervals, gripper, signing) with PX4's behaviour where it differs from ArduPilot's:

- HEARTBEAT autopilot MAV_AUTOPILOT_PX4, custom_mode ``main << 16 | sub << 24``; it boots in
  AUTO.LOITER (Hold).
- SET_ATTITUDE_TARGET is taken in any mode (it is the offboard signal) when attitude and thrust
  are not ignored and the quaternion is a unit one (within 1e-3); thrust is normalized, 0..1.
- MAV_CMD_DO_SET_MODE (param2 main, param3 sub): OFFBOARD only while the setpoints have come at
  > 2 Hz (no gap over :data:`SIGNAL_GAP_S`) for more than :data:`SIGNAL_MIN_S`, else
  TEMPORARILY_REJECTED; AUTO.LOITER (hold position), AUTO.LAND, AUTO.RTL. NAV_LAND lands.
  Arming in OFFBOARD, AUTO.LOITER or POSCTL once the position estimate exists.
- Roll, pitch and yaw follow PX4's attitude loop (:class:`~uavdrop.sim.attitude_loops.Px4Attitude`,
  ``[sim.px4]``: a P controller with MC_xRATE_MAX behind the rate loop's lag, fitted to PX4
  SITL's recordings in ``tests/data/sitl/px4``). In OFFBOARD the setpoint reaches it after
  ``[sim.px4] delay_s`` and the thrust acts directly (after the same delay): specific thrust
  F = thrust * thrust_to_weight * g, so the vehicle alone hovers at thrust 1 / thrust_to_weight
  (:attr:`SimPx4.hover_thrust`). Setpoints silent for ``com_of_loss_t_s`` (COM_OF_LOSS_T) switch
  it to AUTO.LOITER, holding position where it is (COM_OBL_RC_ACT = Hold), with a STATUSTEXT.
- As PX4 SITL does (``tests/data/sitl/px4/meta.json``): HEARTBEAT system_status UNINIT until
  ``[sim.autopilot] boot_s``, no mode change at the boot's end; SET_MESSAGE_INTERVAL for
  HEARTBEAT FAILED (its heartbeat stays at 1 Hz); STATUSTEXT only while a MAV_TYPE_GCS
  heartbeat was heard within :data:`GCS_HEARD_S` ("Armed by external command" and
  "Disarmed by external command" among them); LOCAL_POSITION_NED z of the ground
  ``[sim.px4] ground_z_m``, not 0; and the messages of ids 8, 380, 410, 411, 436, outside the
  ``ardupilotmega`` dialect, at about the periods SITL streamed them.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config
from uavdrop.links.px4 import PX4_MODES, Px4Mode
from uavdrop.links.transport import ByteStream
from uavdrop.model.frames import euler_from_quaternion, euler_ned_to_enu
from uavdrop.sim.airframe import Airframe, G
from uavdrop.sim.attitude_loops import Px4Attitude
from uavdrop.sim.autopilot import (
    ACCEPTED,
    DENIED,
    FAILED,
    FORCE_DISARM,
    QUATERNION_TOLERANCE,
    UNSUPPORTED,
    Guidance,
    SimAutopilot,
)
from uavdrop.state import Vec

log = structlog.get_logger(__name__)

SIGNAL_GAP_S = 0.5
"""largest gap between setpoints of a valid offboard signal (2 Hz) [s]"""
SIGNAL_MIN_S = 1.0
"""how long the signal must have lasted before OFFBOARD is granted [s]"""
COM_OF_LOSS_T_S = 1.0
"""PX4's default COM_OF_LOSS_T: setpoint silence that ends OFFBOARD [s]"""
BOOT_MODE = "AUTO.LOITER"
GCS_HEARD_S = 3.0
"""how long after a MAV_TYPE_GCS heartbeat PX4 still sends STATUSTEXT on the link [s] (PX4's
mavlink module times a peer's heartbeat out after a few seconds; this value is not measured)"""
FOREIGN_PERIODS_S: Mapping[int, float] = {8: 1.0, 380: 2.0, 436: 2.0, 410: 3.5, 411: 3.0}
"""ids outside ardupilotmega PX4 SITL streamed and their periods (117, 58, 58, 33, 38 of each in
its 117 s recording) [s]"""
ARMABLE = ("OFFBOARD", "AUTO.LOITER", "POSCTL")
TEMPORARILY_REJECTED: int = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
MODES_BY_PX4_NAME: dict[str, Px4Mode] = {m.px4_name: m for m in PX4_MODES.values()}
SIMULATED = ("OFFBOARD", "AUTO.LOITER", "AUTO.LAND", "AUTO.RTL")
PASSED_ON = (
    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink2.MAV_CMD_DO_GRIPPER,
)
"""commands answered as the ArduPilot simulation answers them (PX4 has no DO_SET_SERVO)"""


@dataclass(frozen=True)
class _Offboard:
    """An offboard setpoint: ENU/FLU angles [rad], normalized thrust, arrival sim time [s]."""

    t: float
    roll: float
    pitch: float
    yaw: float
    thrust: float


class SimPx4(SimAutopilot):
    """The simulated PX4 on ``stream`` flying ``airframe`` (module doc); truth read-only."""

    FOREIGN_PERIODS_S = FOREIGN_PERIODS_S

    def __init__(
        self,
        stream: ByteStream,
        cfg: Config,
        airframe: Airframe,
        yaw0_rad: float = math.pi / 2,
        *,
        com_of_loss_t_s: float = COM_OF_LOSS_T_S,
        on_release: Callable[[], None] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        super().__init__(
            stream, cfg, airframe, yaw0_rad, on_release=on_release, signing_key=signing_key
        )
        if not com_of_loss_t_s > 0:
            raise ValueError(f"com_of_loss_t_s = {com_of_loss_t_s!r}: must be positive [s]")
        self.com_of_loss_t_s = com_of_loss_t_s
        self._mode = BOOT_MODE
        self._ground_z_ned = cfg.sim.px4.ground_z_m
        self._gcs_heard = -math.inf
        self._offboard: collections.deque[_Offboard] = collections.deque()
        self._signal_since = -math.inf
        self._last_setpoint = -math.inf
        self.offboard_losses = 0
        """times OFFBOARD ended because the setpoints stopped"""

    @property
    def hover_thrust(self) -> float:
        """Normalized thrust that holds the vehicle alone in the air [-]."""
        return 1.0 / self.ap.thrust_to_weight

    @property
    def offboard_signal(self) -> bool:
        """Whether setpoints have come at > 2 Hz for more than SIGNAL_MIN_S until now."""
        t = self.time_s
        return t - self._last_setpoint <= SIGNAL_GAP_S and t - self._signal_since > SIGNAL_MIN_S

    # ------------------------------------------------------------- receiving

    def _heard_heartbeat(self, msg: mavlink2.MAVLink_message, t_rx: float) -> None:
        if int(msg.type) == mavlink2.MAV_TYPE_GCS:
            self._gcs_heard = t_rx

    def _boot_ended(self) -> None:
        """PX4 keeps the mode it has when its boot ends."""

    def _set_attitude_target(self, msg: mavlink2.MAVLink_message, t_rx: float) -> None:
        mask = int(msg.type_mask)
        q = (float(msg.q[0]), float(msg.q[1]), float(msg.q[2]), float(msg.q[3]))
        norm = math.sqrt(sum(x * x for x in q))
        ignored = mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
        ignored |= mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        thrust = float(msg.thrust)
        if mask & ignored or not abs(norm - 1.0) <= QUATERNION_TOLERANCE or not 0 <= thrust <= 1:
            self.rejected_setpoints += 1
            return
        if t_rx - self._last_setpoint > SIGNAL_GAP_S:
            self._signal_since = t_rx
        self._last_setpoint = t_rx
        roll, pitch, yaw = euler_ned_to_enu(*euler_from_quaternion(q))
        self._offboard.append(_Offboard(t_rx, roll, pitch, yaw, thrust))
        horizon = t_rx - self.cfg.sim.px4.delay_s
        while len(self._offboard) > 1 and self._offboard[1].t <= horizon:
            self._offboard.popleft()

    def _command_long(self, msg: mavlink2.MAVLink_message) -> int:
        cmd = int(msg.command)
        if cmd == mavlink2.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return DENIED
            main, sub = int(msg.param2), int(msg.param3)
            for mode in PX4_MODES.values():
                if (mode.main, mode.sub) == (main, sub):
                    return self._px4_mode(mode.px4_name)
            return DENIED
        if cmd == mavlink2.MAV_CMD_NAV_LAND:
            return self._px4_mode("AUTO.LAND")
        if cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                return self._px4_arm()
            if not self.landed and int(msg.param2) != FORCE_DISARM:
                return DENIED
            if self._armed:
                self._disarm("command")
            return ACCEPTED
        if cmd == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL and int(msg.param1) == (
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT
        ):
            return FAILED
        if cmd in PASSED_ON:
            return super()._command_long(msg)
        return UNSUPPORTED

    def _px4_mode(self, name: str) -> int:
        if name not in SIMULATED:
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, f"{name} not available")
            return DENIED
        if name == "OFFBOARD":
            if not self.offboard_signal:
                self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Offboard: no setpoint stream")
                return TEMPORARILY_REJECTED
            self._mode = name
            self._guidance = Guidance.ATTITUDE
        else:
            self._mode = name
            self._hold_or_idle()
            if name == "AUTO.LAND":
                self._guidance = Guidance.LAND
            elif name == "AUTO.RTL" and self._guidance is Guidance.POSITION:
                self._p_target[:2] = 0.0
                self._guidance = Guidance.RETURN
        log.info("sim px4: mode", mode=name)
        return ACCEPTED

    def _hold_or_idle(self) -> None:
        if self._armed and not self.landed:
            self._hold_here()
            af = self.airframe
            hover = self._thrust if self._thrust > 0 else G
            self._climb.reset(float(af.p_I[2]), float(af.v_I[2]), hover)
        else:
            self._guidance = Guidance.IDLE
            self._yaw_hold = self.rpy[2]

    def _px4_arm(self) -> int:
        if self._armed:
            return ACCEPTED
        if self._mode not in ARMABLE:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, f"Arming denied: {self._mode}")
            return DENIED
        if not self.ekf_ready:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Arming denied: no position")
            return DENIED
        self._armed = True
        self._climb.reset(float(self.airframe.p_I[2]), 0.0, G)
        self._yaw_hold = self.rpy[2]
        log.info("sim px4: armed", mode=self._mode)
        self._statustext(mavlink2.MAV_SEVERITY_INFO, "Armed by external command")
        return ACCEPTED

    # ------------------------------------------------------------- flying

    def _delayed_offboard(self) -> _Offboard:
        t_seen = self.time_s - self.cfg.sim.px4.delay_s
        newest = self._offboard[0]
        for sp in self._offboard:
            if sp.t > t_seen:
                break
            newest = sp
        return newest

    def _attitude_loop(self) -> Px4Attitude:
        return Px4Attitude(self.cfg.sim.px4)

    def _command(self, landed: bool) -> tuple[float, float, float, float]:
        """In OFFBOARD the setpoint's attitude; the climb slot carries the net vertical
        acceleration its thrust gives [m/s^2], positive when it lifts the vehicle off."""
        if self._mode == "OFFBOARD" and self.time_s - self._last_setpoint > self.com_of_loss_t_s:
            log.info("sim px4: offboard signal lost, holding")
            self.offboard_losses += 1
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, "Offboard signal lost: Hold")
            self._mode = "AUTO.LOITER"
            self._hold_or_idle()
        if self._mode != "OFFBOARD":
            return super()._command(landed)
        sp = self._delayed_offboard()
        lift = sp.thrust * self.ap.thrust_to_weight * G - G
        return sp.roll, sp.pitch, sp.yaw, lift

    def _vertical(self, dt: float, climb_c: float, R_I_B: Vec) -> float:
        if self._mode != "OFFBOARD":
            return super()._vertical(dt, climb_c, R_I_B)
        return self._delayed_offboard().thrust * self.ap.thrust_to_weight * G

    # --------------------------------------------------------------- sending

    def _disarm_text(self, why: str) -> str:
        return "Disarmed by external command" if why == "command" else "Disarmed by landing"

    def _statustext(self, severity: int, text: str) -> None:
        if self.time_s - self._gcs_heard <= GCS_HEARD_S:
            super()._statustext(severity, text)

    def _system_status(self) -> int:
        if not self.booted:
            return int(mavlink2.MAV_STATE_UNINIT)
        return super()._system_status()

    def _heartbeat(self) -> mavlink2.MAVLink_message:
        mode = MODES_BY_PX4_NAME[self._mode]
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode.main in (4, 6):
            base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        if self._armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        return self._mav.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR,
            mavlink2.MAV_AUTOPILOT_PX4,
            base,
            mode.custom_mode,
            mavlink2.MAV_STATE_ACTIVE if self._armed else mavlink2.MAV_STATE_STANDBY,
        )


def make_sim_autopilot(
    stream: ByteStream,
    cfg: Config,
    airframe: Airframe,
    *,
    on_release: Callable[[], None] | None = None,
    signing_key: bytes | None = None,
) -> SimAutopilot:
    """The simulated autopilot ``[links] autopilot`` names: SimPx4 for "px4", else ArduCopter."""
    kind = SimPx4 if cfg.links.autopilot == "px4" else SimAutopilot
    return kind(stream, cfg, airframe, on_release=on_release, signing_key=signing_key)
