"""The approach reference: the target trajectory plus an offset that decays smoothly to zero.

The NMPC's horizon (1 s at N = 20) is shorter than half the load's swing period (~2.3 s), so
from far away the position cost of Eq. 15 dominates everything it can see: it saturates the
tilt and swings the load (53 deg from 8 m away), and far enough out the single Gauss-Newton
iteration loses the optimum altogether. The NMPC therefore tracks a reference that starts where
the load is and follows the target with bounded acceleration:

    p_ref(t) = p_T(t) + e(t),   v_ref(t) = v_T(t) + e_dot(t)        (horizontal)

The offset e (2-D, in I) obeys a critically damped second-order law with a speed limit, and
the reference's own acceleration is limited,

    a_ref = sat_a(a_T + 2 w (c - e_dot)),   c = sat_v(-(w/2) e),   e_ddot = a_ref - a_T,

(linear part ``(s + w)^2``; ``sat_v`` caps the closing speed at ``approach_speed_mps``,
``sat_a`` the reference's acceleration at ``approach_accel_mps2``; a_T is the predicted target's
acceleration). When the relative motion is faster than the wanted closing velocity c, the cap
rises linearly with the excess speed ``max(0, |e_dot| - |c|)`` from ``approach_accel_mps2`` to
``approach_brake_mps2``, reached at an excess of ``approach_brake_speed_mps``: a vehicle that
meets the target at speed (it entered the view during a search, or the target turned towards
it) is stopped within a couple of metres — from 3 m/s in 2.5 m at the defaults, instead of
5.6 m at the gentle cap, which carries the target out of the camera's view. A step in
acceleration swings a pendulum to twice its steady angle, so capping a_ref caps the swing the
reference asks for, also when the target accelerates harder than that: then e grows and decays
again afterwards. While the target accelerates less, an offset that has decayed stays zero and
the reference is the target's prediction itself.

Vertically, the reference rises above z_des while the load is far from the target, so that the
downward camera, at the tracking height (h + z_des + l above the ground, ~2.1 m above the box
top), keeps the target in its view: a target d off the load stays ``approach_view_margin_m``
inside the narrow half of the view, of half-angle atan(min(cx / fx, cy / fy)), when the camera is
(d + margin) / tan(half-angle) above the box top. The rise is that height less the tracking one,
at least 0, at most up to the take-off height (``[mission] takeoff_alt_m``, where the search
flies), and the same at every stage; it shrinks to 0 as the load closes in (under ~0.9 m at the
defaults). The view's centre is taken under the vehicle (the camera is 0.15 m ahead of it).

e starts at the load's offset when tracking starts; it runs in real time between control steps
and is predicted over the horizon by the same law. When a new prediction moves the target (a
velocity change the previous prediction did not foresee, prediction noise), e takes up the
difference, so the reference itself moves on continuously and within its acceleration cap.
If the load falls more than ``approach_max_lag_m`` behind the reference (a gust, a fallback),
e is pulled back to within that distance, which keeps the NMPC's errors bounded.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config
from uavdrop.control.limits import limit_norm

Vec = NDArray[np.float64]


def _clip(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to length ``limit`` if longer."""
    norm = math.hypot(x, y)
    if norm <= limit:
        return x, y
    return x * limit / norm, y * limit / norm


class ApproachReference:
    """The offset law of the module doc; settings from ``[nmpc] approach_*``."""

    def __init__(self, cfg: Config) -> None:
        n = cfg.nmpc
        self.omega_rps = n.approach_omega_rps
        self.accel_mps2 = n.approach_accel_mps2
        self.speed_mps = n.approach_speed_mps
        self.brake_mps2 = n.approach_brake_mps2
        self._brake_gain = (self.brake_mps2 - self.accel_mps2) / n.approach_brake_speed_mps
        """rise of the acceleration cap per m/s of excess relative speed [1/s]"""
        self.max_lag_m = n.approach_max_lag_m
        cam = cfg.camera
        self.view_slope = min(cam.cx_px / cam.fx_px, cam.cy_px / cam.fy_px)
        """tangent of the view's narrow half-angle [-]"""
        self.view_margin_m = n.approach_view_margin_m
        self.camera_height_m = n.z_des_m + cfg.load.cable_length_m
        """the camera's height above the box top at the tracking height [m]"""
        track_alt = cfg.target.height_m + self.camera_height_m
        self.max_rise_m = max(0.0, cfg.mission.takeoff_alt_m - track_alt)
        self.dt_s = n.dt_s
        """stage length of the horizon, also the longest step between control calls [s]"""
        self._e: Vec | None = None
        self._e_dot = np.zeros(2)
        self._a_T = (0.0, 0.0)
        self._target = (np.zeros(2), np.zeros(2))
        """the previous prediction's target position [m] and velocity [m/s] at ``_t``"""
        self._t = -math.inf

    @property
    def offset(self) -> tuple[Vec, Vec] | None:
        """The current offset e [m] and its rate [m/s] (horizontal, I), None before the start."""
        return None if self._e is None else (self._e.copy(), self._e_dot.copy())

    @property
    def offset_m(self) -> float:
        """The current offset's length |e| [m] (horizontal), infinite before the start."""
        return math.inf if self._e is None else math.hypot(float(self._e[0]), float(self._e[1]))

    def reset(self) -> None:
        """Start afresh at the next call (from the load's offset then)."""
        self._e = None

    def shift(self, offset_I: Vec) -> None:
        """The position estimate jumped by ``offset_I`` [m]: the target and the load now come
        in the new frame, so the reference's memory of the target moves with them (else the
        jump would read as a target leap, and e would take it up)."""
        p_prev, v_prev = self._target
        self._target = (p_prev + np.asarray(offset_I, dtype=float)[:2], v_prev)

    def view_rise_m(self, offset_m: float) -> float:
        """How far above z_des the reference keeps the load [m] while the target is
        ``offset_m`` [m] off it horizontally (the module doc's vertical part)."""
        needed = (offset_m + self.view_margin_m) / self.view_slope - self.camera_height_m
        return min(max(needed, 0.0), self.max_rise_m) if math.isfinite(needed) else 0.0

    def _accel(
        self, ex: float, ey: float, vx: float, vy: float, a_T: tuple[float, float]
    ) -> tuple[float, float]:
        """e_ddot of the module doc for the offset (ex, ey), its rate (vx, vy) and a_T."""
        w = self.omega_rps
        wanted = 0.5 * w * math.hypot(ex, ey)  # closing speed before its cap
        closing = min(wanted, self.speed_mps)
        k = -0.5 * w if wanted <= self.speed_mps else -closing / math.hypot(ex, ey)
        cx, cy = k * ex, k * ey
        excess = max(0.0, math.hypot(vx, vy) - closing)
        limit = min(self.brake_mps2, self.accel_mps2 + self._brake_gain * excess)
        ax, ay = _clip(a_T[0] + 2.0 * w * (cx - vx), a_T[1] + 2.0 * w * (cy - vy), limit)
        return ax - a_T[0], ay - a_T[1]

    def _advance(self, e: Vec, e_dot: Vec, a_T: tuple[float, float], dt: float) -> tuple[Vec, Vec]:
        """One step of dt with the acceleration of the midpoint (second order, plain floats)."""
        ex, ey, vx, vy = float(e[0]), float(e[1]), float(e_dot[0]), float(e_dot[1])
        ax, ay = self._accel(ex, ey, vx, vy, a_T)
        h = 0.5 * dt
        ax, ay = self._accel(ex + h * vx, ey + h * vy, vx + h * ax, vy + h * ay, a_T)
        return (
            np.array([ex + dt * vx + h * dt * ax, ey + dt * vy + h * dt * ay]),
            np.array([vx + dt * ax, vy + dt * ay]),
        )

    def reference(self, t: float, p_L_I: Vec, v_L_I: Vec, p_T: Vec, v_T: Vec) -> tuple[Vec, Vec]:
        """Reference positions and velocities (N+1, 3) in I at ``t + k dt`` (``[nmpc] dt_s``).

        ``p_L_I``, ``v_L_I``: the load at ``t`` [m, m/s]; ``p_T``, ``v_T``: the target
        predicted at the stage times ((N+1, 3)).
        """
        actual = p_L_I[:2] - p_T[0, :2]
        a_T = np.zeros((p_T.shape[0], 2))
        a_T[:-1] = np.diff(v_T[:, :2], axis=0) / self.dt_s
        a_T[-1] = a_T[-2]
        if self._e is None:
            self._e, self._e_dot = actual.copy(), v_L_I[:2] - v_T[0, :2]
        elif t > self._t:
            span = t - self._t
            steps = max(1, math.ceil(span / self.dt_s - 1e-9))
            for _ in range(steps):
                self._e, self._e_dot = self._advance(self._e, self._e_dot, self._a_T, span / steps)
            a_prev = np.array(self._a_T)
            p_prev, v_prev = self._target
            # the reference's own state carries on: the offset takes up the target's move
            self._e = self._e + p_prev + span * v_prev + (0.5 * span * span) * a_prev - p_T[0, :2]
            self._e_dot = self._e_dot + v_prev + span * a_prev - v_T[0, :2]
        self._t, self._a_T = t, (float(a_T[0, 0]), float(a_T[0, 1]))
        self._target = (p_T[0, :2].copy(), v_T[0, :2].copy())
        self._e = actual + limit_norm(self._e - actual, self.max_lag_m)
        offsets = np.zeros((p_T.shape[0], 3))
        offsets[:, 2] = self.view_rise_m(math.hypot(*actual))
        rates = np.zeros_like(offsets)
        e, e_dot = self._e, self._e_dot
        for k in range(p_T.shape[0]):
            offsets[k, :2], rates[k, :2] = e, e_dot
            e, e_dot = self._advance(e, e_dot, (float(a_T[k, 0]), float(a_T[k, 1])), self.dt_s)
        p_ref: Vec = p_T + offsets
        v_ref: Vec = v_T + rates
        return p_ref, v_ref
