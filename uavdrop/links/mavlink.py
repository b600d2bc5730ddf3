"""The MAVLink link to an ArduPilot Copter: telemetry in, commands and attitude setpoints out.

This is the code that flies the real vehicle. It speaks MAVLink 2 (pymavlink's ``ardupilotmega``
dialect, parsing only: no pymavlink I/O) over any :class:`~uavdrop.links.transport.ByteStream`,
so the same class runs over UDP, TCP, a serial port or an in-memory pipe.

All NED/FRD <-> ENU/FLU and unit conversions of the application live here: what it writes into
``SharedState.vehicle`` is ENU/FLU and SI, stamped with the companion-clock time of the
measurement (the autopilot's ``time_boot_ms``/``time_usec`` mapped through :class:`ClockOffset`).

Setpoints follow ArduPilot Copter's GUIDED reading of SET_ATTITUDE_TARGET (GUID_OPTIONS bit 3
clear): type_mask 7 (body rates ignored), a NED/FRD unit quaternion, thrust read as a climb rate
(0.5 holds height, 1 climbs at WPNAV_SPEED_UP, 0 descends at WPNAV_SPEED_DN).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import math
from collections.abc import Awaitable, Callable

import numpy as np
import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.dialects.v20 import development as mavlink_development

from uavdrop.config import LinksConfig, VehicleConfig
from uavdrop.links.autopilot import CommandError
from uavdrop.links.nav_consistency import NavConsistency
from uavdrop.links.nav_frame import NavFrame
from uavdrop.links.signing import enable_signing
from uavdrop.links.transport import ByteStream, StreamClosedError
from uavdrop.model.frames import (
    T_FLU_FRD,
    euler_enu_to_ned,
    euler_ned_to_enu,
    euler_rates,
    euler_to_matrix,
    ned_to_enu,
    quaternion_from_euler,
)
from uavdrop.state import Setpoint, SharedState, Vec, VehicleState

log = structlog.get_logger(__name__)

G = 9.80665
"""standard gravity [m/s^2] (SCALED_IMU's milli-g unit and the gravity removed from a_I)"""

COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
}
"""ArduCopter flight-mode names and their HEARTBEAT custom_mode numbers"""

AUTOPILOT_COMPONENT = mavlink2.MAV_COMP_ID_AUTOPILOT1
ATTITUDE_THRUST_MASK = 0b0000_0111
"""SET_ATTITUDE_TARGET type_mask: the three body rates ignored, attitude and thrust used"""
HEARTBEAT_REQUEST_HZ = 5.0
"""autopilot heartbeat rate asked for, so a pilot's mode change is seen within 0.2 s [Hz]"""
SYS_STATUS_HZ = 1.0
"""requested SYS_STATUS (battery) rate [Hz]: slow data, kept off the telemetry budget"""
GPS_RAW_HZ = 5.0
"""requested GPS_RAW_INT (the fix) and EKF_STATUS_REPORT rate [Hz]"""
POSITION_FRESH_S = 1.0
"""LOCAL_POSITION_NED newer than this means the autopilot has a position estimate [s]"""
IMU_PREFERENCE_S = 1.0
"""SCALED_IMU is ignored while a HIGHRES_IMU arrived within this long [s]"""
ACK_TIMEOUT_S = 1.0
"""wait for a COMMAND_ACK before resending the command [s]"""
COMMAND_TRIES = 3
"""COMMAND_LONG sends (first one included) before a command counts as unanswered"""
ARM_RETRY_S = 1.0
"""pause between arming attempts while pre-arm checks fail [s]"""
MODE_CONFIRM_S = 2.5
"""how long a HEARTBEAT may take to report a mode the autopilot acknowledged [s] (PX4's
heartbeat comes at 1 Hz; ArduPilot's at 1 Hz until request_intervals asks for 5 Hz)"""
MODE_TRIES = 4
"""mode requests (first one included) before a mode that does not hold is an error"""
STATUSTEXT_CHARS = 50
"""longest STATUSTEXT text (one chunk) [characters]"""
NAMED_VALUE_CHARS = 10
"""longest NAMED_VALUE_FLOAT name [characters]"""


def mode_name(custom_mode: int) -> str:
    """ArduCopter mode name of a HEARTBEAT custom_mode (``MODE_<n>`` when unknown)."""
    for name, number in COPTER_MODES.items():
        if number == custom_mode:
            return name
    return f"MODE_{custom_mode}"


def climb_to_thrust(climb_mps: float, speed_up_mps: float, speed_dn_mps: float) -> float:
    """SET_ATTITUDE_TARGET thrust in [0, 1] asking ArduPilot GUIDED for ``climb_mps`` (up > 0).

    0.5 holds height; 0.5 + climb / (2 WPNAV_SPEED_UP) above, 0.5 + climb / (2 WPNAV_SPEED_DN)
    below, clamped, so a request beyond the autopilot's climb limits saturates there.
    """
    speed = speed_up_mps if climb_mps > 0 else speed_dn_mps
    return min(1.0, max(0.0, 0.5 + climb_mps / (2.0 * speed)))


def check_setpoint(sp: Setpoint) -> None:
    """Raise ValueError naming the field when a setpoint value is not finite."""
    for name in ("roll", "pitch", "yaw", "climb_mps"):
        if not math.isfinite(getattr(sp, name)):
            raise ValueError(f"setpoint {name} = {getattr(sp, name)!r}: must be finite")


def command_name(command: int) -> str:
    """MAV_CMD name of a command number."""
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


def result_name(result: int | None) -> str:
    """MAV_RESULT name of a COMMAND_ACK result (``no ack`` for None)."""
    if result is None:
        return "no ack"
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT_{result}"


TRIM_S = 0.003
"""a bin whose least delay lies this far above the fitted line is left out of the fit [s]"""
TRIM_PASSES = 3
"""fits of the offset line, each without the bins above the previous one"""
MAX_DRIFT = 0.02
"""largest clock-rate difference believed [s/s]: PX4 SITL in lockstep ran 1.0-1.5 % slow, and a
sender that stalls and then catches up (a starved PX4) must not bend the line further"""


FOREIGN_IDS = frozenset({8, 380, 410, 411}) | (
    frozenset(mavlink_development.mavlink_map) - frozenset(mavlink2.mavlink_map)
)
"""ids of MAVLink messages newer than pymavlink's ardupilotmega dialect: those PX4 v1.17 streams
(measured on its SITL: 8, 380, 410 EVENT, 411 CURRENT_EVENT_SEQUENCE, 436 CURRENT_MODE) and
development.xml's"""
STANDING_CLIMB_MPS = 0.15
"""a disarmed vehicle climbing slower than this stands on the ground: PX4's local height
wanders there at up to 0.06 m/s, its take-off passes this speed within 2 cm of the ground
[m/s]"""
SILENCE_S = 0.8
"""after the autopilot was silent this long its mode is unknown until its next HEARTBEAT, and
nothing that steers is sent: below PX4's COM_OF_LOSS_T (1 s), so a silence that may have
ended OFFBOARD (or a failsafe that began meanwhile) is never answered with a setpoint [s]"""
MAVLINK2_HEADER_LEN = 10
"""STX, length, two flag bytes, sequence, system, component, 3-byte message id [bytes]"""


def _frame_id(buf: bytes | bytearray) -> int:
    """The message id in a raw MAVLink 2 frame's header."""
    return int.from_bytes(bytes(buf[7:10]), "little")


class ClockOffset:
    """Maps the autopilot's boot clock onto the companion's loop clock, following a rate difference.

    Each stamped message gives ``t_receive - t_boot`` = offset(t) + latency, latency >= 0. The
    smallest such difference per ``bin_s`` of boot time is the offset seen with the least
    latency; a straight line through those minima over the last ``window_s`` (least squares,
    refitted without the bins more than TRIM_S above it: seconds in which every message came
    late because the sender stalled) is the offset and its drift, so an autopilot clock that
    runs slow (PX4 SITL in lockstep: 1-1.5 % here) maps without lagging. The line is lowered to
    the lowest kept minimum, and a mapped time is never later than its reception.
    With one bin only (the first ``bin_s``) the offset is that bin's minimum. A boot clock that
    jumps back (autopilot reboot) restarts the estimate.
    """

    def __init__(self, window_s: float = 10.0, bin_s: float = 1.0) -> None:
        self.window_s = window_s
        self.bin_s = bin_s
        # boot-time bin: (least offset, the boot time and the receive time it was seen at)
        self._bins: dict[int, tuple[float, float, float]] = {}
        self._line = (0.0, 0.0, 0.0)  # (t_boot reference, offset there, drift [s/s])
        self._last_boot = -math.inf

    @property
    def drift(self) -> float:
        """The fitted rate of change of the offset [s/s] (the companion clock's rate over the
        autopilot's, minus 1)."""
        return self._line[2]

    def to_local(self, t_boot_s: float, t_receive: float) -> float:
        """Companion time [s] of a measurement stamped ``t_boot_s``, received at ``t_receive``."""
        if t_boot_s < self._last_boot - 1.0:
            self._bins.clear()
        self._last_boot = t_boot_s
        offset = t_receive - t_boot_s
        key = math.floor(t_boot_s / self.bin_s)
        best = self._bins.get(key)
        if best is None or offset < best[0]:
            self._bins[key] = (offset, t_boot_s, t_receive)
            stale = [k for k, b in self._bins.items() if t_receive - b[2] > self.window_s]
            for old in stale:
                del self._bins[old]
            self._fit()
        t0, off0, drift = self._line
        return min(t_receive, t_boot_s + off0 + drift * (t_boot_s - t0))

    def _fit(self) -> None:
        keys = sorted(self._bins)
        t = np.array([self._bins[k][1] for k in keys])
        mins = np.array([self._bins[k][0] for k in keys])
        t0 = float(t[-1])
        if len(t) < 3:
            self._line = (t0, float(np.min(mins)), 0.0)
            return
        keep = np.ones(len(t), dtype=bool)
        for _ in range(TRIM_PASSES):  # bins where every message came late (the sender stalled)
            drift, icpt = np.polyfit(t[keep] - t0, mins[keep], 1)
            drift = min(MAX_DRIFT, max(-MAX_DRIFT, float(drift)))
            icpt = float(np.median(mins[keep] - drift * (t[keep] - t0)))
            resid = mins - (icpt + drift * (t - t0))
            keep = resid <= TRIM_S
            if keep.sum() < 3:
                break
        off0 = float(np.min((mins - drift * (t - t0))[keep])) if keep.sum() >= 3 else icpt
        self._line = (t0, float(off0), float(drift))


class GroundReference:
    """Heights above the ground where the vehicle armed, from the autopilot's local z.

    The autopilot's local origin need not lie on the ground (PX4 SITL: -1.08 to +0.05 m), and
    on the ground its local height wanders (PX4: 0.1 m within seconds). While a HEARTBEAT says
    the vehicle is disarmed, the reference is the newest local height measured while it climbed
    slower than STANDING_CLIMB_MPS; once armed it stays there. A take-off that starts before the
    next HEARTBEAT reports the arming (PX4's come at 1 Hz) is climbing, so it does not move the
    reference. Before any HEARTBEAT it is 0 (the local origin). The application's ``p_I`` z and
    the take-off height are measured from it; the SITL coupling (``sim/sitl.py``) applies the
    same rule to the same bytes.
    """

    def __init__(self) -> None:
        self.armed: bool | None = None
        """the newest HEARTBEAT's armed flag (None: no HEARTBEAT yet)"""
        self.z_ground_m = 0.0
        """the local height of the ground where the vehicle armed (or stands) [m, up]"""

    def height(self, z_up_m: float, vz_up_mps: float) -> float:
        """Height above the reference of a local height ``z_up_m`` measured while climbing at
        ``vz_up_mps`` [m, m/s]."""
        if self.armed is False and abs(vz_up_mps) < STANDING_CLIMB_MPS:
            self.z_ground_m = z_up_m
        return z_up_m - self.z_ground_m


class MavlinkLink:
    """The companion's MAVLink link to ArduPilot; the single writer of ``state.vehicle``.

    ``run()`` must be running (as a task) for anything to be received; the command helpers
    wait for COMMAND_ACKs that ``run()`` delivers. Writes ``state.health.mavlink_errors`` (bad
    or undecodable bytes) and ``state.health.setpoints_sent``.
    """

    def __init__(
        self,
        stream: ByteStream,
        links: LinksConfig,
        vehicle: VehicleConfig,
        state: SharedState,
        *,
        signing_key: bytes | None = None,
    ) -> None:
        self.stream = stream
        self.links = links
        self.vehicle = vehicle
        self.state = state
        self.target_system = links.source_system
        self.last_statustext = ""
        """the newest STATUSTEXT from the autopilot (e.g. why arming was refused)"""
        self.imu_message = ""
        """the acceleration source request_intervals() obtained: HIGHRES_IMU, SCALED_IMU or ''"""
        self.received: collections.Counter[str] = collections.Counter()
        """messages decoded, by type (preflight measures the telemetry rates with it)"""
        self.foreign_ids: collections.Counter[int] = collections.Counter()
        """messages of ids this dialect does not know, from the autopilot, by id"""
        self._mav = mavlink2.MAVLink(
            None, srcSystem=links.source_system, srcComponent=links.source_component
        )
        self._mav.robust_parsing = True
        if signing_key is not None:
            enable_signing(self._mav, signing_key)
        self._clock = ClockOffset()
        self.ground = GroundReference()
        """where heights are measured from (the ground where the vehicle armed)"""
        self._nav = NavConsistency()
        self._frame = NavFrame(links.position_pull_s, links.position_reset_m)
        self._acks: dict[int, asyncio.Future[int]] = {}
        self._command_lock = asyncio.Lock()
        self._heartbeat = asyncio.Event()
        self._t0: float | None = None
        self._t_position_rx = -math.inf
        self._t_highres_rx = -math.inf
        self._R_I_B: Vec = np.eye(3)
        self._t_rx: float | None = None
        self._mode_stale = False

    def mode_known(self) -> bool:
        """Whether the autopilot's mode is current: no silence of SILENCE_S now, nor since the
        last HEARTBEAT. Before anything was received there is nothing to doubt."""
        if self._t_rx is None:
            return True
        return not self._mode_stale and self._now() - self._t_rx <= SILENCE_S

    # ------------------------------------------------------------------ sending

    def _now(self) -> float:
        now = asyncio.get_running_loop().time()
        if self._t0 is None:
            self._t0 = now
        return now

    def _boot_ms(self) -> int:
        now = self._now()
        assert self._t0 is not None
        return int((now - self._t0) * 1000.0) % (1 << 32)

    def _send(self, msg: mavlink2.MAVLink_message) -> None:
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self.stream.write(buf)

    def send_heartbeat(self) -> None:
        """One companion HEARTBEAT (onboard controller, no autopilot)."""
        self._send(
            self._mav.heartbeat_encode(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )
        )

    def send_setpoint(self, sp: Setpoint) -> None:
        """Send ``sp`` (ENU/FLU angles, climb rate up) as ArduPilot GUIDED's SET_ATTITUDE_TARGET.

        Raises ValueError, sending nothing, when a value is not finite; sends nothing (counted in
        ``state.health.setpoints_withheld``) while the autopilot's mode is not known
        (:meth:`mode_known`).
        """
        check_setpoint(sp)
        if not self.mode_known():
            self.state.health.setpoints_withheld += 1
            return
        roll, pitch, yaw = euler_enu_to_ned(sp.roll, sp.pitch, sp.yaw)
        q = quaternion_from_euler(roll, pitch, yaw)
        thrust = climb_to_thrust(
            sp.climb_mps, self.vehicle.wpnav_speed_up_mps, self.vehicle.wpnav_speed_dn_mps
        )
        self._send(
            self._mav.set_attitude_target_encode(
                self._boot_ms(),
                self.target_system,
                AUTOPILOT_COMPONENT,
                ATTITUDE_THRUST_MASK,
                q,
                0.0,
                0.0,
                0.0,
                thrust,
            )
        )
        self.state.health.setpoints_sent += 1

    def send_statustext(
        self, severity: int, text: str, chunk_id: int = 0, chunk_seq: int = 0
    ) -> None:
        """One STATUSTEXT (MAV_SEVERITY ``severity``, at most 50 ASCII characters) for the GCS.

        ``chunk_id`` (non-zero) and ``chunk_seq`` mark one part of a longer text (MAVLink 2's
        chunking: 50-character parts with one id, the last one shorter). Raises ValueError for
        a bad severity, a longer or non-ASCII text.
        """
        if not 0 <= severity <= mavlink2.MAV_SEVERITY_DEBUG:
            raise ValueError(f"STATUSTEXT severity {severity}: must be a MAV_SEVERITY (0..7)")
        if not text.isascii() or "\0" in text or len(text) > STATUSTEXT_CHARS:
            raise ValueError(
                f"STATUSTEXT {text!r}: must be at most {STATUSTEXT_CHARS} ASCII characters, no NUL"
            )
        self._send(self._mav.statustext_encode(severity, text.encode(), chunk_id, chunk_seq))

    def send_named_value(self, name: str, value: float) -> None:
        """One NAMED_VALUE_FLOAT ``name`` = ``value`` (name: 1-10 ASCII characters, no NUL)."""
        if not (0 < len(name) <= NAMED_VALUE_CHARS and name.isascii() and "\0" not in name):
            raise ValueError(
                f"NAMED_VALUE_FLOAT name {name!r}: must be 1 to {NAMED_VALUE_CHARS} ASCII "
                f"characters without NUL"
            )
        self._send(self._mav.named_value_float_encode(self._boot_ms(), name.encode(), value))

    async def command(self, command: int, *params: float) -> int:
        """Send COMMAND_LONG ``command`` with up to 7 params; the MAV_RESULT of its COMMAND_ACK.

        Resends (with an increasing confirmation) when no ACK comes within ACK_TIMEOUT_S;
        raises CommandError after COMMAND_TRIES sends without an answer.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        loop = asyncio.get_running_loop()
        async with self._command_lock:
            for confirmation in range(COMMAND_TRIES):
                ack: asyncio.Future[int] = loop.create_future()
                self._acks[command] = ack
                self._send(
                    self._mav.command_long_encode(
                        self.target_system, AUTOPILOT_COMPONENT, command, confirmation, *p
                    )
                )
                try:
                    async with asyncio.timeout(ACK_TIMEOUT_S):
                        return await ack
                except TimeoutError:
                    log.info("no command ack, resending", command=command_name(command))
                finally:
                    self._acks.pop(command, None)
        raise CommandError(
            f"{command_name(command)}: no COMMAND_ACK from system {self.target_system} after "
            f"{COMMAND_TRIES} tries of {ACK_TIMEOUT_S} s; is the link up and run() running?",
            command,
            None,
        )

    async def _command_ok(self, what: str, command: int, *params: float) -> None:
        result = await self.command(command, *params)
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            said = f"; autopilot said {self.last_statustext!r}" if self.last_statustext else ""
            raise CommandError(f"{what}: refused with {result_name(result)}{said}", command, result)

    async def set_mode(self, name: str) -> None:
        """Switch to ArduCopter mode ``name`` (a COPTER_MODES key, e.g. GUIDED, LAND).

        Returns once a HEARTBEAT reports the mode (``state.vehicle.mode``), re-requesting it when
        the autopilot acknowledged it and then reported another (ArduCopter replaces a mode set
        while it boots by its boot mode). Raises ValueError for an unknown name and CommandError
        when refused or when the mode does not hold.
        """
        key = name.upper()
        number = COPTER_MODES.get(key)
        if number is None:
            raise ValueError(
                f"flight mode {name!r}: unknown; known modes: {', '.join(COPTER_MODES)}"
            )

        async def request() -> None:
            await self._command_ok(
                f"set mode {key}",
                mavlink2.MAV_CMD_DO_SET_MODE,
                mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                number,
            )

        await self._until_mode(key, request)

    async def _until_mode(self, key: str, request: Callable[[], Awaitable[None]]) -> None:
        """``request()`` the mode ``key`` until a HEARTBEAT reports it, MODE_TRIES times at most."""
        loop = asyncio.get_running_loop()
        for _ in range(MODE_TRIES):
            await request()
            deadline = loop.time() + MODE_CONFIRM_S
            while loop.time() < deadline:
                if self.state.vehicle.mode == key:
                    return
                self._heartbeat.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(max(0.0, deadline - loop.time())):
                        await self._heartbeat.wait()
            log.info(
                "mode acknowledged but not reported, asking again",
                mode=key,
                reported=self.state.vehicle.mode,
            )
        raise CommandError(
            f"set mode {key}: acknowledged {MODE_TRIES} times but the autopilot keeps reporting "
            f"{self.state.vehicle.mode!r} (still booting, or a pilot/RC switch holds the mode?)",
            mavlink2.MAV_CMD_DO_SET_MODE,
            mavlink2.MAV_RESULT_ACCEPTED,
        )

    async def arm(self, timeout_s: float = 60.0) -> None:
        """Arm, resending every ARM_RETRY_S while pre-arm checks refuse, for up to ``timeout_s``.

        Returns when the arm command is ACCEPTED or a HEARTBEAT shows the motors armed; raises
        CommandError after ``timeout_s`` with the last refusal and STATUSTEXT.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        result: int | None = None
        while True:
            with contextlib.suppress(CommandError):
                result = await self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            if result == mavlink2.MAV_RESULT_ACCEPTED or self.state.vehicle.armed:
                return
            if loop.time() + ARM_RETRY_S > deadline:
                break
            log.info(
                "arming refused, retrying", result=result_name(result), why=self.last_statustext
            )
            await asyncio.sleep(ARM_RETRY_S)
        raise CommandError(
            f"arm: not armed after {timeout_s} s (last answer {result_name(result)}, "
            f"autopilot said {self.last_statustext!r}); check its pre-arm messages",
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
            result,
        )

    async def disarm(self) -> None:
        """Stop the motors (MAV_CMD_COMPONENT_ARM_DISARM 0); CommandError when refused."""
        await self._command_ok("disarm", mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    async def takeoff(self, alt_m: float) -> None:
        """Start a GUIDED take-off to ``alt_m`` above home (where it armed) [m]; returns once it is
        accepted."""
        if not alt_m > 0:
            raise ValueError(f"takeoff alt_m = {alt_m!r}: must be a positive height [m]")
        await self._command_ok(
            f"take off to {alt_m} m", mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m
        )

    async def land(self) -> None:
        """Switch to LAND: descend where it is and disarm on touchdown. CommandError while the
        autopilot's mode is not known (after a silence, until its next HEARTBEAT)."""
        if not self.mode_known():
            raise CommandError(
                "LAND: the autopilot's mode is unknown since the link went silent; "
                "waiting for its next HEARTBEAT",
                mavlink2.MAV_CMD_DO_SET_MODE,
                None,
            )
        await self.set_mode("LAND")

    async def request_intervals(self) -> None:
        """Ask for ATTITUDE, LOCAL_POSITION_NED and an IMU at telemetry_hz, SYS_STATUS slowly.

        HIGHRES_IMU is asked for first, SCALED_IMU if it is refused; ``imu_message`` says which
        one streams ('' if neither: ``a_I`` then stays zero). Raises CommandError when
        ATTITUDE or LOCAL_POSITION_NED is refused.
        """
        hz = self.links.telemetry_hz
        for msg_id in (
            mavlink2.MAVLINK_MSG_ID_ATTITUDE,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        ):
            await self._set_interval(msg_id, hz)
        self.imu_message = ""
        for msg_id in (mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink2.MAVLINK_MSG_ID_SCALED_IMU):
            name = mavlink2.mavlink_map[msg_id].msgname
            try:
                await self._set_interval(msg_id, hz)
            except CommandError as exc:
                log.warning("imu stream refused", message=name, error=str(exc))
                continue
            self.imu_message = name
            break
        try:  # a mode change (a pilot taking over) must be seen in well under a second
            await self._set_interval(mavlink2.MAVLINK_MSG_ID_HEARTBEAT, HEARTBEAT_REQUEST_HZ)
        except CommandError as exc:
            log.warning("faster heartbeat refused: mode changes seen within 1 s", error=str(exc))
        try:
            await self._set_interval(mavlink2.MAVLINK_MSG_ID_SYS_STATUS, SYS_STATUS_HZ)
        except CommandError as exc:
            log.warning("battery stream refused", error=str(exc))
        try:  # PX4 flies on in OFFBOARD with a runaway position when its GPS fails (measured)
            await self._set_interval(mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, GPS_RAW_HZ)
        except CommandError as exc:
            log.warning("GPS fix stream refused: a lost fix is not seen", error=str(exc))
        try:  # ArduCopter flies on in GUIDED through a GPS glitch, its position off (measured)
            await self._set_interval(mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT, GPS_RAW_HZ)
        except CommandError as exc:
            log.info("EKF status stream refused (PX4 has none)", error=str(exc))

    async def _set_interval(self, msg_id: int, hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for ``msg_id`` at ``hz`` [Hz]; CommandError if refused."""
        await self._command_ok(
            f"message interval of {mavlink2.mavlink_map[msg_id].msgname}",
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
            msg_id,
            1e6 / hz,
        )

    # ---------------------------------------------------------------- receiving

    async def wait_heartbeat(self, timeout_s: float) -> None:
        """Wait for the autopilot's next HEARTBEAT; TimeoutError after ``timeout_s``."""
        self._heartbeat.clear()
        try:
            async with asyncio.timeout(timeout_s):
                await self._heartbeat.wait()
        except TimeoutError:
            raise TimeoutError(
                f"no HEARTBEAT from autopilot system {self.target_system} within {timeout_s} s; "
                f"check links.mavlink_url and that run() is running"
            ) from None

    async def run(self) -> None:
        """Receive and decode forever, sending companion heartbeats at heartbeat_hz.

        Bad bytes are counted, never raised; returns nothing and ends only by cancellation or
        by StreamClosedError when the stream closes.
        """
        loop = asyncio.get_running_loop()
        beats = asyncio.create_task(self._send_heartbeats())
        try:
            while True:
                data = await self.stream.read()
                self.feed(data, loop.time())
        finally:
            beats.cancel()

    async def _send_heartbeats(self) -> None:
        period = 1.0 / self.links.heartbeat_hz
        with contextlib.suppress(StreamClosedError):
            while True:
                self.send_heartbeat()
                await asyncio.sleep(period)

    def feed(self, data: bytes, t_receive: float) -> None:
        """Decode received bytes (``t_receive``: companion time they arrived [s])."""
        if self._t_rx is not None and t_receive - self._t_rx > SILENCE_S:
            self._mode_stale = True
            log.warning(
                "autopilot was silent: its mode is unknown until its next HEARTBEAT",
                silent_s=round(t_receive - self._t_rx, 3),
            )
        self._t_rx = t_receive
        try:
            messages = self._mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises assorted errors on hostile input
            self.state.health.mavlink_errors += 1
            log.debug("mavlink parse error", error=str(exc))
            return
        for msg in messages:
            if isinstance(msg, mavlink2.MAVLink_unknown) and self._foreign(msg):
                # a message of a newer dialect from the autopilot: its CRC cannot be checked
                # without the definition, so it is counted apart, by id, not as an error
                self.state.health.mavlink_foreign += 1
                self.foreign_ids[_frame_id(msg.get_msgbuf())] += 1
                continue
            if msg.get_type() == "BAD_DATA" or isinstance(msg, mavlink2.MAVLink_unknown):
                self.state.health.mavlink_errors += 1
                continue
            if (
                msg.get_srcSystem() != self.target_system
                or msg.get_srcComponent() != AUTOPILOT_COMPONENT
            ):
                continue
            try:
                self._handle(msg, t_receive)
            except (ValueError, ArithmeticError, TypeError) as exc:
                self.state.health.mavlink_errors += 1
                log.warning("mavlink message not usable", message=msg.get_type(), error=str(exc))

    def _foreign(self, msg: mavlink2.MAVLink_message) -> bool:
        """Whether an undecoded frame is a known newer-dialect message from the autopilot (its
        raw header says); any other unknown id is a damaged frame."""
        buf = msg.get_msgbuf()
        return (
            len(buf) >= MAVLINK2_HEADER_LEN
            and buf[0] == mavlink2.PROTOCOL_MARKER_V2
            and (buf[5], buf[6]) == (self.target_system, AUTOPILOT_COMPONENT)
            and _frame_id(buf) in FOREIGN_IDS
        )

    def _addressed_to_us(self, msg: mavlink2.MAVLink_message) -> bool:
        """Whether a COMMAND_ACK answers us: its target (a MAVLink 2 extension, 0 when absent)
        is our system and component, or unset. A ground station or the simulator's world on the
        same link gets ACKs for its own commands, which must not answer ours."""
        system = int(getattr(msg, "target_system", 0))
        component = int(getattr(msg, "target_component", 0))
        return system in (0, self.links.source_system) and component in (
            0,
            self.links.source_component,
        )

    def _handle(self, msg: mavlink2.MAVLink_message, t_rx: float) -> None:
        kind = msg.get_type()
        self.received[kind] += 1
        v = self.state.vehicle
        new: VehicleState | None = None
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
                return
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            self.ground.armed = armed
            mode = self._mode_name(int(msg.custom_mode))
            self._mode_stale = False
            if (mode, armed) != (v.mode, v.armed):
                log.info("autopilot mode", mode=mode, armed=armed, was=v.mode)
            new = dataclasses.replace(v, t=max(v.t, t_rx), mode=mode, armed=armed)
            self._heartbeat.set()
        elif kind == "ATTITUDE":
            t = self._clock.to_local(msg.time_boot_ms / 1000.0, t_rx)
            rpy = euler_ned_to_enu(msg.roll, msg.pitch, msg.yaw)
            self._R_I_B = euler_to_matrix(*rpy)
            omega_B = T_FLU_FRD @ np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
            new = dataclasses.replace(
                v, t=max(v.t, t), rpy=rpy, rpy_rate=euler_rates(rpy, omega_B), t_attitude=t
            )
        elif kind == "LOCAL_POSITION_NED":
            t = self._clock.to_local(msg.time_boot_ms / 1000.0, t_rx)
            self._t_position_rx = t_rx
            p_I = ned_to_enu(np.array([msg.x, msg.y, msg.z]))
            v_I = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]))
            p_I[2] = self.ground.height(float(p_I[2]), float(v_I[2]))
            frame = self._frame.update if self.ground.armed else self._frame.restart
            p_I = frame(t, p_I, v_I)
            new = dataclasses.replace(
                v,
                t=max(v.t, t),
                p_I=p_I,
                v_I=v_I,
                t_position=t,
                nav_residual_m=self._nav.add(t, p_I, v_I),
            )
        elif kind == "HIGHRES_IMU":
            self._t_highres_rx = t_rx
            t = self._clock.to_local(msg.time_usec / 1e6, t_rx)
            new = self._with_accel(v, t, np.array([msg.xacc, msg.yacc, msg.zacc]))
        elif kind == "SCALED_IMU":
            if t_rx - self._t_highres_rx < IMU_PREFERENCE_S:
                return
            t = self._clock.to_local(msg.time_boot_ms / 1000.0, t_rx)
            f_FRD = np.array([msg.xacc, msg.yacc, msg.zacc]) * (G / 1000.0)
            new = self._with_accel(v, t, f_FRD)
        elif kind == "SYS_STATUS":
            mv = msg.voltage_battery
            new = dataclasses.replace(
                v, t=max(v.t, t_rx), battery_v=math.nan if mv == 0xFFFF else mv / 1000.0
            )
        elif kind == "GPS_RAW_INT":
            fix = int(msg.fix_type)
            lost = None
            if fix < mavlink2.GPS_FIX_TYPE_3D_FIX:  # from the first report without a 3-D fix
                lost = t_rx if v.t_gps_fix_lost is None else v.t_gps_fix_lost
            if fix != v.gps_fix:
                log.info("gps fix", fix_type=fix, was=v.gps_fix)
            new = dataclasses.replace(v, t=max(v.t, t_rx), gps_fix=fix, t_gps_fix_lost=lost)
        elif kind == "EKF_STATUS_REPORT":
            flags = int(msg.flags)
            doubt = bool(flags & mavlink2.EKF_GPS_GLITCHING) or not (
                flags & mavlink2.EKF_POS_HORIZ_ABS
            )
            since = None
            if doubt and v.armed:  # on the ground before the EKF has a position: no doubt yet
                since = t_rx if v.t_ekf_doubt is None else v.t_ekf_doubt
            if (since is None) != (v.t_ekf_doubt is None):
                log.warning("autopilot EKF position", trusted=since is None, flags=flags)
            new = dataclasses.replace(v, t=max(v.t, t_rx), t_ekf_doubt=since)
        elif kind == "STATUSTEXT":
            self._log_statustext(msg, t_rx)
        elif kind == "COMMAND_ACK" and self._addressed_to_us(msg):
            ack = self._acks.get(msg.command)
            if ack is not None and not ack.done() and msg.result != mavlink2.MAV_RESULT_IN_PROGRESS:
                ack.set_result(int(msg.result))
        has_position = t_rx - self._t_position_rx < POSITION_FRESH_S
        if new is None and has_position != v.has_position:
            new = v
        if new is not None:
            self.state.vehicle = dataclasses.replace(new, has_position=has_position)

    def _mode_name(self, custom_mode: int) -> str:
        """The application's mode name of a HEARTBEAT custom_mode (ArduCopter numbering)."""
        return mode_name(custom_mode)

    def _with_accel(self, v: VehicleState, t: float, f_FRD: Vec) -> VehicleState:
        """``v`` with a_I from a body FRD specific force [m/s^2] and the newest attitude."""
        a_I: Vec = self._R_I_B @ (T_FLU_FRD @ f_FRD) - np.array([0.0, 0.0, G])
        return dataclasses.replace(v, t=max(v.t, t), a_I=a_I)

    def _log_statustext(self, msg: mavlink2.MAVLink_message, t_rx: float) -> None:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("ascii", "replace")
        text = text.rstrip("\x00")
        self.last_statustext = text
        if msg.severity <= mavlink2.MAV_SEVERITY_WARNING:
            self.state.health.autopilot_warnings.append((t_rx, text))
            if self.state.vehicle.armed:
                self.state.vehicle = dataclasses.replace(
                    self.state.vehicle, t_autopilot_warning=t_rx
                )
        if msg.severity <= mavlink2.MAV_SEVERITY_ERROR:
            log.error("autopilot says", text=text, severity=int(msg.severity))
        elif msg.severity <= mavlink2.MAV_SEVERITY_WARNING:
            log.warning("autopilot says", text=text, severity=int(msg.severity))
        else:
            log.info("autopilot says", text=text, severity=int(msg.severity))
