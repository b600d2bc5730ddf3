"""Missions: the phases the application flies, each transition with its stated condition.

:class:`HoverMission` is the spine's mission: preflight → arm → take off → hold → land. Any
failsafe raised meanwhile (a failed task, link loss, a pilot taking over) ends it through
:func:`failsafe_land`: hold level, then land — except when a pilot took over, whom we never fight.
"""

from __future__ import annotations

import asyncio

import structlog

from uavdrop.app import Application
from uavdrop.control.hold import HoldController
from uavdrop.links.autopilot import CommandError
from uavdrop.state import Phase

log = structlog.get_logger("uavdrop.mission")

FAILSAFE_HOLD_S = 2.0
"""how long the failsafe holds level before it commands LAND [s]"""
SLOWEST_LAND_MPS = 0.3
"""the slowest descent we wait for after LAND (ArduPilot's LAND_SPEED defaults to 0.5) [m/s]"""


class MissionAborted(Exception):  # noqa: N818 - an outcome, not an error
    """Raised inside a mission when a step cannot be completed; carries the outcome."""

    def __init__(self, outcome: str, why: str) -> None:
        super().__init__(f"{outcome}: {why}")
        self.outcome = outcome
        """short machine-readable outcome for summary.json"""
        self.why = why
        """what went wrong, for the log"""


def hold_here(app: Application) -> HoldController:
    """A hold controller at the vehicle's current height and yaw."""
    v = app.state.vehicle
    return HoldController(
        z_ref_m=float(v.p_I[2]),
        yaw=v.rpy[2],
        max_climb_mps=app.cfg.vehicle.max_climb_mps,
        max_descent_mps=app.cfg.vehicle.max_descent_mps,
    )


async def preflight_arm_takeoff(app: Application) -> None:
    """Preflight → arm → take off to ``mission.takeoff_alt_m``; raises MissionAborted on failure."""
    cfg = app.cfg
    ap = app.autopilot
    app.set_phase(Phase.PREFLIGHT, "application started")
    try:
        await ap.wait_heartbeat(timeout_s=cfg.mission.ready_timeout_s)
    except TimeoutError as exc:
        raise MissionAborted("no_heartbeat", str(exc)) from exc
    try:
        await ap.request_intervals()
        await ap.set_mode("GUIDED")
    except CommandError as exc:
        raise MissionAborted("guided_refused", str(exc)) from exc
    ready = await app.wait_until(
        lambda: app.state.vehicle.has_position, cfg.mission.ready_timeout_s
    )
    if not ready:
        raise MissionAborted("no_position_estimate", "no LOCAL_POSITION_NED from the autopilot")
    app.set_phase(Phase.ARM, "heartbeat, GUIDED and a position estimate")
    try:
        await ap.arm(timeout_s=cfg.mission.ready_timeout_s)
    except CommandError as exc:
        raise MissionAborted("arm_refused", str(exc)) from exc
    app.set_phase(Phase.TAKEOFF, "armed")
    alt = cfg.mission.takeoff_alt_m
    try:
        await ap.takeoff(alt)
    except CommandError as exc:
        raise MissionAborted("takeoff_refused", str(exc)) from exc
    climb_time = alt / cfg.vehicle.wpnav_speed_up_mps
    reached = await app.wait_until(
        lambda: float(app.state.vehicle.p_I[2]) >= 0.95 * alt, timeout=3.0 * climb_time + 15.0
    )
    if not reached:
        raise MissionAborted("takeoff_not_reached", f"did not reach {0.95 * alt:.1f} m")


async def land_and_wait(app: Application, why: str) -> bool:
    """Command LAND and wait until the vehicle disarms on the ground; True if it did."""
    app.streaming = False
    app.set_phase(Phase.LAND, why)
    try:
        await app.autopilot.land()
    except CommandError as exc:
        log.error("land refused", error=str(exc))
        return False
    v = app.state.vehicle
    timeout = max(0.0, float(v.p_I[2])) / SLOWEST_LAND_MPS + 30.0
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while app.state.vehicle.armed:
        if loop.time() > deadline:
            return False
        await asyncio.sleep(0.05)
    app.set_phase(Phase.LANDED, "disarmed on the ground")
    return True


async def failsafe_land(app: Application) -> str:
    """The failsafe: hold level briefly, then land; hands off to a pilot who took over."""
    app.set_phase(Phase.FAILSAFE, app.failsafe_reason)
    if "pilot took over" in app.failsafe_reason:
        app.streaming = False
        return "pilot_takeover"
    if not app.state.vehicle.armed:
        return "failsafe_on_ground"
    app.controller = hold_here(app)
    app.streaming = True
    await asyncio.sleep(FAILSAFE_HOLD_S)
    landed = await land_and_wait(app, "failsafe: hold then land")
    return "failsafe_landed" if landed else "failsafe_land_timeout"


class HoverMission:
    """The spine's mission: preflight → arm → take off → hold for ``mission.hold_s`` → land."""

    async def fly(self, app: Application) -> str:
        """Fly it; returns "landed" on a normal end."""
        try:
            await preflight_arm_takeoff(app)
            app.set_phase(Phase.HOLD, "reached take-off height")
            app.controller = hold_here(app)
            app.streaming = True
            await app.wait_until(lambda: False, timeout=app.cfg.mission.hold_s)
            if app.failsafe_event.is_set():
                return await failsafe_land(app)
            landed = await land_and_wait(app, "hold time elapsed")
            return "landed" if landed else "land_timeout"
        except MissionAborted as abort:
            if app.failsafe_event.is_set():
                return await failsafe_land(app)
            app.set_phase(Phase.ABORTED, abort.why)
            return abort.outcome
