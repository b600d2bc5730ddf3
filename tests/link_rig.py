"""Test rig: an autopilot link and a simulated autopilot joined by an in-memory byte pipe.

Real MAVLink frames cross the pipe; run on the virtual-time loop (``clock.run(...,
virtual=True)``) a simulated minute costs well under a second of CPU.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop import clock
from uavdrop.config import Config
from uavdrop.links.mavlink import MavlinkLink
from uavdrop.links.px4 import make_autopilot_link
from uavdrop.links.transport import ByteStream, memory_pipe
from uavdrop.sim.airframe import Airframe, PointMassAirframe
from uavdrop.sim.autopilot import SimAutopilot
from uavdrop.sim.px4 import make_sim_autopilot
from uavdrop.state import SharedState


class Tap:
    """A ByteStream wrapper that keeps a copy of every frame written through it."""

    def __init__(self, inner: ByteStream) -> None:
        self.inner = inner
        self.written: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.written.append(bytes(data))
        self.inner.write(data)

    async def read(self) -> bytes:
        return await self.inner.read()

    def close(self) -> None:
        self.inner.close()

    def decoded(self, key: bytes | None = None) -> list[mavlink2.MAVLink_message]:
        """The frames written so far, parsed (with signature checks when ``key`` is given)."""
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        if key is not None:
            parser.signing.secret_key = key
        out: list[mavlink2.MAVLink_message] = []
        for frame in self.written:
            out.extend(parser.parse_buffer(frame) or [])
        return out


@dataclass
class Rig:
    cfg: Config
    sim: SimAutopilot
    link: MavlinkLink
    state: SharedState
    link_tap: Tap
    sim_tap: Tap
    tasks: list[asyncio.Task[Any]]

    async def close(self) -> None:
        for t in self.tasks:
            t.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)
        self.link.stream.close()
        self.sim.stream.close()


async def start(
    cfg: Config,
    *,
    sim_cfg: Config | None = None,
    airframe: Airframe | None = None,
    on_release: Callable[[], None] | None = None,
    link_key: bytes | None = None,
    sim_key: bytes | None = None,
) -> Rig:
    """Start the simulated autopilot and the link ``[links] autopilot`` names, both running."""
    scfg = cfg if sim_cfg is None else sim_cfg
    ap_end, app_end = memory_pipe()
    sim_tap, link_tap = Tap(ap_end), Tap(app_end)
    body = airframe or PointMassAirframe(scfg.vehicle.mass_kg, scfg.sim.drag_vehicle_nspm)
    sim = make_sim_autopilot(sim_tap, scfg, body, on_release=on_release, signing_key=sim_key)
    state = SharedState()
    link = make_autopilot_link(link_tap, cfg, state, signing_key=link_key)
    loop = asyncio.get_running_loop()
    tasks = [loop.create_task(sim.run()), loop.create_task(link.run())]
    return Rig(cfg, sim, link, state, link_tap, sim_tap, tasks)


async def until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Wait (loop time) until ``cond()``; fail the test after ``timeout_s``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not cond():
        assert loop.time() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        await asyncio.sleep(0.01)


def virtual(main: Any) -> Any:
    """Run coroutine ``main`` on the virtual-time loop."""
    return clock.run(main, virtual=True)
