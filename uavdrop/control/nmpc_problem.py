"""The optimal control problem of Eq. 15-16 as CasADi functions, stage by stage.

Decision variables per stage k = 0..N-1: the state x_k (17) and input u_k (4) of
:mod:`uavdrop.model.dynamics`, plus x_N; x_{k+1} = F(x_k, u_k) is one step of the model over
dt (the tilt loops sub-stepped, Eq. 7 by RK4). Stage parameters
``ptv_k = [p_T(t_k) (3) m, v_T(t_k) (3) m/s, u_prev (4), rate_on (1)]`` carry the predicted
target in I at ``t_k = t_0 + k dt`` and the input in force with a 0/1 flag that switches the
input-rate cost on (:func:`stage_parameters` builds them).

The cost is a sum of squares, which gives the Gauss-Newton Hessian for free:

* stage k: ``J_p + J_v + J_o + J_L + ||u_k - u_level||_R^2`` (Eq. 15), with the load position
  ``p + l n`` and velocity ``v + l J eta_dot_L``, the height offset z_des above the target's
  box top and ``J_o`` on ``(phi, theta, psi - psi_des)``;
* stage 0 only: ``||u_0 - u_prev||_{R_rate}^2``, the change of the setpoint from the one in
  force (not in the paper). Eq. 15's R weighs the input, not its change, and the real-time
  iteration's first input can then jump between control steps;
* terminal: ``terminal_scale * (J_p + J_v + J_o + J_L)(x_N)``.

``u_level = (0, 0, psi_des, 0)``: R penalises the input's departure from a level hold at
psi_des rather than ``||v||_R`` literally, which would pull the yaw reference towards east. The
quadrature weight dt is dropped (it scales every stage alike), so ``terminal_scale`` is the
terminal cost as a multiple of one stage's. Yaw is not wrapped inside the problem: the caller
passes a yaw within pi of psi_des (see :mod:`uavdrop.control.nmpc`).
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config
from uavdrop.model.dynamics import NU, NX, ModelParams, load_state_casadi, step_casadi
from uavdrop.model.frames import wrap_pi

Vec = NDArray[np.float64]

NP = 11
"""stage parameters: p_T (3), v_T (3), u_prev (4), rate_on (1)"""
NR_STAGE = 21
"""residuals per stage: e_p, e_v, e_o (3 each), eta_L, eta_dot_L (2 each), inputs, rates (4 each)"""
BOUNDED_INPUTS = (0, 1, 3)
"""inputs with bounds (the set U): roll, pitch, climb rate; the yaw reference is free"""


@dataclass(frozen=True)
class OcpSpec:
    """Everything that defines the OCP; weights as in ``[nmpc]`` (see :class:`NmpcConfig`)."""

    model: ModelParams
    stages: int
    dt_s: float
    z_des_m: float
    psi_des_rad: float
    q_p: tuple[float, float, float]
    q_v: tuple[float, float, float]
    q_o: tuple[float, float, float]
    q_l: tuple[float, float, float, float]
    r: tuple[float, float, float, float]
    r_rate: tuple[float, float, float, float]
    terminal_scale: float
    step_damping: float
    max_tilt_rad: float
    max_climb_mps: float
    max_descent_mps: float

    @classmethod
    def from_config(cls, cfg: Config, stages: int | None = None) -> OcpSpec:
        """The OCP of ``cfg``; ``stages`` overrides ``[nmpc] stages``."""
        n = cfg.nmpc
        if stages is not None and stages < 2:
            raise ValueError(f"stages = {stages}: the horizon needs at least 2 stages")
        return cls(
            model=ModelParams.from_config(cfg),
            stages=n.stages if stages is None else stages,
            dt_s=n.dt_s,
            z_des_m=n.z_des_m,
            psi_des_rad=math.radians(n.psi_des_deg),
            q_p=n.q_p,
            q_v=n.q_v,
            q_o=n.q_o,
            q_l=n.q_l,
            r=n.r,
            r_rate=n.r_rate,
            terminal_scale=n.terminal_scale,
            step_damping=n.step_damping,
            max_tilt_rad=cfg.vehicle.max_tilt_rad,
            max_climb_mps=cfg.vehicle.max_climb_mps,
            max_descent_mps=cfg.vehicle.max_descent_mps,
        )

    @property
    def u_lower(self) -> np.ndarray:
        """Lower input bounds (4,); the yaw entry is unbounded (-inf)."""
        return np.array([-self.max_tilt_rad, -self.max_tilt_rad, -np.inf, -self.max_descent_mps])

    @property
    def u_upper(self) -> np.ndarray:
        """Upper input bounds (4,); the yaw entry is unbounded (+inf)."""
        return np.array([self.max_tilt_rad, self.max_tilt_rad, np.inf, self.max_climb_mps])

    def yaw_near_des(self, yaw_rad: float) -> float:
        """``yaw_rad`` moved by whole turns to within pi of psi_des [rad]: the problem does not
        wrap angles, so every yaw it sees (state, input in force, plan) takes that branch."""
        return self.psi_des_rad + wrap_pi(yaw_rad - self.psi_des_rad)

    @property
    def u_level(self) -> np.ndarray:
        """The level hold at psi_des with zero climb (4,), the input R penalises from."""
        return np.array([0.0, 0.0, self.psi_des_rad, 0.0])


def stage_parameters(spec: OcpSpec, p_T: Vec, v_T: Vec, u_prev: Vec | None) -> Vec:
    """The stage parameters (N+1, NP) for target samples p_T, v_T ((N+1, 3), I) [m, m/s].

    ``u_prev`` (4,) is the input in force [rad, m/s]: stage 0 pays R_rate for departing from
    it (its yaw is taken within pi of psi_des, as the problem does not wrap angles). ``None``
    (nothing in force yet) leaves the rate cost off.
    """
    par = np.zeros((p_T.shape[0], NP))
    par[:, 0:3], par[:, 3:6] = p_T, v_T
    if u_prev is not None:
        u = np.array(u_prev, dtype=float)
        u[2] = spec.yaw_near_des(float(u[2]))
        par[0, 6:10], par[0, 10] = u, 1.0
    return par


def _state_residual(spec: OcpSpec, x: ca.SX, ptv: ca.SX) -> ca.SX:
    """Weighted residuals of J_p, J_v, J_o, J_L (13 x 1): their squares sum to the costs."""
    p_l, v_l = (typing.cast(ca.SX, e) for e in load_state_casadi(x, spec.model))
    e_p = p_l - ptv[0:3] - ca.vertcat(0.0, 0.0, spec.z_des_m)
    e_v = v_l - ptv[3:6]
    e_o = ca.vertcat(x[6], x[7], x[8] - spec.psi_des_rad)
    weights = np.sqrt(np.r_[spec.q_p, spec.q_v, spec.q_o, spec.q_l])
    out: ca.SX = weights * ca.vertcat(e_p, e_v, e_o, x[9:13])
    return out


def stage_residual(spec: OcpSpec, x: ca.SX, u: ca.SX, ptv: ca.SX) -> ca.SX:
    """Weighted stage residuals (21 x 1) of Eq. 15, the input cost and the input-rate cost."""
    e_u = np.sqrt(np.asarray(spec.r)) * (u - spec.u_level)
    e_rate = ptv[10] * np.sqrt(np.asarray(spec.r_rate)) * (u - ptv[6:10])
    out: ca.SX = ca.vertcat(_state_residual(spec, x, ptv), e_u, e_rate)
    return out


def terminal_residual(spec: OcpSpec, x: ca.SX, ptv: ca.SX) -> ca.SX:
    """Weighted terminal residuals (13 x 1)."""
    out: ca.SX = math.sqrt(spec.terminal_scale) * _state_residual(spec, x, ptv)
    return out


def discrete_dynamics(spec: OcpSpec) -> ca.Function:
    """``F(x, u) -> x_next``: one step of the model over dt."""
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    x_next = typing.cast(ca.SX, step_casadi(x, u, spec.model, spec.dt_s))
    return ca.Function("uavdrop_F", [x, u], [x_next], ["x", "u"], ["x_next"])


def stage_linearisation(spec: OcpSpec) -> ca.Function:
    """``(x, u, ptv) -> (A, B, x_next, Q, S, R, q, r, cost)`` of one stage, all dense.

    ``A = dF/dx``, ``B = dF/du``; ``[[Q, S^T], [S, R]] = Jr^T Jr`` (the Gauss-Newton Hessian of
    the residual r) with ``step_damping`` added to R's diagonal (Levenberg-Marquardt) and
    ``[q; r] = Jr^T r``; ``cost = ||r||^2``. The damping leaves every fixed point where it is
    (a step of zero has zero gradient either way) and shortens the steps: the tilt loops' limits
    make the OCP non-convex, and undamped full Gauss-Newton steps from a level hold towards a
    0.8 m offset cycle between 0 and 0.31 rad of roll instead of converging. Matrices are
    column-major as HPIPM takes them.
    """
    x, u, ptv = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("ptv", NP)
    x_next = typing.cast(ca.SX, step_casadi(x, u, spec.model, spec.dt_s))
    res = stage_residual(spec, x, u, ptv)
    z = ca.vertcat(x, u)
    jr = ca.jacobian(res, z)
    hess = jr.T @ jr
    grad = jr.T @ res
    outs = [
        ca.jacobian(x_next, x),
        ca.jacobian(x_next, u),
        x_next,
        hess[:NX, :NX],
        hess[NX:, :NX],
        hess[NX:, NX:] + spec.step_damping * np.eye(NU),
        grad[:NX],
        grad[NX:],
        ca.sumsqr(res),
    ]
    return ca.Function(
        "uavdrop_stage",
        [x, u, ptv],
        [ca.densify(o) for o in outs],
        ["x", "u", "ptv"],
        ["A", "B", "x_next", "Q", "S", "R", "q", "r", "cost"],
    )


def terminal_linearisation(spec: OcpSpec) -> ca.Function:
    """``(x, ptv) -> (Q, q, cost)`` of the terminal cost, dense, Gauss-Newton as above."""
    x, ptv = ca.SX.sym("x", NX), ca.SX.sym("ptv", NP)
    res = terminal_residual(spec, x, ptv)
    jr = ca.jacobian(res, x)
    outs = [jr.T @ jr, jr.T @ res, ca.sumsqr(res)]
    return ca.Function(
        "uavdrop_term",
        [x, ptv],
        [ca.densify(o) for o in outs],
        ["x", "ptv"],
        ["Q", "q", "cost"],
    )


def trajectory_cost(spec: OcpSpec) -> ca.Function:
    """``(X (17 x N+1), U (4 x N), P (6 x N+1)) -> cost``: the objective of a whole plan."""
    n = spec.stages
    xs, us, ps = ca.SX.sym("X", NX, n + 1), ca.SX.sym("U", NU, n), ca.SX.sym("P", NP, n + 1)
    total = ca.sumsqr(terminal_residual(spec, xs[:, n], ps[:, n]))
    for k in range(n):
        total += ca.sumsqr(stage_residual(spec, xs[:, k], us[:, k], ps[:, k]))
    return ca.Function("uavdrop_cost", [xs, us, ps], [total], ["X", "U", "P"], ["cost"])
