"""The identification flight: small attitude and climb steps at a hold in GUIDED, then land.

:func:`identification_plan` is the sequence ``uavdrop identify --plan`` prints and
``uavdrop fly mission --identify`` flies with :class:`IdentifyMission`: roll and pitch doublets
(+a then -a, so the vehicle ends near where it started, then level), yaw steps and back, climb
doublets, each followed by a settle at level. Between its own steps each tilt axis brakes the
horizontal drift gently and the climb axis holds the height, so the vehicle stays near its hold
point; every setpoint streamed is logged (``/setpoint``) against the response (``/vehicle``),
which is what ``uavdrop identify LOG`` fits.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

import numpy as np
import structlog

from uavdrop.app import Application
from uavdrop.config import Config, ConfigError
from uavdrop.links.autopilot import CommandError
from uavdrop.mission import failsafe_land, land_and_wait
from uavdrop.preflight import run_preflight
from uavdrop.state import Phase, Setpoint, SharedState

log = structlog.get_logger("uavdrop.identify")

BRAKE_RAD_PER_MPS = 0.08
"""tilt per horizontal speed of the drift brake between steps [rad/(m/s)]"""
BRAKE_MAX_RAD = math.radians(4.0)
"""largest tilt the drift brake commands [rad]"""
HOLD_KP_Z = 0.8
"""height error to climb rate while the climb axis is not stepping [1/s]"""
HOLD_CLIMB_MAX_MPS = 0.5
"""largest climb rate of that height hold [m/s]"""
DRIFT_LIMIT_M = 15.0
"""the plan stops and the vehicle lands when it drifts this far from its hold point [m]"""


@dataclass(frozen=True)
class PlanStep:
    """One step of the plan: ``axis`` held at ``value`` for ``duration_s`` (0: level/hold)."""

    axis: str
    """roll, pitch, yaw or climb"""
    value: float
    """roll/pitch [rad, absolute], yaw [rad, from the heading at the start], climb [m/s]"""
    duration_s: float
    """how long it is held [s]"""


def identification_plan(
    cfg: Config,
    *,
    tilt_deg: float = 6.0,
    yaw_deg: float = 10.0,
    climb_mps: float = 0.5,
    hold_s: float = 1.5,
    settle_s: float = 3.0,
    repeats: int = 2,
) -> list[PlanStep]:
    """The step sequence, checked against the ``[vehicle]`` limits; ConfigError if outside."""
    v = cfg.vehicle
    problems = []
    if not 0 < tilt_deg <= min(10.0, v.max_tilt_deg):
        problems.append(f"tilt step {tilt_deg} deg: must be in (0, min(10, max_tilt_deg)]")
    if not 0 < yaw_deg <= 30.0:
        problems.append(f"yaw step {yaw_deg} deg: must be in (0, 30]")
    if not 0 < climb_mps <= min(1.0, v.max_climb_mps, v.max_descent_mps):
        problems.append(
            f"climb step {climb_mps} m/s: must be in (0, min(1, max_climb_mps, max_descent_mps)]"
        )
    if not (0.5 <= hold_s <= 5.0 and 1.0 <= settle_s <= 10.0 and 1 <= repeats <= 5):
        problems.append("hold_s in [0.5, 5], settle_s in [1, 10] and repeats in [1, 5]")
    if problems:
        raise ConfigError("identification plan: " + "; ".join(problems))
    tilt, yaw = math.radians(tilt_deg), math.radians(yaw_deg)
    steps: list[PlanStep] = []
    for r in range(repeats):
        sign = 1.0 if r % 2 == 0 else -1.0
        for axis in ("roll", "pitch"):
            steps += [
                PlanStep(axis, sign * tilt, hold_s),
                PlanStep(axis, -sign * tilt, hold_s),
                PlanStep(axis, 0.0, settle_s),
            ]
        steps += [
            PlanStep("yaw", sign * yaw, hold_s + 0.5),
            PlanStep("yaw", 0.0, settle_s),
            PlanStep("yaw", -sign * yaw, hold_s + 0.5),
            PlanStep("yaw", 0.0, settle_s),
            PlanStep("climb", sign * climb_mps, hold_s + 0.5),
            PlanStep("climb", -sign * climb_mps, hold_s + 0.5),
            PlanStep("climb", 0.0, settle_s),
        ]
    return steps


def plan_duration_s(plan: list[PlanStep]) -> float:
    """Length of the plan [s]."""
    return sum(s.duration_s for s in plan)


def plan_lines(plan: list[PlanStep]) -> list[str]:
    """The plan as a human table (degrees and m/s)."""
    lines = [f"{'t [s]':>6}  {'axis':<6} {'setpoint':>10}  {'for [s]':>7}"]
    t = 0.0
    for s in plan:
        value = f"{s.value:+.2f} m/s" if s.axis == "climb" else f"{math.degrees(s.value):+.1f} deg"
        if s.value == 0.0:
            value = "level" if s.axis != "climb" else "hold"
        lines.append(f"{t:6.1f}  {s.axis:<6} {value:>10}  {s.duration_s:7.1f}")
        t += s.duration_s
    lines.append(f"total {t:.1f} s at a hold in GUIDED; then LAND")
    return lines


class PlanController:
    """Streams the plan from ``t0`` [s]: the stepping axis at its value, the others braking
    drift (tilt) and holding ``z_ref_m`` (climb); ``yaw0`` [rad, ENU] is the heading."""

    def __init__(self, plan: list[PlanStep], t0: float, yaw0: float, z_ref_m: float) -> None:
        self.plan = plan
        self.t0 = t0
        self.yaw0 = yaw0
        self.z_ref_m = z_ref_m
        self._ends = np.cumsum([s.duration_s for s in plan]) + t0

    def step_at(self, t: float) -> PlanStep | None:
        """The step in force at ``t`` [s], None once the plan is over."""
        i = int(np.searchsorted(self._ends, t, side="right"))
        return self.plan[i] if i < len(self.plan) else None

    def update(self, t: float, state: SharedState) -> Setpoint:
        """The plan's setpoint at ``t`` [ENU/FLU rad, m/s]."""
        v = state.vehicle
        step = self.step_at(t)
        c, s = math.cos(v.rpy[2]), math.sin(v.rpy[2])
        v_fwd = c * float(v.v_I[0]) + s * float(v.v_I[1])
        v_left = -s * float(v.v_I[0]) + c * float(v.v_I[1])
        # positive pitch accelerates forward, positive roll to the right (FLU)
        roll = _clip(BRAKE_RAD_PER_MPS * v_left, BRAKE_MAX_RAD)
        pitch = _clip(-BRAKE_RAD_PER_MPS * v_fwd, BRAKE_MAX_RAD)
        climb = _clip(HOLD_KP_Z * (self.z_ref_m - float(v.p_I[2])), HOLD_CLIMB_MAX_MPS)
        yaw = self.yaw0
        if step is not None:
            if step.axis == "roll":
                roll = step.value
            elif step.axis == "pitch":
                pitch = step.value
            elif step.axis == "yaw":
                yaw = self.yaw0 + step.value
            elif step.axis == "climb" and step.value != 0.0:
                climb = step.value
        return Setpoint(t=t, roll=roll, pitch=pitch, yaw=yaw, climb_mps=climb)


def _clip(x: float, lim: float) -> float:
    return max(-lim, min(lim, x))


@dataclass
class IdentifyMission:
    """Preflight, arm, take off, fly the plan at a hold, land (a mission for ``Application``)."""

    plan: list[PlanStep]
    end_reason: str = ""
    """why the plan stopped early, empty when it was flown to the end"""
    flown_s: float = 0.0
    """how much of the plan was flown [s]"""

    async def fly(self, app: Application) -> str:
        """Fly it; "landed" when the plan ran to its end and the vehicle landed."""
        cfg = app.cfg
        app.set_phase(Phase.PREFLIGHT, "application started")
        failed = [c for c in await run_preflight(app) if not c.ok]
        if failed or app.failsafe_event.is_set():
            why = "; ".join(f"{c.name}: {c.message}" for c in failed) or app.failsafe_reason
            app.set_phase(Phase.ABORTED, f"preflight failed: {why}")
            return "preflight_failed"
        app.set_phase(Phase.ARM, "every preflight check passed")
        try:
            await app.autopilot.arm(timeout_s=cfg.mission.ready_timeout_s)
            app.set_phase(Phase.TAKEOFF, "armed")
            await app.autopilot.takeoff(cfg.mission.takeoff_alt_m)
        except CommandError as exc:
            app.set_phase(Phase.ABORTED, f"arm or take-off refused: {exc}")
            return "takeoff_refused" if app.state.vehicle.armed else "arm_refused"
        alt = cfg.mission.takeoff_alt_m
        reached = await app.wait_until(
            lambda: float(app.state.vehicle.p_I[2]) >= 0.95 * alt,
            timeout=3.0 * alt / cfg.vehicle.wpnav_speed_up_mps + 15.0,
        )
        if app.failsafe_event.is_set():
            return await failsafe_land(app)
        if not reached:
            landed = await land_and_wait(app, f"did not reach {0.95 * alt:.1f} m")
            return "takeoff_not_reached" if landed else "land_timeout"
        await asyncio.sleep(1.0)  # settle at the hold before the first step
        return await self._fly_plan(app)

    async def _fly_plan(self, app: Application) -> str:
        v = app.state.vehicle
        hold = v.p_I.copy()
        controller = PlanController(self.plan, app.now(), v.rpy[2], float(hold[2]))
        app.set_phase(Phase.HOLD, f"identification plan, {plan_duration_s(self.plan):.0f} s")
        app.controller = controller
        app.streaming = True
        period = 1.0 / app.cfg.control.rate_hz
        max_tilt = math.radians(app.cfg.safety.max_tilt_deg)
        while controller.step_at(app.now()) is not None:
            await asyncio.sleep(period)
            if app.failsafe_event.is_set():
                return await failsafe_land(app)
            v = app.state.vehicle
            tilt = math.acos(max(-1.0, min(1.0, math.cos(v.rpy[0]) * math.cos(v.rpy[1]))))
            if tilt > max_tilt:
                app.trigger_failsafe(f"tilt {math.degrees(tilt):.0f} deg during identification")
                return await failsafe_land(app)
            if float(np.linalg.norm(v.p_I - hold)) > DRIFT_LIMIT_M:
                self.end_reason = f"drifted more than {DRIFT_LIMIT_M} m from the hold point"
                break
        self.flown_s = app.now() - controller.t0
        log.info("identification plan done", flown_s=round(self.flown_s, 2), why=self.end_reason)
        landed = await land_and_wait(app, self.end_reason or "identification plan flown")
        return "landed" if landed else "land_timeout"
