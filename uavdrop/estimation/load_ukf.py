"""Load-state Unscented Kalman Filter of Section IV-B (Eq. 9-10), frame I (ENU).

State x_L = [n_I, n_dot_I, d_I] (9): the cable unit vector from the vehicle to the load [-], its
rate [1/s], and the load's specific force other than gravity and the cable, d = D / m_L [m/s^2]
(air drag: the wind the load feels). Inputs, held constant (zero-order hold) from their stamp to
the next input: the load-cell tension |T| [N] and the vehicle's acceleration v_dot_I, gravity
removed [m/s^2]. Measurement (Eq. 10): the camera's n_I [-], stamped with the frame's capture
time.

Process model. The load's m_L (v_dot + l n_ddot) = -m_L g e3 - |T| n + m_L d gives, with the
inputs and d held, n_ddot = -w^2 n + c with w^2 = |T| / (m_L l) and c = (d - g e3 - v_dot) / l:
Eq. 9 plus the drag, a linear, constant-coefficient ODE. Each prediction step uses its exact
solution (no integration error at any step length), applied to all sigma points in one NumPy
expression; the white noise w of Eq. 9 enters as a continuous white acceleration on n_ddot of
spectral density ``process_psd``, discretised per step, and d is a random walk of spectral
density ``drag_psd``. d is what the release needs (:mod:`uavdrop.control.release`): the load
keeps feeling it as it falls. Its horizontal part shows as the mean offset of the cable from
where the tension and the vehicle's acceleration would hold it; the radial part also takes up a
load-cell scale error and is not used. A slack cable's tension (a noisy load
cell can read below zero) is taken as zero: a cable cannot push.

Unit norm, softly: normalise only the output. Renormalising n inside the filter makes the
covariance singular along the radial direction, and was measured to diverge on this problem.
The state is left free instead; it stays on the sphere to within the camera's noise because
the camera's n_I is itself a unit vector, so every update measures |n| = 1 with std
``meas_std`` and keeps the covariance full rank. Pseudo-measurements |n| = 1 and n . n_dot = 0
fused with each frame were tried as well and changed the test flights' RMS errors by less than
0.02 deg and 0.1 deg/s (a 2 s dropout with a 0.2 N tension bias included), so they were left
out. The output alone is mapped exactly onto the surface: n = x_n / |x_n| and
n_dot = (I - n n^T) x_ndot / |x_n| (the derivative of that normalisation), so the reported n is
unit and n . n_dot = 0 to rounding. The load angles and their rates follow by Eq. 2-3
(:func:`frames.load_angles`, :func:`frames.load_angle_rates`).

Late measurements. Camera frames arrive 30-60 ms after capture while tension and acceleration
arrive on time. The filter keeps the inputs and measurements of the last ``history_s`` seconds
with the filter state after each; a measurement stamped in the past is inserted at its stamp,
the filter rewinds to the state just before it and replays the later events (bounded by the
history span). Older measurements are dropped and counted. Between events, and through camera
dropouts, the filter predicts on the held inputs; across a silence longer than ``max_gap_s``
(no input and no frame) it refuses to, and waits for the next frame to restart.

Faults. Non-finite inputs and non-finite or far-from-unit measurements are rejected and counted
(:attr:`LoadUKF.counters`, a warning on the 1st, 2nd, 4th, ... occurrence). A covariance that
is non-finite, not positive definite or wider than ``max_n_std`` marks the filter unhealthy: it
then gives no estimate, and the next frame re-initialises it.

Implementation. filterpy's ``UnscentedKalmanFilter`` calls fx and hx once per sigma point from
Python and its sigma points loop over the state; a subclass here runs predict and update on all
13 sigma points in single NumPy expressions (fx, hx, the cross covariance), with filterpy's
Merwe weights (alpha = 1, beta = 2, kappa = 0: non-negative mean weights, which suit a nearly
linear model), filterpy's ``unscented_transform`` and the same sigma points, drawn from a
LAPACK Cholesky factor.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import structlog
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform
from numpy.typing import ArrayLike, NDArray
from scipy import constants
from scipy.linalg.lapack import dpotrf

from uavdrop.config import LoadConfig, UkfConfig
from uavdrop.model import frames
from uavdrop.state import LoadEstimate

Vec = NDArray[np.float64]

_log = structlog.get_logger(__name__)

_G_MPS2 = constants.g
_E3 = np.array([0.0, 0.0, 1.0])
NX_UKF = 9
"""filter state: n_I (3), n_dot_I (3), d_I (3)"""
_I3 = np.eye(3)
_Z3 = np.zeros((3, 3))
# Q over a step h (state order n, n_dot, d) is [psd h^3/3, psd h^2/2, psd h, drag_psd h] @
# _Q_BASIS: the discretised white acceleration noise on n_ddot, blocks [[h^3/3 I, h^2/2 I],
# [h^2/2 I, h I]], and d's random walk.
_Q_BASIS = np.stack(
    [
        np.block([[_I3, _Z3, _Z3], [_Z3, _Z3, _Z3], [_Z3, _Z3, _Z3]]),
        np.block([[_Z3, _I3, _Z3], [_I3, _Z3, _Z3], [_Z3, _Z3, _Z3]]),
        np.block([[_Z3, _Z3, _Z3], [_Z3, _I3, _Z3], [_Z3, _Z3, _Z3]]),
        np.block([[_Z3, _Z3, _Z3], [_Z3, _Z3, _Z3], [_Z3, _Z3, _I3]]),
    ]
).reshape(4, NX_UKF * NX_UKF)
# F = [cos(wh), sin(wh)/w, -w sin(wh), (1 - cos(wh))/(w^2 l), sin(wh)/(w l), 1] @ _F_BASIS:
# blocks [[cos I, sin/w I, vers/(w^2 l) I], [-w sin I, cos I, sin/(w l) I], [0, 0, I]].
_F_BASIS = np.stack(
    [
        np.block([[_I3, _Z3, _Z3], [_Z3, _I3, _Z3], [_Z3, _Z3, _Z3]]),
        np.block([[_Z3, _I3, _Z3], [_Z3, _Z3, _Z3], [_Z3, _Z3, _Z3]]),
        np.block([[_Z3, _Z3, _Z3], [_I3, _Z3, _Z3], [_Z3, _Z3, _Z3]]),
        np.block([[_Z3, _Z3, _I3], [_Z3, _Z3, _Z3], [_Z3, _Z3, _Z3]]),
        np.block([[_Z3, _Z3, _Z3], [_Z3, _Z3, _I3], [_Z3, _Z3, _Z3]]),
        np.block([[_Z3, _Z3, _Z3], [_Z3, _Z3, _Z3], [_Z3, _Z3, _I3]]),
    ]
).reshape(6, NX_UKF * NX_UKF)
# Below this w*h the closed-form coefficients use their Taylor series (no 0/0).
_SMALL_PHASE = 1e-3
# A measured n_I this far from unit norm is not a cable direction: rejected as a fault.
_MEAS_NORM_TOL = 0.2


@dataclass(frozen=True)
class _Input:
    t: float
    tension_n: float
    a_I: Vec


@dataclass(frozen=True)
class _Measurement:
    t: float
    n_I: Vec


_Event = _Input | _Measurement


class _Snapshot(NamedTuple):
    """The filter at time ``t``: mean, covariance and the inputs in effect from ``t`` on."""

    t: float
    x: Vec
    P: Vec
    tension_n: float
    a_I: Vec
    t_meas: float
    """stamp of the newest measurement (or reset) behind this state [s]"""
    healthy: bool


@dataclass(frozen=True)
class LoadUkfCounters:
    """What the filter refused or repaired since it was built."""

    rejected_inputs: int
    """add_input calls with a non-finite time, tension or acceleration (ignored)"""
    rejected_measurements: int
    """add_measurement calls with a non-finite or far-from-unit n_I (ignored)"""
    dropped_late: int
    """events stamped before the history span (ignored)"""
    reinitialised: int
    """times an unhealthy filter restarted from a measurement"""


def _transition_terms(
    dt: float, tension_n: float, a_I: Vec, mass_kg: float, length_m: float
) -> tuple[Vec, Vec]:
    """F, b with x(t + dt) = F x(t) + b: Eq. 9 with the drag solved exactly, inputs held.

    With w^2 = |T| / (m_L l) and c = (d - g e3 - v_dot) / l, n_ddot = -w^2 n + c gives
    n(dt) = cos(w dt) n + sin(w dt)/w n_dot + (1 - cos(w dt))/w^2 c and its derivative; the
    d part of c goes into F, the rest into b."""
    w2 = max(tension_n, 0.0) / (mass_kg * length_m)
    c = -(_G_MPS2 * _E3 + a_I) / length_m
    phase = math.sqrt(w2) * dt
    if phase < _SMALL_PHASE:
        cos_wt = 1.0 - 0.5 * phase * phase
        sin_w = dt * (1.0 - phase * phase / 6.0)  # sin(w dt) / w
        vers_w2 = dt * dt * (0.5 - phase * phase / 24.0)  # (1 - cos(w dt)) / w^2
    else:
        w = math.sqrt(w2)
        cos_wt = math.cos(phase)
        sin_w = math.sin(phase) / w
        vers_w2 = (1.0 - cos_wt) / w2
    coefficients = [cos_wt, sin_w, -w2 * sin_w, vers_w2 / length_m, sin_w / length_m, 1.0]
    F = (np.array(coefficients) @ _F_BASIS).reshape(NX_UKF, NX_UKF)
    b = np.concatenate((vers_w2 * c, sin_w * c, np.zeros(3)))
    return F, b


def _transition(sigmas: Vec, dt: float, *, F: Vec, b: Vec) -> Vec:
    """The process model fx for sigma points of shape (k, 9); ``dt`` is folded into F, b."""
    out: Vec = sigmas @ F.T + b
    return out


def _measure(sigmas: Vec) -> Vec:
    """The measurement model hx of Eq. 10, y = n_I, for sigma points of shape (k, 9)."""
    out: Vec = sigmas[:, :3]
    return out


class _MerwePoints(MerweScaledSigmaPoints):  # type: ignore[misc]
    """filterpy's scaled sigma points and weights (Van der Merwe), drawn in one expression."""

    def sigma_points(self, x: Vec, P: Vec) -> Vec:
        scale = self.alpha**2 * (self.n + self.kappa)  # lambda + n, as filterpy has it
        # filterpy's upper factor U (U^T U = scale P); row k of U is its U[k]. LAPACK directly:
        # numpy's cholesky costs 3x more in call overhead on a 9x9.
        U, info = dpotrf(scale * P, lower=0, clean=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"covariance not positive definite (dpotrf info {info})")
        sigmas = np.empty((2 * self.n + 1, self.n))
        sigmas[0] = x
        sigmas[1 : self.n + 1] = x + U
        sigmas[self.n + 1 :] = x - U
        return sigmas


class _BatchedUKF(UnscentedKalmanFilter):  # type: ignore[misc]
    """filterpy's UKF whose predict and update pass all sigma points (shape (k, dim)) to fx
    and hx in one call and form the cross covariance in one product.

    The filter's state lives in the caller's snapshots: load it with :meth:`set_state`; each
    step draws its sigma points from the current (x, P) (filterpy redraws after predict too).
    """

    x: Vec
    P: Vec
    Q: Vec

    def __init__(self, points: _MerwePoints) -> None:
        super().__init__(dim_x=NX_UKF, dim_z=3, dt=0.0, hx=_measure, fx=_transition, points=points)

    def set_state(self, x: Vec, P: Vec) -> None:
        self.x, self.P = x, P

    def predict(self, dt: float, **fx_args: Any) -> None:
        sigmas_f = self.fx(self.points_fn.sigma_points(self.x, self.P), dt, **fx_args)
        self.x, self.P = unscented_transform(sigmas_f, self.Wm, self.Wc, self.Q)

    def update(self, z: Vec, R: Vec) -> None:
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        sigmas_h = self.hx(sigmas)
        zp, S = unscented_transform(sigmas_h, self.Wm, self.Wc, R)
        Pxz = ((sigmas - self.x) * self.Wc[:, None]).T @ (sigmas_h - zp)
        K = np.linalg.solve(S, Pxz.T).T
        self.x = self.x + K @ (z - zp)
        P = self.P - K @ S @ K.T
        self.P = 0.5 * (P + P.T)


class LoadUKF:
    """Estimates the load's state from camera n_I, load-cell tension and vehicle acceleration.

    Times are monotonic seconds on the event loop's clock, passed in by the caller. Feed inputs
    with :meth:`add_input` as they arrive, camera measurements with :meth:`add_measurement`
    stamped with their capture time (late and out-of-order arrivals are placed by their stamp),
    and read :meth:`estimate`. The first measurement (or :meth:`reset`) initialises the filter.
    """

    def __init__(self, load: LoadConfig, ukf: UkfConfig) -> None:
        self._mass_kg = load.mass_kg
        self._length_m = load.cable_length_m
        self._cfg = ukf
        self._ukf = _BatchedUKF(_MerwePoints(NX_UKF, alpha=1.0, beta=2.0, kappa=0.0))
        self._R = ukf.meas_std**2 * np.eye(3)
        self._P0 = np.diag(
            [ukf.init_n_std**2] * 3
            + [ukf.init_ndot_std_ps**2] * 3
            + [ukf.init_drag_std_mps2**2] * 3
        )
        # A hanging load at rest until the first input says otherwise.
        self._latest_input = _Input(-math.inf, self._mass_kg * _G_MPS2, np.zeros(3))
        self._base: _Snapshot | None = None
        self._times: list[float] = []
        self._events: list[_Event] = []
        self._after: list[_Snapshot] = []
        self._rejected_inputs = 0
        self._rejected_measurements = 0
        self._dropped_late = 0
        self._reinitialised = 0

    # -- public ------------------------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        """Whether a measurement or :meth:`reset` has given the filter a state."""
        return self._base is not None

    @property
    def healthy(self) -> bool:
        """False before initialisation, while the covariance is non-finite, not positive
        definite or wider than ``max_n_std``, and after a silence (no input or frame) longer than
        ``max_gap_s``; the next measurement then re-initialises the filter."""
        head = self._head()
        return head is not None and head.healthy

    @property
    def counters(self) -> LoadUkfCounters:
        """Rejected, dropped and repaired events so far."""
        return LoadUkfCounters(
            rejected_inputs=self._rejected_inputs,
            rejected_measurements=self._rejected_measurements,
            dropped_late=self._dropped_late,
            reinitialised=self._reinitialised,
        )

    def add_input(self, t: float, tension_n: float, a_I: ArrayLike) -> None:
        """Load-cell tension |T| [N] and vehicle acceleration a_I in I, gravity removed [m/s^2],
        valid from ``t`` [s] on. Non-finite values are rejected with a counted warning."""
        a = _vector3(a_I, "a_I")
        if not (math.isfinite(t) and math.isfinite(tension_n) and bool(np.isfinite(a).all())):
            self._rejected_inputs += 1
            _warn_counted(
                "load_ukf.input_rejected", self._rejected_inputs, t=t, tension_n=tension_n
            )
            return
        event = _Input(float(t), float(tension_n), a)
        if event.t >= self._latest_input.t:
            self._latest_input = event
        self._add_event(event)

    def add_measurement(self, t: float, n_I: ArrayLike) -> None:
        """A camera measurement of the cable unit vector n_I in I [-], captured at ``t`` [s].
        Non-finite or far-from-unit vectors are rejected with a counted warning."""
        n = _vector3(n_I, "n_I")
        norm = float(np.linalg.norm(n))
        if not (math.isfinite(t) and math.isfinite(norm) and abs(norm - 1.0) <= _MEAS_NORM_TOL):
            self._rejected_measurements += 1
            _warn_counted(
                "load_ukf.measurement_rejected", self._rejected_measurements, t=t, norm=norm
            )
            return
        event = _Measurement(float(t), n / norm)
        if self._base is None:
            self._start(event.t, event.n_I, np.zeros(3), event.t)
            return
        self._add_event(event)

    def reset(self, n_I: ArrayLike, t: float, ndot_I: ArrayLike | None = None) -> None:
        """Restart from n_I [-] (normalised here) and ndot_I [1/s] (default zero) at ``t`` [s]
        with the initial covariance; later events in the history are replayed on top."""
        n = _vector3(n_I, "n_I")
        norm = float(np.linalg.norm(n))
        if not (math.isfinite(norm) and norm > 0.0 and math.isfinite(t)):
            raise ValueError(f"reset: n_I = {n} at t = {t} must be a finite non-zero vector")
        nd = np.zeros(3) if ndot_I is None else _vector3(ndot_I, "ndot_I")
        if not np.isfinite(nd).all():
            raise ValueError(f"reset: ndot_I = {nd} must be finite")
        self._start(float(t), n / norm, nd, float(t))

    def estimate(self, t: float) -> LoadEstimate | None:
        """The load state predicted to ``t`` [s]; ``LoadEstimate.t`` is the stamp of the newest
        measurement behind it. None before initialisation, while unhealthy, for a ``t`` more
        than ``max_gap_s`` after the newest input or frame, or before the history span."""
        if self._base is None:
            return None
        i = bisect.bisect_right(self._times, t)
        if i == 0 and t < self._base.t:
            return None
        snap = self._base if i == 0 else self._after[i - 1]
        snap = self._predict(snap, t)
        if not snap.healthy:
            return None
        r = float(np.linalg.norm(snap.x[:3]))
        n = snap.x[:3] / r
        ndot = (snap.x[3:6] - n * float(n @ snap.x[3:6])) / r
        phi, theta = frames.load_angles(n)
        rates = frames.load_angle_rates(phi, theta, ndot)
        return LoadEstimate(
            t=snap.t_meas,
            n_I=n,
            ndot_I=ndot,
            eta_L=(phi, theta),
            etadot_L=rates,
            tension_n=snap.tension_n,
            d_I=snap.x[6:9].copy(),
            d_std_mps2=math.sqrt(max(0.0, float(snap.P[6, 6] + snap.P[7, 7]) / 2.0)),
        )

    # -- history -----------------------------------------------------------------------------

    def _head(self) -> _Snapshot | None:
        return self._after[-1] if self._after else self._base

    def _add_event(self, event: _Event) -> None:
        """Insert ``event`` at its stamp and replay what follows it (nothing, if it is newest)."""
        if self._base is None:
            return  # inputs before initialisation only set _latest_input
        if event.t < self._base.t:
            self._dropped_late += 1
            _warn_counted("load_ukf.dropped_late", self._dropped_late, t=event.t)
            return
        i = bisect.bisect_right(self._times, event.t)
        self._times.insert(i, event.t)
        self._events.insert(i, event)
        del self._after[i:]
        self._replay(i, new=event)
        self._trim()

    def _replay(self, start: int, new: _Event | None = None) -> None:
        """Re-apply the events from index ``start`` on; ``new`` is the one applied first."""
        snap = self._base if start == 0 else self._after[start - 1]
        assert snap is not None
        for event in self._events[start:]:
            snap = self._apply(snap, event, first_time=event is new)
            self._after.append(snap)

    def _trim(self) -> None:
        oldest = self._times[-1] - self._cfg.history_s
        k = bisect.bisect_left(self._times, oldest)
        if k > 0:
            self._base = self._after[k - 1]
            del self._times[:k], self._events[:k], self._after[:k]

    def _start(self, t: float, n: Vec, ndot: Vec, t_meas: float) -> None:
        """Set the state at ``t`` and replay the history's later events on it."""
        inp = self._latest_input
        self._base = _Snapshot(
            t=t,
            x=np.concatenate([n, ndot, np.zeros(3)]),
            P=self._P0.copy(),
            tension_n=inp.tension_n,
            a_I=inp.a_I,
            t_meas=t_meas,
            healthy=True,
        )
        k = bisect.bisect_right(self._times, t)
        del self._times[:k], self._events[:k]
        self._after.clear()
        self._replay(0)

    # -- filter steps ------------------------------------------------------------------------

    def _apply(self, snap: _Snapshot, event: _Event, first_time: bool) -> _Snapshot:
        """``snap`` after ``event``; ``first_time`` is False when replaying (no re-counting)."""
        snap = self._predict(snap, event.t)
        if isinstance(event, _Input):
            return snap._replace(tension_n=event.tension_n, a_I=event.a_I)
        if not snap.healthy:
            if first_time:
                self._reinitialised += 1
                _warn_counted("load_ukf.reinitialised", self._reinitialised, t=event.t)
            return _Snapshot(
                t=event.t,
                x=np.concatenate([event.n_I, np.zeros(6)]),
                P=self._P0.copy(),
                tension_n=snap.tension_n,
                a_I=snap.a_I,
                t_meas=event.t,
                healthy=True,
            )
        ukf = self._ukf
        ukf.set_state(snap.x, snap.P)
        try:
            ukf.update(event.n_I, R=self._R)
        except np.linalg.LinAlgError:
            return snap._replace(healthy=False)
        return snap._replace(x=ukf.x, P=ukf.P, t_meas=event.t, healthy=self._sane(ukf.x, ukf.P))

    def _predict(self, snap: _Snapshot, t: float) -> _Snapshot:
        """``snap`` carried forward to ``t`` with its inputs held (no-op if ``t`` <= its time)."""
        dt = t - snap.t
        if dt <= 0.0:
            return snap
        if not snap.healthy or dt > self._cfg.max_gap_s:
            return snap._replace(t=t, healthy=False)
        steps = max(1, math.ceil(dt / self._cfg.max_step_s - 1e-9))
        h = dt / steps
        ukf = self._ukf
        ukf.set_state(snap.x, snap.P)
        q, q_d = self._cfg.process_psd, self._cfg.drag_psd
        ukf.Q = (np.array([q * h**3 / 3.0, q * h**2 / 2.0, q * h, q_d * h]) @ _Q_BASIS).reshape(
            NX_UKF, NX_UKF
        )
        F, b = _transition_terms(h, snap.tension_n, snap.a_I, self._mass_kg, self._length_m)
        try:
            for _ in range(steps):
                ukf.predict(dt=h, F=F, b=b)
        except np.linalg.LinAlgError:
            return snap._replace(t=t, healthy=False)
        P = 0.5 * (ukf.P + ukf.P.T)
        return snap._replace(t=t, x=ukf.x, P=P, healthy=self._sane(ukf.x, P))

    def _sane(self, x: Vec, P: Vec) -> bool:
        """Finite, |x_n| not collapsed, and the std of n within ``max_n_std``."""
        r2 = float(x[:3] @ x[:3])
        var_n = float(P[0, 0] + P[1, 1] + P[2, 2]) / 3.0
        finite = math.isfinite(r2 + float(x.sum()) + float(P.sum()))  # any inf or nan poisons it
        return finite and r2 > 0.25 and 0.0 < var_n <= self._cfg.max_n_std**2


def _vector3(value: ArrayLike, name: str) -> Vec:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector in I, got shape {arr.shape}")
    return arr.copy()


def _warn_counted(event: str, count: int, **fields: float) -> None:
    """Log the 1st, 2nd, 4th, 8th ... occurrence, so a faulty stream cannot flood the log."""
    if count & (count - 1) == 0:
        _log.warning(event, count=count, **fields)
