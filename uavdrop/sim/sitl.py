"""SITL flights: the vehicle is an external autopilot SITL's; load, target, camera stay simulated.

The coupling is one way: :class:`SitlCoupler` reads the SITL's own telemetry (a tee on the
application's MAVLink stream, so no second connection is needed) and moves the world's pinned
vehicle there; the load swings under it through the cable constraint, the camera renders from
its pose, the load cell reads the cable's tension. The SITL's vehicle does not feel the load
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
import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.links.mavlink import ClockOffset, GroundReference
from uavdrop.links.transport import ByteStream
from uavdrop.model.frames import euler_ned_to_enu, euler_to_matrix, ned_to_enu
from uavdrop.sim.faults import GCS_COMPONENT, GCS_SYSTEM
from uavdrop.sim.world import STANDARD_GRAVITY_MPS2, World
from uavdrop.state import Vec

HISTORY_S = 2.0
"""how much of the SITL's reported states the coupler keeps [s]"""
MAX_EXTRAPOLATION_S = 0.2
"""longest extrapolation past the newest state; beyond it the pose is held [s]"""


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


class _Track:
    """Time-stamped samples of one vector, interpolated linearly; ``angles``: each sample is
    unwrapped to within pi of the one before, so yaw interpolates across +-pi."""

    def __init__(self, *, angles: bool = False) -> None:
        self.angles = angles
        self.t: list[float] = []
        self.values: list[Vec] = []

    def add(self, t: float, value: Vec) -> None:
        if self.t and t <= self.t[-1]:
            return  # a repeated or reordered stamp adds nothing
        if self.angles and self.values:
            prev = self.values[-1]
            value = prev + (value - prev + math.pi) % (2 * math.pi) - math.pi
        self.t.append(t)
        self.values.append(value)
        while self.t[-1] - self.t[0] > HISTORY_S:
            del self.t[0], self.values[0]

    def at(self, t: float) -> tuple[Vec, float] | None:
        """The value at ``t`` and how far past the newest sample ``t`` lies [s] (0 inside)."""
        if not self.t:
            return None
        i = bisect.bisect_right(self.t, t)
        if i == 0:
            return self.values[0], 0.0
        if i == len(self.t):
            return self.values[-1], t - self.t[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        w = (t - t0) / (t1 - t0)
        return (1 - w) * self.values[i - 1] + w * self.values[i], 0.0


class SitlCoupler:
    """Drives the world's vehicle from the SITL's LOCAL_POSITION_NED and ATTITUDE (module doc)."""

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
        self._position = _Track()
        self._velocity = _Track()
        self._attitude = _Track(angles=True)
        self._rates = _Track()
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True

    def feed(self, data: bytes, t_receive: float) -> None:
        """Take the vehicle's state from the autopilot's bytes received at ``t_receive`` [s]."""
        for msg in self._mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                self.ground.armed = armed
                if armed and self.ready_t is None:
                    self._lay_world(t_receive)
            elif kind == "LOCAL_POSITION_NED":
                t = self.clock.to_local(msg.time_boot_ms / 1000.0, t_receive)
                p = ned_to_enu(np.array([msg.x, msg.y, msg.z], dtype=float))
                v = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz], dtype=float))
                p[2] = self.ground.height(float(p[2]), float(v[2]))
                self._position.add(t, p)
                self._velocity.add(t, v)
                self.messages += 1
            elif kind == "ATTITUDE":
                t = self.clock.to_local(msg.time_boot_ms / 1000.0, t_receive)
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

    def pose_at(self, t: float) -> SitlPose | None:
        """The SITL vehicle's state at companion time ``t`` (None before any state arrived)."""
        p = self._position.at(t)
        v = self._velocity.at(t)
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
        steps = 0
        while True:
            if self.ready_t is not None:
                due = int((loop.time() - self.lag_s - self.ready_t) / self.dt)
                for k in range(steps + 1, due + 1):
                    pose = self.pose_at(self.ready_t + k * self.dt)
                    if pose is None:
                        continue
                    x, y, z = (float(c) for c in pose.p_I)
                    self.world.drive_vehicle((x, y, max(0.0, z)), [float(c) for c in pose.v_I])
                    self.world.step(self.dt, euler_to_matrix(*pose.rpy), STANDARD_GRAVITY_MPS2)
                steps = max(steps, due)
            await asyncio.sleep(self.dt)


def world_time(lag_s: float) -> Callable[[], float]:
    """The time the world shows now, on the loop clock: ``lag_s`` before the loop's time [s]."""
    loop = asyncio.get_running_loop()
    return lambda: loop.time() - lag_s


class TeeStream:
    """A ByteStream that also shows every received chunk to a :class:`SitlCoupler`."""

    def __init__(self, inner: ByteStream, coupler: SitlCoupler) -> None:
        self.inner = inner
        self.coupler = coupler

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
