"""A simulated Arduino Uno with its load cell and gripper servo, speaking the protocol of
``docs/arduino-protocol.md``.

:class:`ArduinoBoard` is the firmware's behaviour with no I/O and no clock of its own: it is fed
the companion's bytes and polled with the time, and returns the bytes the board would send.
:class:`SimArduino` runs a board on the event loop over a pty (``os.openpty``; the companion
opens the slave path, or a stable symlink to it, exactly as it would open /dev/ttyACM0) or over
any ByteStream (fast mode's memory pipe). Times are the event loop's clock [s].
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import random
import tty
from collections.abc import Callable
from pathlib import Path

from uavdrop.config import SimConfig
from uavdrop.links.arduino import FdStream
from uavdrop.links.arduino_protocol import (
    FAILSAFE_MS_MAX,
    FAILSAFE_MS_MIN,
    PROTOCOL_VERSION,
    RAW_MAX,
    RAW_MIN,
    SEQ_MOD,
    Ack,
    BadKind,
    BadLine,
    Boot,
    BootCause,
    ConfigReport,
    Error,
    ErrorCode,
    GripperCommand,
    Heartbeat,
    LineParser,
    Message,
    ReadConfig,
    SetCalibration,
    SetFailsafe,
    Status,
    Tension,
    calibrated_mn,
    encode,
)
from uavdrop.links.transport import ByteStream, StreamClosedError

STATUS_PERIOD_S = 0.5
"""the board's status heartbeat period (2 Hz) [s]"""
DEFAULT_OFFSET = 8000
"""factory calibration zero [counts]"""
DEFAULT_SCALE_NN = 25000
"""factory calibration slope, a 5 kg cell at HX711 gain 128 [nN/count]"""
DEFAULT_FAILSAFE_MS = 1000
"""factory heartbeat fail-safe timeout [ms]"""
MAX_CATCH_UP = 4
"""samples the board emits at once when polled late; beyond that the schedule restarts"""

_REPLY_TO_BAD = {
    BadKind.BAD_CHECKSUM: ErrorCode.CRC,
    BadKind.CORRUPT: ErrorCode.FMT,
    BadKind.TOO_LONG: ErrorCode.LEN,
    BadKind.UNKNOWN: ErrorCode.UNK,
}


class ArduinoBoard:
    """The board's firmware: HX711 sampling and calibration, the gripper servo, the heartbeat
    fail-safe and the command handling, as pure state updated by :meth:`receive` and
    :meth:`poll`. ``tension_source() -> float`` is the true cable tension [N]; the HX711 adds
    ``bias_n`` and Gaussian noise of standard deviation ``noise_n`` [N]."""

    def __init__(
        self,
        tension_source: Callable[[], float],
        *,
        rate_hz: float,
        noise_n: float,
        bias_n: float,
        rng: random.Random,
        on_release: Callable[[], None] | None = None,
    ) -> None:
        self.tension_source = tension_source
        self.period_s = 1.0 / rate_hz
        self.noise_n = noise_n
        self.bias_n = bias_n
        self.rng = rng
        self.on_release = on_release
        self.offset = DEFAULT_OFFSET
        """EEPROM: calibration zero [counts]"""
        self.scale_nn = DEFAULT_SCALE_NN
        """EEPROM: calibration slope [nN/count]"""
        self.failsafe_ms = DEFAULT_FAILSAFE_MS
        """EEPROM: heartbeat fail-safe timeout [ms]"""
        self.gripper_open = False
        """whether the servo is commanded open"""
        self.failsafe = True
        """whether the heartbeat fail-safe holds the gripper closed"""
        self.releases = 0
        """closed-to-open transitions of the gripper"""
        self._parser = LineParser()
        self._seq = 0
        self._t0 = math.inf  # samples are due at _t0 + k * period_s, k = _k, _k + 1, ...
        self._k = 1
        self._next_status = math.inf
        self._last_heartbeat = -math.inf

    @property
    def parser(self) -> LineParser:
        """The parser of the companion's lines, with its counters."""
        return self._parser

    def boot(self, now: float, cause: BootCause = BootCause.POWER) -> bytes:
        """Start (or restart) the firmware at ``now``: gripper closed, fail-safe active, EEPROM
        settings kept. Returns the Boot and first Status lines."""
        self.gripper_open = False
        self.failsafe = True
        self._parser.reset()
        self._seq = 0
        self._t0, self._k = now, 1
        self._last_heartbeat = -math.inf
        return encode(Boot(PROTOCOL_VERSION, cause)) + self._status(now)

    def next_due(self) -> float:
        """When :meth:`poll` next has something to do [s]."""
        deadline = self._last_heartbeat + self.failsafe_ms / 1000.0
        next_sample = self._t0 + self._k * self.period_s
        return min(next_sample, self._next_status, math.inf if self.failsafe else deadline)

    def poll(self, now: float) -> bytes:
        """The lines due by ``now``: tension samples, the fail-safe engaging, the status."""
        out = bytearray()
        # >= matches next_due(): under a virtual clock `now` lands exactly on the deadline
        if not self.failsafe and now - self._last_heartbeat >= self.failsafe_ms / 1000.0:
            self.failsafe = True
            self.gripper_open = False
            out += self._status(now)
        if now - (self._t0 + self._k * self.period_s) > MAX_CATCH_UP * self.period_s:
            self._t0, self._k = now, 0  # a stalled loop: restart the schedule from now
        while self._t0 + self._k * self.period_s <= now:
            out += self._sample()
            self._k += 1
        if self._next_status <= now:
            out += self._status(now)
        return bytes(out)

    def receive(self, data: bytes, now: float) -> bytes:
        """Act on the companion's bytes received at ``now``; returns the replies."""
        out = bytearray()
        for event in self._parser.feed(data):
            if isinstance(event, BadLine):
                code = _REPLY_TO_BAD.get(event.kind)
                if code is not None:
                    out += encode(Error(0, code))
            else:
                out += self._command(event, now)
        return bytes(out)

    def _command(self, msg: Message, now: float) -> bytes:
        match msg:
            case Heartbeat():
                self._last_heartbeat = now
                if self.failsafe:
                    self.failsafe = False
                    return self._status(now)
                return b""
            case GripperCommand(cmd_id, True) if self.failsafe:
                return encode(Error(cmd_id, ErrorCode.FS))
            case GripperCommand(cmd_id, is_open):
                changed = is_open != self.gripper_open
                self.gripper_open = is_open
                out = encode(Ack(cmd_id, "G"))
                if changed:
                    out += self._status(now)
                    if is_open:
                        self.releases += 1
                        if self.on_release is not None:
                            self.on_release()
                return out
            case SetCalibration(cmd_id, offset, scale_nn):
                self.offset, self.scale_nn = offset, scale_nn
                return encode(Ack(cmd_id, "C"))
            case SetFailsafe(cmd_id, timeout_ms):
                if not FAILSAFE_MS_MIN <= timeout_ms <= FAILSAFE_MS_MAX:
                    return encode(Error(cmd_id, ErrorCode.FMT))
                changed = timeout_ms != self.failsafe_ms
                self.failsafe_ms = timeout_ms
                return encode(Ack(cmd_id, "F")) + (self._status(now) if changed else b"")
            case ReadConfig(cmd_id):
                return encode(ConfigReport(cmd_id, self.offset, self.scale_nn, self.failsafe_ms))
        return encode(Error(0, ErrorCode.UNK))  # a board-side type sent to the board

    def _sample(self) -> bytes:
        tension_n = self.tension_source() + self.bias_n + self.rng.gauss(0.0, self.noise_n)
        raw = self.offset + round(tension_n * 1e9 / self.scale_nn)
        raw = min(max(raw, RAW_MIN), RAW_MAX)  # the HX711 saturates
        line = encode(Tension(self._seq, calibrated_mn(raw, self.offset, self.scale_nn), raw))
        self._seq = (self._seq + 1) % SEQ_MOD
        return line

    def _status(self, now: float) -> bytes:
        self._next_status = now + STATUS_PERIOD_S  # on-change lines restart the 2 Hz period
        return encode(Status(self.gripper_open, self.failsafe, self.failsafe_ms))


class SimArduino:
    """A simulated board on the event loop, over a pty (:meth:`open_pty`) or a given stream
    (:meth:`attach`); :meth:`run` drives it until cancelled.

    It keeps running while "unplugged" (:meth:`unplug`, the USB cable pulled, the board still
    powered): its lines are lost, and without heartbeats its fail-safe engages.
    """

    def __init__(
        self,
        config: SimConfig,
        tension_source: Callable[[], float],
        *,
        seed: int = 0,
        on_release: Callable[[], None] | None = None,
    ) -> None:
        self.board = ArduinoBoard(
            tension_source,
            rate_hz=config.tension_rate_hz,
            noise_n=config.tension_noise_n,
            bias_n=config.tension_bias_n,
            rng=random.Random(seed),
            on_release=on_release,
        )
        self._stream: ByteStream | None = None
        self._plugged = asyncio.Event()
        self._pty_dir: Path | None = None
        self._pty_name = ""
        self._slave_fd: int | None = None
        self.slave_path: str | None = None
        """the current pty slave's path (/dev/pts/N), None when not on a pty or unplugged"""
        self.port_path: str | None = None
        """what the companion opens: the stable symlink if one was asked for, else the slave"""

    @property
    def gripper_open(self) -> bool:
        """Whether the gripper is (commanded) open."""
        return self.board.gripper_open

    @property
    def failsafe(self) -> bool:
        """Whether the heartbeat fail-safe is active."""
        return self.board.failsafe

    def open_pty(self, link_dir: Path | None = None, name: str = "ttyARDUINO") -> str:
        """Create the pty (call from the running loop); returns the path the companion opens:
        ``link_dir/name``, a symlink kept across :meth:`replug`, or the slave itself."""
        self._pty_dir, self._pty_name = link_dir, name
        self._plug_pty()
        assert self.port_path is not None
        return self.port_path

    def attach(self, stream: ByteStream) -> None:
        """Speak over ``stream`` (e.g. an end of ``memory_pipe()``) instead of a pty."""
        self._stream = stream
        self._plugged.set()

    def unplug(self) -> None:
        """Pull the cable: close the pty (the companion's reads fail) and remove its symlink."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        self._plugged.clear()
        if self._slave_fd is not None:
            os.close(self._slave_fd)
            self._slave_fd = None
        self.slave_path = None
        if self._pty_dir is not None:
            with contextlib.suppress(FileNotFoundError):
                (self._pty_dir / self._pty_name).unlink()

    def replug(self) -> None:
        """Plug the cable back in: a new pty behind the same symlink (the slave path may
        change, as a USB device's number may)."""
        if self.port_path is None:
            raise RuntimeError("replug() needs a pty: call open_pty() first")
        self.unplug()
        self._plug_pty()

    def inject(self, data: bytes) -> None:
        """Send raw bytes to the companion (corrupt frames, garbage) as if from the board."""
        self._send(data)

    async def run(self) -> None:
        """Boot the board and run it until cancelled."""
        loop = asyncio.get_running_loop()
        self._send(self.board.boot(loop.time()))
        receiver = asyncio.create_task(self._receive())
        try:
            while True:
                self._send(self.board.poll(loop.time()))
                await asyncio.sleep(max(0.0, self.board.next_due() - loop.time()))
        finally:
            receiver.cancel()
            self.unplug()

    async def _receive(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await self._plugged.wait()
            stream = self._stream
            if stream is None:
                continue
            try:
                data = await stream.read()
            except StreamClosedError:
                if stream is self._stream:  # the companion closed a memory pipe: unplugged
                    self._stream = None
                    self._plugged.clear()
                continue
            self._send(self.board.receive(data, loop.time()))

    def _send(self, data: bytes) -> None:
        if data and self._stream is not None:
            with contextlib.suppress(StreamClosedError):
                self._stream.write(data)

    def _plug_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line editing before the companion configures the port
        self._slave_fd = slave
        self.slave_path = os.ttyname(slave)
        self._stream = FdStream(master, name="sim arduino pty", on_close=lambda: os.close(master))
        if self._pty_dir is None:
            self.port_path = self.slave_path
        else:
            link = self._pty_dir / self._pty_name
            tmp = link.with_name(link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.slave_path)
            tmp.replace(link)
            self.port_path = str(link)
        self._plugged.set()
