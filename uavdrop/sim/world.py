"""The simulated world's truth: the vehicle with its cable-suspended load, the wind, the target.

:class:`World` is the airframe the simulated autopilot flies (``p_I``, ``v_I``, ``a_I`` and
``step(dt, R_I_B, thrust_accel_mps2)``); it owns the simulation time and advances the wind and
the ground target in the same fixed steps. Frames: ENU inertial I, body B (FLU), z = 0 is the
ground. Units SI.

Dynamics, honest where the controller's model (Eq. 4-7) simplifies. States: vehicle centre of
mass p, v and load p_L, v_L (point masses m, m_L); r = p_L - p, n = r / |r| (Eq. 1). With linear
drag relative to the air, D = -c (v - w), and the tension T >= 0 pulling the two together,

    m   v_dot   = m (-g e3 + F R e3) + D_v + T n          (Eq. 7 with drag)
    m_L v_L_dot = -m_L g e3 + D_L - T n                   (Eq. 5 with drag)

The taut cable keeps |r| = l, so d^2/dt^2 (r.r / 2) = r.r_ddot + |r_dot|^2 = 0. Writing
a0 = -g e3 + F R e3 + D_v / m and a_L0 = -g e3 + D_L / m_L for the accelerations without the
cable, r_ddot = a_L0 - a0 - T n (1/m_L + 1/m), and since r.n = |r| (derived here, not taken from
the paper, whose Eq. 4 drops |r_dot|^2, the centripetal term):

    T = (|v_L - v|^2 + r.(a_L0 - a0)) / (|r| (1/m_L + 1/m))

A vehicle held in place (``pinned``, or on the ground without the thrust to lift off) has
a0 = 0 and 1/m -> 0. Integration is classic RK4 at a fixed step of at most 1/physics_hz; after
each step the constraint is restored by a mass-weighted projection (|r| back to l, the radial
relative velocity removed) that keeps the centre of mass and the momentum, so the length does
not drift. Where T would go negative the cable goes slack: the event is counted and logged, both
bodies fly free (T = 0), and when |r| reaches l again the cable re-tensions inelastically (the
separating radial relative velocity is removed by a mass-weighted impulse).

The ground z = 0 stops both bodies (inelastic, no sliding). A load on the ground with the cable
attached stays there until the cable lifts it. After :meth:`World.release` the load falls freely
with drag and wind until it crosses the top of the target's box (the rectangle at z = h under the
target's heading, at the target's position at that instant) or the ground; the crossing is
interpolated within the step and recorded as :class:`Landing`. Not modelled: rotor downwash on
the load, the load hitting the box's sides, cable mass and elasticity.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import structlog

from uavdrop.config import Config
from uavdrop.model.frames import Vec, load_angle_rates, load_angles
from uavdrop.sim.target import GroundTarget, TargetMotion
from uavdrop.sim.wind import Wind, WindParams
from uavdrop.state import LoadEstimate

log = structlog.get_logger(__name__)

STANDARD_GRAVITY_MPS2 = 9.80665
SLACK_TOLERANCE_N = 1e-6
"""a computed tension below -this [N] makes the cable slack (above it is rounding of zero)"""

_State = list[float]  # [px py pz vx vy vz lx ly lz ux uy uz]: vehicle p, v; load p_L, v_L


@dataclass(frozen=True)
class PhysicsParams:
    """Masses [kg], cable length [m], linear drag [N s/m], integrator rate [Hz], gravity."""

    vehicle_mass_kg: float
    load_mass_kg: float
    cable_length_m: float
    drag_vehicle_nspm: float = 0.0
    drag_load_nspm: float = 0.0
    physics_hz: float = 400.0
    gravity_mps2: float = STANDARD_GRAVITY_MPS2

    def __post_init__(self) -> None:
        checks = {
            "vehicle_mass_kg": self.vehicle_mass_kg > 0,
            "load_mass_kg": self.load_mass_kg > 0,
            "cable_length_m": self.cable_length_m > 0,
            "drag_vehicle_nspm": self.drag_vehicle_nspm >= 0,
            "drag_load_nspm": self.drag_load_nspm >= 0,
            "physics_hz": self.physics_hz >= 200,
            "gravity_mps2": self.gravity_mps2 > 0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not (ok and math.isfinite(value)):
                bound = ">= 200" if name == "physics_hz" else ">= 0" if "drag" in name else "> 0"
                raise ValueError(f"physics {name} = {value!r}: must be finite and {bound}")

    @classmethod
    def from_config(cls, cfg: Config) -> PhysicsParams:
        """Masses of ``[vehicle]``, ``[load]``; cable of ``[load]``; drag and rate of ``[sim]``."""
        return cls(
            vehicle_mass_kg=cfg.vehicle.mass_kg,
            load_mass_kg=cfg.load.mass_kg,
            cable_length_m=cfg.load.cable_length_m,
            drag_vehicle_nspm=cfg.sim.drag_vehicle_nspm,
            drag_load_nspm=cfg.sim.drag_load_nspm,
            physics_hz=cfg.sim.physics_hz,
        )


class LoadMode(StrEnum):
    """What holds the load."""

    TAUT = "taut"
    """hanging on the taut cable"""
    SLACK = "slack"
    """attached, cable slack (flying free, or lying on the ground)"""
    RELEASED = "released"
    """gripper open, falling"""
    LANDED = "landed"
    """came to rest on the ground or in the box"""


@dataclass(frozen=True, eq=False)
class Landing:
    """Where and when the released load met the box top or the ground."""

    t: float
    """time since start [s]"""
    p_I: Vec
    """load position at touch-down in I [m]"""
    v_I: Vec
    """load velocity at touch-down in I [m/s]"""
    box_centre_I: Vec
    """centre of the target's box top at that instant in I (z = h) [m]"""
    in_box: bool
    """whether it came down on the box top"""

    @property
    def miss_distance_m(self) -> float:
        """Horizontal distance from the touch-down point to the box centre [m]."""
        return math.hypot(
            float(self.p_I[0] - self.box_centre_I[0]), float(self.p_I[1] - self.box_centre_I[1])
        )


DRIVEN_AIRBORNE_M = 0.05
"""a driven (SITL) vehicle reported lower than this stands on the ground [m]"""


class World:
    """Vehicle, cable, load, wind and ground target, advanced together in fixed steps.

    Implements the simulated autopilot's ``Airframe``: read ``p_I``, ``v_I``, ``a_I`` and call
    :meth:`step`. All other attributes are read-only truth (fresh arrays on every read).
    """

    def __init__(
        self,
        params: PhysicsParams,
        target: GroundTarget,
        wind: Wind,
        p_I0: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        pinned: bool = False,
    ) -> None:
        self.params = params
        self.target = target
        self.wind = wind
        self.pinned = pinned
        """hold the vehicle in place whatever the thrust (tests: a fixed pivot)"""
        self._m = params.vehicle_mass_kg
        self._mL = params.load_mass_kg
        self._l = params.cable_length_m
        self._g = params.gravity_mps2
        self._cv = params.drag_vehicle_nspm / self._m
        self._cL = params.drag_load_nspm / self._mL
        self._h_max = 1.0 / params.physics_hz
        self._t = 0.0
        self._s: _State = [0.0] * 12
        self._mode = LoadMode.TAUT
        self._slack_events = 0
        self._landing: Landing | None = None
        self._top_crossing: Landing | None = None
        self._landed_offset = (0.0, 0.0, 0.0)  # in the box: load relative to the box, box axes
        self._thrust = (0.0, 0.0, 0.0)  # last F R e3 [m/s^2]
        self._R_I_B: Vec = np.eye(3)
        self._airborne = True
        self.set_state(p_I0)

    @classmethod
    def from_config(
        cls,
        cfg: Config,
        *,
        p_I0: Sequence[float] = (0.0, 0.0, 0.0),
        target_motion: TargetMotion | None = None,
        wind_params: WindParams | None = None,
    ) -> World:
        """The world of ``cfg``; ``target_motion`` and ``wind_params`` replace its sections."""
        return cls(
            PhysicsParams.from_config(cfg),
            GroundTarget.from_config(cfg, target_motion),
            Wind(wind_params or WindParams.from_config(cfg.sim.wind)),
            p_I0,
        )

    def set_state(
        self,
        p_I: Sequence[float],
        v_I: Sequence[float] = (0.0, 0.0, 0.0),
        p_L_I: Sequence[float] | None = None,
        v_L_I: Sequence[float] | None = None,
    ) -> None:
        """Place the vehicle [m, m/s in I] and the attached load (default: hanging at rest).

        Without ``p_L_I`` the load hangs l below the vehicle, or lies on the ground below it when
        the vehicle is lower than l. ``v_L_I`` defaults to ``v_I``. A load closer than l makes a
        slack cable; farther than l is an error. Raises ``ValueError`` on a load below ground.
        """
        p, v = _vec3("p_I", p_I), _vec3("v_I", v_I)
        if p[2] < 0:
            raise ValueError(f"p_I z = {p[2]!r}: the vehicle must be at or above the ground z = 0")
        pL = [p[0], p[1], max(0.0, p[2] - self._l)] if p_L_I is None else _vec3("p_L_I", p_L_I)
        vL = v if v_L_I is None else _vec3("v_L_I", v_L_I)
        if pL[2] < 0:
            raise ValueError(f"p_L_I z = {pL[2]!r}: the load must be at or above the ground z = 0")
        dist = math.dist(p, pL)
        if dist > self._l * (1 + 1e-9):
            raise ValueError(
                f"p_L_I is {dist:.6g} m from p_I, more than the cable length l = {self._l} m; "
                "place the load within l of the vehicle"
            )
        self._s = [*p, *v, *pL, *vL]
        self._mode = LoadMode.TAUT if dist >= self._l * (1 - 1e-9) else LoadMode.SLACK
        if self._mode is LoadMode.TAUT:
            self._project(self._vehicle_held(), remove_radial=True)
        self._landing = None
        self._top_crossing = None
        self._airborne = p[2] > 0

    # --- the Airframe protocol ---------------------------------------------------------------

    @property
    def p_I(self) -> Vec:
        """Vehicle centre of mass in I (ENU) [m]."""
        return np.array(self._s[0:3])

    @property
    def v_I(self) -> Vec:
        """Vehicle velocity in I [m/s]."""
        return np.array(self._s[3:6])

    @property
    def a_I(self) -> Vec:
        """Vehicle acceleration in I now, gravity included (v_dot; accelerometer + g) [m/s^2]."""
        d, _ = self._deriv(self._s, self._vehicle_held(), self._load_held())
        return np.array(d[3:6])

    def step(self, dt: float, R_I_B: Vec, thrust_accel_mps2: float) -> None:
        """Advance everything by ``dt`` [s] under attitude ``R_I_B`` and thrust F [m/s^2].

        F is the collective thrust divided by the vehicle's mass m, along body z (Eq. 7). A ``dt``
        longer than 1/physics_hz is split into equal sub-steps no longer than that.
        """
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"step dt = {dt!r}: must be a finite number > 0 [s]")
        if not (thrust_accel_mps2 >= 0 and math.isfinite(thrust_accel_mps2)):
            raise ValueError(
                f"thrust_accel_mps2 = {thrust_accel_mps2!r}: must be finite and >= 0 [m/s^2]"
            )
        F = float(thrust_accel_mps2)
        self._R_I_B = R_I_B
        self._thrust = (F * float(R_I_B[0, 2]), F * float(R_I_B[1, 2]), F * float(R_I_B[2, 2]))
        n = max(1, math.ceil(dt / self._h_max - 1e-9))
        h = dt / n
        for _ in range(n):
            self._substep(h)

    # --- the gripper ---------------------------------------------------------------------------

    def drive_vehicle(self, p_I: Sequence[float], v_I: Sequence[float]) -> None:
        """Place a ``pinned`` vehicle where an external simulator says it is [m, m/s in I].

        The one-way coupling of SITL flights: the load, the cable and the camera follow the
        vehicle's reported motion (through the cable constraint at the next step); the vehicle
        does not feel the load. Raises RuntimeError unless the world is pinned.
        """
        if not self.pinned:
            raise RuntimeError("drive_vehicle needs a pinned world (World(..., pinned=True))")
        self._s[0:3] = _vec3("p_I", p_I)
        self._s[3:6] = _vec3("v_I", v_I)
        # a vehicle standing on the ground reports heights of a few mm either side of it
        self._airborne = self._s[2] > DRIVEN_AIRBORNE_M

    def translate(self, east_m: float, north_m: float) -> None:
        """Move everything (vehicle, load, target and its arena) by (east, north) [m] in I: the
        world laid around a vehicle found elsewhere (SITL flights)."""
        self._s[0] += east_m
        self._s[1] += north_m
        self._s[6] += east_m
        self._s[7] += north_m
        self.target.translate(east_m, north_m)

    def release(self) -> None:
        """Open the gripper: the load falls from now on (a second call does nothing)."""
        if self._mode in (LoadMode.RELEASED, LoadMode.LANDED):
            return
        self._mode = LoadMode.RELEASED
        log.info("load released", t=round(self._t, 4), p_L_I=[round(c, 3) for c in self._s[6:9]])

    # --- truth -------------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Simulation time since start [s]."""
        return self._t

    @property
    def R_I_B(self) -> Vec:
        """The attitude of the last :meth:`step` (identity before the first)."""
        return np.array(self._R_I_B, dtype=float)

    @property
    def p_L_I(self) -> Vec:
        """Load position in I [m]."""
        return np.array(self._s[6:9])

    @property
    def v_L_I(self) -> Vec:
        """Load velocity in I [m/s]."""
        return np.array(self._s[9:12])

    @property
    def n_I(self) -> Vec:
        """Unit vector from the vehicle to the load (Eq. 1; the cable while attached)."""
        r = np.array(self._s[6:9]) - np.array(self._s[0:3])
        out: Vec = r / float(np.linalg.norm(r))
        return out

    @property
    def ndot_I(self) -> Vec:
        """Time derivative of ``n_I`` [1/s]."""
        r = np.array(self._s[6:9]) - np.array(self._s[0:3])
        dv = np.array(self._s[9:12]) - np.array(self._s[3:6])
        rn = float(np.linalg.norm(r))
        n = r / rn
        out: Vec = (dv - n * float(n @ dv)) / rn
        return out

    @property
    def load_angles(self) -> tuple[float, float]:
        """(phi_L, theta_L) of ``n_I`` by Eq. 2 [rad]."""
        return load_angles(self.n_I)

    @property
    def load_angle_rates(self) -> tuple[float, float]:
        """(phi_L_dot, theta_L_dot) [rad/s] through Eq. 3."""
        phi_L, theta_L = self.load_angles
        return load_angle_rates(phi_L, theta_L, self.ndot_I)

    def load_truth(self, t: float) -> LoadEstimate:
        """The true load state as a :class:`LoadEstimate` stamped ``t`` (the caller's clock)."""
        n_I, ndot_I = self.n_I, self.ndot_I
        eta_L = load_angles(n_I)
        return LoadEstimate(
            t=t,
            n_I=n_I,
            ndot_I=ndot_I,
            eta_L=eta_L,
            etadot_L=load_angle_rates(eta_L[0], eta_L[1], ndot_I),
            tension_n=self.tension_n,
            d_I=-self._cL * (self.v_L_I - self.wind_I),
            d_std_mps2=0.0,
        )

    @property
    def tension_n(self) -> float:
        """Cable tension |T| now [N] (0 when slack or released)."""
        if self._mode is not LoadMode.TAUT:
            return 0.0
        _, T = self._deriv(self._s, self._vehicle_held(), False)
        return max(0.0, T)

    @property
    def mode(self) -> LoadMode:
        """What holds the load."""
        return self._mode

    @property
    def released(self) -> bool:
        """Whether the gripper has opened."""
        return self._mode in (LoadMode.RELEASED, LoadMode.LANDED)

    @property
    def slack_events(self) -> int:
        """How many times the cable went slack in the air (tension would have gone negative)."""
        return self._slack_events

    @property
    def landing(self) -> Landing | None:
        """Where and when the released load came down; None until it has."""
        return self._landing

    @property
    def top_crossing(self) -> Landing | None:
        """Where and when the falling load crossed the box top's plane z = h, in the box or
        beside it (then it lands on the ground later, further on); None until it has."""
        return self._top_crossing

    @property
    def wind_I(self) -> Vec:
        """Wind velocity in I now [m/s]."""
        return self.wind.velocity_I

    @property
    def on_ground(self) -> bool:
        """Whether the vehicle rests on the ground (z = 0, thrust too small to lift it)."""
        return self._s[2] <= 0.0 and self._thrust[2] <= self._g

    # --- integration -------------------------------------------------------------------------

    def _vehicle_held(self) -> bool:
        return self.pinned or self.on_ground

    def _load_held(self) -> bool:
        """A slack-attached load lying on the ground stays there (gravity presses it down)."""
        return self._mode is LoadMode.SLACK and self._s[8] <= 0.0 and self._s[11] <= 0.0

    def _deriv(self, s: _State, v_held: bool, l_held: bool) -> tuple[_State, float]:
        """State derivative and the tension T [N] it used (the constraint's, may be < 0)."""
        px, py, pz, vx, vy, vz, lx, ly, lz, ux, uy, uz = s
        wx, wy, wz = self.wind.value
        mode = self._mode
        if v_held:
            ax = ay = az = 0.0
        else:
            fx, fy, fz = self._thrust
            cv = self._cv
            ax = fx - cv * (vx - wx)
            ay = fy - cv * (vy - wy)
            az = fz - self._g - cv * (vz - wz)
        if l_held or mode is LoadMode.LANDED:
            bx = by = bz = 0.0
        else:
            cL = self._cL
            bx = -cL * (ux - wx)
            by = -cL * (uy - wy)
            bz = -self._g - cL * (uz - wz)
        T = 0.0
        if mode is LoadMode.TAUT:
            rx, ry, rz = lx - px, ly - py, lz - pz
            dx, dy, dz = ux - vx, uy - vy, uz - vz
            rn = math.sqrt(rx * rx + ry * ry + rz * rz)
            inv_m = 0.0 if v_held else 1.0 / self._m
            T = (dx * dx + dy * dy + dz * dz + rx * (bx - ax) + ry * (by - ay) + rz * (bz - az)) / (
                rn * (1.0 / self._mL + inv_m)
            )
            k = T / rn
            kv, kl = k * inv_m, k / self._mL
            ax += kv * rx
            ay += kv * ry
            az += kv * rz
            bx -= kl * rx
            by -= kl * ry
            bz -= kl * rz
        return [vx, vy, vz, ax, ay, az, ux, uy, uz, bx, by, bz], T

    def _substep(self, h: float) -> None:
        self.wind.step(h)
        tx0, ty0 = self.target.x, self.target.y
        self.target.step(h)
        v_held, l_held = self._vehicle_held(), self._load_held()
        s = self._s
        k1, T = self._deriv(s, v_held, l_held)
        if self._mode is LoadMode.TAUT and T < -SLACK_TOLERANCE_N:
            self._mode = LoadMode.SLACK
            self._slack_events += 1
            log.warning(
                "cable slack",
                t=round(self._t, 4),
                tension_n=round(T, 4),
                slack_events=self._slack_events,
            )
            k1, _ = self._deriv(s, v_held, l_held)
        # (the states and their derivatives all have 12 entries: zip needs no length check)
        hh = 0.5 * h
        k2, _ = self._deriv([a + hh * b for a, b in zip(s, k1, strict=False)], v_held, l_held)
        k3, _ = self._deriv([a + hh * b for a, b in zip(s, k2, strict=False)], v_held, l_held)
        k4, _ = self._deriv([a + h * b for a, b in zip(s, k3, strict=False)], v_held, l_held)
        h6 = h / 6.0
        new = [
            a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
            for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=False)
        ]
        self._s = new
        self._t += h
        mode = self._mode
        if mode is LoadMode.TAUT:
            self._project(v_held, remove_radial=True)
        elif mode is LoadMode.SLACK:
            self._maybe_retension(v_held)
        self._ground_vehicle()
        if mode is LoadMode.RELEASED:
            self._check_landing(s, h, tx0, ty0)
        elif mode is LoadMode.LANDED:
            self._ride()
        elif new[8] < 0.0:
            new[8] = 0.0
            new[9] = new[10] = new[11] = 0.0
            self._mode = LoadMode.SLACK

    def _weights(self, v_held: bool) -> tuple[float, float]:
        """Shares (vehicle, load) of a constraint correction; a held vehicle does not move."""
        if v_held:
            return 0.0, 1.0
        total = self._m + self._mL
        return self._mL / total, self._m / total

    def _project(self, v_held: bool, *, remove_radial: bool) -> float:
        """Put the load back at distance l; remove (all or the separating part of) the radial
        relative velocity. Returns the removed radial speed [m/s] (> 0: was separating)."""
        s = self._s
        wv, wl = self._weights(v_held)
        rx, ry, rz = s[6] - s[0], s[7] - s[1], s[8] - s[2]
        rn = math.sqrt(rx * rx + ry * ry + rz * rz)
        nx, ny, nz = rx / rn, ry / rn, rz / rn
        e = rn - self._l  # move the two together by e along n, split by the weights
        s[0] += wv * e * nx
        s[1] += wv * e * ny
        s[2] += wv * e * nz
        s[6] -= wl * e * nx
        s[7] -= wl * e * ny
        s[8] -= wl * e * nz
        radial = (s[9] - s[3]) * nx + (s[10] - s[4]) * ny + (s[11] - s[5]) * nz
        if not remove_radial and radial <= 0.0:
            return radial
        s[3] += wv * radial * nx
        s[4] += wv * radial * ny
        s[5] += wv * radial * nz
        s[9] -= wl * radial * nx
        s[10] -= wl * radial * ny
        s[11] -= wl * radial * nz
        return radial

    def _maybe_retension(self, v_held: bool) -> None:
        s = self._s
        if math.dist(s[0:3], s[6:9]) < self._l:
            return
        radial = self._project(v_held, remove_radial=False)
        self._mode = LoadMode.TAUT
        if radial > 0.0:
            m_eff = 1.0 / (1.0 / self._mL + (0.0 if v_held else 1.0 / self._m))
            log.debug("cable taut again", t=round(self._t, 4), impulse_ns=round(m_eff * radial, 4))

    def _ground_vehicle(self) -> None:
        s = self._s
        if s[2] < 0.0:
            if self._airborne:
                log.info("vehicle touched down", t=round(self._t, 4), speed_mps=round(-s[5], 3))
            s[2] = 0.0
            s[3] = s[4] = s[5] = 0.0
        self._airborne = s[2] > 0.0

    def _check_landing(self, prev: _State, h: float, tx0: float, ty0: float) -> None:
        """Did the falling load cross the box top (inside the box) or the ground this step?"""
        s, top = self._s, self.target.height_m
        z0, z1 = prev[8], s[8]
        for plane in (top, 0.0):
            if not (z0 >= plane > z1 or (plane == 0.0 and z1 <= 0.0)):
                continue
            f = (z0 - plane) / (z0 - z1) if z0 != z1 else 1.0
            p = [a + f * (b - a) for a, b in zip(prev[6:9], s[6:9], strict=True)]
            v = [a + f * (b - a) for a, b in zip(prev[9:12], s[9:12], strict=True)]
            cx = tx0 + f * (self.target.x - tx0)
            cy = ty0 + f * (self.target.y - ty0)
            in_box = plane == top and self.target.box_contains(p[0], p[1], (cx, cy))
            p[2] = plane
            event = Landing(
                self._t - (1 - f) * h, np.array(p), np.array(v), np.array([cx, cy, top]), in_box
            )
            if plane == top:
                self._top_crossing = event
                if not in_box:
                    continue
            self._land(event)
            return

    def _land(self, landing: Landing) -> None:
        self._landing, self._mode = landing, LoadMode.LANDED
        s = self._s
        s[6:9] = landing.p_I.tolist()
        s[9:12] = [0.0, 0.0, 0.0]
        if landing.in_box:
            dx = float(landing.p_I[0] - landing.box_centre_I[0])
            dy = float(landing.p_I[1] - landing.box_centre_I[1])
            c, sn = math.cos(self.target.heading_rad), math.sin(self.target.heading_rad)
            self._landed_offset = (c * dx + sn * dy, -sn * dx + c * dy, 0.0)
            self._ride()
        log.info(
            "load landed",
            t=round(landing.t, 4),
            in_box=landing.in_box,
            miss_distance_m=round(landing.miss_distance_m, 3),
        )

    def _ride(self) -> None:
        """A load in the box moves with the box; one on the ground lies still."""
        landing = self._landing
        if landing is None or not landing.in_box:
            return
        tg, s = self.target, self._s
        c, sn = math.cos(tg.heading_rad), math.sin(tg.heading_rad)
        a, b, _ = self._landed_offset
        s[6], s[7], s[8] = tg.x + c * a - sn * b, tg.y + sn * a + c * b, tg.height_m
        s[9], s[10], s[11] = tg.speed_mps * c, tg.speed_mps * sn, 0.0


def _vec3(name: str, value: Sequence[float]) -> list[float]:
    out = [float(c) for c in value]
    if len(out) != 3 or not all(math.isfinite(c) for c in out):
        raise ValueError(f"{name} = {value!r}: give 3 finite numbers (east, north, up)")
    return out


def benchmark(seconds: float = 5.0) -> float:
    """Print and return the cost of one 400 Hz physics step [us] (hover with the default config).

    Run: ``.venv/bin/python -c "from uavdrop.sim.world import benchmark; benchmark()"``.
    """
    from uavdrop.config import load_config

    cfg = load_config()
    world = World.from_config(cfg, p_I0=(0.0, 0.0, 5.0))
    R = np.eye(3)
    F = world.params.gravity_mps2 * (1 + world.params.load_mass_kg / world.params.vehicle_mass_kg)
    dt = 1.0 / 400.0
    steps = round(seconds / dt)
    start = time.perf_counter()
    for _ in range(steps):
        world.step(dt, R, F)
    us = (time.perf_counter() - start) / steps * 1e6
    print(f"world step at 400 Hz: {us:.1f} us per step, {dt * 1e6 / us:.0f}x real time")
    return us
