"""The wire between the companion and a SITL autopilot: a MAVLink tap that can be cut.

:class:`WireTap` sits on loopback between the application and the SITL's companion port and
forwards every byte both ways, unchanged: TCP for ArduCopter (the application connects to the
tap's port, the tap to SERIAL0), UDP for PX4 (the tap binds the port PX4 sends to, 14540+N, and
relays to the application's own UDP port; the application's datagrams go back to PX4's onboard
port from the same socket, so PX4's link latches on to the port it expects). :meth:`cut` drops
every byte both ways for a while: a MAVLink loss on the wire, seen by both ends as real silence.

What passes is parsed, for the fault campaign's judge (``lab/sitl_fault_campaign.py``):
:attr:`WireTap.modes` holds each autopilot HEARTBEAT forwarded to the application (wall time,
the application's mode name, armed), :attr:`WireTap.commands` each setpoint or command the
application sent that reached the autopilot (wall time, what). Times are ``time.time()`` (wall
clock, seconds): the campaign lines them up with the application's log, another process.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.links.mavlink import mode_name
from uavdrop.links.px4 import px4_mode_name
from uavdrop.sim.sitl_process import SitlKind

_CHUNK = 65536
SETPOINTS = frozenset({"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"})
"""messages that steer the vehicle"""
COMMANDS = frozenset(
    {
        mavlink2.MAV_CMD_DO_SET_MODE,
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink2.MAV_CMD_NAV_TAKEOFF,
        mavlink2.MAV_CMD_NAV_LAND,
    }
)
"""COMMAND_LONG commands that change what the vehicle does"""


def _parser() -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    return mav


@dataclass(frozen=True)
class ModeSeen:
    """An autopilot HEARTBEAT forwarded to the application."""

    t_wall: float
    """when it passed the tap [s, time.time()]"""
    mode: str
    """the application's mode name (GUIDED: ArduCopter GUIDED or PX4 OFFBOARD)"""
    armed: bool


@dataclass(frozen=True)
class CommandSeen:
    """A setpoint or command the application sent that passed the tap to the autopilot."""

    t_wall: float
    """when it passed the tap [s, time.time()]"""
    what: str
    """message type, or COMMAND_LONG:<command number>, or SET_MODE"""


@dataclass
class WireTap:
    """One companion-autopilot wire; see the module doc. ``upstream_port`` is the SITL's
    companion port (ArduCopter SERIAL0 5760+10N, PX4 14540+N); :attr:`url` is the application's
    connection string once :meth:`start` returned."""

    kind: SitlKind
    upstream_port: int
    modes: list[ModeSeen] = field(default_factory=list)
    commands: list[CommandSeen] = field(default_factory=list)
    bytes_dropped: int = 0
    """bytes not forwarded while cut"""
    _cut_until: float = 0.0
    _server: asyncio.base_events.Server | None = None
    _transport: asyncio.DatagramTransport | None = None
    _app_port: int = 0
    _tasks: set[asyncio.Task[None]] = field(default_factory=set)
    _down: mavlink2.MAVLink = field(default_factory=_parser)
    _up: mavlink2.MAVLink = field(default_factory=_parser)

    @property
    def url(self) -> str:
        """The application's pymavlink connection string."""
        if self.kind == "ardupilot":
            return f"tcp:127.0.0.1:{self._app_port}"
        return f"udpin:127.0.0.1:{self._app_port}"

    def cut(self, duration_s: float) -> None:
        """Drop every byte both ways for ``duration_s`` from now [s]."""
        self._cut_until = time.monotonic() + duration_s

    @property
    def is_cut(self) -> bool:
        """Whether the wire drops bytes now."""
        return time.monotonic() < self._cut_until

    async def start(self) -> WireTap:
        """Open the tap's ports on loopback."""
        if self.kind == "ardupilot":
            self._server = await asyncio.start_server(self._serve_tcp, "127.0.0.1", 0)
            self._app_port = int(self._server.sockets[0].getsockname()[1])
        else:
            self._app_port = _free_udp_port()
            loop = asyncio.get_running_loop()
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _Relay(self), local_addr=("127.0.0.1", self.upstream_port)
            )
        return self

    async def stop(self) -> None:
        """Close the tap and every connection through it."""
        if self._server is not None:
            self._server.close()
        if self._transport is not None:
            self._transport.close()
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, OSError):
                await task

    async def __aenter__(self) -> WireTap:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # -- what passes -------------------------------------------------------------------------
    def to_application(self, data: bytes) -> bool:
        """Note the autopilot's ``data``; False when the wire is cut (drop it)."""
        if self.is_cut:
            self.bytes_dropped += len(data)
            return False
        now = time.time()
        for msg in self._down.parse_buffer(data) or []:
            if msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
                armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                self.modes.append(ModeSeen(now, self._mode_name(int(msg.custom_mode)), armed))
        return True

    def to_autopilot(self, data: bytes) -> bool:
        """Note the application's ``data``; False when the wire is cut (drop it)."""
        if self.is_cut:
            self.bytes_dropped += len(data)
            return False
        now = time.time()
        for msg in self._up.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind in SETPOINTS or kind == "SET_MODE":
                self.commands.append(CommandSeen(now, kind))
            elif kind == "COMMAND_LONG" and int(msg.command) in COMMANDS:
                self.commands.append(CommandSeen(now, f"COMMAND_LONG:{int(msg.command)}"))
        return True

    def _mode_name(self, custom_mode: int) -> str:
        return mode_name(custom_mode) if self.kind == "ardupilot" else px4_mode_name(custom_mode)

    # -- TCP (ArduCopter) --------------------------------------------------------------------
    async def _serve_tcp(self, app_r: asyncio.StreamReader, app_w: asyncio.StreamWriter) -> None:
        try:
            ap_r, ap_w = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        except OSError:
            app_w.close()
            return
        pumps = [
            asyncio.ensure_future(_pump(ap_r, app_w, self.to_application)),
            asyncio.ensure_future(_pump(app_r, ap_w, self.to_autopilot)),
        ]
        self._tasks.update(pumps)
        try:
            await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in pumps:
                task.cancel()
                self._tasks.discard(task)
            for writer in (app_w, ap_w):
                writer.close()


async def _pump(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, keep: Callable[[bytes], bool]
) -> None:
    while data := await reader.read(_CHUNK):
        if keep(data):
            writer.write(data)
            await writer.drain()


class _Relay(asyncio.DatagramProtocol):
    """PX4's side of the UDP tap: datagrams from PX4 go to the application, the rest to PX4."""

    def __init__(self, tap: WireTap) -> None:
        self.tap = tap
        self.transport: asyncio.DatagramTransport | None = None
        self.px4: tuple[str, int] | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        if self.transport is None:
            return
        peer = (str(addr[0]), int(str(addr[1])))
        if peer[1] == self.tap._app_port:
            if self.px4 is not None and self.tap.to_autopilot(data):
                self.transport.sendto(data, self.px4)
        else:
            self.px4 = peer
            if self.tap.to_application(data):
                self.transport.sendto(data, ("127.0.0.1", self.tap._app_port))


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
