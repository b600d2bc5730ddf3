"""Target-motion prediction by constrained Bezier regression (Section V-B, Eq. 11-14).

The newest N target positions (x, y in the ENU inertial frame I [m]) are fitted by a Bezier
curve of order n per axis over tau in [0, 1], mapped from t in [t_1, t_p] by Eq. 12 with
t_p = t_N + horizon. The control points minimise the weighted squared distance of Eq. 13 with
the recency weights w_i = tanh(s / (t_N - t_i)) (Fast-Tracker, s = 1.2 s; the newest sample has
w = 1 plus an extra pin weight), divided by sum w_i so that the regulariser weights do not depend
on N, plus two optional regularisers over [t_1, t_p]: lambda_a * integral |B''(t)|^2 dt
(acceleration) and lambda_j * integral |B'''(t)|^2 dt (jerk: a constant-acceleration prior for
the extrapolation, which the acceleration term alone flattens). They are subject to the bounds of
Eq. 14 on the control points' first and second differences, which bound the curve's velocity and
acceleration everywhere on [t_1, t_p] since a Bezier curve lies in the hull of its control points.

The unconstrained weighted least-squares minimiser is tried first: when it satisfies Eq. 14 it
is the QP's optimum (the problem is convex and no bound is active) and the solver is skipped —
about four calls in five on the manoeuvring benchmark. Otherwise the QP is solved by one
clarabel solver built once: the constraint matrix is a fixed difference
operator (t_p - t_1 only scales the bounds b), the Hessian's upper-triangle pattern is fixed, and
each call fills P's non-zeros, q and b in place and calls ``update``. Control points are solved
relative to the newest sample, for conditioning. When the window holds fewer than n + 1 samples,
or the solver does not converge or returns non-finite values, the prediction falls back to
constant velocity (:func:`~uavdrop.prediction.window.predict_const_velocity`) and
:attr:`BezierPredictor.last_reason` says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from math import comb

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from uavdrop.config import BezierConfig
from uavdrop.prediction.window import TargetWindow, predict_const_velocity
from uavdrop.state import TargetPrediction

Vec = NDArray[np.float64]

_ACCEPTED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
_TIME_TOL_S = 1e-9
# Relative slack on Eq. 14 for the unconstrained minimiser: data exactly at a bound (rounding
# either side) is accepted rather than handed to the interior-point solver, which stops short
# of a bound whose multiplier is zero.
_BOUND_SLACK = 1e-9


@cache
def _power_basis(order: int) -> tuple[NDArray[np.int_], Vec, Vec]:
    """Exponents k, the matrix C with b_{i,n}(tau) = sum_k tau^k C[k, i], and d/dtau on powers.

    Evaluating tau^k once and multiplying by a constant matrix is much cheaper in NumPy than
    forming each Bernstein polynomial; for n <= 12 on [0, 1] it loses no useful precision.
    """
    n = order
    to_bernstein = np.zeros((n + 1, n + 1))
    for i in range(n + 1):
        for k in range(i, n + 1):
            to_bernstein[k, i] = comb(n, i) * comb(n - i, k - i) * (-1) ** (k - i)
    derivative = np.diag(np.arange(1.0, n + 1), k=1)
    return np.arange(n + 1), to_bernstein, derivative


def bernstein(tau: ArrayLike, order: int) -> Vec:
    """Bernstein basis b_{i,n}(tau), i = 0..n, at each tau: shape (len(tau), n + 1) [-]."""
    k, to_bernstein, _ = _power_basis(order)
    column = np.asarray(tau, dtype=np.float64).reshape(-1, 1)
    result: Vec = (column**k) @ to_bernstein
    return result


def _difference(order: int, degree: int) -> Vec:
    """The ``degree``-th forward-difference operator on n + 1 control points, dense."""
    d = np.eye(order + 1)
    for _ in range(degree):
        d = d[1:] - d[:-1]
    return d


def _smoothness_gram(order: int, degree: int) -> Vec:
    """S with integral_0^1 |d^m B / dtau^m|^2 dtau = c^T S c per axis, m = ``degree``.

    The m-th derivative is a Bezier curve of order n - m on the m-th differences of the
    control points, scaled by n! / (n - m)!; Bernstein polynomials of order k have the Gram
    matrix C(k, i) C(k, j) / ((2k + 1) C(2k, i + j)). Zero when m > n. Over t the integral is
    S / (t_p - t_1)^(2m - 1).
    """
    n, m = order, degree
    if m > n:
        return np.zeros((n + 1, n + 1))
    k = n - m
    gram = np.array(
        [[comb(k, i) * comb(k, j) / comb(2 * k, i + j) for j in range(k + 1)] for i in range(k + 1)]
    ) / (2 * k + 1)
    d = _difference(n, m)
    result: Vec = (math.perm(n, m) ** 2) * d.T @ gram @ d
    return result


@dataclass(frozen=True)
class BezierCurve:
    """A fitted curve B(tau) in the x-y plane of I, tau = (t - t_1) / (t_p - t_1) (Eq. 11-12)."""

    t_1: float
    """time of the oldest sample, tau = 0 [s]"""
    t_p: float
    """end of the prediction horizon, tau = 1 [s]"""
    control_points: Vec
    """control points c_0..c_n, x and y in I, shape (n + 1, 2) [m]"""

    @property
    def order(self) -> int:
        """Curve order n [-]."""
        return int(self.control_points.shape[0]) - 1

    @property
    def duration_s(self) -> float:
        """t_p - t_1 [s]."""
        return self.t_p - self.t_1

    def _tau(self, times: ArrayLike) -> Vec:
        return (np.asarray(times, dtype=np.float64).reshape(-1) - self.t_1) / self.duration_s

    def position(self, times: ArrayLike) -> Vec:
        """x, y at absolute ``times`` [s], shape (K, 2) [m]."""
        return self.evaluate(times)[0]

    def velocity(self, times: ArrayLike) -> Vec:
        """dx/dt, dy/dt at ``times``, shape (K, 2) [m/s]."""
        return self.evaluate(times)[1]

    def evaluate(self, times: ArrayLike) -> tuple[Vec, Vec]:
        """Position [m] and velocity [m/s] at ``times`` [s], each shape (K, 2)."""
        k, to_bernstein, derivative = _power_basis(self.order)
        powers = self._tau(times)[:, None] ** k
        coefficients = to_bernstein @ self.control_points
        position: Vec = powers @ coefficients
        velocity: Vec = powers @ (derivative @ coefficients) / self.duration_s
        return position, velocity

    def acceleration(self, times: ArrayLike) -> Vec:
        """d2x/dt2, d2y/dt2 at ``times``, shape (K, 2) [m/s^2]."""
        return bernstein(self._tau(times), self.order - 2) @ self.control_accelerations()

    def control_velocities(self) -> Vec:
        """n (c_i - c_{i-1}) / (t_p - t_1), i = 1..n: the quantities Eq. 14 bounds, (n, 2) [m/s]."""
        return self.order * np.diff(self.control_points, axis=0) / self.duration_s

    def control_accelerations(self) -> Vec:
        """n (n-1) (c_i - 2 c_{i-1} + c_{i-2}) / (t_p - t_1)^2, (n - 1, 2) [m/s^2] (Eq. 14)."""
        n = self.order
        return n * (n - 1) * np.diff(self.control_points, n=2, axis=0) / self.duration_s**2


class BezierPredictor:
    """Predicts the target's position and velocity over [t_N, t_p] from its newest positions.

    ``cfg`` sets the window N, the order n, the horizon t_p - t_N, the bounds u_max and a_max
    and the weights; ``height_m`` is the target's known height h, the z of every prediction.
    Feed it with :meth:`add`, ask with :meth:`predict`. Not thread-safe (one solver inside).
    """

    def __init__(self, cfg: BezierConfig, height_m: float) -> None:
        if cfg.window < cfg.order + 1:
            raise ValueError(
                f"[bezier] window = {cfg.window} is shorter than order + 1 = {cfg.order + 1}: "
                "the regression would be under-determined; raise window or lower order"
            )
        self._cfg = cfg
        self._height_m = height_m
        self._window = TargetWindow(cfg.window)
        self._last_curve: BezierCurve | None = None
        self._last_reason = ""
        n = cfg.order
        self._accel_gram = _smoothness_gram(n, 2)
        self._jerk_gram = _smoothness_gram(n, 3)
        # Upper triangle of one axis block in CSC order (column by column); P = diag(G, G).
        rows = [i for j in range(n + 1) for i in range(j + 1)]
        cols = [j for j in range(n + 1) for _ in range(j + 1)]
        self._tri = (np.array(rows), np.array(cols))
        nz_block = len(rows)
        indptr_block = np.cumsum([0, *range(1, n + 2)])
        indptr = np.concatenate((indptr_block, indptr_block[-1] + indptr_block[1:]))
        indices = np.concatenate((self._tri[0], self._tri[0] + n + 1))
        self._p_nz = np.zeros(2 * nz_block)
        self._nz_block = nz_block
        # Eq. 14 per axis as rows +D1, -D1, +D2, -D2 (times T and T^2 moved into b); the QP
        # stacks the x block over the y block: A c + s = b, s >= 0.
        d1, d2 = _difference(n, 1), _difference(n, 2)
        self._block = np.vstack((d1, -d1, d2, -d2))
        a_dense = np.kron(np.eye(2), self._block)
        self._b = np.zeros(a_dense.shape[0])
        self._q = np.zeros(2 * (n + 1))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        settings.max_iter = cfg.max_iterations
        # Measured on this problem: iterative refinement nearly doubles the solve time for no
        # gain; threads only cost on 12 variables; tolerances of 1e-7 keep the predicted
        # positions within a few mm of the exact optimum (1e-8: 0.2 mm, about 30 % slower).
        settings.iterative_refinement_enable = False
        settings.max_threads = 1
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-7
        p_init = sp.csc_matrix(
            (np.ones(2 * nz_block), indices, indptr), shape=(2 * (n + 1), 2 * (n + 1))
        )
        self._solver = clarabel.DefaultSolver(
            p_init,
            self._q,
            sp.csc_matrix(a_dense),
            np.ones(a_dense.shape[0]),
            [clarabel.NonnegativeConeT(a_dense.shape[0])],
            settings,
        )

    @property
    def window(self) -> TargetWindow:
        """The samples the next prediction will use."""
        return self._window

    @property
    def last_curve(self) -> BezierCurve | None:
        """The curve behind the last prediction; None when it fell back to constant velocity."""
        return self._last_curve

    @property
    def last_reason(self) -> str:
        """Why the last prediction fell back to constant velocity; empty when it did not."""
        return self._last_reason

    def add(self, t: float, p_T_I: ArrayLike) -> bool:
        """Add the target position ``p_T_I`` in I [m] measured at ``t`` [s] (see TargetWindow.add).

        Returns False for a dropped sample: non-finite, or not newer than the newest held.
        """
        return self._window.add(t, p_T_I)

    def shift(self, offset_I: ArrayLike) -> None:
        """Move the window's samples by ``offset_I`` (its horizontal part) [m], as when the
        vehicle's position estimate jumped; the last curve, in the old frame, is dropped."""
        self._window.shift(offset_I)
        self._last_curve = None

    def reset(self) -> None:
        """Forget the window (e.g. when the target is lost and re-acquired elsewhere)."""
        self._window.clear()
        self._last_curve = None
        self._last_reason = ""

    def predict(self, times: ArrayLike) -> TargetPrediction:
        """p_T(t) and v_T(t) in I at absolute ``times`` [s] within [t_N, t_N + horizon_s].

        Positions have z = h and vertical velocity 0. Method "bezier", or "const_vel" with
        :attr:`last_reason` set when it fell back. Raises ValueError for an empty window or for
        times that are not finite or lie outside the horizon.
        """
        cfg = self._cfg
        if len(self._window) == 0:
            raise ValueError("BezierPredictor.predict: no target samples yet; call add() first")
        grid = np.asarray(times, dtype=np.float64).reshape(-1)
        t_n = self._window.newest_t
        t_p = t_n + cfg.horizon_s
        if grid.size == 0:
            raise ValueError("BezierPredictor.predict: times is empty; pass at least one time")
        first, last = float(grid.min()), float(grid.max())  # NaN propagates into both
        if not (t_n - _TIME_TOL_S <= first and last <= t_p + _TIME_TOL_S):
            raise ValueError(
                f"BezierPredictor.predict: times must be finite and within [t_N, t_p] = "
                f"[{t_n:.6f}, {t_p:.6f}] s; got [{first:.6f}, {last:.6f}]"
            )
        curve, reason = self._fit(t_p)
        self._last_curve = curve
        self._last_reason = reason
        if curve is None:
            return predict_const_velocity(
                self._window,
                grid,
                height_m=self._height_m,
                samples=cfg.const_vel_samples,
                v_max_mps=cfg.v_max_mps,
            )
        p = np.empty((grid.shape[0], 3))
        v = np.zeros((grid.shape[0], 3))
        p[:, :2], v[:, :2] = curve.evaluate(grid)
        p[:, 2] = self._height_m
        return TargetPrediction(t=t_n, times=grid, p_T_I=p, v_T_I=v, method="bezier")

    def _fit(self, t_p: float) -> tuple[BezierCurve | None, str]:
        """Solve Eq. 13-14 for the window; (None, reason) when the curve cannot be trusted."""
        cfg = self._cfg
        n = cfg.order
        count = len(self._window)
        if count < n + 1:
            return None, f"window holds {count} samples, the fit needs order + 1 = {n + 1}"
        t = self._window.times
        xy = self._window.xy
        t_1, t_n = float(t[0]), float(t[-1])
        duration = t_p - t_1
        w = np.empty(count)
        w[:-1] = np.tanh(cfg.recency_s / (t_n - t[:-1]))
        w[-1] = 1.0 + cfg.pin_weight
        basis = bernstein((t - t_1) / duration, n)
        weighted = basis.T * (w / w.sum())
        gram = weighted @ basis
        if cfg.accel_weight_s3 > 0.0:
            gram += (cfg.accel_weight_s3 / duration**3) * self._accel_gram
        if cfg.jerk_weight_s5 > 0.0:
            gram += (cfg.jerk_weight_s5 / duration**5) * self._jerk_gram
        origin = xy[-1]
        rhs = weighted @ (xy - origin)
        rows = self._block.shape[0]
        b_axis = self._b[:rows]
        b_axis[: 2 * n] = cfg.v_max_mps * duration / n
        b_axis[2 * n :] = cfg.a_max_mps2 * duration**2 / (n * (n - 1))
        try:
            unconstrained = np.linalg.solve(gram, rhs)
        except np.linalg.LinAlgError:
            unconstrained = None
        if unconstrained is not None and np.all(
            self._block @ unconstrained <= b_axis[:, None] * (1 + _BOUND_SLACK)
        ):
            return BezierCurve(t_1=t_1, t_p=t_p, control_points=unconstrained + origin), ""
        self._b[rows:] = b_axis
        nz = gram[self._tri]
        self._p_nz[: self._nz_block] = nz
        self._p_nz[self._nz_block :] = nz
        self._q[: n + 1] = -rhs[:, 0]
        self._q[n + 1 :] = -rhs[:, 1]
        try:
            self._solver.update(P=self._p_nz, q=self._q, b=self._b)
            solution = self._solver.solve()
        except Exception as exc:  # the solver's failures must not take the prediction task down
            return None, f"clarabel raised {type(exc).__name__}: {exc}"
        if solution.status not in _ACCEPTED:
            return None, f"clarabel status {solution.status}"
        x = np.asarray(solution.x)
        if not np.all(np.isfinite(x)):
            return None, "clarabel returned non-finite control points"
        control = x.reshape(2, n + 1).T + origin
        return BezierCurve(t_1=t_1, t_p=t_p, control_points=control), ""
