"""Preflight checks: each one a clear yes or no, with a message a pilot can act on.

:func:`run_preflight` checks, in order: the autopilot's heartbeat, GUIDED accepted, a position
estimate, the telemetry rates, the load cell alive, the gripper closed and acknowledged, the
camera's frame rate, the controller compiled and solving within its budget, and a configuration
that makes sense for this vehicle. Checks that need the links are skipped (and failed) when the
link is absent; the mission flies only when every check passed.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import structlog

from uavdrop.app.application import Application
from uavdrop.config import Config, frames_needed
from uavdrop.config.consistency import PREFLIGHT_RATE_FRACTION as RATE_FRACTION
from uavdrop.config.consistency import PREFLIGHT_RATE_WINDOW_S as RATE_WINDOW_S
from uavdrop.control.release import G_MPS2
from uavdrop.control.tracking import NmpcTracker, make_tracker
from uavdrop.links.autopilot import CommandError
from uavdrop.model.dynamics import NX
from uavdrop.state import GripperState

log = structlog.get_logger("uavdrop.preflight")

TILT_OVERSHOOT_MARGIN_DEG = 5.0
"""least room between a setpoint's combined tilt and the tilt failsafe [deg]: ArduCopter SITL
overshot a saturated 35 deg reversal to 36.5 deg (issue 21)"""

Add = Callable[[str, bool, str], bool]
"""records one check: (name, ok, message) -> ok"""


@dataclass(frozen=True)
class Check:
    """One preflight check's outcome."""

    name: str
    ok: bool
    message: str


def config_sanity(cfg: Config) -> list[str]:
    """What in ``cfg`` cannot work on the vehicle (empty when all is consistent)."""
    problems: list[str] = []
    l = cfg.load.cable_length_m  # noqa: E741 - the paper's symbol
    track_alt = cfg.target.height_m + cfg.nmpc.z_des_m + l
    if track_alt > cfg.safety.max_alt_m:
        problems.append(
            f"tracking height h + z_des + l = {track_alt:.1f} m exceeds [safety] max_alt_m "
            f"= {cfg.safety.max_alt_m} m"
        )
    if cfg.mission.takeoff_alt_m <= l + 0.5:
        problems.append(
            f"[mission] takeoff_alt_m = {cfg.mission.takeoff_alt_m} m must exceed the cable "
            f"length + 0.5 m ({l + 0.5:.1f} m) so the load hangs clear of the ground"
        )
    if cfg.release.min_height_m >= track_alt:
        problems.append(
            f"[release] min_height_m = {cfg.release.min_height_m} m is above the tracking "
            f"height {track_alt:.1f} m: the load could never be released"
        )
    fall_s = math.sqrt(2.0 * cfg.nmpc.z_des_m / G_MPS2) + cfg.release.gripper_latency_s
    if cfg.bezier.horizon_s < fall_s:
        problems.append(
            f"[bezier] horizon_s = {cfg.bezier.horizon_s} s is shorter than the fall from z_des "
            f"plus the gripper latency ({fall_s:.2f} s): the release check could never run"
        )
    if cfg.nmpc.approach_brake_mps2 < cfg.nmpc.approach_accel_mps2:
        problems.append(
            f"[nmpc] approach_brake_mps2 = {cfg.nmpc.approach_brake_mps2} m/s^2 is below "
            f"approach_accel_mps2 = {cfg.nmpc.approach_accel_mps2} m/s^2: the brake cap must be "
            "at least the gentle one"
        )
    if cfg.release.max_fall_s < fall_s:
        problems.append(
            f"[release] max_fall_s = {cfg.release.max_fall_s} s is shorter than the fall from "
            f"z_des plus the gripper latency ({fall_s:.2f} s): the load could never be released"
        )
    if (
        cfg.vehicle.max_tilt_deg > cfg.sim.autopilot.angle_max_deg
        and cfg.links.autopilot == "ardupilot"
    ):
        problems.append(
            f"[vehicle] max_tilt_deg = {cfg.vehicle.max_tilt_deg} exceeds the autopilot's "
            f"ANGLE_MAX {cfg.sim.autopilot.angle_max_deg} deg: setpoints would be clipped"
        )
    return problems


def config_warnings(cfg: Config) -> list[str]:
    """Settings that fly, but less safely than they should; preflight logs them."""
    warnings: list[str] = []
    margin = cfg.safety.max_tilt_deg - cfg.vehicle.max_combined_tilt_deg
    if margin < TILT_OVERSHOOT_MARGIN_DEG:
        warnings.append(
            f"[vehicle] max_combined_tilt_deg = {cfg.vehicle.max_combined_tilt_deg} deg leaves "
            f"{margin:g} deg under the tilt failsafe [safety] max_tilt_deg = "
            f"{cfg.safety.max_tilt_deg} deg; the autopilot's overshoot needs "
            f">= {TILT_OVERSHOOT_MARGIN_DEG:g} deg: lower the first or raise the second"
        )
    return warnings


async def run_preflight(app: Application, *, dry_run: bool = False) -> list[Check]:
    """Run every check; the list says which passed and why not.

    A dry run leaves the flight mode to the pilot: GUIDED is not requested.
    """
    cfg, ap, state = app.cfg, app.autopilot, app.state
    checks: list[Check] = []

    def add(name: str, ok: bool, message: str) -> bool:
        checks.append(Check(name, ok, message))
        (log.info if ok else log.error)("preflight", check=name, ok=ok, message=message)
        return ok

    try:
        await ap.wait_heartbeat(timeout_s=cfg.mission.ready_timeout_s)
        add("heartbeat", True, "autopilot heartbeat received")
    except TimeoutError as exc:
        add("heartbeat", False, f"{exc}")
        return checks
    try:
        await ap.request_intervals()
        if dry_run:
            add("guided", True, "dry run: the mode stays the pilot's")
        else:
            await ap.set_mode("GUIDED")
            add("guided", True, "GUIDED reported by the autopilot's heartbeat")
    except CommandError as exc:
        add("guided", False, f"GUIDED not available: {exc}")
        return checks
    ready = await app.wait_until(lambda: state.vehicle.has_position, cfg.mission.ready_timeout_s)
    add(
        "position",
        ready,
        "position estimate present"
        if ready
        else f"no position estimate after {cfg.mission.ready_timeout_s} s (EKF origin set? GPS?)",
    )
    await _rates(app, add)
    await _gripper(app, add)
    _controller(cfg, add, judge_time=not app.fast)
    problems = config_sanity(cfg)
    warnings = config_warnings(cfg)
    for warning in warnings:
        log.warning("preflight", check="config", warning=warning)
    add(
        "config",
        not problems,
        "; ".join(problems)
        or "configuration consistent" + "".join(f"; warning: {w}" for w in warnings),
    )
    return checks


async def _rates(app: Application, add: Add) -> None:
    cfg, state = app.cfg, app.state
    received = getattr(app.autopilot, "received", None)
    before = dict(received) if received is not None else {}
    frames0 = app.frames_received
    await asyncio.sleep(RATE_WINDOW_S)
    if received is not None:
        want = frames_needed(cfg.links.telemetry_hz)
        got = {k: received[k] - before.get(k, 0) for k in ("ATTITUDE", "LOCAL_POSITION_NED")}
        slow = [f"{k} {n / RATE_WINDOW_S:.0f} Hz" for k, n in got.items() if n < want]
        needed = (
            f"needs {want / RATE_WINDOW_S:.0f} Hz: {RATE_FRACTION:.0%} of [links] telemetry_hz "
            f"= {cfg.links.telemetry_hz:g}"
        )
        add(
            "telemetry",
            not slow,
            f"telemetry too slow: {', '.join(slow)} ({needed})"
            if slow
            else "telemetry rates met: "
            + ", ".join(f"{k} {n / RATE_WINDOW_S:.0f} Hz" for k, n in got.items())
            + f" ({needed})",
        )
    if app.arduino is not None:
        tension = state.tension
        alive = tension is not None and app.now() - tension.t < cfg.safety.arduino_timeout_s
        age = (
            "no sample yet" if tension is None else f"last sample {app.now() - tension.t:.2f} s old"
        )
        add(
            "load_cell",
            alive,
            f"load cell streaming ({age}, [safety] arduino_timeout_s = "
            f"{cfg.safety.arduino_timeout_s} s)"
            if alive
            else f"no load-cell samples within [safety] arduino_timeout_s = "
            f"{cfg.safety.arduino_timeout_s} s ({age}): check the Arduino's cable",
        )
    if app.camera is not None:
        frames = app.frames_received - frames0
        need = frames_needed(cfg.camera.rate_hz)
        ok = frames >= need
        add(
            "camera",
            ok,
            f"camera: {frames} frames in {RATE_WINDOW_S:g} s, "
            f"{'at least' if ok else 'below'} the {need} needed "
            f"({RATE_FRACTION:.0%} of [camera] rate_hz = {cfg.camera.rate_hz:g})",
        )


async def _gripper(app: Application, add: Add) -> None:
    if app.gripper is None:
        add("gripper", False, "no gripper configured")
        return
    acked = await app.gripper.close_gripper()
    closed = app.state.gripper.state == GripperState.CLOSED
    add(
        "gripper",
        acked and closed,
        "gripper closed and acknowledged"
        if acked and closed
        else f"gripper not confirmed closed (ack {acked}, state {app.state.gripper.state})",
    )


def _controller(cfg: Config, add: Add, *, judge_time: bool) -> None:
    """The controller builds and solves; with ``judge_time`` (real time) within its budget."""
    try:
        tracker = make_tracker(cfg)
    except Exception as exc:  # any failure to build the controller stops the flight
        add("controller", False, f"{cfg.control.kind} controller could not be built: {exc}")
        return
    if not isinstance(tracker, NmpcTracker):
        add("controller", True, f"{cfg.control.kind} controller ready")
        return
    nmpc = tracker.nmpc
    x0 = np.zeros(NX)
    x0[2], x0[8] = cfg.mission.takeoff_alt_m, math.radians(cfg.nmpc.psi_des_deg)
    p_T = np.zeros((nmpc.stages + 1, 3))
    p_T[:, 2] = cfg.target.height_m
    start = time.perf_counter()
    results, cpu_ms = [], []
    for _ in range(5):
        cpu0 = time.thread_time()
        results.append(nmpc.solve(x0, p_T, np.zeros_like(p_T)))
        cpu_ms.append((time.thread_time() - cpu0) * 1e3)
    # the budget is the solve's own CPU time: on a busy CPU its wall time also counts the time
    # other processes ran, which the control thread's real-time priority takes back in flight
    worst_ms = max(cpu_ms[1:])
    # fast mode charges its compute at a nominal value: the machine's load must not fail it
    in_budget = worst_ms <= cfg.nmpc.time_limit_ms or not judge_time
    ok = not any(r.fallback for r in results) and in_budget
    budget = f"limit [nmpc] time_limit_ms = {cfg.nmpc.time_limit_ms} ms" + (
        "" if judge_time else ", not judged in fast mode"
    )
    failed = [r.status.value for r in results if r.fallback]
    add(
        "controller",
        ok,
        f"NMPC ({nmpc.backend_name}) solves in {worst_ms:.2f} ms at worst ({budget}; CPU time, "
        f"{max(r.solve_ms for r in results[1:]):.2f} ms wall), "
        f"{(time.perf_counter() - start) * 1e3:.0f} ms for 5 steps incl. warm-up"
        if ok
        else f"NMPC ({nmpc.backend_name}) "
        + (f"failed {len(failed)} of 5 test solves (statuses {failed})" if failed else "solves")
        + f"; worst solve {worst_ms:.2f} ms of CPU against the {budget}",
    )
