"""Fault injection for simulated flights: the scenario's timed faults acting on the real links.

Faults act where a real one would: on the MAVLink bytes between autopilot and companion
(:class:`FaultyMavlinkStream`: loss, packet loss, NaN telemetry, a position jump), on the Arduino
line (:class:`FaultySerialStream`: garbage, an unplugged load cell), on the camera
(:class:`FaultyCamera`: frozen, lost; the session hides the target), on the controller
(:class:`FaultyController`: NMPC failure and, through ``overrun_at``, overrun), and on the
autopilot itself (a pilot switching modes, :func:`pilot_mode_command`), and on the computer
(:class:`CpuHog`: other processes busy on the CPU). Times are seconds after the mission starts,
on the loop clock; every random choice is seeded.
"""

from __future__ import annotations

import asyncio
import math
import random
import subprocess
import sys
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.app.application import Controller
from uavdrop.links.mavlink import COPTER_MODES
from uavdrop.links.transport import ByteStream
from uavdrop.perception.camera import Frame, FrameSource
from uavdrop.sim.scenario import Fault
from uavdrop.state import Setpoint, SharedState

GCS_SYSTEM, GCS_COMPONENT = 255, 190


@dataclass
class FaultClock:
    """Which faults are active at a loop time, counting from the mission's start ``t0``."""

    faults: tuple[Fault, ...]
    t0: float = 0.0

    def active(self, kind: str, t: float) -> Fault | None:
        """The fault of ``kind`` in force at loop time ``t``, if any."""
        rel = t - self.t0
        for fault in self.faults:
            if fault.kind == kind and fault.t_s <= rel < fault.t_s + max(fault.duration_s, 0.0):
                return fault
        return None

    def started(self, kind: str, t: float) -> list[Fault]:
        """Faults of ``kind`` that have started by ``t`` (instantaneous ones included)."""
        rel = t - self.t0
        return [f for f in self.faults if f.kind == kind and f.t_s <= rel]


def _now() -> float:
    return asyncio.get_running_loop().time()


class FaultyMavlinkStream:
    """The autopilot's end of the MAVLink link, with link faults applied in both directions.

    ``mavlink_loss`` drops every byte; ``mavlink_packet_loss`` drops a share ``rate`` of the
    writes and reads (each is one MAVLink packet or datagram); ``telemetry_nan`` rewrites the
    autopilot's ATTITUDE and LOCAL_POSITION_NED with NaN; ``position_jump`` shifts
    LOCAL_POSITION_NED by ``offset_m`` (east, north) from its start on.
    """

    def __init__(self, inner: ByteStream, clock: FaultClock, seed: int) -> None:
        self.inner = inner
        self.clock = clock
        self._rng = random.Random(seed)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.dropped = 0
        """packets dropped by faults"""

    def _drop(self, t: float) -> bool:
        if self.clock.active("mavlink_loss", t) is not None:
            return True
        lossy = self.clock.active("mavlink_packet_loss", t)
        return lossy is not None and self._rng.random() < float(lossy.params.get("rate", 0.2))

    def write(self, data: bytes) -> None:
        """Autopilot → companion, faults applied."""
        t = _now()
        if self._drop(t):
            self.dropped += 1
            return
        jumps = self.clock.started("position_jump", t)
        if self.clock.active("telemetry_nan", t) is not None or jumps:
            data = self._rewrite(data, t, jumps)
        self.inner.write(data)

    def _rewrite(self, data: bytes, t: float, jumps: list[Fault]) -> bytes:
        out = bytearray()
        nan = self.clock.active("telemetry_nan", t) is not None
        east = sum(float(f.params.get("offset_m", (0.0, 0.0))[0]) for f in jumps)
        north = sum(float(f.params.get("offset_m", (0.0, 0.0))[1]) for f in jumps)
        for msg in self._parser.parse_buffer(data) or []:
            name = msg.get_type()
            if name == "ATTITUDE" and nan:
                msg.roll = msg.pitch = math.nan
            elif name == "LOCAL_POSITION_NED":
                msg.x, msg.y = msg.x + north, msg.y + east
                if nan:
                    msg.vx = math.inf
            self._mav.seq = msg.get_seq()
            out += msg.pack(self._mav, force_mavlink1=False)
        return bytes(out)

    async def read(self) -> bytes:
        """Companion → autopilot, faults applied (a dropped packet is never delivered)."""
        while True:
            data = await self.inner.read()
            if not self._drop(_now()):
                return data
            self.dropped += 1

    def close(self) -> None:
        """Close the underlying stream."""
        self.inner.close()


class FaultySerialStream:
    """The board's end of the Arduino line with ``serial_garbage`` and ``loadcell_unplug``.

    Garbage: random bytes and damaged copies of real lines are mixed into what the board sends.
    Unplugged: nothing passes either way (on a pty the session unplugs the port instead).
    """

    def __init__(self, inner: ByteStream, clock: FaultClock, seed: int) -> None:
        self.inner = inner
        self.clock = clock
        self._rng = random.Random(seed)

    def write(self, data: bytes) -> None:
        """Board → companion."""
        t = _now()
        if self.clock.active("loadcell_unplug", t) is not None:
            return
        if self.clock.active("serial_garbage", t) is not None:
            damaged = bytearray(data)
            if damaged:
                damaged[self._rng.randrange(len(damaged))] ^= 1 << self._rng.randrange(8)
            data = garbage(self._rng) + bytes(damaged)
        self.inner.write(data)

    async def read(self) -> bytes:
        """Companion → board."""
        while True:
            data = await self.inner.read()
            if self.clock.active("loadcell_unplug", _now()) is None:
                return data

    def close(self) -> None:
        """Close the underlying stream."""
        self.inner.close()


class FaultyCamera:
    """A camera source with ``camera_freeze`` (the same image again) and ``camera_loss``."""

    def __init__(self, inner: FrameSource, clock: FaultClock) -> None:
        self.inner = inner
        self.clock = clock
        self._last: Frame | None = None

    async def next_frame(self) -> Frame:
        """The next frame as the faulty camera delivers it."""
        while True:
            frame = await self.inner.next_frame()
            t = _now()
            if self.clock.active("camera_loss", t) is not None:
                continue
            if self.clock.active("camera_freeze", t) is not None and self._last is not None:
                return replace(self._last, t_capture=frame.t_capture, seq=frame.seq)
            self._last = frame
            return frame

    def close(self) -> None:
        """Stop the underlying source."""
        self.inner.close()


class FaultyController:
    """A controller whose inputs go bad (``nmpc_failure``) or whose step runs long (overrun).

    During ``nmpc_failure`` the controller is handed a state whose vehicle position is NaN, which
    makes a real solver fail the way corrupted estimates would; ``nmpc_overrun`` adds
    ``extra_ms`` to the time the step is charged (see :meth:`overrun_s`).
    """

    def __init__(self, inner: Controller, clock: FaultClock) -> None:
        self.inner = inner
        self.clock = clock

    def update(self, t: float, state: SharedState) -> Setpoint:
        """The inner controller's setpoint, from a corrupted state while the fault lasts."""
        if self.clock.active("nmpc_failure", t) is None:
            return self.inner.update(t, state)
        bad = SharedState(**{**state.__dict__})
        bad.vehicle = replace(state.vehicle, p_I=np.full(3, np.nan))
        return self.inner.update(t, bad)

    @staticmethod
    def overrun_at(clock: FaultClock, t: float) -> float:
        """Extra compute time of a control step at ``t`` under ``nmpc_overrun`` [s]."""
        fault = clock.active("nmpc_overrun", t)
        return 0.0 if fault is None else float(fault.params.get("extra_ms", 20.0)) / 1e3


_HOG = """
import os, time
try:  # a child inherits a real-time parent's class: a hog runs at normal priority
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.setpriority(os.PRIO_PROCESS, 0, 0)
except OSError:
    pass
end = time.monotonic() + {duration_s!r}
while time.monotonic() < end:
    pass
"""


class CpuHog:
    """``cpu_hog``: busy processes at normal priority (SCHED_OTHER, nice 0), as other programs
    on a shared companion computer (the camera driver, logging, a second application) would be.
    Each ends by itself after the fault's duration; :meth:`stop` ends them sooner."""

    def __init__(self, processes: int, duration_s: float) -> None:
        code = _HOG.format(duration_s=float(duration_s))
        self.procs = [
            subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL)  # noqa: S603
            for _ in range(processes)
        ]

    @classmethod
    def of(cls, fault: Fault) -> CpuHog:
        """The hog of a ``cpu_hog`` fault (``processes``, default 1, for its ``duration_s``)."""
        return cls(int(fault.params.get("processes", 1)), fault.duration_s)

    def stop(self) -> None:
        """End the processes still running and reap them."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait()


def garbage(rng: random.Random) -> bytes:
    """A burst of 1-23 random bytes, as a noisy serial line produces."""
    return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 24)))


def pilot_command(command: int, *params: float) -> bytes:
    """A ground station's COMMAND_LONG to the simulated autopilot, as MAVLink bytes."""
    mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
    p = [*params, *([0.0] * (7 - len(params)))]
    return bytes(mav.command_long_encode(1, 1, command, 0, *p).pack(mav))


def pilot_mode_command(mode: str) -> bytes:
    """A ground station's DO_SET_MODE to ArduCopter mode ``mode``, as MAVLink bytes."""
    number = COPTER_MODES.get(mode.upper())
    if number is None:
        raise ValueError(f"pilot mode {mode!r}: use one of {', '.join(COPTER_MODES)}")
    return pilot_command(
        mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number
    )
