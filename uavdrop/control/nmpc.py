"""The NMPC of Eq. 15-16: Gauss-Newton real-time iterations, warm start, health and fallbacks.

Each :meth:`NmpcController.solve` takes the state estimate x0 at the moment the setpoint takes
effect (the caller predicts it forward with :meth:`NmpcController.predict_state`) and the
predicted target at the stage times ``t_k = t_0 + k dt`` (:func:`sample_prediction`), shifts the
previous plan as the linearisation point, takes up to ``[nmpc] max_iterations`` QP steps
(:mod:`uavdrop.control.nmpc_rti`) and returns the first input with the plan. Without a previous
plan (the first step, after :meth:`NmpcController.reset` or a failure) it starts from a level
hold and takes up to ``cold_start_iterations``, so the real-time iterations start converged.

Health: a step fails when x0 or the targets are not finite, the QP solver does not report
success, or the step is not finite. Then the result carries ``fallback=True`` and the previous
plan shifted in time (while it still covers the moment), else a level hold at the current yaw
with zero climb; :attr:`NmpcController.consecutive_failures` counts failed steps in a row for
the supervisor. A step slower than ``time_limit_ms`` is used but flagged ``limit_hit``; with more
than one iteration allowed, no further iteration starts past the limit.

Yaw: the problem does not wrap angles, so x0's yaw is taken within pi of psi_des and the plan
keeps that branch; the returned input's yaw is wrapped to [-pi, pi).

Timing uses :attr:`NmpcController.compute_clock`, ``time.perf_counter`` by default: it measures
compute, which is real even when a virtual clock drives the loop (the deadline is the setpoint's:
wall time, so a step preempted on a busy CPU stops iterating and returns its best iterate). Fast
mode with measured charges sets it to the thread's CPU time × ``[sim] cpu_scale``.

:func:`recording_solves` collects every step's inputs and result within a context (the closed-loop
benchmark uses it on a whole simulated flight).
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config
from uavdrop.control.nmpc_codegen import CodegenError, compiler_available
from uavdrop.control.nmpc_problem import OcpSpec, stage_parameters
from uavdrop.control.nmpc_rti import CompiledRti, InterpretedRti, RtiBackend
from uavdrop.model import dynamics
from uavdrop.model.dynamics import IYAW, NU, NX
from uavdrop.model.frames import wrap_pi
from uavdrop.state import TargetPrediction

Vec = NDArray[np.float64]

Backend = Literal["auto", "compiled", "interpreted"]

COLD_START_STEP = 0.7
"""step length of the cold-start iterations: full Gauss-Newton steps can cycle far from the
optimum (seen at N = 40 from a 2 m offset); damped ones converge there in ~10 iterations"""
CONVERGED_STEP = 1e-7
"""largest QP step component (m, m/s, rad, rad/s) below which further iterations stop"""


class NmpcStatus(StrEnum):
    """How the returned input was obtained."""

    OK = "ok"
    """the real-time iteration succeeded"""
    FALLBACK_SHIFT = "fallback_shift"
    """the step failed: the previous plan, shifted to now"""
    FALLBACK_HOLD = "fallback_hold"
    """the step failed and no usable plan was left: level, current yaw, zero climb"""


@dataclass(frozen=True)
class NmpcResult:
    """One control step's answer. Inputs ``[phi_ref, theta_ref, psi_ref, v_z,ref]`` [rad, m/s]."""

    u: Vec
    """first input (4,), yaw wrapped to [-pi, pi)"""
    x_plan: Vec
    """planned states (N+1, 17) at t_0 + k dt; NaN for a level hold"""
    u_plan: Vec
    """planned inputs (N, 4), held over each stage"""
    status: NmpcStatus
    """how ``u`` was obtained"""
    fallback: bool
    """``u`` is a fallback, not a fresh solution"""
    reason: str
    """why the step failed ("" when it did not)"""
    solve_ms: float
    """wall time of the step [ms]"""
    iterations: int
    """Gauss-Newton (QP) iterations taken"""
    qp_iterations: int
    """interior point iterations summed over them (0: no bound active, one Riccati pass)"""
    cost: float
    """objective at the last linearisation point [-]"""
    limit_hit: bool
    """``solve_ms`` exceeded ``[nmpc] time_limit_ms``"""
    consecutive_failures: int
    """failed steps in a row, this one included"""


@dataclass(frozen=True)
class SolveRecord:
    """One :meth:`NmpcController.solve` call: its inputs (copies) and its result."""

    stages: int
    x0: Vec
    p_T: Vec
    v_T: Vec
    u_prev: Vec | None
    result: NmpcResult


_RECORDS: contextvars.ContextVar[list[SolveRecord] | None] = contextvars.ContextVar(
    "uavdrop_nmpc_records", default=None
)


@contextlib.contextmanager
def recording_solves() -> Iterator[list[SolveRecord]]:
    """Within the block (and the asyncio loops it starts), every solve is appended to the list."""
    records: list[SolveRecord] = []
    token = _RECORDS.set(records)
    try:
        yield records
    finally:
        _RECORDS.reset(token)


def sample_prediction(
    prediction: TargetPrediction, t0: float, dt: float, stages: int
) -> tuple[Vec, Vec]:
    """Target position and velocity (N+1, 3) in I at ``t0 + k dt``, k = 0..N [m, m/s].

    Inside the prediction's span it interpolates; past its end it extrapolates with the last
    velocity (before its start it holds the first sample).
    """
    times = t0 + dt * np.arange(stages + 1)
    p = np.column_stack(
        [np.interp(times, prediction.times, prediction.p_T_I[:, i]) for i in range(3)]
    )
    v = np.column_stack(
        [np.interp(times, prediction.times, prediction.v_T_I[:, i]) for i in range(3)]
    )
    beyond = np.clip(times - prediction.times[-1], 0.0, None)
    p += beyond[:, None] * prediction.v_T_I[-1]
    return p, v


def shift_plan(x_plan: Vec, u_plan: Vec, stages: float) -> tuple[Vec, Vec]:
    """A plan moved ``stages`` (>= 0, fractional allowed) stages later, the end held.

    States are interpolated linearly between stages; inputs are piecewise constant, so each new
    stage takes the input in force at its start.
    """
    n = u_plan.shape[0]
    where = np.minimum(np.arange(n + 1) + stages, float(n))
    lower = np.minimum(np.floor(where + 1e-9).astype(int), n)
    frac = (where - lower)[:, None]
    upper = np.minimum(lower + 1, n)
    x_new: Vec = ((1.0 - frac) * x_plan[lower] + frac * x_plan[upper]).astype(np.float64)
    idx = np.minimum(lower[:n], n - 1)
    return x_new, u_plan[idx].copy()


class NmpcController:
    """Real-time NMPC of Eq. 15-16 for one horizon length, compiled C or CasADi's interpreter.

    ``backend="auto"`` compiles (or loads from the cache) when a C compiler exists and falls
    back to the interpreted functions otherwise; :attr:`backend_name` says which one runs.
    """

    def __init__(
        self, cfg: Config, *, stages: int | None = None, backend: Backend = "auto"
    ) -> None:
        self.spec = OcpSpec.from_config(cfg, stages)
        self.max_iterations = cfg.nmpc.max_iterations
        self.time_limit_ms = cfg.nmpc.time_limit_ms
        self.compute_clock: Callable[[], float] = time.perf_counter
        """the clock the time limit is judged on [s]"""
        self.cold_start_iterations = max(cfg.nmpc.cold_start_iterations, self.max_iterations)
        self._backend = _make_backend(self.spec, backend)
        self._lo, self._hi = self.spec.u_lower, self.spec.u_upper
        self._plan: tuple[Vec, Vec] | None = None
        self._plan_age = 0.0
        self._warm = False
        self._failures = 0

    @property
    def backend_name(self) -> str:
        """Which backend runs: "compiled" or "interpreted"."""
        return self._backend.name

    @property
    def stages(self) -> int:
        """N."""
        return self.spec.stages

    @property
    def dt_s(self) -> float:
        """Stage length [s]."""
        return self.spec.dt_s

    @property
    def consecutive_failures(self) -> int:
        """Failed steps in a row (0 after a good one): the supervisor's failsafe input."""
        return self._failures

    def stage_times(self, t0: float) -> Vec:
        """The stage times t0 + k dt, k = 0..N [s]."""
        times: Vec = t0 + self.spec.dt_s * np.arange(self.spec.stages + 1, dtype=np.float64)
        return times

    def predict_state(self, x: Vec, u_applied: Vec, dt: float) -> Vec:
        """The state dt [s] ahead under the input in force (see :func:`dynamics.predict_state`)."""
        return dynamics.predict_state(x, u_applied, dt, self.spec.model)

    def reset(self) -> None:
        """Forget the previous plan and the failure count (e.g. when tracking starts anew)."""
        self._plan = None
        self._plan_age = 0.0
        self._warm = False
        self._failures = 0

    def solve(
        self,
        x0: Vec,
        p_T: Vec,
        v_T: Vec,
        *,
        shift_s: float | None = None,
        u_prev: Vec | None = None,
    ) -> NmpcResult:
        """One control step from state x0 (17,) with target samples p_T, v_T ((N+1, 3), I).

        ``shift_s`` is the time since the previous call [s] (default dt): the previous plan is
        moved by that much to warm-start this one. ``u_prev`` (4,) is the input in force, from
        which ``[nmpc] r_rate`` weighs the first input's change (None: no such cost).
        """
        u_prev = None if u_prev is None else _checked(u_prev, (NU,), "u_prev").copy()
        result = self._solve(x0, p_T, v_T, shift_s, u_prev)
        records = _RECORDS.get()
        if records is not None:
            records.append(
                SolveRecord(
                    self.spec.stages,
                    np.array(x0, float),
                    np.array(p_T),
                    np.array(v_T),
                    u_prev,
                    result,
                )
            )
        return result

    def _solve(
        self, x0: Vec, p_T: Vec, v_T: Vec, shift_s: float | None, u_prev: Vec | None
    ) -> NmpcResult:
        start = self.compute_clock()
        n = self.spec.stages
        x0 = _checked(x0, (NX,), "x0")
        par = stage_parameters(
            self.spec, _checked(p_T, (n + 1, 3), "p_T"), _checked(v_T, (n + 1, 3), "v_T"), u_prev
        )
        shift = 1.0 if shift_s is None else shift_s / self.spec.dt_s
        if not math.isfinite(shift) or shift < 0.0:
            raise ValueError(f"shift_s = {shift_s!r}: must be a finite time >= 0 [s]")
        if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(par))):
            return self._fallback(
                x0, shift, "non_finite_input", start=start, iterations=0, qp_iter=0
            )
        x0 = x0.copy()
        x0[IYAW] = self.spec.yaw_near_des(float(x0[IYAW]))
        cap = self.max_iterations if self._warm else self.cold_start_iterations
        alpha = 1.0 if self._warm else COLD_START_STEP
        xbar, ubar = self._initial_guess(x0, shift)
        iterations = qp_iterations = 0
        cost = math.nan
        while iterations < cap:
            step = self._backend.iterate(xbar, ubar, par)
            iterations += 1
            qp_iterations += step.qp_iterations
            cost = step.cost
            if not step.ok:
                return self._fallback(
                    x0,
                    shift,
                    f"qp_{step.status}",
                    start=start,
                    iterations=iterations,
                    qp_iter=qp_iterations,
                )
            if not (np.all(np.isfinite(step.dx)) and np.all(np.isfinite(step.du))):
                return self._fallback(
                    x0,
                    shift,
                    "non_finite_step",
                    start=start,
                    iterations=iterations,
                    qp_iter=qp_iterations,
                )
            xbar += alpha * step.dx
            ubar = np.clip(ubar + alpha * step.du, self._lo, self._hi)
            converged = max(np.abs(step.dx).max(), np.abs(step.du).max()) < CONVERGED_STEP
            if converged or (self.compute_clock() - start) * 1e3 > self.time_limit_ms:
                break
        self._plan = (xbar, ubar)
        self._plan_age = 0.0
        self._warm = True
        self._failures = 0
        solve_ms = (self.compute_clock() - start) * 1e3
        return NmpcResult(
            u=_output(ubar[0]),
            x_plan=xbar.copy(),
            u_plan=ubar.copy(),
            status=NmpcStatus.OK,
            fallback=False,
            reason="",
            solve_ms=solve_ms,
            iterations=iterations,
            qp_iterations=qp_iterations,
            cost=cost,
            limit_hit=solve_ms > self.time_limit_ms,
            consecutive_failures=0,
        )

    def _initial_guess(self, x0: Vec, shift: float) -> tuple[Vec, Vec]:
        n = self.spec.stages
        if self._warm and self._plan is not None:
            xbar, ubar = shift_plan(*self._plan, shift)
        else:
            xbar = np.tile(x0, (n + 1, 1))
            ubar = np.tile(self.spec.u_level, (n, 1))
        xbar[0] = x0
        return xbar, ubar

    def _fallback(
        self, x0: Vec, shift: float, reason: str, *, start: float, iterations: int, qp_iter: int
    ) -> NmpcResult:
        n = self.spec.stages
        self._failures += 1
        self._warm = False
        if self._plan is not None and self._plan_age + shift < n:
            self._plan = shift_plan(*self._plan, shift)
            self._plan_age += shift
            x_plan, u_plan = self._plan
            status = NmpcStatus.FALLBACK_SHIFT
        else:
            self._plan = None
            yaw = float(x0[IYAW]) if math.isfinite(float(x0[IYAW])) else self.spec.psi_des_rad
            u_plan = np.tile([0.0, 0.0, yaw, 0.0], (n, 1))
            x_plan = np.full((n + 1, NX), np.nan)
            status = NmpcStatus.FALLBACK_HOLD
        solve_ms = (self.compute_clock() - start) * 1e3
        return NmpcResult(
            u=_output(u_plan[0]),
            x_plan=x_plan.copy(),
            u_plan=u_plan.copy(),
            status=status,
            fallback=True,
            reason=reason,
            solve_ms=solve_ms,
            iterations=iterations,
            qp_iterations=qp_iter,
            cost=math.nan,
            limit_hit=solve_ms > self.time_limit_ms,
            consecutive_failures=self._failures,
        )


def _make_backend(spec: OcpSpec, backend: Backend) -> RtiBackend:
    if backend == "interpreted" or (backend == "auto" and not compiler_available()):
        return InterpretedRti(spec)
    try:
        return CompiledRti(spec)
    except CodegenError:
        if backend == "compiled":
            raise
        return InterpretedRti(spec)


def _checked(a: Vec, shape: tuple[int, ...], name: str) -> Vec:
    arr = np.asarray(a, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name}: shape {arr.shape}, expected {shape} (stages N+1 = rows)")
    return arr


def _output(u: Vec) -> Vec:
    out = np.array(u, dtype=float)
    out[2] = wrap_pi(float(out[2]))
    return out
