"""The real Arduino firmware (``firmware/``) running in simavr, behind a pty.

:class:`FirmwareBoard` starts ``firmware/build/harness`` (built by ``scripts/build-firmware``),
which runs ``firmware/build/uavdrop.elf`` on an emulated ATmega328P at 16 MHz paced to the wall
clock, bridges its UART to a pty, emulates the HX711 on its pins and times the servo pulses on
pin 9. The companion opens :attr:`FirmwareBoard.port_path` exactly as it opens /dev/ttyACM0.
Controls: the force on the load cell [N], a reset (the reset pin, as DTR does), a hang (the
watchdog must act); observations: the servo pulse width [us], the emulated clock [s] and the
HX711's counters. The EEPROM persists in a file across resets and restarts.
"""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import structlog

log = structlog.get_logger(__name__)

REPO = Path(__file__).resolve().parents[2]
FIRMWARE_DIR = REPO / "firmware"
ELF = FIRMWARE_DIR / "build" / "uavdrop.elf"
"""the firmware image"""
HARNESS = FIRMWARE_DIR / "build" / "harness"
"""the simavr harness binary"""
BUILD_SCRIPT = REPO / "scripts" / "build-firmware"

SERVO_CLOSED_US = 1000
"""servo pulse holding the gripper closed, as built (firmware/src/config.h) [us]"""
SERVO_OPEN_US = 2000
"""servo pulse opening the gripper, as built (firmware/src/config.h) [us]"""
CELL_OFFSET = 8000
"""the emulated cell's reading at zero force, by default [counts]"""
CELL_SCALE_NN = 25000
"""the emulated cell's slope, by default [nN/count]"""

_START_TIMEOUT_S = 10.0
_COMMAND_TIMEOUT_S = 5.0


def _sources() -> list[Path]:
    return [
        *sorted((FIRMWARE_DIR / "src").glob("*.[ch]")),
        FIRMWARE_DIR / "sim" / "harness.c",
        FIRMWARE_DIR / "Makefile",
    ]


def missing_tools() -> list[str]:
    """The build tools (and the Debian packages bringing them) absent from this machine."""
    missing = [
        f"{tool} ({package})"
        for tool, package in [
            ("avr-gcc", "gcc-avr"),
            ("avr-objcopy", "binutils-avr"),
            ("make", "make"),
            ("cc", "gcc"),
        ]
        if shutil.which(tool) is None
    ]
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        missing.append("simavr headers (libsimavr-dev)")
    if not Path("/usr/lib/avr/include/avr/io.h").exists():
        missing.append("avr-libc headers (avr-libc)")
    return missing


def is_built() -> bool:
    """Whether the firmware and the harness are built and newer than their sources."""
    if not (ELF.exists() and HARNESS.exists()):
        return False
    built = min(ELF.stat().st_mtime, HARNESS.stat().st_mtime)
    return all(src.stat().st_mtime <= built for src in _sources())


def ensure_built() -> str | None:
    """Build the firmware and harness if stale; returns why they cannot run here, or None."""
    if is_built():
        return None
    missing = missing_tools()
    if missing:
        return (
            "the firmware is not built and cannot be here: missing "
            + ", ".join(missing)
            + " (apt-get install gcc-avr binutils-avr avr-libc libsimavr-dev libelf-dev,"
            " then scripts/build-firmware)"
        )
    done = subprocess.run(  # noqa: S603 - our own script
        ["bash", str(BUILD_SCRIPT)],  # noqa: S607
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"scripts/build-firmware failed:\n{done.stdout}\n{done.stderr}")
    return None


@dataclass(frozen=True)
class ServoPulse:
    """The servo signal on pin 9 as measured from its edges."""

    width_us: int
    """high time of the newest pulse (0: no pulses) [us]"""
    period_us: int
    """time between rising edges (0: not yet known) [us]"""


@dataclass(frozen=True)
class HX711Stats:
    """What the emulated HX711 saw of the firmware."""

    conversions: int
    """conversions completed"""
    reads: int
    """conversions the firmware shifted out"""
    wrong_gain: int
    """reads with other than the 25 clocks of channel A, gain 128"""
    overwritten: int
    """conversions replaced by the next before the firmware read them"""
    powerdowns: int
    """times SCK stayed high > 60 us (the chip powers down)"""
    tx_dropped: int
    """UART bytes lost because nobody read the pty"""


class FirmwareBoard:
    """The firmware in simavr; use ``async with`` or :meth:`start` / :meth:`stop`.

    ``eeprom`` is the file holding the EEPROM (None: a blank EEPROM that is not kept);
    ``cell_offset`` [counts] and ``cell_scale_nn`` [nN/count] are the emulated load cell's true
    calibration, mapping force to counts. With ``outlive_log`` the board keeps running when this
    process ends (as a real board outlives a crashed companion) and logs its reports there with
    wall times (:mod:`uavdrop.sim.board_log` reads them); SIGTERM stops it then.
    """

    def __init__(
        self,
        *,
        eeprom: Path | None = None,
        cell_offset: int = CELL_OFFSET,
        cell_scale_nn: int = CELL_SCALE_NN,
        tension_n: float = 0.0,
        outlive_log: Path | None = None,
    ) -> None:
        if cell_scale_nn == 0:
            raise ValueError("cell_scale_nn=0: the cell's slope must be non-zero [nN/count]")
        self.eeprom = eeprom
        self.cell_offset = cell_offset
        self.cell_scale_nn = cell_scale_nn
        self._tension_n = tension_n
        self.outlive_log = outlive_log
        self.port_path = ""
        """the pty slave the companion opens (set by start())"""
        self.servo: ServoPulse | None = None
        """the newest servo measurement, None before the first pulse"""
        self.servo_changes = 0
        """servo pulse-width changes reported since start"""
        self.crashed = False
        """whether the emulated core crashed (the harness then exits)"""
        self._proc: asyncio.subprocess.Process | None = None
        self._reader: asyncio.Task[None] | None = None
        self._stderr: asyncio.Task[None] | None = None
        self._lock = asyncio.Lock()
        self._answer: asyncio.Future[list[str]] | None = None
        self._data: list[str] = []
        self._pty: asyncio.Future[str] | None = None

    async def __aenter__(self) -> FirmwareBoard:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    @property
    def gripper_open(self) -> bool:
        """Whether the servo pulse is nearer the open width than the closed one."""
        return (
            self.servo is not None and self.servo.width_us > (SERVO_OPEN_US + SERVO_CLOSED_US) / 2
        )

    async def start(self) -> str:
        """Start the harness (the board powers on: ``B,1,P``); returns the pty path."""
        reason = ensure_built()
        if reason is not None:
            raise RuntimeError(reason)
        args = [
            "--offset", str(self.cell_offset),
            "--scale-nn", str(self.cell_scale_nn),
        ]  # fmt: skip
        if self.eeprom is not None:
            args += ["--eeprom", str(self.eeprom)]
        if self.outlive_log is not None:
            args += ["--outlive", str(self.outlive_log)]
        self._pty = asyncio.get_running_loop().create_future()
        self._proc = await asyncio.create_subprocess_exec(
            str(HARNESS),
            *args,
            str(ELF),
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        self._reader = asyncio.create_task(self._read_reports())
        self._stderr = asyncio.create_task(self._read_stderr())
        try:
            self.port_path = await asyncio.wait_for(self._pty, _START_TIMEOUT_S)
        except BaseException:
            await self.stop()
            raise
        await self.set_tension(self._tension_n)
        return self.port_path

    async def stop(self) -> None:
        """Quit the harness (the EEPROM file is saved) and wait for it."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.returncode is None:
            assert proc.stdin is not None
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                proc.stdin.write(b"quit\n")
                await proc.stdin.drain()
            try:
                await asyncio.wait_for(proc.wait(), _COMMAND_TIMEOUT_S)
            except TimeoutError:
                proc.kill()
                await proc.wait()
        for task in (self._reader, self._stderr):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task

    async def set_tension(self, tension_n: float) -> None:
        """Set the force on the load cell [N]; later conversions read it."""
        self._tension_n = tension_n
        await self._command(f"tension {tension_n!r}")

    async def reset(self) -> None:
        """Pull the reset pin, as the USB adapter's DTR does (the board says ``B,1,E``)."""
        await self._command("reset")

    async def hang(self) -> None:
        """Stall the firmware with interrupts off; its watchdog resets it (``B,1,W``)."""
        await self._command("hang")

    async def board_time(self) -> float:
        """The emulated clock [s] (the AVR's cycles since power-on at 16 MHz)."""
        (line,) = await self._command("time")
        return float(line.split()[1])

    async def hx711_stats(self) -> HX711Stats:
        """The emulated HX711's and the UART bridge's counters."""
        (line,) = await self._command("stats")
        fields = dict(item.split("=") for item in line.split()[1:])
        return HX711Stats(**{key: int(value) for key, value in fields.items()})

    async def _command(self, command: str) -> list[str]:
        """Send one control line; returns the data lines answered before its ``ok``."""
        async with self._lock:
            proc = self._proc
            if proc is None or proc.stdin is None or proc.returncode is not None:
                raise RuntimeError(f"firmware harness not running (command {command!r})")
            self._answer = asyncio.get_running_loop().create_future()
            self._data = []
            proc.stdin.write(command.encode() + b"\n")
            await proc.stdin.drain()
            # not asyncio.wait_for: on Python 3.11 it loses a cancellation that comes as the
            # answer arrives (measured: 22 of 200), and a task driving the board at 80 Hz then
            # never stops (a SITL flight hung in its shutdown)
            async with asyncio.timeout(_COMMAND_TIMEOUT_S):
                return await self._answer

    async def _read_reports(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        stdout = self._proc.stdout
        while line_bytes := await stdout.readline():
            self._report(line_bytes.decode(errors="replace").strip())
        error = RuntimeError("firmware harness exited")
        for future in (self._pty, self._answer):
            if future is not None and not future.done():
                future.set_exception(error)

    def _report(self, line: str) -> None:
        kind, _, rest = line.partition(" ")
        if kind == "pty" and self._pty is not None and not self._pty.done():
            self._pty.set_result(rest)
        elif kind == "servo":
            width, period = (int(v) for v in rest.split())
            if self.servo is not None and width != self.servo.width_us:
                self.servo_changes += 1
            self.servo = ServoPulse(width, period)
        elif kind in {"ok", "error"} and self._answer is not None and not self._answer.done():
            if kind == "ok":
                self._answer.set_result(self._data)
            else:
                self._answer.set_exception(RuntimeError(f"firmware harness: {rest}"))
        elif kind == "crashed":
            self.crashed = True
            log.error("firmware_crashed")
        else:
            self._data.append(line)

    async def _read_stderr(self) -> None:
        assert self._proc is not None and self._proc.stderr is not None
        stderr = self._proc.stderr
        while line := await stderr.readline():
            log.debug("firmware_harness", line=line.decode(errors="replace").rstrip())
