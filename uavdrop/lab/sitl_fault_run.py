"""One flight of the SITL fault campaign: a fresh SITL, the application in its own process, a
fault injected at a random moment of the track phase, and everything recorded to judge it.

:func:`fly_with_fault` starts the SITL (:class:`~uavdrop.sim.sitl_process.SitlProcess`), a
:class:`~uavdrop.sim.sitl_wire.WireTap` on the companion's wire, a
:class:`~uavdrop.sim.sitl_gcs.GcsLink` on the SITL's GCS link, and the application as a child
process, ``uavdrop fly mission --sitl <the tap's URL>`` (the simulated load and target in that
process as in every SITL flight; its Arduino the real firmware in simavr, started to outlive
the application as a real board outlives a crashed companion: ``board.log``), whose JSON log
lines it reads as they come. When the
log says the track phase began, it waits a seeded random 0.5-5 s and injects the fault: SITL
parameters or commands over the GCS link, a cut of the wire, or SIGKILL of the application.
The child is given ``FLIGHT_TIMEOUT_S`` to end; the autopilot is then watched ``AFTER_S`` more
(``AFTER_KILL_S`` after a kill: the autopilot's GUIDED/OFFBOARD timeout must act on its own).
The board is stopped last. Everything lands in the run's folder (``app.log``, ``summary.json``,
``flight.mcap``, ``sitl-console.log``, ``board.log``, ``record.json``); ``record.json`` is what
:mod:`uavdrop.lab.sitl_fault_judge` judges. All times are wall clock (``time.time()``), the one
clock the processes share.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import random
import shutil
import signal
import sys
import time
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import structlog

from uavdrop.lab.campaign import to_toml
from uavdrop.lab.sitl_campaign import SITL_PARAMS, autopilot_system_id
from uavdrop.lab.sitl_faults import SitlFault
from uavdrop.sim.board_log import read_board_log, stop_board
from uavdrop.sim.sitl_gcs import GcsError, GcsLink
from uavdrop.sim.sitl_process import SitlKind, SitlProcess
from uavdrop.sim.sitl_wire import WireTap

log = structlog.get_logger("uavdrop.campaign")

INJECT_AFTER_TRACK_S = (0.5, 5.0)
"""the fault comes this long after the track phase began, drawn uniformly per run [s]"""
FLIGHT_TIMEOUT_S = 300.0
"""longest flight of the application's process, from its start [s]"""
AFTER_S = 3.0
"""how long the autopilot is still watched once the application's process ended [s]"""
AFTER_KILL_S = 15.0
"""how long it is watched after the application was killed (its own timeouts act) [s]"""
NO_TRACK_S = 150.0
"""inject anyway when no track phase began this long after the application started [s]"""
EXTRA_PARAMS: dict[SitlKind, dict[str, float | int | str]] = {
    "ardupilot": {},
    "px4": {"SYS_FAILURE_EN": 1},
}
"""parameters every flight of the campaign starts with beside the SITL campaign's: PX4 takes
MAV_CMD_INJECT_FAILURE only with SYS_FAILURE_EN 1"""


_KEPT = ("phase", "failsafe", "autopilot mode", "autopilot EKF position", "gps fix")
"""the application's log events a run's record keeps (besides errors)"""


@dataclass(frozen=True)
class Injection:
    """What was done to inject the fault, and when."""

    t_wall: float | None
    """when it was injected [s, time.time()]; None: the flight ended before"""
    phase: str
    """the application's phase then"""
    results: tuple[str, ...]
    """each action's outcome (accepted, the ACK's result, an error)"""
    cut_s: float | None = None
    """how long the companion's wire was cut from ``t_wall`` on [s]; None: not cut"""


def child_scenario(
    fault: SitlFault, kind: SitlKind, seed: int, instance: int, board_log: Path
) -> dict[str, Any]:
    """The scenario of the application's flight: the SITL's firmware and system id, truth
    estimation, no rendering (the faults are the autopilot's, not the camera's: the camera
    faults fly in the emulated catalogue), the real firmware as the Arduino, outliving the
    application and logging to ``board_log``, the world of ``seed``."""
    return {
        "name": f"sitl-{kind}-{fault.name}-{seed}",
        "description": f"uavdrop campaign --sitl {kind} --faults: {fault.what}",
        "duration_s": 120.0,
        "seed": seed,
        "config": {
            "links": {"autopilot": kind, "source_system": autopilot_system_id(kind, instance)},
            "sim": {"render_camera": False, "board": "firmware", "board_log": str(board_log)},
            "estimation": {"source": "truth"},
        },
    }


async def fly_with_fault(
    kind: SitlKind,
    fault: SitlFault,
    seed: int,
    *,
    config_path: Path,
    run_dir: Path,
    sitl_path: Path,
    ready_timeout_s: float,
) -> dict[str, Any]:
    """Fly one run (module doc); the record (also written to ``run_dir/record.json``).

    Raises :class:`~uavdrop.sim.sitl_process.SitlError` when the SITL does not start.
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    params = {**SITL_PARAMS[kind], **EXTRA_PARAMS[kind], **fault.start_params(kind)}
    started = time.time()
    process = SitlProcess(kind, params=params, sitl_path=sitl_path, ready_timeout_s=ready_timeout_s)
    async with process:
        scenario_path = run_dir / "scenario.toml"
        table = child_scenario(fault, kind, seed, process.instance, run_dir / "board.log")
        scenario_path.write_text(to_toml(table), encoding="utf-8")
        tap = await WireTap(kind, process.port).start()
        gcs = GcsLink(kind, process.ready_url).start()
        try:
            record = await _fly(
                kind,
                fault,
                seed,
                scenario_path=scenario_path,
                config_path=config_path,
                run_dir=run_dir,
                tap=tap,
                gcs=gcs,
            )
        finally:
            gcs.stop()
            await tap.stop()
            with contextlib.suppress(OSError):
                shutil.copyfile(process.console_log, run_dir / "sitl-console.log")
    record.update(
        {
            "kind": kind,
            "fault": fault.name,
            "seed": seed,
            "started_wall": started,
            "wall_time_s": round(time.time() - started, 1),
            "sitl_instance": process.instance,
        }
    )
    (run_dir / "record.json").write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return record


async def _fly(
    kind: SitlKind,
    fault: SitlFault,
    seed: int,
    *,
    scenario_path: Path,
    config_path: Path,
    run_dir: Path,
    tap: WireTap,
    gcs: GcsLink,
) -> dict[str, Any]:
    child = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "uavdrop.cli",
        "fly",
        "mission",
        "--sitl",
        tap.url,
        "--scenario",
        str(scenario_path),
        "--config",
        str(config_path),
        "--out",
        str(run_dir),
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.PIPE,
    )
    events: list[dict[str, Any]] = []
    track = asyncio.Event()
    reader = asyncio.ensure_future(_read_log(child, run_dir / "app.log", events, track))
    delay = random.Random(seed).uniform(*INJECT_AFTER_TRACK_S)
    t_child = time.time()
    injection = Injection(None, "", ())
    exit_code: int | None = None
    try:
        done = asyncio.ensure_future(child.wait())
        waited = asyncio.ensure_future(track.wait())
        await asyncio.wait({done, waited}, timeout=NO_TRACK_S, return_when="FIRST_COMPLETED")
        if not done.done():
            await asyncio.sleep(delay)
        if not done.done():
            injection = await _inject(
                fault, kind, tap=tap, gcs=gcs, child=child, phase=_phase_now(events)
            )
        remaining = FLIGHT_TIMEOUT_S - (time.time() - t_child)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(asyncio.shield(done), max(1.0, remaining))
        if not done.done():
            log.error("application did not end: killed", fault=fault.name, seed=seed)
            child.kill()
        exit_code = await done
        await asyncio.sleep(AFTER_KILL_S if fault.kills_application else AFTER_S)
    finally:
        if child.returncode is None:
            child.kill()
            await child.wait()
        await reader
        board = read_board_log(run_dir / "board.log")
        board_outlived = stop_board(board)
    summary_path = run_dir / "summary.json"
    summary = (
        json.loads(summary_path.read_text(encoding="utf-8")) if summary_path.exists() else None
    )
    return {
        "delay_after_track_s": round(delay, 3),
        "injection": asdict(injection),
        "exit_code": exit_code,
        "hung": exit_code == -signal.SIGKILL and not fault.kills_application,
        "summary": summary,
        "events": events,
        "wire_modes": [asdict(m) for m in _changes(tap.modes)],
        "wire_commands": [asdict(c) for c in tap.commands],
        "wire_bytes_dropped": tap.bytes_dropped,
        "gcs_modes": [asdict(m) for m in _changes(gcs.modes)],
        "gcs_last_heartbeat_wall": gcs.modes[-1].t_wall if gcs.modes else None,
        "statustext": gcs.statustext,
        "final_height_m": gcs.height_m,
        "heights": gcs.heights,
        "board": None if board is None else {**board.as_record(), "outlived": board_outlived},
    }


async def _inject(
    fault: SitlFault,
    kind: SitlKind,
    *,
    tap: WireTap,
    gcs: GcsLink,
    child: asyncio.subprocess.Process,
    phase: str,
) -> Injection:
    t = time.time()
    results: list[str] = []
    for action in fault.actions(kind):
        try:
            if action.param is not None:
                name, value, integer = action.param
                await gcs.set_param(name, value, integer=integer)
                results.append(f"{name}={value} accepted")
            elif action.command is not None:
                number, params = action.command
                result = await gcs.command(number, *params)
                results.append(f"command {number}: result {result}")
            elif action.cut_s is not None:
                tap.cut(action.cut_s)
                results.append(f"wire cut for {action.cut_s} s")
            elif action.kill:
                child.send_signal(signal.SIGKILL)
                results.append("application SIGKILLed")
        except GcsError as exc:
            results.append(f"error: {exc}")
    log.info("fault injected", fault=fault.name, phase=phase, results=results)
    cut = next((a.cut_s for a in fault.actions(kind) if a.cut_s is not None), None)
    return Injection(t, phase, tuple(results), cut)


async def _read_log(
    child: asyncio.subprocess.Process,
    path: Path,
    events: list[dict[str, Any]],
    track: asyncio.Event,
) -> None:
    """Copy the child's stderr to ``path``; keep its phase, failsafe and error events (with their
    wall time) and set ``track`` when the track phase begins."""
    assert child.stderr is not None
    with path.open("wb") as out:
        while line := await child.stderr.readline():
            out.write(line)
            try:
                event = json.loads(line)
            except ValueError:
                if line.startswith(b"Traceback"):
                    events.append({"event": "traceback", "t_wall": time.time()})
                continue
            if not isinstance(event, dict):
                continue
            name = event.get("event")
            if name in _KEPT or event.get("level") in (
                "error",
                "critical",
            ):
                event["t_wall"] = _wall(event.get("timestamp"))
                events.append(event)
                if name == "phase" and event.get("phase") == "track":
                    track.set()


def _wall(timestamp: object) -> float:
    """The wall time of a structlog ISO timestamp (UTC, ``Z``); now when absent."""
    if isinstance(timestamp, str):
        with contextlib.suppress(ValueError):
            return datetime.fromisoformat(timestamp.replace("Z", "+00:00")).timestamp()
    return time.time()


def _phase_now(events: list[dict[str, Any]]) -> str:
    phases = [str(e["phase"]) for e in events if e.get("event") == "phase"]
    return phases[-1] if phases else "none"


def _changes(modes: list[Any]) -> list[Any]:
    """Only the HEARTBEATs whose mode or armed flag differ from the one before."""
    out: list[Any] = []
    for m in modes:
        if not out or (m.mode, m.armed) != (out[-1].mode, out[-1].armed):
            out.append(m)
    return out
