"""The controller's model of the vehicle with its cable-suspended load (Eq. 1-8), CasADi and NumPy.

State x (17), frames ENU inertial I and FLU body B, SI units, radians::

    x = [p_I (3) m, v_I (3) m/s, phi, theta, psi (rad), eta_L = (phi_L, theta_L) rad,
         eta_dot_L (2) rad/s, the tilt loops' targets (phi_t, theta_t) rad and rates
         (phi_t_dot, theta_t_dot) rad/s]

Input u (4): ``[phi_ref, theta_ref, psi_ref (rad), v_z,ref (m/s, up positive)]``.

The first 13 states are the paper's. Eq. 8's first-order roll and pitch loops are replaced by
what the autopilot does to a tilt setpoint (:mod:`uavdrop.model.tilt_loop`: ArduCopter's
shaping with its acceleration limit, PX4's rate-capped P loop), which needs the loop's target
and rate as states; the climb-rate loop's acceleration is limited (``climb_accel_max_mps2``,
ArduCopter's WPNAV_ACCEL_Z). So the NMPC never plans a tilt change the autopilot will not make.

One step of the model over dt (:func:`step_casadi`, :func:`step_numpy`): the tilt loops
sub-stepped at ``h <= TILT_STEP_S`` (their time scales are far below dt), and the rest of Eq. 7
by one classic RK4 step that reads the loops' angles at t, t + dt/2 and t + dt. One formula
serves both twins through :class:`~uavdrop.model.scalar_ops.Ops`.

Two closures the paper leaves open are made explicit here:

* **Cable tension.** Eq. 4 neglects the quadratic rate terms, which makes the taut-cable
  constraint read ``n . (v_dot_L - v_dot) = 0`` (``n . J = 0``). With Eq. 5 and Eq. 7,
  ``n . v_dot_L = -g n_z - |T|/m_L`` and ``n . v_dot = -g n_z + F n . b3 + |T|/m``, where
  ``b3 = R_I_B e3``. The equality is linear in ``|T|`` and gives the closed form

      |T| = -(m m_L / (m + m_L)) F (n . b3)

  (positive while the cable hangs below the rotor plane, ``n . b3 < 0``). Then
  ``v_dot = -g e3 + F (b3 - m_L/(m + m_L) (n . b3) n)`` needs no linear solve.
* **Hover thrust.** Eq. 8 with ``g`` would let the loaded vehicle sink. The autopilot learns its
  hover thrust with the load attached (ArduCopter's MOT_THST_HOVER), so the model uses the
  specific hover thrust ``g_h = g (m + m_L)/m`` in place of ``g`` in Eq. 8; level hover with the
  load hanging is then an equilibrium, with ``|T| = m_L g``.

Since Eq. 6 drops the centripetal terms, the model's small-swing frequency is exact: with the
vehicle free to move horizontally, ``omega^2 = (g/l)(1 + m_L/m)`` (a pendulum on a free pivot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config
from uavdrop.model.scalar_ops import CASADI_OPS, FLOAT_OPS, Ops, clip
from uavdrop.model.tilt_loop import TiltLoop, substep, substeps

Vec = NDArray[np.float64]

NX = 17
"""number of states"""
NU = 4
"""number of inputs"""
GRAVITY_MPS2 = 9.80665
"""standard gravity g [m/s^2]"""

# Indices into x.
IP = slice(0, 3)
IV = slice(3, 6)
IROLL, IPITCH, IYAW = 6, 7, 8
IETA = slice(9, 11)
IETADOT = slice(11, 13)
ITARGET = slice(13, 15)
"""roll and pitch targets of the tilt loops"""
ITILTRATE = slice(15, 17)
"""their rates"""


@dataclass(frozen=True)
class ModelParams:
    """Parameters of Eq. 7-8: masses [kg], cable length [m], inner-loop gains [-], lags [s], the
    tilt loops (:class:`TiltLoop`) and the climb's acceleration limit [m/s^2] (0: none)."""

    mass_kg: float
    load_mass_kg: float
    cable_length_m: float
    k_roll: float
    k_pitch: float
    tilt: TiltLoop
    k_yaw: float
    tau_yaw_s: float
    k_climb: float
    tau_climb_s: float
    climb_accel_max_mps2: float
    g_mps2: float = GRAVITY_MPS2

    @classmethod
    def from_config(cls, cfg: Config, autopilot: str | None = None) -> ModelParams:
        """The model of ``[vehicle]``, the tilt loops of ``autopilot`` (default: ``[links]
        autopilot``) and ``[load]``."""
        v = cfg.vehicle
        loop = v.tilt_loop(autopilot or cfg.links.autopilot)
        return cls(
            mass_kg=v.mass_kg,
            load_mass_kg=cfg.load.mass_kg,
            cable_length_m=cfg.load.cable_length_m,
            k_roll=loop.k_roll,
            k_pitch=loop.k_pitch,
            tilt=TiltLoop.from_config(loop),
            k_yaw=v.k_yaw,
            tau_yaw_s=v.tau_yaw_s,
            k_climb=v.k_climb,
            tau_climb_s=v.tau_climb_s,
            climb_accel_max_mps2=v.climb_accel_max_mps2,
        )

    @property
    def load_fraction(self) -> float:
        """m_L / (m + m_L) [-]."""
        return self.load_mass_kg / (self.mass_kg + self.load_mass_kg)

    @property
    def hover_thrust_mps2(self) -> float:
        """Specific hover thrust g_h = g (m + m_L)/m that replaces g in Eq. 8 [m/s^2]."""
        return self.g_mps2 * (self.mass_kg + self.load_mass_kg) / self.mass_kg


def _climb_accel(x: Sequence[Any], u: Sequence[Any], prm: ModelParams, ops: Ops) -> Any:
    """Eq. 8's climb-rate loop, its acceleration within ``climb_accel_max_mps2`` [m/s^2]."""
    acc = (prm.k_climb * u[3] - x[5]) / prm.tau_climb_s
    if prm.climb_accel_max_mps2 > 0.0:
        acc = clip(acc, prm.climb_accel_max_mps2, ops)
    return acc


def _thrust_and_cable(
    x: Sequence[Any], u: Sequence[Any], prm: ModelParams, ops: Ops
) -> tuple[Any, list[Any], list[Any]]:
    """Specific thrust F (Eq. 8, hover thrust g_h), thrust axis b3 = R_I_B e3 and cable n_I."""
    sin, cos = ops.sin, ops.cos
    roll, pitch, yaw = x[IROLL], x[IPITCH], x[IYAW]
    phi_l, theta_l = x[9], x[10]
    cr, sr, cp, sp, cy, sy = cos(roll), sin(roll), cos(pitch), sin(pitch), cos(yaw), sin(yaw)
    b3 = [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr]
    n = [-sin(theta_l) * cos(phi_l), sin(phi_l), -cos(theta_l) * cos(phi_l)]
    thrust = (prm.hover_thrust_mps2 + _climb_accel(x, u, prm, ops)) / (cp * cr)
    return thrust, b3, n


def _rhs(x: Sequence[Any], u: Sequence[Any], prm: ModelParams, ops: Ops) -> list[Any]:
    """Eq. 7 component by component: the state derivatives with the tilt loops held (their
    seven entries, roll, pitch and the loops' states, are 0: :func:`_step` moves them)."""
    g, ell = prm.g_mps2, prm.cable_length_m
    sin, cos = ops.sin, ops.cos
    thrust, b3, n = _thrust_and_cable(x, u, prm, ops)
    n_b3 = n[0] * b3[0] + n[1] * b3[1] + n[2] * b3[2]
    along_cable = prm.load_fraction * n_b3
    acc = [thrust * (b3[i] - along_cable * n[i]) for i in range(3)]
    acc[2] = acc[2] - g
    # Eq. 6 with J^T J = diag(1, cos^2 phi_L): the columns of J are orthogonal.
    phi_l, theta_l = x[9], x[10]
    cpl, spl, ctl, stl = cos(phi_l), sin(phi_l), cos(theta_l), sin(theta_l)
    w = [-acc[0], -acc[1], -g - acc[2]]
    eta_dd_phi = (stl * spl * w[0] + cpl * w[1] + ctl * spl * w[2]) / ell
    eta_dd_theta = (-ctl * cpl * w[0] + stl * cpl * w[2]) / (ell * cpl * cpl)
    return [
        x[3],
        x[4],
        x[5],
        acc[0],
        acc[1],
        acc[2],
        0.0,
        0.0,
        (prm.k_yaw * u[2] - x[IYAW]) / prm.tau_yaw_s,
        x[11],
        x[12],
        eta_dd_phi,
        eta_dd_theta,
        0.0,
        0.0,
        0.0,
        0.0,
    ]


def _tilt_loops(
    x: Sequence[Any], u: Sequence[Any], prm: ModelParams, *, m: int, h: float, ops: Ops
) -> list[list[Any]]:
    """The roll and pitch loops over m sub-steps of h [s]: their states at each of the m + 1
    instants, in the order of ``_TILT_INDICES``."""
    desired = (prm.k_roll * u[0], prm.k_pitch * u[1])
    # (target, rate, angle) of roll and of pitch
    axes = [(x[ITARGET.start + i], x[ITILTRATE.start + i], x[(IROLL, IPITCH)[i]]) for i in (0, 1)]

    def snapshot() -> list[Any]:
        (rt, rw, ra), (pt, pw, pa) = axes
        return [ra, pa, rt, pt, rw, pw]

    out = [snapshot()]
    for _ in range(m):
        axes = [
            substep(*axis, goal, loop=prm.tilt, h=h, ops=ops)
            for axis, goal in zip(axes, desired, strict=True)
        ]
        out.append(snapshot())
    return out


_TILT_INDICES = (
    IROLL,
    IPITCH,
    ITARGET.start,
    ITARGET.start + 1,
    ITILTRATE.start,
    ITILTRATE.start + 1,
)
"""the states the tilt loops move: roll, pitch, their targets, the targets' rates"""


def _step(x: list[Any], u: list[Any], prm: ModelParams, dt: float, ops: Ops) -> list[Any]:
    """One model step of dt [s] (the module doc), component by component."""
    m, h = substeps(dt)
    loops = _tilt_loops(x, u, prm, m=m, h=h, ops=ops)

    def with_tilt(z: list[Any], tilt: list[Any]) -> list[Any]:
        z = list(z)
        for i, value in zip(_TILT_INDICES, tilt, strict=True):
            z[i] = value
        return z

    def f(z: list[Any], tilt: list[Any]) -> list[Any]:
        return _rhs(with_tilt(z, tilt), u, prm, ops)

    def axpy(a: float, k: list[Any]) -> list[Any]:
        return [xi + a * ki for xi, ki in zip(x, k, strict=True)]

    k1 = f(x, loops[0])
    k2 = f(axpy(0.5 * dt, k1), loops[m // 2])
    k3 = f(axpy(0.5 * dt, k2), loops[m // 2])
    k4 = f(axpy(dt, k3), loops[m])
    rk = [
        xi + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + d)
        for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)
    ]
    return with_tilt(rk, loops[m])


def step_casadi(x: ca.SX | ca.MX, u: ca.SX | ca.MX, prm: ModelParams, dt: float) -> ca.SX | ca.MX:
    """The state (17 x 1) dt [s] after CasADi x (17 x 1) under u (4 x 1) held."""
    terms = _step([x[i] for i in range(NX)], [u[i] for i in range(NU)], prm, dt, CASADI_OPS)
    out: ca.SX | ca.MX = ca.vertcat(*terms)
    return out


def step_numpy(x: Vec, u: Vec, prm: ModelParams, dt: float) -> Vec:
    """The state (17,) dt [s] after x (17,) under u (4,) held, NumPy."""
    return np.array(_step([float(v) for v in x], [float(v) for v in u], prm, dt, FLOAT_OPS))


def rhs_numpy(x: Vec, u: Vec, prm: ModelParams) -> Vec:
    """Eq. 7's derivatives (17,) with the tilt loops held (their entries 0), NumPy: the
    translational and load dynamics at one instant."""
    return np.array(_rhs([float(v) for v in x], [float(v) for v in u], prm, FLOAT_OPS))


def cable_tension(x: Vec, u: Vec, prm: ModelParams) -> float:
    """The model's taut-cable tension |T| [N] (closed form in the module doc)."""
    xs = [float(v) for v in x]
    us = [float(v) for v in u]
    thrust, b3, n = _thrust_and_cable(xs, us, prm, FLOAT_OPS)
    n_b3 = n[0] * b3[0] + n[1] * b3[1] + n[2] * b3[2]
    reduced_mass = prm.mass_kg * prm.load_fraction
    return float(-reduced_mass * thrust * n_b3)


def predict_state(
    x: Vec, u_applied: Vec, dt: float, prm: ModelParams, max_step_s: float = 0.01
) -> Vec:
    """The state dt [s] ahead under the input held constant, by RK4 steps of at most max_step_s.

    The application calls it to start the NMPC horizon at the moment its setpoint takes effect
    (measurement age plus compute and link latency), from the input that is in force meanwhile.
    """
    if dt < 0.0 or not math.isfinite(dt):
        raise ValueError(f"predict_state: dt = {dt!r} s must be finite and >= 0")
    x_out = np.array(x, dtype=float)
    u_arr = np.asarray(u_applied, dtype=float)
    steps = max(1, math.ceil(dt / max_step_s)) if dt > 0.0 else 0
    for _ in range(steps):
        x_out = step_numpy(x_out, u_arr, prm, dt / steps)
    return x_out


def _load_terms(x: Sequence[Any], prm: ModelParams, ops: Ops) -> list[Any]:
    """Eq. 1-3: load position p_L = p + l n and velocity v_L = v + l J eta_dot_L, 6 components."""
    ell, sin, cos = prm.cable_length_m, ops.sin, ops.cos
    phi_l, theta_l, dphi, dtheta = x[9], x[10], x[11], x[12]
    cpl, spl, ctl, stl = cos(phi_l), sin(phi_l), cos(theta_l), sin(theta_l)
    n = [-stl * cpl, spl, -ctl * cpl]
    n_dot = [
        stl * spl * dphi - ctl * cpl * dtheta,
        cpl * dphi,
        ctl * spl * dphi + stl * cpl * dtheta,
    ]
    return [x[i] + ell * n[i] for i in range(3)] + [x[3 + i] + ell * n_dot[i] for i in range(3)]


def load_state_casadi(x: ca.SX | ca.MX, prm: ModelParams) -> tuple[ca.SX | ca.MX, ca.SX | ca.MX]:
    """Load position p_L [m] and velocity v_L [m/s] in I (3 x 1 each) of a CasADi state."""
    terms = _load_terms([x[i] for i in range(NX)], prm, CASADI_OPS)
    return ca.vertcat(*terms[:3]), ca.vertcat(*terms[3:])


def load_position(x: Vec, prm: ModelParams) -> Vec:
    """Eq. 1: load position p_L = p + l n in I [m]."""
    return np.array(_load_terms([float(v) for v in x], prm, FLOAT_OPS)[:3])


def load_velocity(x: Vec, prm: ModelParams) -> Vec:
    """Eq. 1 and 3: load velocity v_L = v + l J eta_dot_L in I [m/s]."""
    return np.array(_load_terms([float(v) for v in x], prm, FLOAT_OPS)[3:])


def hover_state(p_I: Vec, yaw: float = 0.0) -> Vec:
    """Level hover at p_I [m] with yaw [rad], at rest, the load hanging straight down."""
    x = np.zeros(NX)
    x[IP] = p_I
    x[IYAW] = yaw
    return x
