"""The companion's link to the Arduino that reads the load cell and drives the gripper servo.

Speaks the line protocol of ``docs/arduino-protocol.md`` (framing in
:mod:`uavdrop.links.arduino_protocol`) over any :class:`~uavdrop.links.transport.ByteStream`: a
serial port opened with pyserial and driven by the event loop's reader (:func:`open_serial`), a
pty, or an in-memory pipe in fast mode. It is the single writer of ``state.tension`` and
``state.gripper`` and of the Arduino counters in ``state.health``. Bad lines are counted and
dropped; a lost port is logged and re-opened every ``links.arduino_reopen_s``; nothing the port
or the board does makes :meth:`ArduinoLink.run` raise. Times are the event loop's clock [s].
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import serial
import structlog

from uavdrop.config import LinksConfig
from uavdrop.links.arduino_protocol import (
    SEQ_MOD,
    Ack,
    BadLine,
    Boot,
    BootCause,
    CompanionMessage,
    ConfigReport,
    Error,
    GripperCommand,
    Heartbeat,
    LineParser,
    Message,
    ParserStats,
    ReadConfig,
    SetCalibration,
    SetFailsafe,
    Status,
    Tension,
    encode,
)
from uavdrop.links.transport import ByteStream, StreamClosedError
from uavdrop.state import Gripper, GripperState, SharedState, TensionSample

log = structlog.get_logger(__name__)

_READ_SIZE = 4096


class FdStream:
    """A ByteStream over a non-blocking file descriptor (serial port, pty master), driven by the
    event loop's ``add_reader``/``add_writer``: reads and writes never block the loop.

    A read error (EIO, ENXIO: the device went away) or end of file closes the stream; the pending
    and later reads then raise StreamClosedError naming the cause. Writes the device cannot take
    yet are queued up to ``max_pending`` bytes; beyond that new data is dropped and counted in
    ``dropped`` (a UART with nobody listening loses bytes too).
    """

    def __init__(
        self, fd: int, *, name: str, on_close: Callable[[], None], max_pending: int = 65536
    ) -> None:
        self.name = name
        """what the fd is, for messages"""
        self.dropped = 0
        """bytes dropped because the device did not take them [bytes]"""
        self._fd = fd
        self._on_close = on_close
        self._max_pending = max_pending
        self._loop = asyncio.get_running_loop()
        self._chunks: deque[bytes] = deque()
        self._out = bytearray()
        self._waiter: asyncio.Future[None] | None = None
        self._closed: StreamClosedError | None = None
        os.set_blocking(fd, False)
        self._loop.add_reader(fd, self._on_readable)

    def write(self, data: bytes) -> None:
        """Send ``data`` now, or queue it until the device can take it."""
        if self._closed is not None:
            raise self._closed
        if len(self._out) + len(data) > self._max_pending:
            self.dropped += len(data)
            return
        was_idle = not self._out
        self._out += data
        if was_idle:
            self._flush()
            if self._out and self._closed is None:
                self._loop.add_writer(self._fd, self._flush)

    async def read(self) -> bytes:
        """The bytes received since the last read (waits for at least one)."""
        while not self._chunks:
            if self._closed is not None:
                raise self._closed
            self._waiter = self._loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        return b"".join(self._chunks.popleft() for _ in range(len(self._chunks)))

    def close(self) -> None:
        """Stop watching the fd, close it, and wake a pending read."""
        self._fail(StreamClosedError(f"{self.name}: closed"))

    @property
    def closed(self) -> bool:
        """Whether the stream has been closed or has failed."""
        return self._closed is not None

    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, _READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._fail(StreamClosedError(f"{self.name}: {exc.strerror or exc}"))
            return
        if not data:
            self._fail(StreamClosedError(f"{self.name}: end of file (device disconnected)"))
            return
        self._chunks.append(data)
        self._wake()

    def _flush(self) -> None:
        try:
            n = os.write(self._fd, self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._fail(StreamClosedError(f"{self.name}: {exc.strerror or exc}"))
            return
        del self._out[:n]
        if not self._out:
            self._loop.remove_writer(self._fd)

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def _fail(self, error: StreamClosedError) -> None:
        if self._closed is not None:
            return
        self._closed = error
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        self._out.clear()
        self._on_close()
        self._wake()


async def open_serial(port: str, baud: int) -> FdStream:
    """Open ``port`` (a serial device or pty path) at ``baud`` 8N1, raw, exclusive, with stale
    input discarded; raises OSError (pyserial's SerialException) when it cannot be opened."""
    ser = serial.Serial()
    ser.port = port
    ser.baudrate = baud
    ser.timeout = 0
    ser.exclusive = True
    ser.open()  # O_NONBLOCK open and termios set-up: no waiting
    try:
        ser.reset_input_buffer()  # what the board sent while nobody listened is stale
        return FdStream(ser.fileno(), name=port, on_close=ser.close)
    except BaseException:
        ser.close()
        raise


StreamOpener = Callable[[], Awaitable[ByteStream]]
"""opens the stream to the board; raises OSError or StreamClosedError when it cannot"""


@dataclass
class ArduinoLinkStats:
    """What the link has seen, beyond the counters of its parser."""

    samples: int = 0
    """tension samples received"""
    samples_lost: int = 0
    """tension samples missing from the sequence numbers (corrupted or dropped lines)"""
    commands: int = 0
    """commands issued (gripper, calibration, settings)"""
    resends: int = 0
    """command sends after an ack timeout"""
    unanswered: int = 0
    """commands that got no answer after every attempt"""
    refused: int = 0
    """commands the board answered with an Error"""
    board_errors: int = 0
    """Error replies without a command id: our line reached the board damaged"""
    stale_replies: int = 0
    """acks and reports for a command no longer waited for (a late duplicate)"""
    unexpected: int = 0
    """good lines of a companion-side type (an echoing port?)"""
    boots: int = 0
    """board (re)starts announced"""


class ArduinoLink:
    """The Arduino link: tension in, gripper commands out, heartbeats both ways.

    ``opener`` opens the stream (default: :func:`open_serial` on ``links.arduino_port`` at
    ``links.arduino_baud``); it is called again ``links.arduino_reopen_s`` after the stream fails.
    Use :meth:`over_stream` for a stream that cannot be re-opened (fast mode's memory pipe).
    """

    def __init__(
        self, config: LinksConfig, state: SharedState, *, opener: StreamOpener | None = None
    ) -> None:
        self.config = config
        self.state = state
        self.stats = ArduinoLinkStats()
        """counters beyond the parser's"""
        self.board_status: Status | None = None
        """the board's newest status line, None while disconnected"""
        self.last_sample: Tension | None = None
        """the newest tension line as sent, with its raw count (for calibration)"""
        self._opener = opener or (lambda: open_serial(config.arduino_port, config.arduino_baud))
        self._parser = LineParser()
        self._stream: ByteStream | None = None
        self._pending: dict[int, tuple[str, asyncio.Future[Ack | Error | ConfigReport]]] = {}
        self._next_id = 1
        self._last_seq: int | None = None
        self._commanded_open = False
        self._opening = 0
        self._ever_connected = False
        self._tasks: set[asyncio.Task[None]] = set()

    @classmethod
    def over_stream(
        cls, config: LinksConfig, state: SharedState, stream: ByteStream
    ) -> ArduinoLink:
        """A link over one given stream (e.g. an end of ``memory_pipe()``); once it closes the
        link reports the loss and stays disconnected."""
        handed_out = False

        async def opener() -> ByteStream:
            nonlocal handed_out
            if handed_out:
                raise StreamClosedError("the Arduino stream was closed and cannot be re-opened")
            handed_out = True
            return stream

        return cls(config, state, opener=opener)

    @property
    def connected(self) -> bool:
        """Whether a stream to the board is open."""
        return self._stream is not None

    @property
    def parser_stats(self) -> ParserStats:
        """Lines received: messages and each kind of dropped line."""
        return self._parser.stats

    async def run(self) -> None:
        """Open, serve and re-open the stream until cancelled; never raises anything else."""
        try:
            await self._connect_forever()
        finally:
            for task in self._tasks:
                task.cancel()

    async def _connect_forever(self) -> None:
        reported = False  # an unavailable port is logged once per outage, not per attempt
        while True:
            try:
                stream = await self._opener()
            except (OSError, ValueError, StreamClosedError) as exc:
                if not reported:
                    log.warning(
                        "arduino_unavailable", port=self.config.arduino_port, error=str(exc)
                    )
                    reported = True
                await asyncio.sleep(self.config.arduino_reopen_s)
                continue
            reported = False
            if self._ever_connected:
                self.state.health.arduino_reconnects += 1
            self._ever_connected = True
            log.info(
                "arduino_connected",
                port=self.config.arduino_port,
                reconnects=self.state.health.arduino_reconnects,
            )
            try:
                await self._serve(stream)
            except (OSError, StreamClosedError) as exc:
                log.warning("arduino_lost", port=self.config.arduino_port, error=str(exc))
            except Exception:  # a bug here must not take the loop's other tasks down with it
                log.exception("arduino_link_fault", port=self.config.arduino_port)
            await asyncio.sleep(self.config.arduino_reopen_s)

    async def open_gripper(self) -> bool:
        """Command the gripper open (release the load); True once the board acknowledges it."""
        self._commanded_open = True
        self._opening += 1
        self._write_gripper()
        try:
            reply = await self._request(lambda i: GripperCommand(i, open=True))
        finally:
            self._opening -= 1
        ok = isinstance(reply, Ack)
        if not ok:
            log.warning("arduino_open_failed", reply=repr(reply))
        self._write_gripper(GripperState.OPEN if ok else None)
        return ok

    async def close_gripper(self) -> bool:
        """Command the gripper closed; True once the board acknowledges it."""
        self._commanded_open = False
        reply = await self._request(lambda i: GripperCommand(i, open=False))
        ok = isinstance(reply, Ack)
        self._write_gripper(GripperState.CLOSED if ok else None)
        return ok

    async def set_calibration(self, offset: int, scale_nn: int) -> bool:
        """Store a load-cell calibration in the board's EEPROM (tension_mN = (raw - offset) *
        scale_nn / 10^6, see the protocol doc); True once acknowledged."""
        return isinstance(await self._request(lambda i: SetCalibration(i, offset, scale_nn)), Ack)

    async def set_failsafe(self, timeout_s: float) -> bool:
        """Store the board's heartbeat fail-safe timeout [s]; True once acknowledged."""
        ms = round(timeout_s * 1000)
        return isinstance(await self._request(lambda i: SetFailsafe(i, ms)), Ack)

    async def read_config(self) -> ConfigReport | None:
        """The board's stored calibration and fail-safe timeout, None without an answer."""
        reply = await self._request(ReadConfig)
        return reply if isinstance(reply, ConfigReport) else None

    # --- one connection --------------------------------------------------------------------------

    async def _serve(self, stream: ByteStream) -> None:
        loop = asyncio.get_running_loop()
        self._stream = stream
        self._parser.reset()
        self._last_seq = None
        heartbeat = asyncio.create_task(self._heartbeats(stream))
        self._configure()
        try:
            while True:
                chunk = await stream.read()
                now = loop.time()
                for event in self._parser.feed(chunk):
                    self._handle(event, now)
        finally:
            heartbeat.cancel()
            self._stream = None
            self.board_status = None
            stream.close()
            self._write_gripper(GripperState.UNKNOWN)

    async def _heartbeats(self, stream: ByteStream) -> None:
        line = encode(Heartbeat())
        period = 1.0 / self.config.arduino_heartbeat_hz
        with contextlib.suppress(StreamClosedError):
            while True:
                stream.write(line)
                await asyncio.sleep(period)

    def _configure(self) -> None:
        """Push the configured fail-safe timeout (after connecting and after a board restart)."""

        async def configure() -> None:
            if not await self.set_failsafe(self.config.arduino_failsafe_s):
                log.warning("arduino_failsafe_not_set", timeout_s=self.config.arduino_failsafe_s)

        task = asyncio.create_task(configure())
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _handle(self, event: Message | BadLine, now: float) -> None:
        match event:
            case BadLine(kind, data):
                self.state.health.arduino_errors += 1
                log.debug("arduino_bad_line", kind=kind.value, data=data)
            case Tension():
                self._on_tension(event, now)
            case Status():
                if self.board_status is None or event.failsafe != self.board_status.failsafe:
                    (log.warning if event.failsafe else log.info)(
                        "arduino_failsafe", active=event.failsafe, timeout_ms=event.failsafe_ms
                    )
                self.board_status = event
                self._write_gripper(now=now)
            case Ack(cmd_id) | ConfigReport(cmd_id) | Error(cmd_id) if cmd_id in self._pending:
                self._on_reply(event)
            case Error(0, code):
                self.stats.board_errors += 1
                self.state.health.arduino_errors += 1
                log.warning("arduino_board_error", code=code.value)
            case Ack() | ConfigReport() | Error():
                self.stats.stale_replies += 1
            case Boot(version, cause):
                self.stats.boots += 1
                self._last_seq = None
                (log.warning if cause is BootCause.WATCHDOG else log.info)(
                    "arduino_boot", version=version, cause=cause.name
                )
                self._configure()
            case _:
                self.stats.unexpected += 1
                self.state.health.arduino_errors += 1
                log.debug("arduino_unexpected", message=repr(event))

    def _on_tension(self, msg: Tension, now: float) -> None:
        if self._last_seq is not None:
            self.stats.samples_lost += (msg.seq - self._last_seq - 1) % SEQ_MOD
        self._last_seq = msg.seq
        self.last_sample = msg
        self.stats.samples += 1
        self.state.tension = TensionSample(t=now, tension_n=msg.tension_n, seq=msg.seq)

    def _on_reply(self, reply: Ack | ConfigReport | Error) -> None:
        expected, future = self._pending[reply.cmd_id]
        matches = (
            isinstance(reply, Error)
            or (isinstance(reply, Ack) and reply.command == expected)
            or (isinstance(reply, ConfigReport) and expected == "R")
        )
        if not matches or future.done():
            self.stats.stale_replies += 1
            return
        if isinstance(reply, Error):
            self.stats.refused += 1
        future.set_result(reply)

    # --- commands --------------------------------------------------------------------------------

    async def _request(
        self, make: Callable[[int], CompanionMessage]
    ) -> Ack | Error | ConfigReport | None:
        """Send command ``make(id)`` until answered, at most ``links.arduino_attempts`` times
        ``links.arduino_ack_timeout_s`` apart; the answer, or None."""
        cmd_id = self._next_id
        self._next_id = self._next_id % 65535 + 1
        line = encode(make(cmd_id))
        future: asyncio.Future[Ack | Error | ConfigReport] = (
            asyncio.get_running_loop().create_future()
        )
        self._pending[cmd_id] = (chr(line[1]), future)
        self.stats.commands += 1
        try:
            for attempt in range(self.config.arduino_attempts):
                if attempt:
                    self.stats.resends += 1
                if self._stream is not None:
                    with contextlib.suppress(StreamClosedError):
                        self._stream.write(line)
                await asyncio.wait({future}, timeout=self.config.arduino_ack_timeout_s)
                if future.done():
                    return future.result()
            self.stats.unanswered += 1
            log.warning("arduino_no_answer", command=line.decode(errors="replace").strip())
            return None
        finally:
            del self._pending[cmd_id]

    def _write_gripper(
        self, acked: GripperState | None = None, *, now: float | None = None
    ) -> None:
        """Publish the gripper: ``acked`` if given, else OPENING while an open is in flight, else
        what the board's status says (UNKNOWN without one)."""
        if acked is None:
            if self._opening:
                acked = GripperState.OPENING
            elif self.board_status is None:
                acked = GripperState.UNKNOWN
            else:
                acked = GripperState.OPEN if self.board_status.gripper_open else GripperState.CLOSED
        t = asyncio.get_running_loop().time() if now is None else now
        self.state.gripper = Gripper(t=t, state=acked, commanded_open=self._commanded_open)
