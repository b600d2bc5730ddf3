"""One protocol suite, two boards: the simulated Arduino (uavdrop.sim.arduino) and the real
firmware running in simavr (uavdrop.sim.firmware_board), each behind a pty that the companion
opens as it opens /dev/ttyACM0. Every test runs against both (ids "sim" and "firmware"); the
firmware's are skipped, with the reason, where its toolchain or simavr is absent.

Expected values are the protocol doc's numbers: a 5 kg cell at 25 000 nN/count with its zero at
8000 counts, so 4.905 N (0.5 kg) reads 8000 + 4.905e9 / 25000 = 204 200 counts and 4905 mN.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Protocol

import pytest

from uavdrop.config import Config, SimConfig, load_config
from uavdrop.links.arduino import ArduinoLink, FdStream, open_serial
from uavdrop.links.arduino_protocol import (
    Ack,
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
    crc8,
    encode,
)
from uavdrop.links.transport import StreamClosedError
from uavdrop.sim.arduino import SimArduino
from uavdrop.sim.firmware_board import FirmwareBoard, ensure_built
from uavdrop.state import GripperState, SharedState

TENSION_N = 4.905


class Board(Protocol):
    """What the suite needs of a board under test."""

    port_path: str

    @property
    def gripper_open(self) -> bool:
        """The actuator's state: the servo pulse for the firmware."""
        ...

    async def set_tension(self, tension_n: float) -> None: ...

    async def reset(self) -> None:
        """An external reset (reset pin / DTR)."""

    async def board_time(self) -> float:
        """The board's own clock [s]."""
        ...


class SimBoard:
    """The simulated board with a noise-free cell, behind the Board interface."""

    def __init__(self, sim_config: SimConfig) -> None:
        exact = dataclasses.replace(
            sim_config, tension_noise_n=0.0, tension_bias_n=0.0, tension_rate_hz=80.0
        )
        self.tension_n = 0.0
        self.sim = SimArduino(exact, lambda: self.tension_n)
        self.port_path = ""
        self._task: asyncio.Task[None] | None = None

    @property
    def gripper_open(self) -> bool:
        return self.sim.gripper_open

    async def start(self) -> None:
        self.port_path = self.sim.open_pty()
        self._task = asyncio.create_task(self.sim.run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    async def set_tension(self, tension_n: float) -> None:
        self.tension_n = tension_n

    async def reset(self) -> None:
        loop = asyncio.get_running_loop()
        self.sim.inject(self.sim.board.boot(loop.time(), BootCause.EXTERNAL))

    async def board_time(self) -> float:
        return asyncio.get_running_loop().time()


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


@pytest.fixture(params=["sim", "firmware"])
async def board(
    request: pytest.FixtureRequest, cfg: Config, tmp_path: Path
) -> AsyncIterator[Board]:
    if request.param == "sim":
        sim = SimBoard(cfg.sim)
        await sim.start()
        await sim.set_tension(TENSION_N)
        yield sim
        await sim.stop()
        return
    reason = ensure_built()
    if reason is not None:
        pytest.skip(reason)
    async with FirmwareBoard(eeprom=tmp_path / "eeprom.bin", tension_n=TENSION_N) as fw:
        yield fw


async def until(cond: Callable[[], bool], timeout: float = 3.0, what: str = "condition") -> None:
    """Wait (on the loop's clock) until ``cond()`` holds; fail the test if it never does."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():
        if loop.time() > end:
            raise AssertionError(f"{what} not met within {timeout} s")
        await asyncio.sleep(0.002)


def framed(body: bytes) -> bytes:
    """A line with a correct checksum around ``body``, to reach the checks behind the CRC."""
    return b"$%s*%02X\n" % (body, crc8(body))


class Port:
    """The companion's end of a board's pty at the line level: every message received, kept."""

    def __init__(self, stream: FdStream) -> None:
        self.stream = stream
        self.parser = LineParser()
        self.received: list[Message] = []
        self._task = asyncio.create_task(self._read())

    @classmethod
    async def open(cls, path: str) -> Port:
        return cls(await open_serial(path, 115200))

    async def close(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task
        self.stream.close()

    async def _read(self) -> None:
        with contextlib.suppress(StreamClosedError):
            chunk = await self.stream.read()
            while not chunk.startswith(b"$"):  # opened mid-line: drop the rest of that line
                chunk = chunk.partition(b"\n")[2] or await self.stream.read()
            while True:
                self.received += [e for e in self.parser.feed(chunk) if not isinstance(e, BadLine)]
                chunk = await self.stream.read()

    def send(self, data: bytes) -> None:
        self.stream.write(data)

    async def wait_for(
        self, match: Callable[[Message], bool], start: int = 0, timeout: float = 3.0
    ) -> int:
        """Index of the first message from ``start`` on that matches."""
        found: list[int] = []

        def seen() -> bool:
            found.extend(i for i in range(start, len(self.received)) if match(self.received[i]))
            return bool(found)

        await until(seen, timeout, "an expected line")
        return found[0]

    async def fenced(self, data: bytes, fence: int = 999) -> list[Message]:
        """Send ``data`` and then a ReadConfig ``fence``; the answers (A, E, K) in between."""
        start = len(self.received)
        self.send(data + encode(ReadConfig(fence)))
        end = await self.wait_for(
            lambda m: isinstance(m, ConfigReport) and m.cmd_id == fence, start
        )
        return [m for m in self.received[start:end] if isinstance(m, (Ack, Error, ConfigReport))]

    def samples(self, start: int = 0) -> list[Tension]:
        return [m for m in self.received[start:] if isinstance(m, Tension)]

    async def armed(self) -> None:
        """Send a heartbeat and wait until the board's fail-safe has cleared."""
        start = len(self.received)
        self.send(encode(Heartbeat()))
        await self.wait_for(lambda m: isinstance(m, Status) and not m.failsafe, start)


@pytest.fixture
async def port(board: Board) -> AsyncIterator[Port]:
    p = await Port.open(board.port_path)
    yield p
    assert p.parser.stats.bad == 0, p.parser.stats  # the board never sends a bad line
    await p.close()


# --- boot and tension ----------------------------------------------------------------------------


async def test_reset_announces_boot_cause_then_closed_failsafe_status(
    board: Board, port: Port
) -> None:
    start = len(port.received)
    await board.reset()
    i = await port.wait_for(lambda m: isinstance(m, Boot), start)
    assert port.received[i] == Boot(1, BootCause.EXTERNAL)
    j = await port.wait_for(lambda m: isinstance(m, Status), i)
    assert port.received[j] == Status(gripper_open=False, failsafe=True, failsafe_ms=1000)
    k = await port.wait_for(lambda m: isinstance(m, Tension), i)
    assert k > j  # B, then S, then the samples, counted from 0 again
    assert port.received[k].seq == 0  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("tension_n", "mn", "raw"),
    [
        (TENSION_N, 4905, 204200),  # (204200 - 8000) * 25000 / 1e6 = 4905 exactly
        (-0.012, -12, 7520),  # -480 counts
        (0.0, 0, 8000),
        (300.0, 209515, 2**23 - 1),  # the HX711 saturates: (8388607 - 8000) * 0.025 mN
    ],
    ids=["half-kg", "negative", "zero", "saturated"],
)
async def test_tension_values(
    board: Board, port: Port, tension_n: float, mn: int, raw: int
) -> None:
    await board.set_tension(tension_n)
    first = await port.wait_for(lambda m: isinstance(m, Tension) and m.raw == raw)
    await until(lambda: len(port.samples(first)) >= 8)
    samples = port.samples(first)
    assert {(s.tension_mn, s.raw) for s in samples} == {(mn, raw)}
    assert [s.seq for s in samples] == list(range(samples[0].seq, samples[0].seq + len(samples)))


async def test_tension_rate_is_80_hz(board: Board, port: Port) -> None:
    loop = asyncio.get_running_loop()
    await port.wait_for(lambda m: isinstance(m, Tension))
    seq0, board0, wall0 = port.samples()[-1].seq, await board.board_time(), loop.time()
    await asyncio.sleep(1.0)
    seq1, board1, wall1 = port.samples()[-1].seq, await board.board_time(), loop.time()
    # on the board's clock: 80 Hz within the +-1 sample of reading the newest seq at each end
    assert (seq1 - seq0) / (board1 - board0) == pytest.approx(80.0, abs=3.0)
    # and on the companion's, since the emulation is paced to the wall clock
    assert (seq1 - seq0) / (wall1 - wall0) == pytest.approx(80.0, rel=0.25)
    seqs = [s.seq for s in port.samples()]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # none lost


# --- through the application's link --------------------------------------------------------------


async def test_link_gets_tension_and_opens_the_gripper_only_on_command(
    board: Board, cfg: Config
) -> None:
    state = SharedState()
    link = ArduinoLink(dataclasses.replace(cfg.links, arduino_port=board.port_path), state)
    task = asyncio.create_task(link.run())
    try:
        await until(lambda: link.board_status is not None and not link.board_status.failsafe)
        await until(lambda: link.stats.samples >= 10)
        assert state.tension is not None
        assert state.tension.tension_n == pytest.approx(TENSION_N, abs=1e-9)
        report = await link.read_config()
        assert report is not None
        assert report.failsafe_ms == round(cfg.links.arduino_failsafe_s * 1000)
        for _ in range(50):  # heartbeats flow, samples flow: the gripper stays shut
            assert not board.gripper_open
            await asyncio.sleep(0.01)
        assert await link.open_gripper()
        assert state.gripper.state is GripperState.OPEN
        # the ack means the pulse width has been changed; the servo sees it at its next
        # 20 ms period (the bound leaves room for a busy machine)
        await until(lambda: board.gripper_open, timeout=0.25, what="servo open")
        assert await link.close_gripper()
        await until(lambda: not board.gripper_open, timeout=0.25, what="servo closed")
        assert link.stats.refused == 0
        # at most the partial line the port was opened in the middle of
        assert link.parser_stats.bad == link.parser_stats.garbage <= 1
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


# --- refusals ------------------------------------------------------------------------------------

REFUSALS: list[tuple[bytes, list[Message]]] = [
    (b"$G,1,O*00\n", [Error(0, ErrorCode.CRC)]),
    (b"$G,1,O\n", [Error(0, ErrorCode.FMT)]),
    (b"$G,1\x01,O*AB\n", [Error(0, ErrorCode.FMT)]),
    (b"$G,1,O", [Error(0, ErrorCode.FMT)]),  # truncated by the fence's "$"
    (b"$F,1," + b"1" * 80 + b"*00\n", [Error(0, ErrorCode.LEN)]),
    (encode(Tension(1, 2, 3)), [Error(0, ErrorCode.UNK)]),
    (framed(b"T,1,2"), [Error(0, ErrorCode.FMT)]),
    (framed(b"Z,1"), [Error(0, ErrorCode.UNK)]),
    (framed(b"F,2,99"), [Error(0, ErrorCode.FMT)]),
    (framed(b"C,3,0,0"), [Error(0, ErrorCode.FMT)]),
    (framed(b"G,0,O"), [Error(0, ErrorCode.FMT)]),
    (framed(b"G,17,X"), [Error(0, ErrorCode.FMT)]),
    (framed(b"G,17,O,1"), [Error(0, ErrorCode.FMT)]),
    (framed(b"R,99999999999"), [Error(0, ErrorCode.FMT)]),
    (b"noise\n", []),
]


@pytest.mark.parametrize(
    ("data", "replies"),
    REFUSALS,
    ids=[
        "bad-checksum", "no-checksum", "non-printable", "truncated", "too-long", "board-type",
        "malformed-board-type", "unknown-type", "failsafe-out-of-range", "scale-zero",
        "id-zero", "bad-token", "extra-field", "eleven-digits", "garbage",
    ],
)  # fmt: skip
async def test_bad_command_is_refused(
    board: Board, port: Port, data: bytes, replies: list[Message]
) -> None:
    await port.armed()  # a good open would be obeyed now
    assert await port.fenced(data) == replies
    assert not board.gripper_open
    assert not any(isinstance(m, Status) and m.gripper_open for m in port.received)
    # the line after a refused one is read normally
    assert await port.fenced(encode(GripperCommand(5, open=True))) == [Ack(5, "G")]
    await until(lambda: board.gripper_open, timeout=0.25, what="servo open")


async def test_lowercase_checksum_and_crlf_accepted(board: Board, port: Port) -> None:
    await port.armed()
    assert await port.fenced(b"$G,17,O*ab\r\n") == [Ack(17, "G")]
    await until(lambda: board.gripper_open, timeout=0.25, what="servo open")


# --- fail-safe and settings ----------------------------------------------------------------------


async def test_heartbeat_failsafe_holds_the_gripper_closed(board: Board, port: Port) -> None:
    await port.armed()
    assert await port.fenced(encode(SetFailsafe(1, 300))) == [Ack(1, "F")]
    start = len(port.received)
    port.send(encode(Heartbeat()))
    assert await port.fenced(encode(GripperCommand(2, open=True))) == [Ack(2, "G")]
    await until(lambda: board.gripper_open, timeout=0.25, what="servo open")
    # no heartbeat from here on: after 300 ms the board closes and says so
    i = await port.wait_for(lambda m: isinstance(m, Status) and m.failsafe, start)
    assert port.received[i] == Status(gripper_open=False, failsafe=True, failsafe_ms=300)
    await until(lambda: not board.gripper_open, timeout=0.25, what="servo closed")
    assert await port.fenced(encode(GripperCommand(3, open=True))) == [Error(3, ErrorCode.FS)]
    assert await port.fenced(encode(GripperCommand(4, open=False))) == [Ack(4, "G")]
    # a heartbeat clears the fail-safe; the gripper stays closed until commanded open
    start = len(port.received)
    await port.armed()
    assert await port.fenced(b"") == []
    assert not board.gripper_open
    assert not any(isinstance(m, Status) and m.gripper_open for m in port.received[start:])


async def test_settings_are_applied_and_survive_a_reset(board: Board, port: Port) -> None:
    assert await port.fenced(encode(SetCalibration(4, 100, 10000))) == [Ack(4, "C")]
    assert await port.fenced(encode(SetFailsafe(5, 2500))) == [Ack(5, "F")]
    assert await port.fenced(encode(ReadConfig(6))) == [ConfigReport(6, 100, 10000, 2500)]
    start = len(port.received)
    await until(lambda: len(port.samples(start)) >= 5)
    for s in port.samples(start):  # the new calibration is the one in force
        assert s.tension_mn == calibrated_mn(s.raw, 100, 10000)
    start = len(port.received)
    await board.reset()
    i = await port.wait_for(lambda m: isinstance(m, Boot), start)
    j = await port.wait_for(lambda m: isinstance(m, Status), i)
    assert port.received[j] == Status(gripper_open=False, failsafe=True, failsafe_ms=2500)
    assert await port.fenced(encode(ReadConfig(7))) == [ConfigReport(7, 100, 10000, 2500)]
