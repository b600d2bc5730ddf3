"""SITL flights: the vehicle is an external ArduPilot SITL's; load, target, camera stay simulated.

The coupling is one way: :class:`SitlCoupler` reads the SITL's own telemetry (a tee on the
application's MAVLink stream, so no second connection is needed) and moves the world's pinned
vehicle there at the physics rate; the load swings under it through the cable constraint, the
camera renders from its pose, the load cell reads the cable's tension. The SITL's vehicle does
not feel the load (its own slung-payload model, SIM_SLUP_*, can be enabled for that). ArduPilot
speaks NED: this module converts at its edge, as the simulated autopilot does.
"""

from __future__ import annotations

import asyncio

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.links.transport import ByteStream
from uavdrop.model.frames import euler_ned_to_enu, euler_to_matrix, ned_to_enu
from uavdrop.sim.world import STANDARD_GRAVITY_MPS2, World
from uavdrop.state import Vec


class SitlCoupler:
    """Drives the world's vehicle from the SITL's LOCAL_POSITION_NED and ATTITUDE."""

    def __init__(self, world: World, physics_hz: float) -> None:
        world.pinned = True
        self.world = world
        self.dt = 1.0 / physics_hz
        self.p_I: Vec | None = None
        self.v_I: Vec = np.zeros(3)
        self.R_I_B: Vec = np.eye(3)
        self.messages = 0
        """SITL position and attitude messages used"""
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True

    def feed(self, data: bytes) -> None:
        """Take the vehicle's state from the autopilot's bytes (other messages are ignored)."""
        for msg in self._mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.p_I = ned_to_enu(np.array([msg.x, msg.y, msg.z]))
                self.v_I = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]))
                self.messages += 1
            elif kind == "ATTITUDE":
                self.R_I_B = euler_to_matrix(*euler_ned_to_enu(msg.roll, msg.pitch, msg.yaw))
                self.messages += 1

    async def run(self) -> None:
        """Step the world at the physics rate, catching up with the loop clock, forever."""
        loop = asyncio.get_running_loop()
        t0, steps = loop.time(), 0
        while True:
            due = int((loop.time() - t0) / self.dt)
            if self.p_I is not None and due > steps:
                x, y, z = (float(c) for c in self.p_I)
                self.world.drive_vehicle((x, y, max(0.0, z)), [float(c) for c in self.v_I])
            for _ in range(due - steps):
                self.world.step(self.dt, self.R_I_B, STANDARD_GRAVITY_MPS2)
            steps = max(steps, due)
            await asyncio.sleep(self.dt)


class TeeStream:
    """A ByteStream that also shows every received chunk to a :class:`SitlCoupler`."""

    def __init__(self, inner: ByteStream, coupler: SitlCoupler) -> None:
        self.inner = inner
        self.coupler = coupler

    def write(self, data: bytes) -> None:
        """Send to the SITL."""
        self.inner.write(data)

    async def read(self) -> bytes:
        """The SITL's next bytes, after the coupler has seen them."""
        data = await self.inner.read()
        self.coupler.feed(data)
        return data

    def close(self) -> None:
        """Close the connection to the SITL."""
        self.inner.close()
