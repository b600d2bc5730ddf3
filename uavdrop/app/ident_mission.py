"""The identification flight: small attitude and climb steps and chirps at a hold in GUIDED.

:func:`identification_plan` is the sequence ``uavdrop identify --plan`` prints and
``uavdrop fly mission --identify`` flies with :class:`IdentifyMission`, then lands; ``[mission]
identify_inputs`` picks steps, chirps or both.

- Steps: roll and pitch doublets (+a then -a, so the vehicle ends near where it started, then
  level), yaw steps and back, climb doublets, each followed by a settle at level.
- Chirps (:class:`PlanChirp`): one frequency sweep per axis, ``a cos(phase(t))`` with the
  frequency rising linearly or logarithmically over a band around the loop's corner. The cosine
  starts the sweep at its peak, so the velocity it builds up (its integral, ~ sin(phase) / omega)
  swings about zero, where a sine's (~ (1 - cos(phase)) / omega) would keep one sign: its mean,
  the drift, is 3 to 10 times smaller. Its amplitude is
  the step's, cut so that the setpoint's peak acceleration a (2 pi f1)^2 (tilt, yaw) or
  a 2 pi f1 (climb) stays below ArduCopter's default input-shaping limits, which would otherwise
  make the response non-linear (ATC_ACCEL_R/P_MAX 1100 deg/s^2, ATC_ACCEL_Y_MAX 270 deg/s^2,
  PILOT_ACCEL_Z 2.5 m/s^2).

Between its own steps each tilt axis brakes the horizontal drift gently back to the hold point
and the climb axis holds the height, so the vehicle stays near it; a chirp rides on that brake or
hold (the sweep lasts long enough for wind to push the vehicle off otherwise). Every setpoint
streamed is logged (``/setpoint``) against the response (``/vehicle``), which is what
``uavdrop identify LOG`` fits, whatever the input's shape.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import structlog
from numpy.typing import NDArray

from uavdrop.app.application import Application
from uavdrop.app.mission import failsafe_land, land_and_wait
from uavdrop.app.preflight import run_preflight
from uavdrop.config import Config, ConfigError
from uavdrop.links.autopilot import CommandError
from uavdrop.state import Phase, Setpoint, SharedState

log = structlog.get_logger("uavdrop.identify")

Vec = NDArray[np.float64]

BRAKE_RAD_PER_MPS = 0.08
"""tilt per horizontal speed of the drift brake between steps [rad/(m/s)]"""
BRAKE_RAD_PER_M = 0.02
"""tilt per metre from the hold point of the drift brake: it pulls the vehicle back against a
steady wind, which the speed term alone would let it drift with (~0.1 m/s in a 1 m/s wind, 13 m
over the whole plan); with the speed term a well-damped (zeta ~0.9) 0.07 Hz loop [rad/m]"""
BRAKE_MAX_RAD = math.radians(4.0)
"""largest tilt the drift brake commands [rad]"""
HOLD_KP_Z = 0.8
"""height error to climb rate while the climb axis is not stepping [1/s]"""
HOLD_CLIMB_MAX_MPS = 0.5
"""largest climb rate of that height hold [m/s]"""
DRIFT_LIMIT_M = 15.0
"""the plan stops and the vehicle lands when it drifts this far from its hold point [m]"""
TILT_CHIRP_HZ = (0.3, 2.0)
"""band of the roll and pitch sweeps: ~0.3 to 2 x the corner of a 0.15-0.2 s lag [Hz]"""
YAW_CHIRP_HZ = (0.15, 1.0)
"""band of the yaw sweep [Hz]"""
CLIMB_CHIRP_HZ = (0.1, 1.0)
"""band of the climb-rate sweep [Hz]"""
TILT_ACCEL_MAX_DPS2 = 800.0
"""peak roll/pitch setpoint acceleration of a sweep (ATC_ACCEL_R/P_MAX: 1100) [deg/s^2]"""
YAW_ACCEL_MAX_DPS2 = 200.0
"""peak yaw setpoint acceleration of a sweep (ATC_ACCEL_Y_MAX: 270) [deg/s^2]"""
CLIMB_ACCEL_MAX_MPS2 = 2.0
"""peak vertical acceleration a climb-rate sweep asks for (PILOT_ACCEL_Z: 2.5) [m/s^2]"""
Inputs = Literal["steps", "chirps", "both"]
"""which inputs a plan holds"""
Sweep = Literal["linear", "log"]
"""how a chirp's frequency rises with time"""


@dataclass(frozen=True)
class PlanStep:
    """One step of the plan: ``axis`` held at ``value`` for ``duration_s`` (0: level/hold)."""

    axis: str
    """roll, pitch, yaw or climb"""
    value: float
    """roll/pitch [rad, absolute], yaw [rad, from the heading at the start], climb [m/s]"""
    duration_s: float
    """how long it is held [s]"""

    def describe(self) -> str:
        """The step's setpoint in degrees or m/s, for a human."""
        if self.value == 0.0:
            return "hold" if self.axis == "climb" else "level"
        if self.axis == "climb":
            return f"{self.value:+.2f} m/s"
        return f"{math.degrees(self.value):+.1f} deg"


@dataclass(frozen=True)
class PlanChirp:
    """One frequency sweep of ``axis``: ``amplitude cos(phase(t))`` for ``duration_s``, the
    instantaneous frequency phase'(t) / 2 pi rising from ``f0_hz`` to ``f1_hz``."""

    axis: str
    """roll, pitch, yaw or climb"""
    amplitude: float
    """roll/pitch/yaw [rad, about the hold's attitude], climb [m/s]"""
    f0_hz: float
    """start frequency [Hz]"""
    f1_hz: float
    """end frequency [Hz]"""
    duration_s: float
    """length of the sweep [s]"""
    sweep: Sweep = "log"
    """``linear``: f = f0 + (f1 - f0) t / T; ``log``: f = f0 (f1 / f0)^(t / T), as long at each
    octave"""

    def __post_init__(self) -> None:
        if not (0.0 < self.f0_hz < self.f1_hz and math.isfinite(self.f1_hz)):
            raise ValueError(
                f"PlanChirp {self.axis}: band f0_hz={self.f0_hz}, f1_hz={self.f1_hz} must rise "
                "from above 0 Hz (0 < f0_hz < f1_hz)"
            )
        if not (self.duration_s > 0.0 and math.isfinite(self.duration_s)):
            raise ValueError(f"PlanChirp {self.axis}: duration_s={self.duration_s} must be > 0 s")
        if self.sweep not in ("linear", "log"):
            raise ValueError(
                f"PlanChirp {self.axis}: sweep {self.sweep!r} is not 'linear' or 'log'"
            )

    def phase(self, t_s: float) -> float:
        """phase(t) [rad] at ``t_s`` [s] into the sweep, 0 at its start."""
        f0, f1, T = self.f0_hz, self.f1_hz, self.duration_s
        if self.sweep == "linear":
            return 2.0 * math.pi * (f0 * t_s + 0.5 * (f1 - f0) * t_s * t_s / T)
        k = math.log(f1 / f0)
        return 2.0 * math.pi * f0 * T / k * math.expm1(k * t_s / T)

    def value_at(self, t_s: float) -> float:
        """The sweep's setpoint ``t_s`` [s] into it [rad or m/s], added to the hold's."""
        return self.amplitude * math.cos(self.phase(t_s))

    def describe(self) -> str:
        """The sweep's amplitude and band, for a human."""
        if self.axis == "climb":
            amplitude = f"{self.amplitude:.2f} m/s"
        else:
            amplitude = f"{math.degrees(self.amplitude):.1f} deg"
        return f"±{amplitude} chirp {self.f0_hz:g}-{self.f1_hz:g} Hz {self.sweep}"


PlanSegment = PlanStep | PlanChirp
"""one entry of an identification plan"""


def identification_plan(
    cfg: Config,
    *,
    inputs: Inputs | None = None,
    tilt_deg: float = 6.0,
    yaw_deg: float = 10.0,
    climb_mps: float = 0.5,
    hold_s: float = 1.5,
    settle_s: float = 3.0,
    repeats: int = 2,
    chirp_s: float = 15.0,
    sweep: Sweep = "log",
) -> list[PlanSegment]:
    """The step and/or chirp sequence (``inputs``, default ``[mission] identify_inputs``), the
    steps ``repeats`` times, each chirp ``chirp_s`` [s] once; checked against the ``[vehicle]``
    limits, ConfigError if outside."""
    v = cfg.vehicle
    inputs = inputs or cfg.mission.identify_inputs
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
    if not 5.0 <= chirp_s <= 60.0:
        problems.append(f"chirp length {chirp_s} s: must be in [5, 60]")
    if inputs not in ("steps", "chirps", "both"):
        problems.append(f"inputs {inputs!r}: must be 'steps', 'chirps' or 'both'")
    if sweep not in ("linear", "log"):
        problems.append(f"sweep {sweep!r}: must be 'linear' or 'log'")
    if problems:
        raise ConfigError("identification plan: " + "; ".join(problems))
    tilt, yaw = math.radians(tilt_deg), math.radians(yaw_deg)
    plan: list[PlanSegment] = []
    if inputs in ("steps", "both"):
        plan += _steps(
            tilt=tilt,
            yaw=yaw,
            climb_mps=climb_mps,
            hold_s=hold_s,
            settle_s=settle_s,
            repeats=repeats,
        )
    if inputs in ("chirps", "both"):
        plan += _chirps(
            tilt=tilt,
            yaw=yaw,
            climb_mps=climb_mps,
            settle_s=settle_s,
            chirp_s=chirp_s,
            sweep=sweep,
        )
    return plan


def _steps(
    *, tilt: float, yaw: float, climb_mps: float, hold_s: float, settle_s: float, repeats: int
) -> list[PlanSegment]:
    """Doublets and steps of every axis, ``repeats`` times with alternating signs."""
    steps: list[PlanSegment] = []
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


def _chirps(
    *, tilt: float, yaw: float, climb_mps: float, settle_s: float, chirp_s: float, sweep: Sweep
) -> list[PlanSegment]:
    """One sweep per axis, each followed by a settle; amplitudes cut to the accel limits."""
    plan: list[PlanSegment] = []
    for axis, band, amplitude in (
        ("roll", TILT_CHIRP_HZ, _chirp_amplitude(tilt, TILT_CHIRP_HZ[1], TILT_ACCEL_MAX_DPS2)),
        ("pitch", TILT_CHIRP_HZ, _chirp_amplitude(tilt, TILT_CHIRP_HZ[1], TILT_ACCEL_MAX_DPS2)),
        ("yaw", YAW_CHIRP_HZ, _chirp_amplitude(yaw, YAW_CHIRP_HZ[1], YAW_ACCEL_MAX_DPS2)),
        (
            "climb",
            CLIMB_CHIRP_HZ,
            min(climb_mps, CLIMB_ACCEL_MAX_MPS2 / (2.0 * math.pi * CLIMB_CHIRP_HZ[1])),
        ),
    ):
        plan += [
            PlanChirp(axis, amplitude, band[0], band[1], chirp_s, sweep),
            PlanStep(axis, 0.0, settle_s),
        ]
    return plan


def _chirp_amplitude(step_rad: float, f1_hz: float, accel_max_dps2: float) -> float:
    """The step's amplitude [rad], cut so that a (2 pi f1)^2 <= ``accel_max_dps2``."""
    return min(step_rad, math.radians(accel_max_dps2) / (2.0 * math.pi * f1_hz) ** 2)


def plan_duration_s(plan: list[PlanSegment]) -> float:
    """Length of the plan [s]."""
    return sum(s.duration_s for s in plan)


def plan_lines(plan: list[PlanSegment]) -> list[str]:
    """The plan as a human table (degrees and m/s)."""
    lines = [f"{'t [s]':>6}  {'axis':<6} {'for [s]':>7}  setpoint"]
    t = 0.0
    for s in plan:
        lines.append(f"{t:6.1f}  {s.axis:<6} {s.duration_s:7.1f}  {s.describe()}")
        t += s.duration_s
    lines.append(f"total {t:.1f} s at a hold in GUIDED; then LAND")
    return lines


class PlanController:
    """Streams the plan from ``t0`` [s]: the stepping axis at its value, the others braking
    drift back to ``hold_I`` (tilt) and holding its height (climb); ``yaw0`` [rad, ENU] is the
    heading, ``hold_I`` [m, ENU] the hold point."""

    def __init__(self, plan: list[PlanSegment], t0: float, yaw0: float, hold_I: Vec) -> None:
        self.plan = plan
        self.t0 = t0
        self.yaw0 = yaw0
        self.hold_I = np.asarray(hold_I, dtype=np.float64)
        self._ends = np.cumsum([s.duration_s for s in plan]) + t0

    def _index(self, t: float) -> int:
        return int(np.searchsorted(self._ends, t, side="right"))

    def step_at(self, t: float) -> PlanSegment | None:
        """The step or chirp in force at ``t`` [s], None once the plan is over."""
        i = self._index(t)
        return self.plan[i] if i < len(self.plan) else None

    def update(self, t: float, state: SharedState) -> Setpoint:
        """The plan's setpoint at ``t`` [ENU/FLU rad, m/s]."""
        v = state.vehicle
        i = self._index(t)
        step = self.plan[i] if i < len(self.plan) else None
        e_I = self.hold_I - v.p_I  # towards the hold point
        # the brake-and-hold tilt demand in I, turned into the body's forward and left axes;
        # positive pitch accelerates forward, positive roll to the right (FLU)
        b_x, b_y = BRAKE_RAD_PER_MPS * v.v_I[:2] - BRAKE_RAD_PER_M * e_I[:2]
        c, s = math.cos(v.rpy[2]), math.sin(v.rpy[2])
        sp = {
            "roll": _clip(-s * float(b_x) + c * float(b_y), BRAKE_MAX_RAD),
            "pitch": _clip(-(c * float(b_x) + s * float(b_y)), BRAKE_MAX_RAD),
            "yaw": self.yaw0,
            "climb": _clip(HOLD_KP_Z * float(e_I[2]), HOLD_CLIMB_MAX_MPS),
        }
        if isinstance(step, PlanChirp):  # on top of the brake and the hold
            sp[step.axis] += step.value_at(t - (float(self._ends[i]) - step.duration_s))
        elif step is not None and not (step.axis == "climb" and step.value == 0.0):
            sp[step.axis] = self.yaw0 + step.value if step.axis == "yaw" else step.value
        roll, pitch, yaw, climb = sp["roll"], sp["pitch"], sp["yaw"], sp["climb"]
        return Setpoint(t=t, roll=roll, pitch=pitch, yaw=yaw, climb_mps=climb)


def _clip(x: float, lim: float) -> float:
    return max(-lim, min(lim, x))


@dataclass
class IdentifyMission:
    """Preflight, arm, take off, fly the plan at a hold, land (a mission for ``Application``)."""

    plan: list[PlanSegment]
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
        controller = PlanController(self.plan, app.now(), v.rpy[2], hold)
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
