"""The real firmware outliving the companion's process (the SITL fault campaign's companion
kill): a process that started the board and fed it heartbeats is SIGKILLed; the board runs on,
its heartbeat fail-safe engages after its timeout, the gripper stays closed, and the log says
so with wall times. Skipped, with the reason, where the AVR toolchain or simavr is absent; CI
installs them (scripts/ci-setup)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from uavdrop.sim.board_log import BoardLog, read_board_log, stop_board
from uavdrop.sim.firmware_board import SERVO_CLOSED_US, ensure_built

FAILSAFE_MS = 300
STATUS_PERIOD_S = 0.5
"""the firmware's Status period (firmware/src/config.h)"""

COMPANION = f"""
import asyncio, sys
from pathlib import Path
from uavdrop.links.arduino import open_serial
from uavdrop.links.arduino_protocol import Heartbeat, SetFailsafe, encode
from uavdrop.sim.firmware_board import FirmwareBoard

async def main() -> None:
    board = FirmwareBoard(outlive_log=Path(sys.argv[1]), tension_n=4.9)
    stream = await open_serial(await board.start(), 115200)
    stream.write(encode(SetFailsafe(1, {FAILSAFE_MS})))
    while True:
        stream.write(encode(Heartbeat()))
        print("beat", flush=True)
        await asyncio.sleep(0.05)

asyncio.run(main())
"""


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    reason = ensure_built()
    if reason is not None:
        pytest.skip(reason)


def wait_for(path: Path, cond: Callable[[BoardLog], bool], timeout_s: float) -> BoardLog:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        log = read_board_log(path)
        if log is not None and cond(log):
            return log
        time.sleep(0.05)
    raise AssertionError(f"board log {path} did not show it within {timeout_s} s")


def test_the_board_holds_the_gripper_closed_after_the_companion_is_killed(tmp_path: Path) -> None:
    path = tmp_path / "board.log"
    child = subprocess.Popen(
        [sys.executable, "-c", COMPANION, str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        beats = 0
        while beats < 20:  # a second of heartbeats: the fail-safe is cleared
            line = child.stdout.readline()
            assert line, "the companion process ended"
            beats += line == "beat\n"
        wait_for(path, lambda b: any(w == SERVO_CLOSED_US for _, w in b.servo), 5.0)
        t_kill = time.time()
        child.send_signal(signal.SIGKILL)
        child.wait()
        log = wait_for(
            path,
            lambda b: b.failsafe_after(t_kill) is not None and len(b.alive) >= 3,
            10.0,
        )
        assert log.pid is not None
        assert log.eof_wall is not None and log.eof_wall >= t_kill - 0.01
        fs = log.failsafe_after(t_kill)
        assert fs is not None
        # the last heartbeat went out at most 50 ms before the kill; the firmware reports the
        # fail-safe when its timeout runs out (at once, or with its next 2 Hz Status)
        assert (
            FAILSAFE_MS / 1000 - 0.06 <= fs - t_kill <= FAILSAFE_MS / 1000 + STATUS_PERIOD_S + 0.2
        )
        assert log.opened_after(t_kill - 1.0) is None
        held = log.held_closed_until()
        assert held is not None and held >= t_kill + 2.0
        assert stop_board(log)
        assert not stop_board(log)  # stopped: nothing is signalled twice
    finally:
        if child.poll() is None:
            child.kill()
        stop_board(read_board_log(path))  # whatever failed above, no board is left running
