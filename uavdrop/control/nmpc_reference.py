"""A converged solve of the same OCP with ipopt, and plan costs, to judge the real-time iteration.

Not for flight: a multiple-shooting NLP (interpreted SX, exact Hessian) solved to tight
tolerance, typically 10-50 ms. :func:`rollout_cost` scores an input sequence by simulating the
discrete model from x0, so a real-time plan and the converged one are compared on equal terms.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from uavdrop.control.nmpc_problem import (
    NP,
    OcpSpec,
    discrete_dynamics,
    stage_parameters,
    trajectory_cost,
)
from uavdrop.model.dynamics import IYAW, NU, NX

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class ReferenceResult:
    """The converged plan: states (N+1, 13), inputs (N, 4), objective and ipopt's verdict."""

    x_plan: Vec
    u_plan: Vec
    cost: float
    success: bool
    status: str
    solve_ms: float


class ReferenceSolver:
    """ipopt on the OCP of ``spec`` (same dynamics, costs, bounds as the real-time NMPC)."""

    def __init__(self, spec: OcpSpec, *, tol: float = 1e-10, max_iter: int = 300) -> None:
        self.spec = spec
        n = spec.stages
        f = discrete_dynamics(spec)
        xs, us = ca.SX.sym("X", NX, n + 1), ca.SX.sym("U", NU, n)
        x0, ps = ca.SX.sym("x0", NX), ca.SX.sym("P", NP, n + 1)
        xn = f.map(n)(xs[:, :n], us)
        gaps = ca.vertcat(xs[:, 0] - x0, ca.vec(xn - xs[:, 1:]))
        cost = trajectory_cost(spec)(xs, us, ps)
        self._solver = ca.nlpsol(
            "uavdrop_nmpc_reference",
            "ipopt",
            {
                "x": ca.vertcat(ca.vec(xs), ca.vec(us)),
                "f": cost,
                "g": gaps,
                "p": ca.vertcat(x0, ca.vec(ps)),
            },
            {
                "ipopt.print_level": 0,
                "print_time": False,
                "ipopt.sb": "yes",
                "ipopt.tol": tol,
                "ipopt.max_iter": max_iter,
            },
        )
        self._lbx = np.r_[np.full(NX * (n + 1), -np.inf), np.tile(spec.u_lower, n)]
        self._ubx = np.r_[np.full(NX * (n + 1), np.inf), np.tile(spec.u_upper, n)]
        self._ng = NX * (n + 1)

    def solve(
        self,
        x0: Vec,
        p_T: Vec,
        v_T: Vec,
        x_guess: Vec | None = None,
        u_guess: Vec | None = None,
        *,
        u_prev: Vec | None = None,
    ) -> ReferenceResult:
        """Converge from x0 (13,) for targets (N+1, 3); guesses default to holding x0 level.

        ``u_prev`` is the input in force, as for :meth:`NmpcController.solve`.
        """
        n, spec = self.spec.stages, self.spec
        x0 = np.array(x0, dtype=float)
        x0[IYAW] = spec.yaw_near_des(float(x0[IYAW]))
        xg = np.tile(x0, (n + 1, 1)) if x_guess is None else np.asarray(x_guess, dtype=float)
        ug = np.tile(spec.u_level, (n, 1)) if u_guess is None else np.asarray(u_guess, dtype=float)
        par = stage_parameters(spec, p_T, v_T, u_prev)
        start = time.perf_counter()
        sol = self._solver(
            x0=np.r_[xg.ravel(), ug.ravel()],
            p=np.r_[x0, par.ravel()],
            lbx=self._lbx,
            ubx=self._ubx,
            lbg=np.zeros(self._ng),
            ubg=np.zeros(self._ng),
        )
        solve_ms = (time.perf_counter() - start) * 1e3
        stats = self._solver.stats()
        z = np.asarray(sol["x"]).ravel()
        return ReferenceResult(
            x_plan=z[: NX * (n + 1)].reshape(n + 1, NX),
            u_plan=z[NX * (n + 1) :].reshape(n, NU),
            cost=float(sol["f"]),
            success=bool(stats["success"]),
            status=str(stats["return_status"]),
            solve_ms=solve_ms,
        )


class PlanScorer:
    """Objective of an input sequence simulated through the discrete model from x0."""

    def __init__(self, spec: OcpSpec) -> None:
        self.spec = spec
        n = spec.stages
        us, x0 = ca.SX.sym("U", NU, n), ca.SX.sym("x0", NX)
        ps = ca.SX.sym("P", NP, n + 1)
        f = discrete_dynamics(spec)
        cols = [x0]
        for k in range(n):
            cols.append(f(cols[-1], us[:, k]))
        xs = ca.horzcat(*cols)
        self._fn = ca.Function(
            "uavdrop_rollout_cost", [x0, us, ps], [trajectory_cost(spec)(xs, us, ps)]
        )

    def rollout_cost(
        self, x0: Vec, u_plan: Vec, p_T: Vec, v_T: Vec, u_prev: Vec | None = None
    ) -> float:
        """The objective of ``u_plan`` (N, 4) from x0 (yaw taken within pi of psi_des)."""
        x0 = np.array(x0, dtype=float)
        x0[IYAW] = self.spec.yaw_near_des(float(x0[IYAW]))
        u = np.array(u_plan, dtype=float)
        u[:, 2] = np.vectorize(self.spec.yaw_near_des)(u[:, 2])
        value = float(self._fn(x0, u.T, stage_parameters(self.spec, p_T, v_T, u_prev).T))
        return value if math.isfinite(value) else math.inf
