"""A ground station on a SITL's second link: it injects faults and watches what the autopilot does.

:class:`GcsLink` connects to the SITL's GCS port (:attr:`~uavdrop.sim.sitl_process.SitlProcess.
ready_url`, never the application's link) as system 255, sends a GCS HEARTBEAT at 1 Hz (PX4
sends STATUSTEXT only then), and records every autopilot HEARTBEAT (mode, armed) and STATUSTEXT
with its wall time (``time.time()``, to line up with the application's log, another process),
and the newest local height. It sets parameters (waiting for the PARAM_VALUE echo) and sends
COMMAND_LONGs (waiting for the COMMAND_ACK): the SITLs' own failure injection, ArduCopter's
``SIM_*`` parameters and PX4's MAV_CMD_INJECT_FAILURE. pymavlink's connection is blocking, so
one thread owns it; :meth:`set_param` and :meth:`command` are awaitable from the event loop.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import queue
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil

from uavdrop.links.mavlink import mode_name
from uavdrop.links.px4 import px4_mode_name
from uavdrop.sim.sitl_process import SitlKind

GCS_SYSTEM = 255
REPLY_TIMEOUT_S = 3.0
"""how long a PARAM_VALUE echo or a COMMAND_ACK may take [s]"""
FAST_HEARTBEAT_HZ = 10.0
"""ArduCopter's HEARTBEAT rate asked for on this link, to time its mode changes [Hz]"""


HEIGHT_PERIOD_S = 0.2
"""how often the local height is kept in :attr:`GcsLink.heights` [s]"""


class GcsError(RuntimeError):
    """The SITL refused or did not answer a request."""


@dataclass(frozen=True)
class AutopilotMode:
    """An autopilot HEARTBEAT as the GCS heard it."""

    t_wall: float
    """[s, time.time()]"""
    mode: str
    """the application's mode name (GUIDED stands for PX4's OFFBOARD too)"""
    armed: bool


@dataclass
class GcsLink:
    """See the module doc. ``url`` is the SITL's GCS link (pymavlink connection string)."""

    kind: SitlKind
    url: str
    modes: list[AutopilotMode] = field(default_factory=list)
    statustext: list[tuple[float, str]] = field(default_factory=list)
    """(wall time [s], text) of every STATUSTEXT"""
    link_errors: int = 0
    """reads that failed (the SITL's link dropped, e.g. while it rebooted)"""
    system: int = 1
    """the autopilot's system id, from its first HEARTBEAT (PX4 instance N: N+1)"""
    height_m: float | None = None
    """the newest local height, up from the local origin [m]"""
    heights: list[tuple[float, float]] = field(default_factory=list)
    """(wall time [s], local height up [m]) every HEIGHT_PERIOD_S"""
    _requests: queue.Queue[tuple[Callable[[Any], Any], concurrent.futures.Future[Any]]] = field(
        default_factory=queue.Queue
    )
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _conn: Any = None
    _waiters: list[tuple[Callable[[Any], bool], concurrent.futures.Future[Any]]] = field(
        default_factory=list
    )

    def start(self) -> GcsLink:
        """Connect and start the link's thread."""
        self._conn = mavutil.mavlink_connection(
            self.url, source_system=GCS_SYSTEM, source_component=190, autoreconnect=True
        )
        self._thread = threading.Thread(target=self._run, name="sitl-gcs", daemon=True)
        self._thread.start()
        if self.kind == "ardupilot":
            self._submit(
                lambda c: c.mav.command_long_send(
                    self.system,
                    1,
                    mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    mavutil.mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                    1e6 / FAST_HEARTBEAT_HZ,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        return self

    def stop(self) -> None:
        """End the thread and close the connection."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._conn is not None:
            with contextlib.suppress(OSError, AttributeError):
                self._conn.close()

    def mode_now(self) -> AutopilotMode | None:
        """The newest HEARTBEAT heard (None before the first)."""
        return self.modes[-1] if self.modes else None

    async def set_param(self, name: str, value: float, *, integer: bool = False) -> None:
        """Set parameter ``name`` to ``value`` and wait for its echo; GcsError otherwise.

        ``integer``: an INT32 parameter, which PX4 carries as the integer's bytes in the float
        field (ArduPilot converts the float's value).
        """
        echo: concurrent.futures.Future[Any] = concurrent.futures.Future()
        as_bytes = integer and self.kind == "px4"
        wire = _int_bits(int(value)) if as_bytes else float(value)
        kind = (
            mavutil.mavlink.MAV_PARAM_TYPE_INT32
            if integer
            else (mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        )

        def matches(m: Any) -> bool:
            if m.get_type() != "PARAM_VALUE" or m.param_id != name:
                return False
            got = _bits_int(m.param_value) if as_bytes else float(m.param_value)
            return abs(got - float(value)) <= 1e-3 * max(1.0, abs(float(value)))

        def send(c: Any) -> None:
            self._waiters.append((matches, echo))
            c.mav.param_set_send(self.system, 1, name.encode(), wire, kind)

        self._submit(send)
        try:
            await asyncio.wait_for(asyncio.wrap_future(echo), REPLY_TIMEOUT_S)
        except TimeoutError as exc:
            raise GcsError(
                f"set {name} = {value}: no PARAM_VALUE echoing it within {REPLY_TIMEOUT_S} s"
            ) from exc

    async def command(self, command: int, *params: float) -> int:
        """Send COMMAND_LONG ``command`` (up to 7 params) and return the COMMAND_ACK result."""
        ack: concurrent.futures.Future[Any] = concurrent.futures.Future()
        p = [float(x) for x in params] + [0.0] * (7 - len(params))

        def send(c: Any) -> None:
            self._waiters.append(
                (lambda m: m.get_type() == "COMMAND_ACK" and int(m.command) == command, ack)
            )
            c.mav.command_long_send(self.system, 1, command, 0, *p)

        self._submit(send)
        try:
            msg = await asyncio.wait_for(asyncio.wrap_future(ack), REPLY_TIMEOUT_S)
        except TimeoutError as exc:
            raise GcsError(f"command {command}: no COMMAND_ACK within {REPLY_TIMEOUT_S} s") from exc
        return int(msg.result)

    # -- the link's thread -------------------------------------------------------------------
    def _submit(self, action: Callable[[Any], Any]) -> None:
        self._requests.put((action, concurrent.futures.Future()))

    def _run(self) -> None:
        next_heartbeat = 0.0
        while not self._stop.is_set():
            try:
                now = time.monotonic()
                if now >= next_heartbeat:
                    self._conn.mav.heartbeat_send(
                        mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                    )
                    next_heartbeat = now + 1.0
                while not self._requests.empty():
                    action, _ = self._requests.get_nowait()
                    action(self._conn)
                msg = self._conn.recv_match(blocking=True, timeout=0.02)
            except (OSError, AttributeError):
                # the SITL went away (a reboot): pymavlink reconnects on the next read
                self.link_errors += 1
                time.sleep(0.2)
                continue
            if msg is not None:
                self._take(msg)

    def _take(self, msg: Any) -> None:
        kind = msg.get_type()
        now = time.time()
        if (
            kind == "HEARTBEAT"
            and msg.get_srcComponent() == 1
            and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID
        ):
            self.system = int(msg.get_srcSystem())
            custom = int(msg.custom_mode)
            name = mode_name(custom) if self.kind == "ardupilot" else px4_mode_name(custom)
            armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.modes.append(AutopilotMode(now, name, armed))
        elif kind == "STATUSTEXT":
            self.statustext.append((now, str(msg.text)))
        elif kind == "LOCAL_POSITION_NED":
            self.height_m = -float(msg.z)
            if not self.heights or now - self.heights[-1][0] >= HEIGHT_PERIOD_S:
                self.heights.append((now, self.height_m))
        for i, (match, future) in enumerate(self._waiters):
            if match(msg):
                del self._waiters[i]
                future.set_result(msg)
                break


def _int_bits(value: int) -> float:
    """The float whose bytes are the int32 ``value`` (PX4's parameter encoding)."""
    return float(struct.unpack("<f", struct.pack("<i", value))[0])


def _bits_int(value: float) -> int:
    """The int32 whose bytes are the float ``value``."""
    return int(struct.unpack("<i", struct.pack("<f", value))[0])
