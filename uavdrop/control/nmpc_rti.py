"""The two ways of taking one Gauss-Newton real-time iteration of the OCP (same QP, same answer).

* :class:`CompiledRti`: the generated C library of :mod:`uavdrop.control.nmpc_codegen`, one
  ctypes call per iteration into preallocated arrays.
* :class:`InterpretedRti`: CasADi's virtual machine evaluates the same linearisation and
  ``conic('hpipm')`` solves the QP; for machines without a C compiler.

Each takes the linearisation point ``xbar`` ((N+1) x 13, ``xbar[0]`` the measured state, which
is fixed), ``ubar`` (N x 4) and the target samples ``par`` ((N+1) x 6), and returns the QP step
``dx`` ((N+1) x 13, ``dx[0] = 0``) and ``du`` (N x 4) towards the minimiser of the quadratic
model, subject to the input bounds of :class:`~uavdrop.control.nmpc_problem.OcpSpec`.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from uavdrop.control.nmpc_codegen import load_library
from uavdrop.control.nmpc_problem import (
    NP,
    OcpSpec,
    stage_linearisation,
    terminal_linearisation,
)
from uavdrop.model.dynamics import NU, NX

Vec = NDArray[np.float64]

QP_ITER_MAX = 50
"""interior point iterations allowed per QP"""
QP_TOL = 1e-10
"""HPIPM's stationarity, equality, inequality and complementarity tolerance"""
CONIC_INF = 1e3
"""what ``conic('hpipm')`` puts in place of infinite bounds: it bounds every variable, and the
variables are steps (m, m/s, rad), so 1e3 is never reached; its default 1e8 made the interior
point iterations stall"""
CONIC_MODE = "speed"
"""HPIPM's mode through ``conic('hpipm')``"""
CONIC_QP_TOL = 1e-8
"""the same through ``conic('hpipm')``, whose extra bounds put 1e-10 out of reach; its solutions
still agree with the C path's to ~1e-8"""
_HPIPM_SPEED_ABS = 0
_HPIPM_SQUARE_ROOT_RICCATI = 1
_HPIPM_STATUS = {0: "success", 1: "max_iter", 2: "min_step", 3: "nan_sol", 4: "inconsistent_eq"}


@dataclass(frozen=True)
class RtiStep:
    """The result of one QP: steps, HPIPM's verdict and the cost at the linearisation point."""

    dx: Vec
    """state step (N+1) x 13, dx[0] = 0"""
    du: Vec
    """input step N x 4"""
    ok: bool
    """the QP solver reported success"""
    status: str
    """HPIPM's status name (success, max_iter, min_step, nan_sol, ...)"""
    qp_iterations: int
    """interior point iterations (0 when no bound was active: one Riccati pass)"""
    cost: float
    """objective at (xbar, ubar) [-]"""


class RtiBackend(Protocol):
    """One Gauss-Newton iteration of the OCP at a linearisation point."""

    name: str

    def iterate(self, xbar: Vec, ubar: Vec, par: Vec) -> RtiStep:
        """The QP step at (xbar, ubar) for target samples par."""
        ...


def _status_name(status: object) -> str:
    if isinstance(status, int | float):
        return _HPIPM_STATUS.get(int(status), f"status_{int(status)}")
    return str(status)


def _hpipm_bounds(spec: OcpSpec) -> tuple[Vec, Vec]:
    lo, hi = spec.u_lower, spec.u_upper
    return np.where(np.isfinite(lo), lo, -1e9), np.where(np.isfinite(hi), hi, 1e9)


class CompiledRti:
    """The generated C library (see :mod:`uavdrop.control.nmpc_codegen`), raising CodegenError."""

    name = "compiled"

    def __init__(self, spec: OcpSpec) -> None:
        self.library = load_library(spec)
        n = spec.stages
        lib = self.library.lib
        handle = lib.rti_create(
            n, _HPIPM_SPEED_ABS, QP_ITER_MAX, QP_TOL, _HPIPM_SQUARE_ROOT_RICCATI, 1
        )
        if not handle:
            raise MemoryError("rti_create failed: out of memory for the HPIPM workspace")
        self._handle = handle
        weakref.finalize(self, lib.rti_free, handle)
        self._xbar = np.zeros((n + 1, NX))
        self._ubar = np.zeros((n, NU))
        self._par = np.zeros((n + 1, NP))
        self._lo, self._hi = _hpipm_bounds(spec)
        self._dx = np.zeros((n + 1, NX))
        self._du = np.zeros((n, NU))
        self._info = np.zeros(4)
        arrays = (self._xbar, self._ubar, self._par, self._lo, self._hi)
        outs = (self._dx, self._du, self._info)
        self._ptrs = [a.ctypes.data for a in (*arrays, *outs)]
        self._solve = lib.rti_solve

    def iterate(self, xbar: Vec, ubar: Vec, par: Vec) -> RtiStep:
        """One call into C; the returned arrays are copies."""
        np.copyto(self._xbar, xbar)
        np.copyto(self._ubar, ubar)
        np.copyto(self._par, par)
        rc = self._solve(self._handle, *self._ptrs)
        status = int(self._info[0])
        if rc != 0:
            return RtiStep(self._dx.copy(), self._du.copy(), False, "eval_error", 0, np.nan)
        return RtiStep(
            dx=self._dx.copy(),
            du=self._du.copy(),
            ok=status == 0,
            status=_status_name(status),
            qp_iterations=int(self._info[1]),
            cost=float(self._info[2]),
        )


class InterpretedRti:
    """The same iteration through CasADi's virtual machine and ``conic('hpipm')``."""

    name = "interpreted"

    def __init__(self, spec: OcpSpec) -> None:
        n = spec.stages
        stage, term = stage_linearisation(spec), terminal_linearisation(spec)
        xb, ub, pb = ca.MX.sym("X", NX, n + 1), ca.MX.sym("U", NU, n), ca.MX.sym("P", NP, n + 1)
        a_all, b_all, x_next, q_all, s_all, r_all, qv, rv, costs = stage.map(n)(
            xb[:, :n], ub, pb[:, :n]
        )
        q_n, qv_n, cost_n = term(xb[:, n], pb[:, n])
        defects = x_next - xb[:, 1:]
        # Variables [u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N]: x_0 is fixed and eliminated.
        sizes = [NU] + [NX + NU] * (n - 1) + [NX]
        h_blocks, g_parts = [r_all[:, :NU]], [rv[:, 0]]
        for k in range(1, n):
            qk, sk = q_all[:, k * NX : (k + 1) * NX], s_all[:, k * NX : (k + 1) * NX]
            rk = r_all[:, k * NU : (k + 1) * NU]
            h_blocks.append(ca.blockcat([[qk, sk.T], [sk, rk]]))
            g_parts += [qv[:, k], rv[:, k]]
        h_blocks.append(q_n)
        g_parts.append(qv_n)
        rows = []
        for k in range(n):
            ak = a_all[:, k * NX : (k + 1) * NX]
            bk = b_all[:, k * NU : (k + 1) * NU]
            row = [ca.MX(NX, sz) for sz in sizes]
            row[k] = bk if k == 0 else ca.horzcat(ak, bk)
            row[k + 1] = ca.horzcat(-ca.MX.eye(NX), ca.MX(NX, sizes[k + 1] - NX))
            rows.append(row)
        hess, grad = ca.diagcat(*h_blocks), ca.vertcat(*g_parts)
        jac = ca.blockcat(rows)
        rhs = -ca.vec(defects)
        self._data = ca.Function(
            "uavdrop_qp_data",
            [xb, ub, pb],
            [hess, grad, jac, rhs, ca.sum2(costs) + cost_n],
        )
        self._solver = ca.conic(
            "uavdrop_rti",
            "hpipm",
            {"h": hess.sparsity(), "a": jac.sparsity()},
            {
                "N": n,
                "nx": [0] + [NX] * n,
                "nu": [NU] * n + [0],
                "ng": [0] * (n + 1),
                "error_on_fail": False,
                "inf": CONIC_INF,
                "hpipm": {
                    "mode": CONIC_MODE,
                    "iter_max": QP_ITER_MAX,
                    "res_g_max": CONIC_QP_TOL,
                    "res_b_max": CONIC_QP_TOL,
                    "res_d_max": CONIC_QP_TOL,
                    "res_m_max": CONIC_QP_TOL,
                },
            },
        )
        self._n = n
        self._sizes = sizes
        self._lo, self._hi = spec.u_lower, spec.u_upper

    def iterate(self, xbar: Vec, ubar: Vec, par: Vec) -> RtiStep:
        """Evaluate the QP data, solve it, unpack the steps."""
        n = self._n
        hess, grad, jac, rhs, cost = self._data(xbar.T, ubar.T, par.T)
        lo = np.empty(sum(self._sizes))
        hi = np.empty_like(lo)
        offset = 0
        for k, size in enumerate(self._sizes):
            x_part = 0 if k == 0 else NX
            lo[offset : offset + x_part] = -np.inf
            hi[offset : offset + x_part] = np.inf
            if k < n:
                lo[offset + x_part : offset + size] = self._lo - ubar[k]
                hi[offset + x_part : offset + size] = self._hi - ubar[k]
            offset += size
        sol = self._solver(h=hess, g=grad, a=jac, lba=rhs, uba=rhs, lbx=lo, ubx=hi)
        stats = self._solver.stats()
        z = np.asarray(sol["x"]).ravel()
        dx = np.zeros((n + 1, NX))
        du = np.zeros((n, NU))
        du[0] = z[:NU]
        offset = NU
        for k in range(1, n + 1):
            dx[k] = z[offset : offset + NX]
            if k < n:
                du[k] = z[offset + NX : offset + NX + NU]
            offset += NX + NU
        return RtiStep(
            dx=dx,
            du=du,
            ok=bool(stats.get("success", False)),
            status=_status_name(stats.get("return_status", -1)),
            qp_iterations=int(stats.get("iter_count", 0)),
            cost=float(cost),
        )
