"""What the firmware board logged when it was started to outlive the application
(``[sim] board_log``, the harness's ``--outlive``), read back by the SITL fault campaign.

Each line of the log begins with the wall time [s, CLOCK_REALTIME: ``time.time()``]: ``pid N``
at start, the harness's reports (``servo <width_us> <period_us>``, ``pty``, ``crashed``),
``eof`` when the application's process went away, and from then on ``tx <hex>`` (a line the
firmware sent on its UART, nobody reading it) and ``alive <width_us>`` once a second.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavdrop.links.arduino_protocol import LineParser, Status
from uavdrop.sim.firmware_board import SERVO_CLOSED_US, SERVO_OPEN_US

OPEN_ABOVE_US = (SERVO_OPEN_US + SERVO_CLOSED_US) / 2
"""a servo pulse wider than this holds the gripper open [us]"""
STOP_TIMEOUT_S = 5.0
"""how long :func:`stop_board` waits for the board to exit after SIGTERM [s]"""


@dataclass
class BoardLog:
    """The log, parsed; every time is wall clock [s]."""

    pid: int | None = None
    """the harness's process id"""
    servo: list[tuple[float, int]] = field(default_factory=list)
    """(when, pulse width [us]) at each change of the servo pulse (0: no pulses)"""
    eof_wall: float | None = None
    """when the application's process went away (None: it did not, or it quit the board)"""
    failsafe_wall: list[float] = field(default_factory=list)
    """when the firmware reported its heartbeat fail-safe engaged (Status lines after eof)"""
    alive: list[tuple[float, int]] = field(default_factory=list)
    """(when, pulse width [us]) once a second after eof"""

    def as_record(self) -> dict[str, Any]:
        """JSON-ready (a run's ``record.json``); :meth:`from_record` reads it back."""
        return {
            "pid": self.pid,
            "servo": self.servo,
            "eof_wall": self.eof_wall,
            "failsafe_wall": self.failsafe_wall,
            "alive": self.alive,
        }

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> BoardLog:
        """The log of :meth:`as_record`'s ``record``."""
        return cls(
            pid=record.get("pid"),
            servo=[(float(t), int(w)) for t, w in record.get("servo", [])],
            eof_wall=record.get("eof_wall"),
            failsafe_wall=[float(t) for t in record.get("failsafe_wall", [])],
            alive=[(float(t), int(w)) for t, w in record.get("alive", [])],
        )

    def failsafe_after(self, t: float) -> float | None:
        """The first fail-safe report at or after wall time ``t`` (None: none)."""
        return next((x for x in self.failsafe_wall if x >= t), None)

    def opened_after(self, t: float) -> float | None:
        """When the servo first turned from closed (or no pulse) to open after wall time ``t``
        (None: never; a gripper already open at ``t`` was opened before it)."""
        seen = sorted([*self.servo, *self.alive])
        was_open = next((w > OPEN_ABOVE_US for tw, w in reversed(seen) if tw <= t), False)
        for tw, w in seen:
            if tw <= t:
                continue
            if w > OPEN_ABOVE_US and not was_open:
                return tw
            was_open = w > OPEN_ABOVE_US
        return None

    def held_closed_until(self) -> float | None:
        """The last wall time the board was seen alive holding the gripper closed after eof."""
        closed = [tw for tw, w in self.alive if 0 < w <= OPEN_ABOVE_US]
        return max(closed, default=None)


def read_board_log(path: Path) -> BoardLog | None:
    """Parse ``path`` (None when there is no such file)."""
    if not path.exists():
        return None
    out = BoardLog()
    parser = LineParser()
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        t_text, _, rest = line.partition(" ")
        kind, _, args = rest.partition(" ")
        try:
            t = float(t_text)
            if kind == "pid":
                out.pid = int(args)
            elif kind == "servo":
                out.servo.append((t, int(args.split()[0])))
            elif kind == "eof":
                out.eof_wall = t
            elif kind == "alive":
                out.alive.append((t, int(args)))
            elif kind == "tx":
                for msg in parser.feed(bytes.fromhex(args)):
                    if isinstance(msg, Status) and msg.failsafe:
                        out.failsafe_wall.append(t)
        except ValueError:
            continue  # a line cut short when the board was stopped
    return out


def _running_harness(pid: int) -> bool:
    """Whether ``pid`` is a live (not zombie) firmware harness: a finished board's id may have
    been given to another process since."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return b"harness" in cmdline and state != "Z"


def stop_board(log: BoardLog | None) -> bool:
    """SIGTERM the board of ``log`` if it still runs and wait for it to exit; whether it ran."""
    if log is None or log.pid is None or not _running_harness(log.pid):
        return False
    with contextlib.suppress(ProcessLookupError):
        os.kill(log.pid, signal.SIGTERM)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    while time.monotonic() < deadline and _running_harness(log.pid):
        time.sleep(0.05)
    if _running_harness(log.pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(log.pid, signal.SIGKILL)
    return True
