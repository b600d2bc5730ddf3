"""The simulated world behind the application's real links, for one flight.

:class:`SimSession` starts the simulated autopilot and Arduino and hands out the ends the
application connects to: in real time a MAVLink UDP socket on loopback and a pty for the
Arduino, exactly as on the vehicle; in fast mode (a virtual-time loop) in-memory byte pipes that
carry the same MAVLink and serial frames.
"""

from __future__ import annotations

import asyncio
import contextlib
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from scipy.constants import g

from uavdrop.config import Config
from uavdrop.links.arduino import ArduinoLink
from uavdrop.links.net import open_stream
from uavdrop.links.transport import ByteStream, memory_pipe
from uavdrop.sim.airframe import PointMassAirframe
from uavdrop.sim.arduino import SimArduino
from uavdrop.sim.autopilot import SimAutopilot
from uavdrop.state import SharedState


@dataclass
class SimSession:
    """The simulated autopilot and Arduino of one flight; ``start()`` then ``stop()``."""

    cfg: Config
    fast: bool
    seed: int = 0
    autopilot: SimAutopilot | None = None
    arduino: SimArduino | None = None
    _tasks: list[asyncio.Task[Any]] = field(default_factory=list)
    _streams: list[ByteStream] = field(default_factory=list)
    _tmp: tempfile.TemporaryDirectory[str] | None = None

    async def start(self, state: SharedState) -> tuple[ByteStream, ArduinoLink]:
        """Start the world; returns the application's MAVLink stream and its Arduino link."""
        cfg = self.cfg
        ap_end: ByteStream
        app_end: ByteStream
        if self.fast:
            ap_end, app_end = memory_pipe()
        else:
            server = await open_stream("udpin:127.0.0.1:0")
            address = server.local_address
            if address is None:
                raise RuntimeError("the simulated autopilot's UDP socket has no address")
            ap_end = server
            app_end = await open_stream(f"udpout:127.0.0.1:{address[1]}")
        self._streams += [ap_end, app_end]
        airframe = PointMassAirframe(cfg.vehicle.mass_kg, cfg.sim.drag_vehicle_nspm)
        self.autopilot = SimAutopilot(ap_end, cfg, airframe)
        self.arduino = SimArduino(cfg.sim, lambda: cfg.load.mass_kg * g, seed=self.seed)
        if self.fast:
            board_end, link_end = memory_pipe()
            self._streams += [board_end, link_end]
            self.arduino.attach(board_end)
            link = ArduinoLink.over_stream(cfg.links, state, link_end)
        else:
            self._tmp = tempfile.TemporaryDirectory(prefix="uavdrop-sim-")
            port_path = self.arduino.open_pty(Path(self._tmp.name), "ttyACM0")
            link = ArduinoLink(replace(cfg.links, arduino_port=port_path), state)
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self.autopilot.run(), name="sim_autopilot"),
            loop.create_task(self.arduino.run(), name="sim_arduino"),
        ]
        return app_end, link

    async def stop(self) -> None:
        """Stop the simulated components and release sockets, pipes and the pty."""
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.arduino is not None:
            self.arduino.unplug()
        for stream in self._streams:
            with contextlib.suppress(Exception):
                stream.close()
        if self._tmp is not None:
            self._tmp.cleanup()
