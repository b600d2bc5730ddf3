"""The mission: one explicit state machine over the phases, each transition with its condition.

    preflight → arm → take off → search ⇄ approach → track → release → egress → return → land

- preflight: every check of ``preflight.py`` passed (else aborted, nothing flies);
- arm, take off: GUIDED, armed, at take-off height; then the load must be hanging (tension
  ≈ m_L g) or the mission returns and lands;
- search: an expanding square around home while no fresh target estimate exists; after
  ``search_timeout_s`` it gives up and returns; a lost target is searched for around where its
  last predicted velocity takes it (for ``search_chase_s``), the square moving with it;
- approach: a target is seen; the tracker flies the load towards it; no release yet;
- track: the load within ``approach_radius_m`` of the target; the release rule is checked each
  control step; a target unseen for ``target_lost_s`` sends it back to search;
- release: the rule fired and the interlock agreed; the gripper opens;
- egress: climb away, tracking stops; return: fly home; land: LAND until disarmed.

Safety limits are checked every step in flight: tilt beyond ``[safety] max_tilt_deg`` is a
failsafe (hold level, then land); leaving the geofence or the altitude band, or losing the
Arduino (so no release is possible), makes it return home with the load. Any failsafe raised
elsewhere (a failed task, link loss, NMPC failure, a pilot taking over) ends the mission
through :func:`failsafe_land` — except a pilot taking over, whom we never fight.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np
import structlog

from uavdrop.app.application import Application, Controller, GripperLike
from uavdrop.app.preflight import run_preflight
from uavdrop.config import Config
from uavdrop.control.hold import HoldController
from uavdrop.control.pid import CascadedPid
from uavdrop.control.release import G_MPS2, ReleaseRule
from uavdrop.control.release_tally import ReleaseTally
from uavdrop.control.tracking import make_tracker
from uavdrop.links.autopilot import CommandError
from uavdrop.state import Phase, ReleaseCheck, Setpoint, SharedState, TargetTrack, Vec

log = structlog.get_logger("uavdrop.mission")

FAILSAFE_HOLD_S = 2.0
"""how long the failsafe holds level before it commands LAND [s]"""
SLOWEST_LAND_MPS = 0.3
"""the slowest descent we wait for after LAND (ArduPilot's LAND_SPEED defaults to 0.5) [m/s]"""
LAND_RETRY_S = 60.0
"""how long LAND is re-sent while unacknowledged (a link outage) before giving up [s]"""
ATTITUDE_FRESH_S = 0.2
"""attitude this recent means the link is up, so a stale position is the estimator's fault [s]"""
WAYPOINT_REACHED_M = 1.5
"""a search or return waypoint counts as reached this close (load, horizontally) [m]"""
END_CAUSES = {
    "released": "the load was released; the mission flew home after the egress",
    "target_never_found": "no release: the target was never seen",
    "target_lost": "no release: the target was seen, lost and not found again",
    "no_release_opportunity": "no release: the target was tracked to the end, the rule never fired",
    "limit": "no release: a safety limit (geofence, altitude, Arduino link) sent it home",
    "failsafe": "no release: a failsafe (or a pilot taking over) ended the mission",
    "preflight_refused": "nothing flew: a preflight check failed",
    "aborted": "no release: arming, the take-off or the load check failed",
    "dry_run": "a dry run: nothing is released",
}
"""the mission's ``end_cause`` values: why it ended (summary.json ``end_cause``)"""


ON_GROUND_M = 0.5
"""below this height above where it armed, an aborted vehicle is on the ground: disarm [m]"""


class MissionAborted(Exception):  # noqa: N818 - an outcome, not an error
    """Raised inside a mission when a step cannot be completed; carries the outcome."""

    def __init__(self, outcome: str, why: str) -> None:
        super().__init__(f"{outcome}: {why}")
        self.outcome = outcome
        """short machine-readable outcome for summary.json"""
        self.why = why
        """what went wrong, for the log"""


def hold_here(app: Application, climb_m: float = 0.0) -> HoldController:
    """A hold controller at the vehicle's current height (+ ``climb_m``) and yaw."""
    v = app.state.vehicle
    z = float(v.p_I[2])
    return HoldController(
        z_ref_m=(z if math.isfinite(z) else 0.0) + climb_m,
        yaw=v.rpy[2] if math.isfinite(v.rpy[2]) else 0.0,
        max_climb_mps=app.cfg.vehicle.max_climb_mps,
        max_descent_mps=app.cfg.vehicle.max_descent_mps,
    )


class WaypointController:
    """Flies the load over a list of ground points (I, z ignored) with the cascaded PID, no
    faster than ``max_speed_mps`` [m/s] (default: ``[control.pid] max_speed_mps``),
    accelerating no harder than ``[mission] waypoint_accel_mps2`` (the load's swing), at the
    take-off height ``[mission] takeoff_alt_m`` (the tracking height, the load z_des above the
    box top, may be too low for the camera to see much of the ground). ``drift``: the points
    move with it (a lost target's dead reckoning), and the first is followed for as long as it
    moves, however close the load is (the chase), before the others are flown."""

    def __init__(
        self,
        cfg: Config,
        points: list[Vec],
        max_speed_mps: float | None = None,
        drift: Drift | None = None,
    ) -> None:
        self.pid = CascadedPid(
            cfg, max_speed_mps, cfg.mission.waypoint_accel_mps2, cfg.mission.takeoff_alt_m
        )
        self.points = points
        self.index = 0
        self.cfg = cfg
        self.drift = drift

    @property
    def done(self) -> bool:
        """Whether the last point has been reached."""
        return self.index >= len(self.points)

    def point_at(self, t: float) -> Vec:
        """The current point at time ``t`` [s] (I) [m]."""
        point = self.points[min(self.index, len(self.points) - 1)]
        return point if self.drift is None else point + self.drift.offset(t)

    def update(self, t: float, state: SharedState) -> Setpoint:
        """Setpoint towards the current point; moves on when the load is within reach."""
        point = self.point_at(t)
        p_T = np.array([point[0], point[1], self.cfg.target.height_m])
        v = state.vehicle
        n = state.load.n_I if state.load is not None else np.array([0.0, 0.0, -1.0])
        p_L = v.p_I + self.cfg.load.cable_length_m * n
        chasing = self.index == 0 and self.drift is not None and self.drift.moving(t)
        if not chasing and float(np.hypot(*(p_L[:2] - p_T[:2]))) < WAYPOINT_REACHED_M:
            self.index += 1
        return self.pid.update(t, v, state.load, TargetTrack(t=t, p_T_I=p_T))


@dataclass(frozen=True)
class Drift:
    """A ground offset that grows at ``v_I`` [m/s, I, horizontal] from ``t0`` [s] for at most
    ``for_s`` [s], then stays: where a target that kept its velocity has gone."""

    v_I: Vec
    t0: float
    for_s: float

    def moving(self, t: float) -> bool:
        """Whether the offset still grows at ``t`` [s]."""
        return t < self.t0 + self.for_s and bool(np.any(self.v_I[:2]))

    def offset(self, t: float) -> Vec:
        """The offset at time ``t`` [s] (I) [m]."""
        elapsed = min(max(t - self.t0, 0.0), self.for_s)
        return np.array([self.v_I[0] * elapsed, self.v_I[1] * elapsed, 0.0])


def expanding_square(centre: Vec, leg_m: float, legs: int = 12) -> list[Vec]:
    """Corners of an expanding-square search pattern around ``centre`` (I) [m]."""
    points: list[Vec] = []
    x, y = float(centre[0]), float(centre[1])
    directions = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)]
    for k in range(legs):
        dx, dy = directions[k % 4]
        length = leg_m * (k // 2 + 1)
        x, y = x + dx * length, y + dy * length
        points.append(np.array([x, y, 0.0]))
    return points


def lost_target_guess(state: SharedState, t: float) -> tuple[Vec, Vec]:
    """Where a lost target most likely is at ``t`` [s] and how it moves (I) [m, m/s]: its last
    prediction (held at the horizon's end), or without one its last position, standing; the
    vehicle's position, standing, when neither is finite. The search for it starts there."""
    zero = np.zeros(3)
    if state.prediction is not None:
        guess, velocity = state.prediction.at(t)
    elif state.target is not None:
        guess, velocity = state.target.p_T_I, zero
    else:
        guess, velocity = state.vehicle.p_I, zero
    if not (np.all(np.isfinite(guess)) and np.all(np.isfinite(velocity))):
        return np.array(state.vehicle.p_I, dtype=float), zero
    return np.array(guess, dtype=float), np.array(velocity, dtype=float)


async def disarm_on_ground(app: Application, why: str) -> None:
    """Disarm a vehicle that never left the ground (an aborted take-off); a refusal is logged
    (the autopilot disarms a landed vehicle by itself after a while)."""
    try:
        await app.autopilot.disarm()
        log.warning("disarmed on the ground", why=why)
    except CommandError as exc:
        log.error("disarm refused on the ground", why=why, error=str(exc))


def autopilot_in_charge(app: Application, *, landing: bool = False) -> str | None:
    """The mode of an armed autopilot that flies by itself (neither GUIDED nor, once the
    application has asked for it, LAND): a failsafe of its own or a pilot; None otherwise."""
    v = app.state.vehicle
    ours = ("GUIDED", "LAND") if landing else ("GUIDED",)
    return v.mode if v.armed and v.mode not in ours else None


def hand_off(app: Application, mode: str) -> str:
    """Leave the vehicle to the autopilot flying in ``mode``: stream nothing, command nothing."""
    app.streaming = False
    app.trigger_failsafe(f"mode changed to {mode}: pilot took over")
    log.warning("the autopilot flies by itself: handed off", mode=mode)
    return "pilot_takeover"


async def land_and_wait(app: Application, why: str) -> bool:
    """Command LAND and wait until the vehicle disarms on the ground; True if it did. While the
    LAND is not acknowledged (the link is down) it asks again, unless the autopilot took over
    meanwhile (:func:`autopilot_in_charge`): then it returns False and commands nothing."""
    app.streaming = False
    app.set_phase(Phase.LAND, why)
    loop = asyncio.get_running_loop()
    give_up = loop.time() + LAND_RETRY_S
    while True:
        if autopilot_in_charge(app) is not None:
            return False
        if not app.state.vehicle.armed:  # disarmed meanwhile (its own LAND, a reboot)
            app.set_phase(Phase.LANDED, "disarmed before LAND was commanded")
            return True
        try:
            await app.autopilot.land()
            break
        except CommandError as exc:  # e.g. the link is down: keep asking until it is back
            if loop.time() > give_up:
                log.error("LAND never acknowledged", error=str(exc))
                return False
            log.warning("LAND not acknowledged, retrying", error=str(exc))
            await asyncio.sleep(0.5)
    z = float(app.state.vehicle.p_I[2])
    timeout = (z if math.isfinite(z) else 30.0) / SLOWEST_LAND_MPS + 30.0
    deadline = loop.time() + max(0.0, timeout)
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
    mode = autopilot_in_charge(app)
    if mode is not None:  # its own failsafe took over during the hold: never fight it
        return hand_off(app, mode)
    landed = await land_and_wait(app, "failsafe: hold then land")
    mode = autopilot_in_charge(app, landing=True)
    if not landed and mode is not None:
        return hand_off(app, mode)
    return "failsafe_landed" if landed else "failsafe_land_timeout"


@dataclass
class ReleaseInterlock:
    """The only path to the gripper: opens it only in the release phase, high enough, on a
    fresh check whose rule fired. Everything else is refused and counted."""

    gripper: GripperLike
    refused: int = 0
    """open requests refused by the interlock"""
    refusals: list[str] = field(default_factory=list)

    async def open_for(self, app: Application, check: ReleaseCheck) -> bool:
        """Open if every condition holds; False (and logged) otherwise."""
        v = app.state.vehicle
        cfg = app.cfg
        reasons = []
        if app.state.phase != Phase.RELEASE:
            reasons.append(f"phase is {app.state.phase.value}, not release")
        if not (check.fire and check.satisfied and check.fresh and check.high_enough):
            reasons.append("the release check did not fire on fresh estimates")
        if not float(v.p_I[2]) > cfg.release.min_height_m:
            reasons.append(f"height {float(v.p_I[2]):.1f} m below {cfg.release.min_height_m} m")
        if app.now() - check.t > 2.0 / cfg.control.rate_hz:
            reasons.append("the check is stale")
        if reasons:
            self.refused += 1
            self.refusals.append("; ".join(reasons))
            log.error("release refused by the interlock", why="; ".join(reasons))
            return False
        return await self.gripper.open_gripper()


@dataclass
class DropMission:
    """The whole mission; see the module docstring for its phases and transitions."""

    rule: ReleaseRule
    gripper: GripperLike
    duration_s: float
    """longest time after take-off before it returns with the load [s]"""
    dry_run: bool = False
    """compute everything, send no setpoint, never open the gripper"""
    release_time: float | None = None
    """loop time the gripper was commanded open [s], None without a release"""
    interlock: ReleaseInterlock = field(init=False)
    dry_run_report: dict[str, object] = field(default_factory=dict)
    release_check: ReleaseCheck | None = None
    """the check that fired the release"""
    end_reason: str = ""
    """why the mission returned home (a limit, a lost target, the end), empty otherwise"""
    end_cause: str = ""
    """why the mission ended, a key of :data:`END_CAUSES` (the first cause met; empty while
    flying)"""
    target_found: bool = False
    """whether the target was ever seen (an approach began)"""
    release_tally: ReleaseTally = field(default_factory=ReleaseTally)
    """the tracked checks, by what kept each from releasing"""
    _tracker: Controller | None = None
    _entered: float = 0.0

    def __post_init__(self) -> None:
        self.interlock = ReleaseInterlock(self.gripper)

    async def fly(self, app: Application) -> str:
        """Fly it; "landed" on a normal end (released or not; summary.json says which)."""
        app.set_phase(Phase.PREFLIGHT, "application started")
        checks = await run_preflight(app, dry_run=self.dry_run)
        failed = [c for c in checks if not c.ok]
        if failed or app.failsafe_event.is_set():
            why = "; ".join(f"{c.name}: {c.message}" for c in failed) or app.failsafe_reason
            app.set_phase(Phase.ABORTED, f"preflight failed: {why}")
            self._end("preflight_refused")
            return "preflight_failed"
        if self.dry_run:
            self._end("dry_run")
            return await self._dry_run(app)
        try:
            await self._arm_and_take_off(app)
        except MissionAborted as abort:
            return await self._aborted_take_off(app, abort)
        outcome = await self._phases(app)
        if app.failsafe_reason:
            self._end("failsafe")
        return outcome

    def _end(self, cause: str) -> None:
        """Note why the mission ends (the first cause met is kept)."""
        if not self.end_cause:
            self.end_cause = cause

    async def _aborted_take_off(self, app: Application, abort: MissionAborted) -> str:
        """End a mission whose arming or take-off failed: land an airborne vehicle, disarm one
        still on the ground (an armed vehicle must not be left sitting there)."""
        if app.failsafe_event.is_set():
            self._end("failsafe")
            return await failsafe_land(app)
        self._end("aborted")
        v = app.state.vehicle
        if v.armed and float(v.p_I[2]) > ON_GROUND_M:
            return await self._return_home(app, abort.why)
        if v.armed:
            await disarm_on_ground(app, abort.why)
        app.set_phase(Phase.ABORTED, abort.why)
        return abort.outcome

    # -- before the phase machine ------------------------------------------------------------
    async def _arm_and_take_off(self, app: Application) -> None:
        cfg, ap = app.cfg, app.autopilot
        app.set_phase(Phase.ARM, "every preflight check passed")
        try:  # the mode may have changed since preflight (ArduCopter's boot ends in STABILIZE)
            if app.state.vehicle.mode != "GUIDED":
                await ap.set_mode("GUIDED")
        except CommandError as exc:
            raise MissionAborted("mode_refused", str(exc)) from exc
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
        await asyncio.sleep(1.0)  # let the load settle on the cable
        tension = app.state.tension
        weight = cfg.load.mass_kg * G_MPS2
        tol = cfg.mission.load_tension_tolerance
        if tension is None or abs(tension.tension_n - weight) > tol * weight:
            got = "no sample" if tension is None else f"{tension.tension_n:.2f} N"
            raise MissionAborted(
                "no_load", f"tension {got}, expected {weight:.2f} N ± {tol:.0%}: is the load on?"
            )

    # -- the phase machine -------------------------------------------------------------------
    async def _phases(self, app: Application) -> str:
        cfg = app.cfg
        home = app.state.vehicle.p_I.copy()
        self._tracker = make_tracker(cfg, wall_clock_limits=not app.fast)
        self._enter(app, Phase.SEARCH, "at height with the load hanging")
        search = self._search(cfg, home)
        app.controller = search
        app.streaming = True
        deadline = app.now() + self.duration_s
        period = 1.0 / cfg.control.rate_hz
        while True:
            await asyncio.sleep(period)
            if app.failsafe_event.is_set():
                return await failsafe_land(app)
            limit = self._limit_broken(app, home)
            if limit is not None:
                self._end("limit")
                return await self._return_home(app, limit, home)
            phase, now = app.state.phase, app.now()
            seen = self._target_fresh(app)
            if now > deadline:
                why = f"no release within {self.duration_s:.0f} s"
                if phase != Phase.SEARCH:
                    self._end("no_release_opportunity")
                    blocker = self.release_tally.most_often()
                    why += f": {blocker}" if blocker else ""
                elif self.target_found:
                    self._end("target_lost")
                    why += ": the target was lost and not found again"
                else:
                    self._end("target_never_found")
                    why += ": the target was never found"
                return await self._return_home(app, why, home)
            if phase == Phase.SEARCH:
                if seen:
                    self._enter(app, Phase.APPROACH, "target seen")
                    self.target_found = True
                    app.controller = self._tracker
                elif now - self._entered > cfg.mission.search_timeout_s or search.done:
                    lost = self.target_found
                    self._end("target_lost" if lost else "target_never_found")
                    why = "target lost and not found again" if lost else "target not found"
                    return await self._return_home(app, f"{why}: search gave up", home)
            elif phase in (Phase.APPROACH, Phase.TRACK):
                if not seen:
                    self._enter(
                        app, Phase.SEARCH, f"target unseen for {cfg.mission.target_lost_s} s"
                    )
                    now = app.now()
                    guess, velocity = lost_target_guess(app.state, now)
                    search = self._search(
                        cfg, guess, Drift(velocity, now, cfg.mission.search_chase_s)
                    )
                    app.controller = search
                    self.rule.reset()
                elif phase == Phase.APPROACH:
                    if self._load_target_distance(app) < cfg.mission.approach_radius_m:
                        self._enter(app, Phase.TRACK, "load within the approach radius")
                elif await self._check_release(app):
                    break
        self._enter(app, Phase.EGRESS, "gripper open: climbing away")
        app.controller = hold_here(app, cfg.mission.egress_climb_m)
        await app.wait_until(lambda: False, timeout=cfg.mission.egress_s)
        self._end("released")
        if app.failsafe_event.is_set():
            return await failsafe_land(app)
        return await self._return_home(app, "egress complete", home)

    async def _check_release(self, app: Application) -> bool:
        s = app.state
        if app.now() - self._entered < app.cfg.release.min_track_s:
            return False  # a freshly (re)acquired track: its prediction rests on few samples
        check = self.rule.check(app.now(), s.vehicle, s.load, s.prediction)
        s.release = check
        self.release_tally.add(check)
        if not check.fire:
            return False
        self._enter(
            app,
            Phase.RELEASE,
            f"release rule held {check.count} times, predicted miss {check.miss_m:.3f} m",
        )
        self.release_time = app.now()
        self.release_check = check
        if app.reporter is not None:
            app.reporter.release(check.miss_m, float(s.vehicle.p_I[2]))
        opened = await self.interlock.open_for(app, check)
        if not opened:
            log.error("gripper did not open")
        return True

    def _limit_broken(self, app: Application, home: Vec) -> str | None:
        """A safety limit broken now, as the reason to return; a tilt breach is a failsafe."""
        cfg, v = app.cfg, app.state.vehicle
        roll, pitch, _ = v.rpy
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch)))))
        if tilt > cfg.safety.max_tilt_deg:
            app.trigger_failsafe(f"tilt {tilt:.0f} deg beyond {cfg.safety.max_tilt_deg} deg")
            return None
        if not all(math.isfinite(x) for x in (*v.p_I, *v.rpy)):
            app.trigger_failsafe("vehicle estimate not finite")
            return None
        attitude_fresh = app.now() - v.t_attitude < ATTITUDE_FRESH_S  # the link itself is up
        if attitude_fresh and app.now() - v.t_position > cfg.safety.estimate_timeout_s:
            app.trigger_failsafe("vehicle position estimate stale (telemetry without position)")
            return None
        if float(np.hypot(*(v.p_I[:2] - home[:2]))) > cfg.safety.geofence_radius_m:
            return f"geofence: more than {cfg.safety.geofence_radius_m} m from home"
        z = float(v.p_I[2])
        if z > cfg.safety.max_alt_m:
            return f"altitude {z:.1f} m above {cfg.safety.max_alt_m} m"
        if z < cfg.safety.min_alt_m and app.state.phase in (Phase.APPROACH, Phase.TRACK):
            return f"altitude {z:.1f} m below {cfg.safety.min_alt_m} m while tracking"
        tension = app.state.tension
        if app.state.phase != Phase.EGRESS and (
            tension is None or app.now() - tension.t > cfg.safety.arduino_timeout_s
        ):
            return "Arduino link lost: no load-cell samples, the gripper cannot be trusted"
        return None

    def _search(self, cfg: Config, centre: Vec, drift: Drift | None = None) -> WaypointController:
        """The expanding-square search around ``centre`` (I), flown from the centre outwards;
        with ``drift``, the whole pattern moves with it (a lost target's dead reckoning)."""
        points = [centre.copy(), *expanding_square(centre, cfg.mission.search_leg_m)]
        return WaypointController(cfg, points, cfg.mission.search_speed_mps, drift)

    def _target_fresh(self, app: Application) -> bool:
        target = app.state.target
        return (
            target is not None
            and app.now() - target.t < app.cfg.mission.target_lost_s
            and bool(np.all(np.isfinite(target.p_T_I)))
        )

    def _load_target_distance(self, app: Application) -> float:
        s = app.state
        if s.target is None:
            return math.inf
        n = s.load.n_I if s.load is not None else np.array([0.0, 0.0, -1.0])
        p_L = s.vehicle.p_I + app.cfg.load.cable_length_m * n
        return float(np.hypot(*(p_L[:2] - s.target.p_T_I[:2])))

    def _enter(self, app: Application, phase: Phase, why: str) -> None:
        app.set_phase(phase, why)
        self._entered = app.now()

    async def _return_home(self, app: Application, why: str, home: Vec | None = None) -> str:
        """Fly back over home at the take-off height, then land."""
        self.end_reason = why
        log.info("returning home", why=why)
        self._enter(app, Phase.RETURN, why)
        target = home if home is not None else app.state.vehicle.p_I.copy()
        back = WaypointController(app.cfg, [target])
        app.controller = back
        app.streaming = True
        await app.wait_until(lambda: back.done, timeout=120.0)
        if app.failsafe_event.is_set():
            return await failsafe_land(app)
        landed = await land_and_wait(app, f"home after: {why}")
        return "landed" if landed else "land_timeout"

    # -- dry run ---------------------------------------------------------------------------
    async def _dry_run(self, app: Application) -> str:
        """Estimate, predict and solve at the control rate; send nothing, open nothing."""
        cfg = app.cfg
        tracker = make_tracker(cfg, wall_clock_limits=not app.fast)
        self._enter(app, Phase.TRACK, "dry run: computing without sending")
        period = 1.0 / cfg.control.rate_hz
        computed = would_release = 0
        first_release: float | None = None
        end = app.now() + self.duration_s
        while app.now() < end and not app.failsafe_event.is_set():
            await asyncio.sleep(period)
            if app.state.target is None and app.state.prediction is None:
                continue
            sp = tracker.update(app.now(), app.state)
            app.state.setpoint = sp
            computed += 1
            s = app.state
            check = self.rule.check(app.now(), s.vehicle, s.load, s.prediction)
            s.release = check
            if check.satisfied:
                would_release += 1
                if first_release is None:
                    first_release = app.now() - app.t0
                self.rule.reset()
        self.dry_run_report = {
            "setpoints_computed": computed,
            "release_condition_met": would_release,
            "first_release_condition_s": first_release,
        }
        app.set_phase(Phase.HOLD, "dry run finished; nothing was sent, the pilot has the vehicle")
        return "dry_run"
