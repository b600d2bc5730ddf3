"""Durability of the flight log under SIGKILL: kill simulated flights at random moments, read back.

``uavdrop bench durability [--kills 20] [--seed 0]`` runs, ``kills`` times, a child process
flying ``uavdrop fly mission --sim --fast --log FILE`` (the CLI's own code path) and SIGKILLs it
at a seeded random wall time after its flight started. It then reads the log back
(:func:`uavdrop.log.reader.read_log`, which recovers a file that was never closed) and measures
what was lost.

The measurement. The child runs the CLI with one addition: a *beacon* task on the flight's own
event loop that writes the loop time to a pipe every ``BEACON_PERIOD_S`` of flight time, with
``os.write`` (a system call: once it returns the kernel holds the bytes, and SIGKILL cannot take
them back). The last beacon the parent reads after the kill is a lower bound of the flight time
at the kill, at most one beacon period (plus one loop step) earlier. The loss is that beacon
time minus the newest log time in the file read back; the flight time really lost is at most
``loss + BEACON_PERIOD_S``. The recorder's contract is ``flush_period_s`` (50 ms) of flight time.
Flights fly with the simulator's truth as estimates and no rendering, which keeps the child fast
and does not change what the recorder does.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

from uavdrop.log.reader import LogError, read_log

T = TypeVar("T")

BEACON_PERIOD_S = 0.01
"""flight time between two beacons [s]"""
LOSS_LIMIT_S = 0.1
"""the most flight time a SIGKILL may take from the log [s]"""
KILL_AFTER_S = (1.0, 5.0)
"""a kill falls uniformly this long (wall) after the flight's first beacon [s]"""
SCENARIO = """name = "durability"
description = "uavdrop bench durability: a flight to be killed"
duration_s = 60.0
[config.sim]
render_camera = false
[config.estimation]
source = "truth"
"""


@dataclass(frozen=True)
class Kill:
    """One killed flight and what its log kept."""

    index: int
    kill_after_s: float
    """wall time from the first beacon to the SIGKILL [s]"""
    flight_time_s: float | None
    """last beacon: flight (loop) time reached at the kill, within one beacon [s]"""
    log_time_s: float | None
    """newest log time read back [s] (None: unreadable)"""
    loss_s: float | None
    """flight_time_s - log_time_s [s]"""
    messages: int
    complete: bool
    error: str | None
    """why the log did not read back, or the child ended before the kill"""


class _Beacons:
    """Reads the child's beacons in a thread; ``last`` is the newest, ``started`` the first."""

    def __init__(self, fd: int) -> None:
        self.last: float | None = None
        self.started = threading.Event()
        self._file = os.fdopen(fd, "rb")
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self._file:
            try:
                self.last = float(line)
            except ValueError:
                continue  # a line cut by the kill
            self.started.set()

    def join(self) -> None:
        """Wait for the end of the pipe (the child is dead: everything written is read)."""
        self._thread.join(timeout=10.0)
        self._file.close()


def kill_one(index: int, kill_after_s: float, folder: Path) -> Kill:
    """Fly, SIGKILL ``kill_after_s`` after the first beacon, read the log back."""
    scenario = folder / f"scenario-{index}.toml"
    scenario.write_text(SCENARIO, encoding="utf-8")
    log_path = folder / f"flight-{index}.mcap"
    read_fd, write_fd = os.pipe()
    argv = [
        "--log-level", "error", "fly", "mission", "--sim", "--fast",
        "--scenario", str(scenario), "--seed", str(index), "--out", str(folder),
        "--log", str(log_path),
    ]  # fmt: skip
    child = subprocess.Popen(  # noqa: S603 - our own argument list, no shell
        [sys.executable, "-m", "uavdrop.cli.beacon", "--child-fd", str(write_fd), "--", *argv],
        pass_fds=(write_fd,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write_fd)
    beacons = _Beacons(read_fd)
    error = None
    try:
        if not beacons.started.wait(timeout=120.0):
            error = "the flight never started"
        else:
            time.sleep(kill_after_s)
            if child.poll() is not None:
                error = f"the flight ended (exit {child.returncode}) before the kill"
            child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
        beacons.join()
    flight_t = beacons.last
    try:
        flight_log = read_log(log_path)
    except LogError as exc:
        return Kill(index, kill_after_s, flight_t, None, None, 0, False, str(exc))
    log_t = flight_log.time_span[1]
    loss = None if flight_t is None else round(flight_t - log_t, 6)
    return Kill(
        index,
        round(kill_after_s, 3),
        flight_t,
        log_t,
        loss,
        flight_log.message_count,
        flight_log.complete,
        error,
    )


def run_kills(
    kills: int,
    seed: int,
    folder: Path | None = None,
    kill_after_s: tuple[float, float] = KILL_AFTER_S,
    parallel: int = 1,
) -> list[Kill]:
    """``kills`` killed flights at seeded random moments (in ``folder``, else a temporary one),
    ``parallel`` children at a time."""
    rng = random.Random(seed)
    times = [rng.uniform(*kill_after_s) for _ in range(kills)]
    with tempfile.TemporaryDirectory(prefix="uavdrop-durability-") as tmp:
        where = folder or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        with ThreadPoolExecutor(max_workers=parallel) as pool:
            return list(pool.map(lambda it: kill_one(it[0], it[1], where), enumerate(times)))


def report(results: Sequence[Kill]) -> dict[str, Any]:
    """The figures: kills, logs read back, loss statistics, kills over the limit."""
    losses = [k.loss_s for k in results if k.loss_s is not None]
    return {
        "kills": len(results),
        "read_back": sum(k.log_time_s is not None for k in results),
        "errors": [k.error for k in results if k.error],
        "loss_limit_s": LOSS_LIMIT_S,
        "beacon_period_s": BEACON_PERIOD_S,
        "loss_s": None
        if not losses
        else {
            "median": round(statistics.median(losses), 4),
            "max": round(max(losses), 4),
            "min": round(min(losses), 4),
        },
        "over_limit": sum(loss > LOSS_LIMIT_S for loss in losses),
        "runs": [asdict(k) for k in results],
    }


def main(args: argparse.Namespace) -> int:
    """``uavdrop bench durability``: 0 when every log read back losing at most the limit."""
    figures = report(run_kills(args.kills, args.seed))
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for run in figures["runs"]:
            print(
                f"kill {run['index']:2d} after {run['kill_after_s']:.2f} s: flight t "
                f"{run['flight_time_s']}, log t {run['log_time_s']}, loss {run['loss_s']} s, "
                f"{run['messages']} messages" + (f"  ({run['error']})" if run["error"] else "")
            )
        loss = figures["loss_s"]
        print(
            f"{figures['kills']} kills, {figures['read_back']} logs read back; loss median "
            f"{loss and loss['median']} s, max {loss and loss['max']} s (limit {LOSS_LIMIT_S} s, "
            f"beacon {BEACON_PERIOD_S} s); over the limit: {figures['over_limit']}"
        )
    ok = figures["read_back"] == figures["kills"] and figures["over_limit"] == 0
    return 0 if ok and not figures["errors"] else 1
