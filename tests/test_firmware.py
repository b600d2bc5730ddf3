"""The firmware in simavr, on what only real firmware has: its build size, the HX711 clocking
seen on the pins, the servo pulse train, the physical cell behind a calibration, the watchdog
and an EEPROM that outlives resets and power cycles. (Its protocol behaviour is tested with the
simulated board's in test_board_protocol.py.) Skipped, with the reason, where the AVR toolchain
or simavr is absent; CI installs them (scripts/ci-setup)."""

from __future__ import annotations

import asyncio
import contextlib
import random
import re
import subprocess
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import pytest

from uavdrop.links.arduino import FdStream, open_serial
from uavdrop.links.arduino_protocol import (
    Ack,
    BadLine,
    Boot,
    BootCause,
    ConfigReport,
    Error,
    GripperCommand,
    Heartbeat,
    LineParser,
    Message,
    ReadConfig,
    SetCalibration,
    SetFailsafe,
    Status,
    Tension,
    encode,
)
from uavdrop.links.transport import StreamClosedError
from uavdrop.sim import firmware_board
from uavdrop.sim.arduino import ArduinoBoard
from uavdrop.sim.firmware_board import (
    ELF,
    FIRMWARE_DIR,
    SERVO_CLOSED_US,
    SERVO_OPEN_US,
    FirmwareBoard,
    ensure_built,
)

TENSION_N = 4.905  # 204 200 counts on the default cell (8000 + 4.905e9 / 25 000)


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    reason = ensure_built()
    if reason is not None:
        pytest.skip(reason)


@pytest.fixture
def eeprom(tmp_path: Path) -> Path:
    return tmp_path / "eeprom.bin"


@pytest.fixture
async def fw(eeprom: Path) -> AsyncIterator[FirmwareBoard]:
    async with FirmwareBoard(eeprom=eeprom, tension_n=TENSION_N) as board:
        yield board


async def until(cond: Callable[[], bool], timeout: float = 3.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():
        if loop.time() > end:
            raise AssertionError(f"condition not met within {timeout} s")
        await asyncio.sleep(0.002)


def is_answer(m: Message) -> bool:
    """An answer to a command: A, E or K."""
    return isinstance(m, (Ack, Error, ConfigReport))


class Lines:
    """Every message the board sends on a port, with a way to wait for one."""

    def __init__(self, stream: FdStream) -> None:
        self.stream = stream
        self.parser = LineParser()
        self.got: list[Message] = []
        self._task = asyncio.create_task(self._read())

    async def _read(self) -> None:
        with contextlib.suppress(StreamClosedError):
            while True:
                events = self.parser.feed(await self.stream.read())
                self.got += [e for e in events if not isinstance(e, BadLine)]

    async def next(self, kind: type, start: int = 0, timeout: float = 3.0) -> int:
        """Index of the first message of type ``kind`` from ``start`` on."""
        await until(lambda: any(isinstance(m, kind) for m in self.got[start:]), timeout)
        return next(i for i in range(start, len(self.got)) if isinstance(self.got[i], kind))

    async def ask(self, msg: Message) -> Message:
        """Send a command; its answer (A, E or K)."""
        start = len(self.got)
        self.stream.write(encode(msg))
        await until(lambda: any(isinstance(m, (Ack, ConfigReport)) for m in self.got[start:]))
        return next(m for m in self.got[start:] if isinstance(m, (Ack, ConfigReport)))

    async def answers(self, data: bytes, fence: int) -> list[Message]:
        """Send ``data`` ending with ReadConfig ``fence``; the answers up to its K."""
        start = len(self.got)
        self.stream.write(data)

        def fenced() -> bool:
            return any(isinstance(m, ConfigReport) and m.cmd_id == fence for m in self.got[start:])

        await until(fenced)
        return [m for m in self.got[start:] if is_answer(m)]

    async def close(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task
        self.stream.close()


@pytest.fixture
async def lines(fw: FirmwareBoard) -> AsyncIterator[Lines]:
    ls = Lines(await open_serial(fw.port_path, 115200))
    yield ls
    await ls.close()


# --- build -----------------------------------------------------------------------------------


def test_firmware_fits_an_uno_with_its_bootloader() -> None:
    size = subprocess.run(
        ["avr-size", "-A", str(ELF)], capture_output=True, text=True, check=True
    ).stdout
    sections = {m[0]: int(m[1]) for m in re.findall(r"^(\.\w+)\s+(\d+)", size, re.MULTILINE)}
    flash = sections[".text"] + sections.get(".data", 0)
    ram = sections.get(".data", 0) + sections.get(".bss", 0) + sections.get(".noinit", 0)
    assert flash <= 32 * 1024 - 512  # Optiboot keeps the last 512 bytes
    assert ram <= 2048 - 512  # leaves the stack half a kilobyte


def test_servo_widths_match_the_firmware_build() -> None:
    config = (FIRMWARE_DIR / "src" / "config.h").read_text()
    defined = dict(re.findall(r"#define (SERVO_\w+_US) (\d+)", config))
    assert int(defined["SERVO_CLOSED_US"]) == SERVO_CLOSED_US
    assert int(defined["SERVO_OPEN_US"]) == SERVO_OPEN_US


def test_board_refuses_a_zero_cell_slope() -> None:
    with pytest.raises(ValueError, match="cell_scale_nn=0"):
        FirmwareBoard(cell_scale_nn=0)


# --- pins ------------------------------------------------------------------------------------


async def test_servo_pulses_at_50_hz_closed_from_power_on(fw: FirmwareBoard) -> None:
    await until(lambda: fw.servo is not None and fw.servo.period_us > 0)
    assert fw.servo is not None
    assert fw.servo.period_us == pytest.approx(20000, abs=2)  # 50 Hz from Timer1's ICR1
    assert fw.servo.width_us == pytest.approx(SERVO_CLOSED_US, abs=2)
    assert not fw.gripper_open


async def test_hx711_is_read_at_80_hz_with_gain_128_and_never_powered_down(
    fw: FirmwareBoard, lines: Lines
) -> None:
    t0 = await fw.board_time()
    before = await fw.hx711_stats()
    await asyncio.sleep(1.0)
    after = await fw.hx711_stats()
    t1 = await fw.board_time()
    conversions = after.conversions - before.conversions
    assert conversions / (t1 - t0) == pytest.approx(80.0, abs=2.0)  # the RATE pin is high
    assert after.reads - before.reads == pytest.approx(conversions, abs=1)  # every one read
    assert after.wrong_gain == 0  # 25 clocks each: channel A, gain 128
    assert after.overwritten == 0  # never a conversion missed
    assert after.powerdowns == 0  # SCK never held high for 60 us
    assert {m.raw for m in lines.got if isinstance(m, Tension)} == {204200}


async def test_calibration_changes_the_tension_not_the_reading(lines: Lines) -> None:
    assert await lines.ask(SetCalibration(1, 100, 10000)) == Ack(1, "C")
    start = len(lines.got)
    await until(lambda: sum(isinstance(m, Tension) for m in lines.got[start:]) >= 3)
    samples = {(m.tension_mn, m.raw) for m in lines.got[start:] if isinstance(m, Tension)}
    # the cell still reads 204 200 counts: (204200 - 100) * 10000 / 1e6 = 2041 mN
    assert samples == {(2041, 204200)}


# --- watchdog and EEPROM ---------------------------------------------------------------------


async def test_watchdog_restarts_a_hung_board_closed_with_its_settings(
    fw: FirmwareBoard, lines: Lines
) -> None:
    assert await lines.ask(SetCalibration(1, 100, 10000)) == Ack(1, "C")
    lines.stream.write(encode(Heartbeat()))
    await until(lambda: any(isinstance(m, Status) and not m.failsafe for m in lines.got))
    assert await lines.ask(GripperCommand(2, open=True)) == Ack(2, "G")
    await until(lambda: fw.gripper_open)
    start = len(lines.got)
    await fw.hang()  # interrupts off, a jump to itself: only the watchdog gets it out
    i = await lines.next(Boot, start, timeout=2.0)
    assert lines.got[i] == Boot(1, BootCause.WATCHDOG)
    j = await lines.next(Status, i)
    assert lines.got[j] == Status(gripper_open=False, failsafe=True, failsafe_ms=1000)
    await until(lambda: not fw.gripper_open, timeout=0.25)
    k = await lines.next(Tension, j)
    assert lines.got[k] == Tension(0, 2041, 204200)  # sampling again, with the stored calibration
    assert await lines.ask(ReadConfig(3)) == ConfigReport(3, 100, 10000, 1000)


async def test_eeprom_outlives_a_power_cycle_and_a_corrupt_record_gives_defaults(
    eeprom: Path,
) -> None:
    async with FirmwareBoard(eeprom=eeprom) as fw:
        ls = Lines(await open_serial(fw.port_path, 115200))
        assert await ls.ask(SetCalibration(1, -5000, -30000)) == Ack(1, "C")
        assert await ls.ask(SetFailsafe(2, 750)) == Ack(2, "F")
        await ls.close()
    async with FirmwareBoard(eeprom=eeprom) as fw:  # power on again, same EEPROM
        ls = Lines(await open_serial(fw.port_path, 115200))
        assert await ls.ask(ReadConfig(3)) == ConfigReport(3, -5000, -30000, 750)
        await ls.close()
    record = bytearray(eeprom.read_bytes())
    record[2] ^= 0x01  # one flipped bit in the stored offset: the record's CRC fails
    eeprom.write_bytes(bytes(record))
    async with FirmwareBoard(eeprom=eeprom) as fw:
        ls = Lines(await open_serial(fw.port_path, 115200))
        assert await ls.ask(ReadConfig(4)) == ConfigReport(4, 8000, 25000, 1000)  # factory
        await ls.close()


def test_missing_toolchain_gives_a_skip_reason_naming_the_packages(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(firmware_board, "is_built", lambda: False)
    monkeypatch.setattr(firmware_board.shutil, "which", lambda tool: None)
    reason = ensure_built()
    assert reason is not None
    assert "gcc-avr" in reason
    assert "scripts/build-firmware" in reason


def mutations(seed: int, n: int) -> list[bytes]:
    """Command lines, good and damaged: flipped, dropped and inserted bytes, a lost newline,
    a stray "$", a checksum in lower case, a "\\r", garbage, over-long fields; never a
    heartbeat (the simulated board here runs on a frozen clock, so both stay in fail-safe)."""
    rng = random.Random(seed)
    out: list[bytes] = []
    while len(out) < n:
        cmd_id = rng.randrange(1, 65536)
        good = [
            encode(GripperCommand(cmd_id, open=rng.random() < 0.5)),
            encode(SetCalibration(cmd_id, rng.randrange(-(2**23), 2**23), rng.choice([-7, 25000]))),
            encode(SetFailsafe(cmd_id, rng.randrange(100, 60001))),
            encode(ReadConfig(cmd_id)),
            encode(Tension(1, 2, 3)),
        ]
        line = bytearray(rng.choice(good))
        match rng.randrange(9):
            case 0:
                pass
            case 1:
                line[rng.randrange(len(line) - 1)] ^= 1 << rng.randrange(8)
            case 2:
                del line[rng.randrange(len(line) - 1)]
            case 3:
                line.insert(rng.randrange(len(line)), rng.randrange(256))
            case 4:
                line = line[:-1]  # the fence's "$" truncates it
            case 5:
                line = line[:-3] + line[-3:].lower()
            case 6:
                line = line[:-1] + b"\r\n"
            case 7:
                line = bytearray(rng.randbytes(rng.randrange(1, 20))) + b"\n"
            case 8:
                line = line[:3] + b"9" * rng.randrange(1, 70) + line[3:]
        if not any(isinstance(m, Heartbeat) for m in LineParser().feed(bytes(line) + b"\n")):
            out.append(bytes(line))
    return out


async def test_firmware_answers_every_line_as_the_simulated_board_does(lines: Lines) -> None:
    sim = ArduinoBoard(
        lambda: TENSION_N, rate_hz=80.0, noise_n=0.0, bias_n=0.0, rng=random.Random(0)
    )
    sim.boot(0.0)
    for k, line in enumerate(mutations(seed=11, n=120)):
        data = line + encode(ReadConfig(60000 + k))  # the fence: a K ends the answers
        expected = [m for m in LineParser().feed(sim.receive(data, 0.1)) if is_answer(m)]
        got = await lines.answers(data, 60000 + k)
        assert got == expected, line


async def test_a_task_commanding_the_board_stops_when_cancelled(fw: FirmwareBoard) -> None:
    """A task setting the cell's force in a loop (the world's feed, 80 Hz) is cancelled at
    random moments: each cancellation ends it. (asyncio.wait_for on Python 3.11 lost 22 of 200
    that came as the harness's answer arrived, and a SITL flight hung in its shutdown.)"""
    rng = random.Random(7)

    async def feed() -> None:
        while True:
            await fw.set_tension(TENSION_N)

    for _ in range(200):
        task = asyncio.create_task(feed())
        await asyncio.sleep(rng.uniform(0.001, 0.02))
        task.cancel()
        done, _ = await asyncio.wait({task}, timeout=1.0)
        assert done == {task}, "a cancelled task went on commanding the board"
        assert task.cancelled()
