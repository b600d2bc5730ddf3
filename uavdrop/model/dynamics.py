"""The controller's model of the vehicle with its cable-suspended load (Eq. 1-8), CasADi and NumPy.

State x (13), frames ENU inertial I and FLU body B, SI units, radians::

    x = [p_I (3) m, v_I (3) m/s, phi, theta, psi (rad), eta_L = (phi_L, theta_L) rad,
         eta_dot_L (2) rad/s]

Input u (4): ``[phi_ref, theta_ref, psi_ref (rad), v_z,ref (m/s, up positive)]``.

One formula (:func:`_rhs`) serves both twins: it only uses arithmetic, ``sin`` and ``cos``, so
:func:`rhs_casadi` feeds it CasADi symbols and :func:`rhs_numpy` plain floats.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config

Vec = NDArray[np.float64]

NX = 13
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


@dataclass(frozen=True)
class ModelParams:
    """Parameters of Eq. 7-8: masses [kg], cable length [m], inner-loop gains [-] and lags [s]."""

    mass_kg: float
    load_mass_kg: float
    cable_length_m: float
    k_roll: float
    tau_roll_s: float
    k_pitch: float
    tau_pitch_s: float
    k_yaw: float
    tau_yaw_s: float
    k_climb: float
    tau_climb_s: float
    g_mps2: float = GRAVITY_MPS2

    @classmethod
    def from_config(cls, cfg: Config) -> ModelParams:
        """The model of ``[vehicle]`` and ``[load]``."""
        v = cfg.vehicle
        return cls(
            mass_kg=v.mass_kg,
            load_mass_kg=cfg.load.mass_kg,
            cable_length_m=cfg.load.cable_length_m,
            k_roll=v.k_roll,
            tau_roll_s=v.tau_roll_s,
            k_pitch=v.k_pitch,
            tau_pitch_s=v.tau_pitch_s,
            k_yaw=v.k_yaw,
            tau_yaw_s=v.tau_yaw_s,
            k_climb=v.k_climb,
            tau_climb_s=v.tau_climb_s,
        )

    @property
    def load_fraction(self) -> float:
        """m_L / (m + m_L) [-]."""
        return self.load_mass_kg / (self.mass_kg + self.load_mass_kg)

    @property
    def hover_thrust_mps2(self) -> float:
        """Specific hover thrust g_h = g (m + m_L)/m that replaces g in Eq. 8 [m/s^2]."""
        return self.g_mps2 * (self.mass_kg + self.load_mass_kg) / self.mass_kg


Trig = Callable[[Any], Any]


def _thrust_and_cable(
    x: Sequence[Any], u: Sequence[Any], prm: ModelParams, sin: Trig, cos: Trig
) -> tuple[Any, list[Any], list[Any]]:
    """Specific thrust F (Eq. 8, hover thrust g_h), thrust axis b3 = R_I_B e3 and cable n_I."""
    roll, pitch, yaw = x[IROLL], x[IPITCH], x[IYAW]
    phi_l, theta_l = x[9], x[10]
    cr, sr, cp, sp, cy, sy = cos(roll), sin(roll), cos(pitch), sin(pitch), cos(yaw), sin(yaw)
    b3 = [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr]
    n = [-sin(theta_l) * cos(phi_l), sin(phi_l), -cos(theta_l) * cos(phi_l)]
    climb_acc = (prm.k_climb * u[3] - x[5]) / prm.tau_climb_s
    thrust = (prm.hover_thrust_mps2 + climb_acc) / (cp * cr)
    return thrust, b3, n


def _rhs(x: Sequence[Any], u: Sequence[Any], prm: ModelParams, sin: Trig, cos: Trig) -> list[Any]:
    """Eq. 7 component by component: the 13 state derivatives (see the module doc)."""
    g, ell = prm.g_mps2, prm.cable_length_m
    thrust, b3, n = _thrust_and_cable(x, u, prm, sin, cos)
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
        (prm.k_roll * u[0] - x[IROLL]) / prm.tau_roll_s,
        (prm.k_pitch * u[1] - x[IPITCH]) / prm.tau_pitch_s,
        (prm.k_yaw * u[2] - x[IYAW]) / prm.tau_yaw_s,
        x[11],
        x[12],
        eta_dd_phi,
        eta_dd_theta,
    ]


def rhs_casadi(x: ca.SX | ca.MX, u: ca.SX | ca.MX, prm: ModelParams) -> ca.SX | ca.MX:
    """Eq. 7: x_dot (13 x 1) for CasADi symbols x (13 x 1) and u (4 x 1)."""
    terms = _rhs([x[i] for i in range(NX)], [u[i] for i in range(NU)], prm, ca.sin, ca.cos)
    out: ca.SX | ca.MX = ca.vertcat(*terms)
    return out


def rhs_numpy(x: Vec, u: Vec, prm: ModelParams) -> Vec:
    """Eq. 7: x_dot (13,) for a state x (13,) and an input u (4,) as NumPy arrays."""
    xs = [float(v) for v in x]
    us = [float(v) for v in u]
    return np.array(_rhs(xs, us, prm, math.sin, math.cos))


def cable_tension(x: Vec, u: Vec, prm: ModelParams) -> float:
    """The model's taut-cable tension |T| [N] (closed form in the module doc)."""
    xs = [float(v) for v in x]
    us = [float(v) for v in u]
    thrust, b3, n = _thrust_and_cable(xs, us, prm, math.sin, math.cos)
    n_b3 = n[0] * b3[0] + n[1] * b3[1] + n[2] * b3[2]
    reduced_mass = prm.mass_kg * prm.load_fraction
    return float(-reduced_mass * thrust * n_b3)


def rk4(f: Callable[[Any, Any], Any], x: Any, u: Any, dt: float) -> Any:
    """One classic Runge-Kutta step of x_dot = f(x, u) with u held over dt [s] (NumPy or CasADi)."""
    k1 = f(x, u)
    k2 = f(x + (0.5 * dt) * k1, u)
    k3 = f(x + (0.5 * dt) * k2, u)
    k4 = f(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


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
        x_out = rk4(lambda xx, uu: rhs_numpy(xx, uu, prm), x_out, u_arr, dt / steps)
    return x_out


def _load_terms(x: Sequence[Any], prm: ModelParams, sin: Trig, cos: Trig) -> list[Any]:
    """Eq. 1-3: load position p_L = p + l n and velocity v_L = v + l J eta_dot_L, 6 components."""
    ell = prm.cable_length_m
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
    terms = _load_terms([x[i] for i in range(NX)], prm, ca.sin, ca.cos)
    return ca.vertcat(*terms[:3]), ca.vertcat(*terms[3:])


def load_position(x: Vec, prm: ModelParams) -> Vec:
    """Eq. 1: load position p_L = p + l n in I [m]."""
    return np.array(_load_terms([float(v) for v in x], prm, math.sin, math.cos)[:3])


def load_velocity(x: Vec, prm: ModelParams) -> Vec:
    """Eq. 1 and 3: load velocity v_L = v + l J eta_dot_L in I [m/s]."""
    return np.array(_load_terms([float(v) for v in x], prm, math.sin, math.cos)[3:])


def hover_state(p_I: Vec, yaw: float = 0.0) -> Vec:
    """Level hover at p_I [m] with yaw [rad], at rest, the load hanging straight down."""
    x = np.zeros(NX)
    x[IP] = p_I
    x[IYAW] = yaw
    return x
