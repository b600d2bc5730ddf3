"""SITL flights: the vehicle is an external autopilot SITL's; load, target, camera stay simulated.

The coupling is one way: :class:`SitlCoupler` reads the SITL's own telemetry (a tee on the
application's MAVLink stream, so no second connection is needed) and moves the world's pinned
vehicle there: where the SITL's simulation has its airframe (its truth messages, asked for on
the same stream: ``sitl_truth.py``), with the attitude the autopilot reports (ATTITUDE), or, from
a SITL that sends no truth, where the autopilot estimates it (LOCAL_POSITION_NED). The load
swings under it through the cable constraint, the camera renders from its pose, the load cell
reads the cable's tension. The SITL's vehicle does not feel the load
(ArduCopter's own slung-payload model, SIM_SLUP_*, can be enabled for that). The autopilot
speaks NED: this module converts at its edge, as the simulated autopilot does.

Time. The SITL's states reach us 10-30 ms after they were true (more on a busy machine), so the
world runs ``lag_s`` behind the loop clock: at loop time t it shows the SITL's state at
t - lag_s, interpolated in the history of received states, each stamped through the same
:class:`~uavdrop.links.mavlink.ClockOffset` mapping (the same bytes at the same receive times)
that the application uses for its own pose history. A frame rendered from the world is
stamped with the world's time and delivered ``[camera] latency_s`` after it, as a real camera's
(:func:`world_time` and ``SimCameraSource``). Past the newest state the pose is extrapolated
with the reported velocity and body rates.

Space. The world is laid around the SITL's vehicle as found: at the first armed HEARTBEAT the
world (vehicle, load under it, target and its arena) is moved to the vehicle's horizontal
position, and heights are measured from where it armed (the application's
:class:`~uavdrop.links.mavlink.GroundReference`, same rule on the same bytes). Until then the
world does not run, so the target's start delay counts from the moment the vehicle is ready.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.links.mavlink import ClockOffset, GroundReference
from uavdrop.links.nav_frame import NavFrame
from uavdrop.links.transport import ByteStream
from uavdrop.model.frames import euler_ned_to_enu, euler_to_matrix, ned_to_enu
from uavdrop.sim.faults import GCS_COMPONENT, GCS_SYSTEM
from uavdrop.sim.sitl_truth import TRUTH_KINDS, SitlTruth
from uavdrop.sim.timed_track import TimedTrack
from uavdrop.sim.world import STANDARD_GRAVITY_MPS2, World
from uavdrop.state import Vec

_log = structlog.get_logger(__name__)

MAX_EXTRAPOLATION_S = 0.2
"""longest extrapolation past the newest state; beyond it the pose is held [s]"""
TRUTH_PULL_S = 0.5
"""the world's vehicle integrates the truth's velocity and is pulled to its position with this
time constant [s]: the truth's positions come rounded to 1e-7 deg (1.1 cm), which as steps
would jerk the load"""


@dataclass(frozen=True)
class SitlPose:
    """The SITL vehicle's state at companion time ``t`` (I: ENU, heights above where it armed)."""

    t: float
    """companion (loop) time the state was true [s]"""
    p_I: Vec
    """position [m]"""
    v_I: Vec
    """velocity [m/s]"""
    rpy: tuple[float, float, float]
    """roll, pitch, yaw (ENU/FLU) [rad]"""
    rates: tuple[float, float, float]
    """d(roll, pitch, yaw)/dt, approximated by the body rates (ENU/FLU) [rad/s]"""


class SitlCoupler:
    """Drives the world's vehicle from the SITL's truth (or its LOCAL_POSITION_NED) and its
    ATTITUDE (module doc)."""

    def __init__(self, world: World, physics_hz: float, lag_s: float) -> None:
        world.pinned = True
        self.world = world
        self.dt = 1.0 / physics_hz
        self.lag_s = lag_s
        """how far the world runs behind the loop clock [s]"""
        self.messages = 0
        """SITL position and attitude messages used"""
        self.extrapolated = 0
        """world steps whose pose lay past the newest received state"""
        self.ready_t: float | None = None
        """loop time of the first armed HEARTBEAT (the world runs from then on) [s]"""
        self.offset_I: tuple[float, float] | None = None
        """where the world was moved to: the vehicle's east, north at arming [m]"""
        self.clock = ClockOffset()
        self.ground = GroundReference()
        self.truth = SitlTruth()
        self.source = "estimate"
        """what moves the world's vehicle: "truth" (the SITL's own state, sitl_truth.py) when it
        had arrived by arming, else "estimate" (the autopilot's LOCAL_POSITION_NED)"""
        self.send: Callable[[bytes], None] | None = None
        """writes to the SITL (set by :class:`TeeStream`): the truth's request"""
        self._position = TimedTrack()
        self._velocity = TimedTrack()
        self._attitude = TimedTrack(angles=True)
        self._rates = TimedTrack()
        self._stamp: tuple[float, float] | None = None
        self._truth_frame = NavFrame(TRUTH_PULL_S, reset_m=math.inf)
        self._steps = 0
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True

    def feed(self, data: bytes, t_receive: float) -> None:
        """Take the vehicle's state from the autopilot's bytes received at ``t_receive`` [s]."""
        for msg in self._mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                self.ground.armed = armed
                request = self.truth.request(msg.autopilot, t_receive)
                if request is not None and self.send is not None:
                    self.send(request)
                if armed and self.ready_t is None:
                    self._lay_world(t_receive)
            elif kind in TRUTH_KINDS:
                if self._stamp is not None:  # stamped as the newest stamped message (sitl_truth)
                    self.truth.take(msg, self._stamp[0] + t_receive - self._stamp[1], t_receive)
            elif kind == "LOCAL_POSITION_NED":
                t = self.clock.to_local(msg.time_boot_ms / 1000.0, t_receive)
                self._stamp = (t, t_receive)
                p = ned_to_enu(np.array([msg.x, msg.y, msg.z], dtype=float))
                v = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz], dtype=float))
                p[2] = self.ground.height(float(p[2]), float(v[2]))
                self._position.add(t, p)
                self._velocity.add(t, v)
                self.messages += 1
            elif kind == "ATTITUDE":
                t = self.clock.to_local(msg.time_boot_ms / 1000.0, t_receive)
                self._stamp = (t, t_receive)
                rpy = euler_ned_to_enu(msg.roll, msg.pitch, msg.yaw)
                self._attitude.add(t, np.array(rpy, dtype=float))
                # FRD body rates to FLU: roll rate kept, pitch and yaw rates negated
                self._rates.add(
                    t, np.array([msg.rollspeed, -msg.pitchspeed, -msg.yawspeed], dtype=float)
                )
                self.messages += 1

    def _lay_world(self, t: float) -> None:
        """Move the world to the vehicle where it armed; the world runs from ``t`` on."""
        newest = self._position.at(math.inf)
        east, north = (0.0, 0.0) if newest is None else (float(newest[0][0]), float(newest[0][1]))
        self.world.translate(east, north)
        self.offset_I = (east, north)
        self.ready_t = t
        if self.truth.anchor(np.array([east, north, 0.0])):
            self.source = "truth"
        else:
            _log.warning(
                "the SITL sent no truth by arming: the world follows the autopilot's estimate",
                truth_messages=self.truth.received,
            )

    def pose_at(self, t: float) -> SitlPose | None:
        """The SITL vehicle's state at companion time ``t`` (None before any state arrived): its
        attitude as the autopilot estimates it, its position and velocity from :attr:`source`."""
        truth = self.source == "truth"
        p = (self.truth.position if truth else self._position).at(t)
        v = (self.truth.velocity if truth else self._velocity).at(t)
        a = self._attitude.at(t)
        w = self._rates.at(t)
        if p is None or v is None or a is None or w is None:
            return None
        ahead_p = min(p[1], MAX_EXTRAPOLATION_S)
        ahead_a = min(a[1], MAX_EXTRAPOLATION_S)
        if p[1] > 0 or a[1] > 0:
            self.extrapolated += 1
        rpy = a[0] + ahead_a * w[0]
        return SitlPose(
            t=t,
            p_I=p[0] + ahead_p * v[0],
            v_I=v[0],
            rpy=(float(rpy[0]), float(rpy[1]), float(rpy[2])),
            rates=(float(w[0][0]), float(w[0][1]), float(w[0][2])),
        )

    async def run(self) -> None:
        """Step the world at the physics rate, ``lag_s`` behind the loop clock, forever."""
        loop = asyncio.get_running_loop()
        while True:
            self.step_to(loop.time())
            await asyncio.sleep(self.dt)

    def step_to(self, now: float) -> None:
        """Run the world's steps due by loop time ``now`` [s] (it shows ``now - lag_s``)."""
        if self.ready_t is None:
            return
        due = int((now - self.lag_s - self.ready_t) / self.dt)
        for k in range(self._steps + 1, due + 1):
            pose = self.pose_at(self.ready_t + k * self.dt)
            if pose is None:
                continue
            x, y, z = (float(c) for c in self._world_position(pose))
            self.world.drive_vehicle((x, y, max(0.0, z)), [float(c) for c in pose.v_I])
            self.world.step(self.dt, euler_to_matrix(*pose.rpy), STANDARD_GRAVITY_MPS2)
        self._steps = max(self._steps, due)

    def _world_position(self, pose: SitlPose) -> Vec:
        """Where the world's vehicle goes this step [m, I]: the estimate's position as it is;
        the truth's velocity integrated, pulled to its position (TRUTH_PULL_S)."""
        if self.source != "truth":
            return pose.p_I
        return self._truth_frame.update(pose.t, pose.p_I, pose.v_I)


def world_time(lag_s: float) -> Callable[[], float]:
    """The time the world shows now, on the loop clock: ``lag_s`` before the loop's time [s]."""
    loop = asyncio.get_running_loop()
    return lambda: loop.time() - lag_s


class TeeStream:
    """A ByteStream that also shows every received chunk to a :class:`SitlCoupler`."""

    def __init__(self, inner: ByteStream, coupler: SitlCoupler) -> None:
        self.inner = inner
        self.coupler = coupler
        coupler.send = inner.write

    def write(self, data: bytes) -> None:
        """Send to the SITL."""
        self.inner.write(data)

    async def read(self) -> bytes:
        """The SITL's next bytes, after the coupler has seen them (at the loop time the
        application will stamp them with: nothing awaits between this return and its feed)."""
        data = await self.inner.read()
        self.coupler.feed(data, asyncio.get_running_loop().time())
        return data

    def close(self) -> None:
        """Close the connection to the SITL."""
        self.inner.close()


async def sitl_pilot_takes_off(
    stream: ByteStream, coupler: SitlCoupler, autopilot: str, alt_m: float
) -> None:
    """A pilot (a ground station, system 255) arms the SITL, takes off to ``alt_m`` above where it
    armed [m] and leaves it holding there, for dry runs (``--sitl --dry-run``).

    ArduCopter: GUIDED, arm, NAV_TAKEOFF, LOITER once at height. PX4: MIS_TAKEOFF_ALT, arm,
    NAV_TAKEOFF (AUTO.TAKEOFF ends in AUTO.LOITER by itself).
    """
    mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)

    def command(cmd: int, *params: float) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        stream.write(bytes(mav.command_long_encode(1, 1, cmd, 0, *p).pack(mav)))

    px4 = autopilot == "px4"
    if px4:
        stream.write(
            bytes(
                mav.param_set_encode(
                    1, 1, b"MIS_TAKEOFF_ALT", alt_m, mavlink2.MAV_PARAM_TYPE_REAL32
                ).pack(mav)
            )
        )
    else:
        command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    while not coupler.ground.armed:
        command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        await asyncio.sleep(1.0)
    command(mavlink2.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, math.nan if px4 else alt_m)
    while True:
        pose = coupler.pose_at(math.inf)
        if pose is not None and float(pose.p_I[2]) >= 0.95 * alt_m:
            break
        await asyncio.sleep(0.1)
    if not px4:
        command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)
