"""The MAVLink link to a PX4 multicopter: offboard attitude with normalized thrust.

``[links] autopilot = "px4"``. The same telemetry as ArduPilot's link (ATTITUDE,
LOCAL_POSITION_NED, HIGHRES_IMU, SYS_STATUS; NED/FRD converted to ENU/FLU in the base class),
the same COMMAND_LONG arming, but PX4's flight modes and PX4's reading of SET_ATTITUDE_TARGET:

- Modes: the application keeps its (ArduPilot) vocabulary; :data:`PX4_MODES` maps each name to
  PX4's main/sub mode. "GUIDED" is OFFBOARD: the companion flies. HEARTBEAT custom_mode is
  ``main << 16 | sub << 24``; MAV_CMD_DO_SET_MODE takes param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
  param2 = main, param3 = sub.
- Setpoints: type_mask 7 (body rates ignored), NED/FRD quaternion, thrust normalized 0..1 (PX4
  has no climb-rate reading). The climb-rate setpoint becomes thrust here (:class:`ThrustLoop`:
  hover-thrust estimate, learnt in flight, and a PI vertical-speed loop).
- The offboard stream: PX4 enters OFFBOARD only after > 1 s of setpoints at > 2 Hz, and leaves
  it (COM_OBL_RC_ACT, e.g. Hold) when they stop for COM_OF_LOSS_T. So ``set_mode("GUIDED")``
  streams a setpoint of its own for :data:`OFFBOARD_PRESTREAM_S` first, and while in OFFBOARD a
  setpoint goes out at least every 1/px4_stream_hz: the application's newest one, re-sent with
  fresh thrust, or, before the application streams, the link's own (level, yaw kept, holding
  height or climbing to the take-off height; thrust 0 on the ground). When the application's
  setpoints stop for ``px4_setpoint_timeout_s`` the stream stops and PX4's own loss action
  takes over (the application sees the mode change). Leaving OFFBOARD for any other reason (a
  pilot) also stops it: never fight the pilot.
- Take-off: PX4's NAV_TAKEOFF would leave OFFBOARD (AUTO.TAKEOFF, then Hold), unlike ArduPilot's
  GUIDED take-off, so :meth:`Px4Link.takeoff` climbs in OFFBOARD on the thrust loop to the
  height above where it stands.

Why not mavsdk (not a dependency): its offboard streaming, telemetry and command calls run on
libcmavsdk's own threads, timers and sockets, so it cannot run over a
:class:`~uavdrop.links.transport.ByteStream` (memory pipes, the serial/pty code) nor on the
virtual-time loop of fast mode, which waits for nothing done in other threads (``clock.py``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass

import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config, LinksConfig, VehicleConfig
from uavdrop.links.autopilot import CommandError
from uavdrop.links.mavlink import (
    ATTITUDE_THRUST_MASK,
    AUTOPILOT_COMPONENT,
    POSITION_FRESH_S,
    G,
    MavlinkLink,
    check_setpoint,
)
from uavdrop.links.transport import ByteStream, StreamClosedError
from uavdrop.model.frames import euler_enu_to_ned, quaternion_from_euler
from uavdrop.state import Setpoint, SharedState

log = structlog.get_logger(__name__)


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 flight mode: its name in PX4 and its main/sub mode numbers."""

    px4_name: str
    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode of this mode (px4_custom_mode: main in bits 16-23, sub 24-31)."""
        return (self.main << 16) | (self.sub << 24)


PX4_MODES: dict[str, Px4Mode] = {
    "MANUAL": Px4Mode("MANUAL", 1),
    "ALT_HOLD": Px4Mode("ALTCTL", 2),
    "POSHOLD": Px4Mode("POSCTL", 3),
    "TAKEOFF": Px4Mode("AUTO.TAKEOFF", 4, 2),
    "LOITER": Px4Mode("AUTO.LOITER", 4, 3),
    "AUTO": Px4Mode("AUTO.MISSION", 4, 4),
    "RTL": Px4Mode("AUTO.RTL", 4, 5),
    "LAND": Px4Mode("AUTO.LAND", 4, 6),
    "ACRO": Px4Mode("ACRO", 5),
    "GUIDED": Px4Mode("OFFBOARD", 6),
    "STABILIZE": Px4Mode("STABILIZED", 7),
}
"""the application's mode names and the PX4 modes they stand for"""

OFFBOARD_PRESTREAM_S = 1.5
"""setpoints streamed before asking for OFFBOARD (PX4 wants > 1 s at > 2 Hz) [s]"""
KP_CLIMB = 4.0
"""vertical-speed loop: speed error to acceleration [1/s] (time constant 0.25 s)"""
KI_CLIMB = 4.0
"""hover-thrust adaptation: speed error integral to acceleration [1/s^2] (with KP: damping 1)"""
HOVER_MIN, HOVER_MAX = 0.05, 0.95
"""bounds of the hover-thrust estimate [-]"""
COS_TILT_MIN = 0.5
"""thrust tilt compensation stops growing beyond 60 deg of tilt [-]"""
MAX_LOOP_DT_S = 0.2
"""longest step the thrust loop integrates over (after a gap) [s]"""
KP_HEIGHT = 1.0
"""the link's own setpoint: height error to climb rate [1/s]"""
KV_HOLD = 0.5
"""the link's own setpoint: horizontal speed to braking acceleration [1/s]"""
HOLD_TILT_MAX = math.radians(10.0)
"""largest tilt of the link's own setpoint [rad]"""
AIRBORNE_M = 0.3
"""above this height over the local origin, entering OFFBOARD holds height instead of idling [m]"""


def px4_mode_name(custom_mode: int) -> str:
    """The application's name of a PX4 HEARTBEAT custom_mode (``PX4_<main>_<sub>`` if unknown)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, mode in PX4_MODES.items():
        if (mode.main, mode.sub) == (main, sub):
            return name
    return f"PX4_{main}_{sub}"


class ThrustLoop:
    """Climb rate to PX4's normalized thrust: t = h (1 + KP e / g) / cos(tilt), e = v_ref - v.

    ``h`` is the hover-thrust estimate, adapted as h <- h (1 + KI e dt / g), so with the true
    hover thrust h* the vertical dynamics v_dot = g (t cos / h*) - g become v_dot = KP e plus the
    integral term: a PI loop on vertical speed with the integrator acting as the weight's
    feed-forward, converging to h = h* (heavier with the load). The integration pauses while the
    thrust saturates in the error's direction (anti-windup).
    """

    def __init__(self, hover_thrust: float) -> None:
        if not HOVER_MIN <= hover_thrust <= HOVER_MAX:
            raise ValueError(
                f"hover_thrust = {hover_thrust!r}: must be in [{HOVER_MIN}, {HOVER_MAX}]"
            )
        self.hover = hover_thrust
        """hover-thrust estimate [-]"""

    def thrust(
        self, climb_ref_mps: float, climb_mps: float, cos_tilt: float, dt: float, adapt: bool
    ) -> float:
        """Thrust in [0, 1] for ``climb_ref_mps`` at measured ``climb_mps`` (up positive) [m/s],
        with the attitude's cos(roll) cos(pitch), after ``dt`` [s]; ``adapt`` learns hover."""
        err = climb_ref_mps - climb_mps
        raw = self.hover * (1.0 + KP_CLIMB * err / G) / max(cos_tilt, COS_TILT_MIN)
        saturated = (raw >= 1.0 and err > 0) or (raw <= 0.0 and err < 0)
        if adapt and not saturated:
            step = 1.0 + KI_CLIMB * err * min(max(dt, 0.0), MAX_LOOP_DT_S) / G
            self.hover = min(HOVER_MAX, max(HOVER_MIN, self.hover * step))
        return min(1.0, max(0.0, raw))


def tilt_for_accel(a_fwd: float, a_left: float) -> tuple[float, float]:
    """Roll and pitch (ENU/FLU) [rad] that accelerate forward / left by these [m/s^2]."""
    pitch = math.atan2(a_fwd, G)
    roll = -math.atan2(a_left * math.cos(pitch), G)
    return roll, pitch


class Px4Link(MavlinkLink):
    """The companion's MAVLink link to PX4 (module doc); the single writer of ``state.vehicle``.

    ``run()`` must be running for telemetry, acknowledgements and the offboard stream.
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
        super().__init__(stream, links, vehicle, state, signing_key=signing_key)
        self.thrust_loop = ThrustLoop(links.px4_hover_thrust)
        self._period = 1.0 / links.px4_stream_hz
        self._streaming = False
        self._in_offboard = False
        self._offboard_seen = False
        self._stream_since = math.inf
        self._last_emit = -math.inf
        self._app: Setpoint | None = None
        self._t_app = -math.inf
        self._z_target: float | None = None
        self._hold_yaw = 0.0

    @property
    def hover_thrust(self) -> float:
        """The current hover-thrust estimate [-]."""
        return self.thrust_loop.hover

    @property
    def streaming(self) -> bool:
        """Whether the offboard setpoint stream runs."""
        return self._streaming

    def _mode_name(self, custom_mode: int) -> str:
        return px4_mode_name(custom_mode)

    def send_heartbeat(self) -> None:
        """The companion's HEARTBEAT, and one as a ground station (component
        MAV_COMP_ID_MISSIONPLANNER): PX4 sends STATUSTEXT (why it refuses to arm or to switch
        mode) only on a link where it hears a MAV_TYPE_GCS heartbeat."""
        super().send_heartbeat()
        component = self._mav.srcComponent
        self._mav.srcComponent = mavlink2.MAV_COMP_ID_MISSIONPLANNER
        try:
            self._send(
                self._mav.heartbeat_encode(
                    mavlink2.MAV_TYPE_GCS,
                    mavlink2.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink2.MAV_STATE_ACTIVE,
                )
            )
        finally:
            self._mav.srcComponent = component

    # ---------------------------------------------------------------- the stream

    async def run(self) -> None:
        """Receive forever (see MavlinkLink.run) and keep the offboard stream alive."""
        keeper = asyncio.create_task(self._keep_streaming())
        try:
            await super().run()
        finally:
            keeper.cancel()

    async def _keep_streaming(self) -> None:
        loop = asyncio.get_running_loop()
        with contextlib.suppress(StreamClosedError):
            while True:
                now = loop.time()
                self._watch_mode()
                if self._streaming and now - self._last_emit >= self._period * 0.999:
                    if (
                        self._app is not None
                        and now - self._t_app > self.links.px4_setpoint_timeout_s
                    ):
                        self._stop_stream(
                            "application setpoints stopped; PX4 takes over after COM_OF_LOSS_T"
                        )
                    else:
                        self._emit(now)
                due = self._last_emit + self._period if self._streaming else now + self._period
                await asyncio.sleep(max(0.001, due - loop.time()))

    def _watch_mode(self) -> None:
        mode = self.state.vehicle.mode
        if not self._in_offboard:
            return
        if mode == "GUIDED":
            self._offboard_seen = True
        elif self._offboard_seen:
            self._stop_stream(f"PX4 left OFFBOARD for {mode}: not fighting it")

    def _stop_stream(self, why: str) -> None:
        if self._streaming:
            log.warning("px4 offboard stream stopped", why=why)
        self._streaming = False
        self._in_offboard = False
        self._offboard_seen = False
        self._stream_since = math.inf
        self._app = None
        self._z_target = None

    def _own_setpoint(self, now: float) -> tuple[float, float, float, float | None]:
        """Roll, pitch, yaw [rad] and climb [m/s] of the link's own setpoint; climb None = idle."""
        v = self.state.vehicle
        if self._z_target is None or not v.armed:
            return 0.0, 0.0, self._hold_yaw, None
        if now - v.t_position > POSITION_FRESH_S:
            return 0.0, 0.0, self._hold_yaw, 0.0
        c, s = math.cos(v.rpy[2]), math.sin(v.rpy[2])
        ax, ay = -KV_HOLD * float(v.v_I[0]), -KV_HOLD * float(v.v_I[1])
        roll, pitch = tilt_for_accel(c * ax + s * ay, -s * ax + c * ay)
        roll = min(HOLD_TILT_MAX, max(-HOLD_TILT_MAX, roll))
        pitch = min(HOLD_TILT_MAX, max(-HOLD_TILT_MAX, pitch))
        climb = KP_HEIGHT * (self._z_target - float(v.p_I[2]))
        return roll, pitch, self._hold_yaw, climb

    def _emit(self, now: float) -> None:
        """Send one SET_ATTITUDE_TARGET: the application's setpoint or the link's own (nothing
        while PX4's mode is not known, :meth:`mode_known`)."""
        if not self.mode_known():
            self.state.health.setpoints_withheld += 1
            return
        climb: float | None
        if self._app is not None:
            sp = self._app
            roll, pitch, yaw, climb = sp.roll, sp.pitch, sp.yaw, sp.climb_mps
        else:
            roll, pitch, yaw, climb = self._own_setpoint(now)
        thrust = 0.0
        if climb is not None:
            climb = min(self.vehicle.max_climb_mps, max(-self.vehicle.max_descent_mps, climb))
            v = self.state.vehicle
            fresh = now - v.t_position <= POSITION_FRESH_S
            measured = float(v.v_I[2]) if fresh else climb
            cos_tilt = math.cos(v.rpy[0]) * math.cos(v.rpy[1])
            dt = now - self._last_emit
            thrust = self.thrust_loop.thrust(climb, measured, cos_tilt, dt, adapt=fresh)
        q = quaternion_from_euler(*euler_enu_to_ned(roll, pitch, yaw))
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
        self._last_emit = now
        self.state.health.setpoints_sent += 1

    def send_setpoint(self, sp: Setpoint) -> None:
        """Fly ``sp`` (ENU/FLU angles, climb rate up): sent now with thrust from the climb loop,
        and re-sent by the stream until the next one. Raises ValueError when not finite."""
        check_setpoint(sp)
        now = self._now()
        self._app, self._t_app = sp, now
        self._z_target = None
        self._emit(now)

    # ---------------------------------------------------------------- commands

    async def set_mode(self, name: str) -> None:
        """Switch to the PX4 mode standing for ``name`` (a PX4_MODES key; "GUIDED" = OFFBOARD).

        "GUIDED" first streams setpoints for OFFBOARD_PRESTREAM_S. Any other mode stops the
        stream once PX4 accepted it. Returns once a HEARTBEAT reports the mode (PX4's come at
        1 Hz). Raises ValueError for an unknown name and CommandError when refused.
        """
        key = name.upper()
        mode = PX4_MODES.get(key)
        if mode is None:
            raise ValueError(f"flight mode {name!r}: unknown; known modes: {', '.join(PX4_MODES)}")
        what = f"set mode {key} (PX4 {mode.px4_name})"

        async def request() -> None:
            if key == "GUIDED":
                await self._enter_offboard(what, mode)
                return
            await self._command_ok(
                what,
                mavlink2.MAV_CMD_DO_SET_MODE,
                mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                mode.main,
                mode.sub,
            )
            self._stop_stream(f"switched to {mode.px4_name}")

        await self._until_mode(key, request)

    async def _enter_offboard(self, what: str, mode: Px4Mode) -> None:
        loop = asyncio.get_running_loop()
        if not self._streaming:
            v = self.state.vehicle
            self._app = None
            self._hold_yaw = v.rpy[2]
            airborne = v.armed and float(v.p_I[2]) > AIRBORNE_M
            self._z_target = float(v.p_I[2]) if airborne else None
            self._streaming = True
            self._stream_since = loop.time()
            self._emit(loop.time())
        wait = self._stream_since + OFFBOARD_PRESTREAM_S - loop.time()
        if wait > 0:
            await asyncio.sleep(wait)
        try:
            await self._command_ok(
                what,
                mavlink2.MAV_CMD_DO_SET_MODE,
                mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                mode.main,
                mode.sub,
            )
        except CommandError:
            self._stop_stream("OFFBOARD refused")
            raise
        self._in_offboard = True

    async def takeoff(self, alt_m: float) -> None:
        """Climb in OFFBOARD to ``alt_m`` above where the vehicle stands [m]; returns at once.

        Raises ValueError for a non-positive height and CommandError when not in OFFBOARD
        (call ``set_mode("GUIDED")`` and ``arm()`` first).
        """
        if not alt_m > 0:
            raise ValueError(f"takeoff alt_m = {alt_m!r}: must be a positive height [m]")
        if not self._in_offboard:
            raise CommandError(
                f"take off to {alt_m} m: PX4 is not in OFFBOARD; call set_mode('GUIDED') first",
                mavlink2.MAV_CMD_NAV_TAKEOFF,
                None,
            )
        v = self.state.vehicle
        self._app = None
        self._hold_yaw = v.rpy[2]
        self._z_target = float(v.p_I[2]) + alt_m
        log.info("px4 take-off in offboard", target_m=round(self._z_target, 2))


def make_autopilot_link(
    stream: ByteStream, cfg: Config, state: SharedState, *, signing_key: bytes | None = None
) -> MavlinkLink:
    """The link ``[links] autopilot`` names on ``stream``: Px4Link for "px4", else MavlinkLink."""
    kind = Px4Link if cfg.links.autopilot == "px4" else MavlinkLink
    return kind(stream, cfg.links, cfg.vehicle, state, signing_key=signing_key)
