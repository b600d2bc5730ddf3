"""Missions: the phases the application flies, each transition with its stated condition.

:class:`TrackAndReleaseMission`: preflight → arm → take off → track → release → egress → land.
Any failsafe raised meanwhile (a failed task, link loss, a pilot taking over) ends it through
:func:`failsafe_land`: hold level, then land — except when a pilot took over, whom we never fight.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

import structlog

from uavdrop.app import Application
from uavdrop.control.hold import HoldController
from uavdrop.control.release import ReleaseRule
from uavdrop.control.tracking import make_tracker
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


EGRESS_CLIMB_M = 2.0
"""how far the vehicle climbs away after the release [m]"""
EGRESS_HOLD_S = 2.0
"""how long it holds there before landing [s]"""


class TrackAndReleaseMission:
    """Preflight → arm → take off → track → release → egress → land.

    While tracking, each control step asks the release rule whether the load, let go now,
    would land on the target (Eq. 17-18 or the baseline's simple rule); when it fires the gripper
    opens, the vehicle climbs away and lands. Without a release within ``duration_s`` of
    tracking, it lands with the load.
    """

    def __init__(self, rule: ReleaseRule, gripper: Gripper, duration_s: float) -> None:
        self.rule = rule
        self.gripper = gripper
        self.duration_s = duration_s
        """longest tracking time [s]"""
        self.release_time: float | None = None
        """loop time the gripper was commanded open [s], None without a release"""

    async def fly(self, app: Application) -> str:
        """Fly it; "landed" on a normal end, whether or not the load was released."""
        try:
            await preflight_arm_takeoff(app)
        except MissionAborted as abort:
            if app.failsafe_event.is_set():
                return await failsafe_land(app)
            app.set_phase(Phase.ABORTED, abort.why)
            return abort.outcome
        if not await app.wait_until(lambda: app.state.target is not None, timeout=10.0):
            return await self._give_up(app, "no target estimate within 10 s of take-off")
        app.set_phase(Phase.TRACK, "at height with a target estimate")
        app.controller = make_tracker(app.cfg)
        app.streaming = True
        if not await self._track_until_release(app):
            if app.failsafe_event.is_set():
                return await failsafe_land(app)
            return await self._give_up(app, f"no release within {self.duration_s:.0f} s")
        app.set_phase(Phase.EGRESS, "gripper open: climbing away")
        v = app.state.vehicle
        app.controller = HoldController(
            z_ref_m=float(v.p_I[2]) + EGRESS_CLIMB_M,
            yaw=v.rpy[2],
            max_climb_mps=app.cfg.vehicle.max_climb_mps,
            max_descent_mps=app.cfg.vehicle.max_descent_mps,
        )
        await app.wait_until(lambda: False, timeout=EGRESS_HOLD_S)
        if app.failsafe_event.is_set():
            return await failsafe_land(app)
        landed = await land_and_wait(app, "egress complete")
        return "landed" if landed else "land_timeout"

    async def _track_until_release(self, app: Application) -> bool:
        period = 1.0 / app.cfg.control.rate_hz
        deadline = app.now() + self.duration_s
        while app.now() < deadline:
            if app.failsafe_event.is_set():
                return False
            s = app.state
            check = self.rule.check(app.now(), s.vehicle, s.load, s.prediction)
            s.release = check
            if check.fire:
                app.set_phase(
                    Phase.RELEASE,
                    f"release rule held {check.count} times, predicted miss {check.miss_m:.3f} m",
                )
                self.release_time = app.now()
                if not await self.gripper.open_gripper():
                    log.error("gripper did not acknowledge the open command")
                return True
            await asyncio.sleep(period)
        return False

    async def _give_up(self, app: Application, why: str) -> str:
        log.warning("landing with the load", why=why)
        landed = await land_and_wait(app, why)
        return "landed" if landed else "land_timeout"


class Gripper(Protocol):
    """Whatever opens the gripper (the Arduino's servo, or the autopilot's gripper)."""

    async def open_gripper(self) -> bool:
        """Open; True once acknowledged."""
