"""The simulated ground target: a UGV in the plane z = 0 carrying a box whose top is at height h.

It is driven like by a person with a joystick: every so often (exponentially distributed holds,
mean ``mean_hold_s``) the driver picks a new speed (a normal distribution about the mean speed,
clipped symmetrically so the average stays the mean, never above the peak) and a new heading
(up to 120 deg either way; back towards the start as soon as it leaves ``arena_radius_m``) and
turns towards it at a random fraction of the largest turn rate. Alternatively a script of
segments (duration, speed, turn rate) is followed; after the script the target stops. Either
way speed, turn rate and acceleration stay within the limits: the total acceleration |v_dot|
(along the path and centripetal) never exceeds ``max_accel_mps2``; turning may use 80 % of it,
so the driver can always brake (a turn too tight for the speed is widened). Seeded and
repeatable (numpy Generator).

Frames: ENU inertial I; heading psi is the ENU yaw of the path (0 = east, pi/2 = north) [rad].
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uavdrop.config import Config, SimTargetConfig
from uavdrop.model.frames import Vec, wrap_pi

_HEADING_GAIN = 2.0  # [1/s] turn-rate demand per radian of heading error (the driver's hand)
_MIN_HOLD_S = 0.5  # a driver does not change the stick faster than this
_MAX_TURN_RAD = math.radians(120.0)  # largest heading change of one stick move
_HOME_SPREAD_RAD = math.radians(30.0)  # scatter of the heading back to the start
_CIRCLE_S = 1e6  # the scripted circle of ``circle_turn_rate_dps`` lasts longer than any flight [s]
_LATERAL_SHARE = 0.8  # turning may use this much of max_accel, so braking always has 60 %


@dataclass(frozen=True)
class DriveSegment:
    """One scripted piece of drive: hold ``speed_mps`` and ``turn_rate_dps`` for ``duration_s``."""

    duration_s: float
    speed_mps: float
    turn_rate_dps: float
    """turn rate, positive = counter-clockwise seen from above (ENU yaw rate) [deg/s]"""


@dataclass(frozen=True)
class TargetMotion:
    """The target's motion limits, start and drive (random by ``seed`` or by ``segments``)."""

    mean_speed_mps: float = 1.5
    peak_speed_mps: float = 2.5
    max_accel_mps2: float = 1.0
    max_turn_rate_dps: float = 60.0
    seed: int = 0
    segments: tuple[DriveSegment, ...] = ()
    """scripted drive; empty = random joystick drive"""
    start_I: tuple[float, float] = (0.0, 0.0)
    """start position, east north [m]"""
    start_heading_deg: float = 90.0
    start_delay_s: float = 0.0
    """the target waits this long at its start before it drives off [s]"""
    mean_hold_s: float = 3.0
    arena_radius_m: float = 40.0

    def __post_init__(self) -> None:
        positive = {
            "peak_speed_mps": self.peak_speed_mps,
            "max_accel_mps2": self.max_accel_mps2,
            "max_turn_rate_dps": self.max_turn_rate_dps,
            "mean_hold_s": self.mean_hold_s,
            "arena_radius_m": self.arena_radius_m,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"target motion {name} = {value!r}: must be a number > 0")
        if not (0 <= self.mean_speed_mps <= self.peak_speed_mps):
            raise ValueError(
                f"target motion mean_speed_mps = {self.mean_speed_mps!r}: must be between 0 and "
                f"peak_speed_mps = {self.peak_speed_mps!r}"
            )
        for i, seg in enumerate(self.segments):
            if not (math.isfinite(seg.duration_s) and seg.duration_s > 0):
                raise ValueError(f"target segment {i}: duration_s = {seg.duration_s!r} must be > 0")
            if not (0 <= seg.speed_mps <= self.peak_speed_mps):
                raise ValueError(
                    f"target segment {i}: speed_mps = {seg.speed_mps!r} must be between 0 and "
                    f"peak_speed_mps = {self.peak_speed_mps!r}"
                )
            if not abs(seg.turn_rate_dps) <= self.max_turn_rate_dps:
                raise ValueError(
                    f"target segment {i}: |turn_rate_dps| = {abs(seg.turn_rate_dps)!r} exceeds "
                    f"max_turn_rate_dps = {self.max_turn_rate_dps!r}"
                )

    @classmethod
    def from_config(
        cls, cfg: SimTargetConfig, segments: Sequence[DriveSegment] = ()
    ) -> TargetMotion:
        """The motion of ``[sim.target]``, optionally scripted by ``segments``; without them a
        ``circle_turn_rate_dps`` other than 0 scripts one endless circle at ``mean_speed_mps``."""
        if not segments and cfg.circle_turn_rate_dps != 0.0:
            segments = (DriveSegment(_CIRCLE_S, cfg.mean_speed_mps, cfg.circle_turn_rate_dps),)
        return cls(
            mean_speed_mps=cfg.mean_speed_mps,
            peak_speed_mps=cfg.peak_speed_mps,
            max_accel_mps2=cfg.max_accel_mps2,
            max_turn_rate_dps=cfg.max_turn_rate_dps,
            seed=cfg.seed,
            segments=tuple(segments),
            start_I=cfg.start_m,
            start_heading_deg=cfg.start_heading_deg,
            start_delay_s=cfg.start_delay_s,
            mean_hold_s=cfg.mean_hold_s,
            arena_radius_m=cfg.arena_radius_m,
        )


class GroundTarget:
    """The UGV and its box; advance it with :meth:`step`, read its truth from the properties."""

    def __init__(
        self, motion: TargetMotion, box_size_m: tuple[float, float], height_m: float
    ) -> None:
        if len(box_size_m) != 2 or not all(s > 0 for s in box_size_m):
            raise ValueError(f"target box_size_m = {box_size_m!r}: give length, width > 0 [m]")
        if not height_m >= 0:
            raise ValueError(f"target height_m = {height_m!r}: must be >= 0 [m]")
        self.motion = motion
        self.box_size_m = (float(box_size_m[0]), float(box_size_m[1]))
        self.height_m = float(height_m)
        self._rng = np.random.default_rng(motion.seed)
        self._peak = motion.peak_speed_mps
        self._a_max = motion.max_accel_mps2
        self._r_max = math.radians(motion.max_turn_rate_dps)
        self._t = 0.0
        self._x, self._y = float(motion.start_I[0]), float(motion.start_I[1])
        self._psi = wrap_pi(math.radians(motion.start_heading_deg))
        self._speed = 0.0
        self._rate = 0.0
        self._accel = 0.0
        # the driver's current stick: speed demand, heading goal, turn-rate magnitude, until when
        self._speed_cmd = 0.0
        self._heading_goal = self._psi
        self._rate_cmd = 0.0
        self._hold_until = 0.0
        self._homing = False  # heading back to the start after leaving the arena
        self._segment_ends = np.cumsum([s.duration_s for s in motion.segments]).tolist()

    @classmethod
    def from_config(cls, cfg: Config, motion: TargetMotion | None = None) -> GroundTarget:
        """The target of ``[sim.target]`` (or ``motion``) with the box of ``[target]``."""
        return cls(
            motion or TargetMotion.from_config(cfg.sim.target),
            cfg.target.box_size_m,
            cfg.target.height_m,
        )

    # --- truth -----------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Time since start [s]."""
        return self._t

    @property
    def x(self) -> float:
        """East position of the box centre [m]."""
        return self._x

    @property
    def y(self) -> float:
        """North position of the box centre [m]."""
        return self._y

    @property
    def p_I(self) -> Vec:
        """Centre of the box top in I, z = h (the paper's p_T) [m]."""
        return np.array([self._x, self._y, self.height_m])

    @property
    def v_I(self) -> Vec:
        """Velocity in I [m/s] (horizontal)."""
        return np.array([self._speed * math.cos(self._psi), self._speed * math.sin(self._psi), 0.0])

    @property
    def heading_rad(self) -> float:
        """Heading, ENU yaw of the path and of the box's long side [rad]."""
        return self._psi

    @property
    def speed_mps(self) -> float:
        """Speed along the path [m/s]."""
        return self._speed

    @property
    def turn_rate_rps(self) -> float:
        """Turn rate of the last step (ENU yaw rate) [rad/s]."""
        return self._rate

    @property
    def path_accel_mps2(self) -> float:
        """Acceleration along the path during the last step [m/s^2]."""
        return self._accel

    @property
    def box_corners_I(self) -> Vec:
        """The box top's corners in I, shape (4, 3), counter-clockwise from front-left [m]."""
        c, s = math.cos(self._psi), math.sin(self._psi)
        hl, hw = self.box_size_m[0] / 2, self.box_size_m[1] / 2
        local = ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
        return np.array(
            [[self._x + c * a - s * b, self._y + s * a + c * b, self.height_m] for a, b in local]
        )

    def box_contains(self, x: float, y: float, centre: tuple[float, float] | None = None) -> bool:
        """Whether the point (x, y) [m] in I lies on the box top's rectangle (edges included).

        ``centre`` (east, north) [m] overrides the box centre, e.g. for an interpolated instant.
        """
        cx, cy = centre if centre is not None else (self._x, self._y)
        dx, dy = x - cx, y - cy
        c, s = math.cos(self._psi), math.sin(self._psi)
        along, across = c * dx + s * dy, -s * dx + c * dy
        return abs(along) <= self.box_size_m[0] / 2 and abs(across) <= self.box_size_m[1] / 2

    def translate(self, east_m: float, north_m: float) -> None:
        """Move the target, its start and arena by (east, north) [m] in I."""
        self._x += east_m
        self._y += north_m
        x0, y0 = self.motion.start_I
        self.motion = dataclasses.replace(self.motion, start_I=(x0 + east_m, y0 + north_m))

    # --- motion ----------------------------------------------------------------------------

    def step(self, dt: float) -> None:
        """Advance by ``dt`` [s] within the limits (speed, total acceleration, turn rate)."""
        if not dt > 0:
            raise ValueError(f"target step dt = {dt!r}: must be > 0 [s]")
        if self._t < self.motion.start_delay_s:
            self._t += dt
            return
        speed_cmd, rate_des = self._stick()
        s = self._speed
        # centripetal acceleration first, bounded with the largest speed this step can reach
        a_lat_max = _LATERAL_SHARE * self._a_max
        r_lim = min(self._r_max, a_lat_max / max(s + self._a_max * dt, 1e-9))
        rate = min(r_lim, max(-r_lim, rate_des))
        a_lat = (s + self._a_max * dt) * abs(rate)
        a_lon_max = math.sqrt(max(0.0, self._a_max * self._a_max - a_lat * a_lat))
        accel = min(a_lon_max, max(-a_lon_max, (speed_cmd - s) / dt))
        s_end = min(self._peak, max(0.0, s + accel * dt))
        accel = (s_end - s) / dt
        psi_mid = self._psi + 0.5 * rate * dt
        s_mid = 0.5 * (s + s_end)
        self._x += dt * s_mid * math.cos(psi_mid)
        self._y += dt * s_mid * math.sin(psi_mid)
        self._psi = wrap_pi(self._psi + rate * dt)
        self._speed, self._rate, self._accel = s_end, rate, accel
        self._t += dt

    def _stick(self) -> tuple[float, float]:
        """The driver's (speed demand [m/s], turn-rate demand [rad/s]) now."""
        if self.motion.segments:
            return self._script()
        if self._t >= self._hold_until or (not self._homing and self._outside_arena()):
            self._new_stick()
        err = wrap_pi(self._heading_goal - self._psi)
        rate = min(self._rate_cmd, max(-self._rate_cmd, _HEADING_GAIN * err))
        return self._speed_cmd, rate

    def _script(self) -> tuple[float, float]:
        for end, seg in zip(self._segment_ends, self.motion.segments, strict=True):
            if self._t < end:
                return seg.speed_mps, math.radians(seg.turn_rate_dps)
        return 0.0, 0.0

    def _outside_arena(self) -> bool:
        start = self.motion.start_I
        return math.hypot(self._x - start[0], self._y - start[1]) > self.motion.arena_radius_m

    def _new_stick(self) -> None:
        m, rng = self.motion, self._rng
        self._hold_until = self._t + max(_MIN_HOLD_S, float(rng.exponential(m.mean_hold_s)))
        half = min(m.mean_speed_mps, self._peak - m.mean_speed_mps)
        speed = m.mean_speed_mps
        if half > 0:
            speed += half * float(np.clip(rng.standard_normal() / 2.0, -1.0, 1.0))
        self._speed_cmd = speed
        self._homing = self._outside_arena()
        if self._homing:
            home = math.atan2(m.start_I[1] - self._y, m.start_I[0] - self._x)
            self._heading_goal = wrap_pi(home + float(rng.uniform(-1, 1)) * _HOME_SPREAD_RAD)
        else:
            self._heading_goal = wrap_pi(self._psi + float(rng.uniform(-1, 1)) * _MAX_TURN_RAD)
        self._rate_cmd = self._r_max * float(rng.uniform(0.3, 1.0))
