"""When to open the gripper: the ballistic fall of Eq. 17 and the release condition of Eq. 18.

Each control step a rule is asked whether the load, released now, would land on the target. The
load state comes from the estimates (p_L = p + l n, v_L = v + l n_dot, Eq. 1) in ENU inertial I.

Assumptions, stated once:
- after the gripper opens the load falls under gravity (Eq. 17, no cable pull) and keeps the
  horizontal drag acceleration it felt on the cable (the load UKF's ``d_I``): the air the load
  moves through stays the same over the 0.5-0.8 s fall and its horizontal speed changes little, so
  the drag does too; the vertical drag of the fall itself is neglected (it lengthens a 3 m fall
  by under 2 %);
- until it opens, i.e. over the estimates' age up to the check time and then over the gripper's
  opening latency, the load keeps its velocity (constant-velocity extrapolation; the cable's
  curvature over ~0.1 s is neglected);
- the box top is the horizontal plane z = h of I, h = ``config.target.height_m`` (ground at z = 0);
- the miss of Eq. 18 is horizontal (both points lie on the plane z = h).

Interlocks on every rule: load and prediction no older than ``max_estimate_age_s`` and the
vehicle's telemetry no older than ``max_telemetry_age_s`` (a few of its periods: a link that has
just gone silent stops a release at once, long before the supervisor's link timeout), the vehicle
higher than ``min_height_m``, a fall no longer than ``max_fall_s`` (the target's prediction
error grows with the fall time squared: no release on the way down from the search height),
the load's horizontal drag acceleration within ``max_drag_mps2`` with two
standard deviations of its estimate added (wind beyond the envelope the prediction was tested
in, or a drag not yet estimated: refuse rather than extrapolate), the condition held
on ``consecutive`` successive checks, and one firing only. With ``closest_approach`` the rule
then also waits while its distance (the predicted miss) still shrinks from one check to the
next: the landing point sweeps across the target at the relative speed (~1 m/s), so opening at
the first check inside d lands near the circle's edge, and opening one check past the minimum
lands near its centre.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Protocol

import numpy as np
from scipy import constants

from uavdrop.config import Config
from uavdrop.state import LoadEstimate, ReleaseCheck, TargetPrediction, Vec, VehicleState

G_MPS2 = constants.g
"""standard gravity [m/s^2]"""


def release_point(
    p_L_I: Vec, v_L_I: Vec, h: float, latency_s: float, d_I: Vec | None = None
) -> tuple[float, Vec] | None:
    """Eq. 17: time [s] from the open command until the load reaches z = h, and where (I) [m].

    ``p_L_I``, ``v_L_I``: the load's position [m] and velocity [m/s] in I at the command time;
    ``latency_s``: the gripper's opening delay, during which the load keeps ``v_L_I``; ``d_I``:
    the drag acceleration [m/s^2] whose horizontal part acts through the fall (None: none). Returns
    ``(t_h, p_land_I)`` with ``t_h`` counted from the command (latency included) and
    ``p_land_I[2] == h``; ``None`` when the load is not above h when it opens (it would never come
    down onto the box top) or the state is not finite.
    """
    if not (math.isfinite(latency_s) and latency_s >= 0.0):
        raise ValueError(f"latency_s = {latency_s!r}: must be a finite delay >= 0 [s]")
    p = np.asarray(p_L_I, dtype=float)
    v = np.asarray(v_L_I, dtype=float)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and math.isfinite(h)):
        return None
    p_open = p + v * latency_s
    drop = float(p_open[2]) - h
    if drop <= 0.0:
        return None
    vz = float(v[2])
    fall = (vz + math.sqrt(vz * vz + 2.0 * G_MPS2 * drop)) / G_MPS2  # the positive root
    p_land: Vec = p_open + v * fall
    if d_I is not None and bool(np.all(np.isfinite(d_I))):
        p_land[:2] += (0.5 * fall * fall) * np.asarray(d_I, dtype=float)[:2]
    p_land[2] = h
    return latency_s + fall, p_land


def load_kinematics(
    vehicle: VehicleState, load: LoadEstimate, cable_length_m: float, t: float, max_age_s: float
) -> tuple[Vec, Vec]:
    """The load's position [m] and velocity [m/s] in I at time ``t`` [s] (Eq. 1 and its rate).

    The vehicle's state (stamped ``t_position``) and the cable's (stamped ``t``) are each carried
    forward at constant rate to ``t``, by at most ``max_age_s`` (older data is not extrapolated
    further: it is stale and a release is refused anyway).
    """
    dt_v = min(max(t - vehicle.t_position, 0.0), max_age_s)
    dt_n = min(max(t - load.t, 0.0), max_age_s)
    p_L = vehicle.p_I + vehicle.v_I * dt_v + cable_length_m * (load.n_I + load.ndot_I * dt_n)
    v_L = vehicle.v_I + cable_length_m * load.ndot_I
    return p_L, v_L


class ReleaseRule(Protocol):
    """What the release task calls once per control step."""

    @property
    def fired(self) -> bool:
        """Whether the rule has fired."""
        ...

    def check(
        self,
        t: float,
        vehicle: VehicleState,
        load: LoadEstimate | None,
        prediction: TargetPrediction | None,
    ) -> ReleaseCheck:
        """Evaluate the rule at time ``t`` [s] on the newest estimates."""
        ...

    def reset(self) -> None:
        """Re-arm: clear the count and the fired flag (a new load on board)."""
        ...


class _Rule(ABC):
    """The shared machinery: Eq. 17 from the estimates, the interlocks, counting, firing once."""

    def __init__(self, config: Config) -> None:
        self._cfg = config.release
        self._l = config.load.cable_length_m
        self._h = config.target.height_m
        self._count = 0
        self._fired = False
        self._last_distance = math.inf

    @property
    def fired(self) -> bool:
        """Whether the rule has fired."""
        return self._fired

    def reset(self) -> None:
        """Re-arm: clear the count and the fired flag (a new load on board)."""
        self._count = 0
        self._fired = False
        self._last_distance = math.inf

    def check(
        self,
        t: float,
        vehicle: VehicleState,
        load: LoadEstimate | None,
        prediction: TargetPrediction | None,
    ) -> ReleaseCheck:
        """Evaluate the rule at time ``t`` [s]; missing estimates count as stale."""
        cfg = self._cfg
        high_enough = bool(vehicle.p_I[2] > cfg.min_height_m)
        t_h: float | None = None
        p_land: Vec | None = None
        p_T: Vec | None = None
        miss: float | None = None
        inside = fresh = short_fall = False
        distance: float | None = None
        calm = load is not None and _drag_within(load, cfg.max_drag_mps2)
        if load is not None and prediction is not None:
            ages = (t - load.t, t - prediction.t)
            # a position the autopilot itself doubts (no 3-D fix, an EKF GPS glitch, a warning
            # of its own not long ago) or that strays from its own velocity is no fresh
            # estimate, however new its message
            warned = vehicle.t_autopilot_warning
            trusted = (
                vehicle.t_gps_fix_lost is None
                and vehicle.t_ekf_doubt is None
                and (warned is None or t - warned > cfg.warning_hold_s)
                and vehicle.nav_residual_m <= cfg.max_nav_residual_m
            )
            fresh = (
                trusted
                and t - vehicle.t_position <= cfg.max_telemetry_age_s
                and all(age <= cfg.max_estimate_age_s for age in ages)
            )
            p_L, v_L = load_kinematics(vehicle, load, self._l, t, cfg.max_estimate_age_s)
            fall = release_point(p_L, v_L, self._h, cfg.gripper_latency_s, load.d_I)
            if fall is not None:
                t_h, p_land = t + fall[0], fall[1]
                short_fall = fall[0] <= cfg.max_fall_s
                p_T = prediction.at(t_h)[0]
                miss = float(np.hypot(*(p_land[:2] - p_T[:2])))
                inside = bool(prediction.t <= t_h <= float(prediction.times[-1]))
            distance = self._condition(
                t=t, p_L_I=p_L, v_L_I=v_L, prediction=prediction, inside_horizon=inside, miss_m=miss
            )
        satisfied = fresh and high_enough and short_fall and calm and distance is not None
        self._count = self._count + 1 if satisfied else 0
        shrinking = distance is not None and distance < self._last_distance
        self._last_distance = distance if satisfied and distance is not None else math.inf
        fire = (
            not self._fired
            and self._count >= cfg.consecutive
            and not (cfg.closest_approach and shrinking)
        )
        self._fired = self._fired or fire
        return ReleaseCheck(
            t=t,
            t_h=t_h,
            p_land_I=p_land,
            p_T_I=p_T,
            miss_m=miss,
            inside_horizon=inside,
            fresh=fresh,
            high_enough=high_enough,
            short_fall=short_fall,
            calm=calm,
            satisfied=satisfied,
            count=self._count,
            fire=fire,
        )

    @abstractmethod
    def _condition(
        self,
        *,
        t: float,
        p_L_I: Vec,
        v_L_I: Vec,
        prediction: TargetPrediction,
        inside_horizon: bool,
        miss_m: float | None,
    ) -> float | None:
        """The rule's own condition, before the interlocks (load state at ``t`` in I): the
        distance it judges by [m] when the condition holds, None when it does not."""


class ReleaseDecider(_Rule):
    """Eq. 18: release when the predicted miss at t_h is within d and t_h is inside the horizon.

    Settings from ``config.release`` (d_m, gripper_latency_s, consecutive, closest_approach,
    max_estimate_age_s, max_telemetry_age_s, min_height_m, max_fall_s), the cable length and the
    box-top height h.
    """

    def _condition(
        self,
        *,
        t: float,
        p_L_I: Vec,
        v_L_I: Vec,
        prediction: TargetPrediction,
        inside_horizon: bool,
        miss_m: float | None,
    ) -> float | None:
        return miss_m if inside_horizon and miss_m is not None and miss_m <= self._cfg.d_m else None


class SimpleReleaseRule(_Rule):
    """The baseline's rule: the load within d of the target now, horizontally, and moving slower
    than ``simple_max_speed_mps`` relative to it; no prediction of the fall.

    It fills the same :class:`ReleaseCheck` (the Eq. 17 fields are computed for the log only) and
    shares the interlocks of :class:`ReleaseDecider`.
    """

    def _condition(
        self,
        *,
        t: float,
        p_L_I: Vec,
        v_L_I: Vec,
        prediction: TargetPrediction,
        inside_horizon: bool,
        miss_m: float | None,
    ) -> float | None:
        p_T, v_T = prediction.at(t)
        offset = float(np.hypot(*(p_L_I[:2] - p_T[:2])))
        speed = float(np.hypot(*(v_L_I[:2] - v_T[:2])))
        held = offset <= self._cfg.d_m and speed <= self._cfg.simple_max_speed_mps
        return offset if held else None


def _drag_within(load: LoadEstimate, limit_mps2: float) -> bool:
    """Whether the load's horizontal drag acceleration, two standard deviations of its estimate
    added, is finite and within ``limit_mps2`` (an unestimated drag has an infinite std)."""
    d = float(np.hypot(load.d_I[0], load.d_I[1])) + 2.0 * load.d_std_mps2
    return math.isfinite(d) and d <= limit_mps2


def make_release_rule(config: Config) -> ReleaseRule:
    """The rule ``config.release.rule`` names: "ballistic" (Eq. 17-18) or "simple"."""
    if config.release.rule == "simple":
        return SimpleReleaseRule(config)
    return ReleaseDecider(config)
