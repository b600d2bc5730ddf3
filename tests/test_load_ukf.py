"""The load UKF (Eq. 9-10) against an exact spherical pendulum on a moving pivot.

The truth is integrated here from first principles, independently of the filter's model: the
Euler-Lagrange equations of a point load on a massless taut cable of length l, hung from a pivot
moving on a prescribed path, in the paper's angles (phi_L, theta_L) of Eq. 2 (no small-rate
approximation), with linear air drag on the load as a generalised force. The tension the load
cell reads follows from Newton's law along the cable. The filter sees that tension and the
pivot's acceleration with sensor noise at their rates (80 and 50 Hz, on time), and the camera's
n_I with noise at 30 Hz, possibly late, out of order or missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.constants import g as G
from scipy.integrate import solve_ivp

from uavdrop.config import load_config
from uavdrop.estimation.load_ukf import LoadUKF
from uavdrop.model.frames import cable_unit_vector

Arr = NDArray[np.float64]

CFG = load_config()
LOAD = CFG.load
UKF = CFG.estimation.ukf
L_M = LOAD.cable_length_m
M_KG = LOAD.mass_kg
E3 = np.array([0.0, 0.0, 1.0])
DRAG_NSPM = 0.05  # load drag [N s/m] ([sim] drag_load_nspm): the filter does not model it
CAMERA_HZ, TENSION_HZ, ACCEL_HZ, QUERY_HZ = 30.0, 80.0, 50.0, 50.0
SETTLE_S = 2.0  # errors are scored from here on


# -- truth ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pivot:
    """A pivot path p(t) = sum_k a_k sin(w_k t + f_k), per axis, with analytic v and a."""

    amp: Arr  # (K, 3) [m]
    omega: Arr  # (K,) [rad/s]
    phase: Arr  # (K,) [rad]

    def v(self, t: float) -> Arr:
        w = self.omega
        return np.asarray((self.amp * (w * np.cos(w * t + self.phase))[:, None]).sum(0))

    def a(self, t: float) -> Arr:
        w = self.omega
        return np.asarray((-self.amp * (w * w * np.sin(w * t + self.phase))[:, None]).sum(0))


STILL = Pivot(np.zeros((1, 3)), np.ones(1), np.zeros(1))
# Tracking a ground vehicle: up to 2.1 m/s, 2.9 m/s^2 and 4.9 m/s^3, forcing near the
# pendulum's 0.4 Hz, so the load swings up to 36 deg.
MANOEUVRE = Pivot(
    amp=np.array([[2.0, 0.0, 0.1], [0.0, 1.2, 0.0], [0.3, 0.3, 0.05]]),
    omega=np.array([0.7, 1.2, 2.0]),
    phase=np.array([0.0, 0.7, 1.9]),
)
SWING = (0.25, -0.2, 0.3, -0.4)  # phi_L, theta_L [rad] and their rates [rad/s] at t = 0
REST = (0.0, 0.0, 0.0, 0.0)


def _basis(phi: float, theta: float) -> tuple[Arr, Arr, Arr]:
    """n of Eq. 2 and its partial derivatives dn/dphi, dn/dtheta (by hand)."""
    sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    n = np.array([-st * cp, sp, -ct * cp])
    dn_dphi = np.array([st * sp, cp, ct * sp])
    dn_dtheta = np.array([-ct * cp, 0.0, st * cp])
    return n, dn_dphi, dn_dtheta


@dataclass(frozen=True)
class Truth:
    pivot: Pivot
    drag_nspm: float
    sol: object  # scipy OdeSolution of [phi, theta, phi_dot, theta_dot]

    def angles(self, t: float) -> Arr:
        """[phi_L, theta_L, phi_L_dot, theta_L_dot] at t."""
        return np.asarray(self.sol(t))  # type: ignore[operator]

    def n_ndot(self, t: float) -> tuple[Arr, Arr]:
        phi, theta, dphi, dtheta = self.angles(t)
        n, n_phi, n_theta = _basis(phi, theta)
        return n, n_phi * dphi + n_theta * dtheta

    def tension(self, t: float) -> float:
        """Newton along the cable: m (a_p + l n_ddot) = -m g e3 - T n + F with n . n_ddot =
        -|n_dot|^2 gives T = m (l |n_dot|^2 - n . (g e3 + a_p)) + n . F."""
        n, nd = self.n_ndot(t)
        drag = -self.drag_nspm * (self.pivot.v(t) + L_M * nd)
        return float(M_KG * (L_M * nd @ nd - n @ (G * E3 + self.pivot.a(t))) + n @ drag)


def _rhs(pivot: Pivot, drag_nspm: float, t: float, s: Arr) -> Arr:
    """Euler-Lagrange equations of L = 1/2 |v_p + l n_dot|^2 - g (z_p + l n_z) per unit mass,
    |n_dot|^2 = phi_dot^2 + cos(phi)^2 theta_dot^2, with the drag F = -c v_L entering as the
    generalised force l (dn/dq) . F / m."""
    phi, theta, dphi, dtheta = s
    _, n_phi, n_theta = _basis(phi, theta)
    v_load = pivot.v(t) + L_M * (n_phi * dphi + n_theta * dtheta)
    f = -drag_nspm * v_load / M_KG - (G * E3 + pivot.a(t))
    cp, sp = math.cos(phi), math.sin(phi)
    ddphi = -sp * cp * dtheta**2 + float(n_phi @ f) / L_M
    ddtheta = 2.0 * math.tan(phi) * dphi * dtheta + float(n_theta @ f) / (L_M * cp * cp)
    return np.array([dphi, dtheta, ddphi, ddtheta])


def simulate(
    pivot: Pivot, eta0: tuple[float, ...], duration: float, drag_nspm: float = DRAG_NSPM
) -> Truth:
    sol = solve_ivp(
        lambda t, s: _rhs(pivot, drag_nspm, t, s),
        (0.0, duration),
        np.asarray(eta0, dtype=float),
        method="DOP853",
        rtol=1e-10,
        atol=1e-12,
        dense_output=True,
    )
    assert sol.success
    return Truth(pivot, drag_nspm, sol.sol)


# -- the flight as the filter sees it --------------------------------------------------------


@dataclass(frozen=True)
class Sensors:
    meas_std: float = 0.01  # camera noise on each component of n_I before normalising [-]
    tension_std: float = 0.05  # [N]
    tension_bias: float = 0.02  # [N]
    accel_std: float = 0.1  # [m/s^2]
    delay_s: float = 0.0  # camera latency, capture to arrival [s]
    jitter_s: float = 0.0  # plus uniform in [-jitter, jitter] [s]
    naive: bool = False  # stamp late frames with their arrival time instead of their capture
    dropout: tuple[float, float] | None = None  # no camera frames captured in [t0, t1) [s]
    camera: bool = True


@dataclass(frozen=True)
class Run:
    times: Arr  # query times [s]
    eta_err: Arr  # (K, 2) estimated - true load angles [rad]
    rate_err: Arr  # (K, 2) [rad/s]
    norm_err: Arr  # (K,) ||n| - 1|
    n_dot_ndot: Arr  # (K,) n . n_dot [1/s]
    out_of_order: int  # camera frames that arrived after a newer one

    def rms_deg(self, t0: float = SETTLE_S, t1: float = math.inf) -> tuple[float, float]:
        """RMS of |eta_L - eta_L_true| [deg] and of |eta_L_dot - true| [deg/s] on [t0, t1)."""
        sel = (self.times >= t0) & (self.times < t1)
        ang = math.sqrt(np.mean(np.sum(self.eta_err[sel] ** 2, axis=1)))
        rate = math.sqrt(np.mean(np.sum(self.rate_err[sel] ** 2, axis=1)))
        return math.degrees(ang), math.degrees(rate)

    def max_deg(self, t0: float, t1: float) -> float:
        sel = (self.times >= t0) & (self.times < t1)
        return math.degrees(float(np.max(np.linalg.norm(self.eta_err[sel], axis=1))))


def fly(
    truth: Truth,
    duration: float,
    sensors: Sensors = Sensors(),
    seed: int = 1,
    start: tuple[Arr, Arr] | None = None,
) -> Run:
    """A new filter reset to the truth (or ``start`` = (n_I, ndot_I)) at t = 0, fed in arrival
    order and queried at 50 Hz between samples."""
    rng = np.random.default_rng(seed)
    arrivals: list[tuple[float, int, str, object]] = []  # (arrival, order, kind, payload)
    for t in np.arange(0.0, duration, 1.0 / TENSION_HZ):
        noisy = truth.tension(t) + sensors.tension_bias + rng.normal(0.0, sensors.tension_std)
        arrivals.append((t, 0, "tension", (t, noisy)))
    for t in np.arange(0.0, duration, 1.0 / ACCEL_HZ):
        a = truth.pivot.a(t) + rng.normal(0.0, sensors.accel_std, 3)
        arrivals.append((t, 0, "accel", (t, a)))
    stamps = np.arange(0.0, duration, 1.0 / CAMERA_HZ) if sensors.camera else np.zeros(0)
    delays = sensors.delay_s + rng.uniform(-sensors.jitter_s, sensors.jitter_s, stamps.size)
    for t, d in zip(stamps, delays, strict=True):
        if sensors.dropout and sensors.dropout[0] <= t < sensors.dropout[1]:
            continue
        y = truth.n_ndot(t)[0] + rng.normal(0.0, sensors.meas_std, 3)
        arrivals.append((t + d, 1, "camera", (t, y / np.linalg.norm(y))))
    arrivals += [(t, 2, "query", t) for t in np.arange(0.5, duration * QUERY_HZ) / QUERY_HZ]
    arrivals.sort(key=lambda a: (a[0], a[1]))

    ukf = LoadUKF(LOAD, UKF)
    n0, ndot0 = start or truth.n_ndot(0.0)
    ukf.reset(n0, 0.0, ndot_I=ndot0)
    tension, accel = M_KG * G, np.zeros(3)
    rows: list[tuple[float, Arr, Arr, float, float]] = []
    newest_stamp, out_of_order = -math.inf, 0
    for arrival, _, kind, payload in arrivals:
        if kind == "tension":
            t, tension = payload  # type: ignore[misc]
            ukf.add_input(t, tension, accel)
        elif kind == "accel":
            t, accel = payload  # type: ignore[misc]
            ukf.add_input(t, tension, accel)
        elif kind == "camera":
            t, y = payload  # type: ignore[misc]
            out_of_order += t < newest_stamp
            newest_stamp = max(newest_stamp, t)
            ukf.add_measurement(arrival if sensors.naive else t, y)
        else:
            t = arrival
            est = ukf.estimate(t)
            assert est is not None, f"no estimate at t = {t:.3f} s"
            phi, theta, dphi, dtheta = truth.angles(t)
            err = np.array([est.eta_L[0] - phi, est.eta_L[1] - theta])
            rerr = np.array([est.etadot_L[0] - dphi, est.etadot_L[1] - dtheta])
            norm_err = abs(float(np.linalg.norm(est.n_I)) - 1.0)
            rows.append((t, err, rerr, norm_err, float(est.n_I @ est.ndot_I)))
    return Run(
        times=np.array([r[0] for r in rows]),
        eta_err=np.array([r[1] for r in rows]),
        rate_err=np.array([r[2] for r in rows]),
        norm_err=np.array([r[3] for r in rows]),
        n_dot_ndot=np.array([r[4] for r in rows]),
        out_of_order=out_of_order,
    )


@pytest.fixture(scope="module")
def manoeuvre() -> Truth:
    return simulate(MANOEUVRE, SWING, 12.0)


@pytest.fixture(scope="module")
def timely(manoeuvre: Truth) -> Run:
    return fly(manoeuvre, 12.0)


# -- the process model alone against the truth -----------------------------------------------


@pytest.mark.parametrize(
    ("a_I", "theta_deg"),
    [((0.0, 0.0, 0.0), 0.0), ((2.0, 0.0, 0.0), math.degrees(math.atan(2.0 / G)))],
    ids=["hover", "accelerating-east-2mps2"],
)
def test_steady_pivot_acceleration_holds_the_trailing_angle(
    a_I: tuple[float, float, float], theta_deg: float
) -> None:
    """Accelerating at a, the load trails at theta_L = atan(a_x / g), phi_L = 0, tension
    m_L |g e3 + a|: started there and never measured, the prediction must stay there."""
    ukf = LoadUKF(LOAD, UKF)
    ukf.reset(cable_unit_vector(0.0, math.radians(theta_deg)), 0.0)
    a = np.array(a_I)
    for t in np.arange(0.0, 3.0, 1.0 / TENSION_HZ):
        ukf.add_input(t, M_KG * float(np.linalg.norm(G * E3 + a)), a)
    est = ukf.estimate(3.0)
    assert est is not None
    assert math.degrees(est.eta_L[0]) == pytest.approx(0.0, abs=1e-6)
    assert math.degrees(est.eta_L[1]) == pytest.approx(theta_deg, abs=1e-6)
    assert np.abs(est.etadot_L).max() == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize(
    ("pivot", "eta0"), [(STILL, SWING), (MANOEUVRE, SWING)], ids=["still-pivot", "manoeuvre"]
)
def test_prediction_alone_follows_the_exact_pendulum(pivot: Pivot, eta0: tuple[float, ...]) -> None:
    """Eq. 9 with the true tension and acceleration is exact (no drag): fed noiseless inputs at
    1 kHz and no camera for 1 s, the filter's prediction follows the Lagrangian truth."""
    truth = simulate(pivot, eta0, 1.0, drag_nspm=0.0)
    ukf = LoadUKF(LOAD, UKF)
    n0, ndot0 = truth.n_ndot(0.0)
    ukf.reset(n0, 0.0, ndot_I=ndot0)
    for t in np.arange(0.0, 1.0, 1e-3):
        ukf.add_input(t, truth.tension(t), truth.pivot.a(t))
    est = ukf.estimate(1.0)
    assert est is not None
    phi, theta, dphi, dtheta = truth.angles(1.0)
    assert np.degrees(est.eta_L) == pytest.approx(np.degrees([phi, theta]), abs=0.05)
    assert np.degrees(est.etadot_L) == pytest.approx(np.degrees([dphi, dtheta]), abs=0.3)


# -- the filter on a noisy flight ------------------------------------------------------------


@pytest.mark.parametrize(
    ("pivot", "eta0", "seed"),
    [(STILL, SWING, 1), (MANOEUVRE, REST, 2), (MANOEUVRE, SWING, 3)],
    ids=["swing-still-pivot", "manoeuvre-from-rest", "swing-and-manoeuvre"],
)
def test_accuracy_within_the_goals(pivot: Pivot, eta0: tuple[float, ...], seed: int) -> None:
    angle_deg, rate_dps = fly(simulate(pivot, eta0, 12.0), 12.0, seed=seed).rms_deg()
    assert angle_deg <= 1.0
    assert rate_dps <= 5.0


def test_without_the_camera_the_error_grows(manoeuvre: Truth, timely: Run) -> None:
    """The measurement matters: dead reckoning on noisy inputs alone drifts well beyond it."""
    blind = fly(manoeuvre, 12.0, Sensors(camera=False))
    assert blind.rms_deg()[0] > 5.0 * timely.rms_deg()[0]


def test_output_is_on_the_constraint_surface(timely: Run) -> None:
    assert float(np.max(timely.norm_err)) <= 1e-6
    assert float(np.max(np.abs(timely.n_dot_ndot))) <= 1e-9


@pytest.mark.parametrize(
    ("eta_wrong", "ndot_wrong"),
    [((0.3, 0.3), (0.0, 0.0, 0.0)), ((-0.5, 0.2), (1.0, -1.0, 0.0))],
    ids=["off-by-25deg", "off-by-30deg-and-moving"],
)
def test_converges_from_a_wrong_state(
    manoeuvre: Truth, eta_wrong: tuple[float, float], ndot_wrong: tuple[float, float, float]
) -> None:
    n_wrong = cable_unit_vector(*eta_wrong)
    off_deg = math.degrees(math.acos(float(n_wrong @ manoeuvre.n_ndot(0.0)[0])))
    assert off_deg > 20.0  # the start really is wrong
    run = fly(manoeuvre, 6.0, start=(n_wrong, np.array(ndot_wrong)))
    angle_deg, rate_dps = run.rms_deg(t0=2.0)
    assert angle_deg <= 1.0
    assert rate_dps <= 5.0


def test_predicts_through_a_camera_dropout(manoeuvre: Truth) -> None:
    run = fly(manoeuvre, 10.0, Sensors(dropout=(5.0, 5.5)))
    assert run.max_deg(5.0, 5.6) <= 3.0  # bounded while blind
    angle_deg, rate_dps = run.rms_deg(t0=6.5)  # and back to normal a second later
    assert angle_deg <= 1.0
    assert rate_dps <= 5.0


# -- late measurements -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("delay_s", "jitter_s"),
    [(0.05, 0.0), (0.05, 0.04)],
    ids=["50ms-late", "50ms-late-out-of-order"],
)
def test_late_frames_placed_by_stamp_lose_nothing(
    manoeuvre: Truth, timely: Run, delay_s: float, jitter_s: float
) -> None:
    late = fly(manoeuvre, 12.0, Sensors(delay_s=delay_s, jitter_s=jitter_s))
    assert (late.out_of_order > 20) == (jitter_s > 0)
    angle_timely, rate_timely = timely.rms_deg()
    angle_late, rate_late = late.rms_deg()
    assert angle_late <= angle_timely + 0.2
    assert rate_late <= rate_timely + 1.0


def test_late_frames_applied_at_arrival_are_worse(manoeuvre: Truth) -> None:
    """The same late frames stamped with their arrival time: the timestamps matter."""
    late = Sensors(delay_s=0.05, jitter_s=0.04)
    by_stamp = fly(manoeuvre, 12.0, late)
    naive = fly(manoeuvre, 12.0, replace(late, naive=True))
    assert naive.rms_deg()[0] > 2.5 * by_stamp.rms_deg()[0]
    assert naive.rms_deg()[1] > 1.5 * by_stamp.rms_deg()[1]


# -- faults, bad input and the API's edges ---------------------------------------------------

HANG = np.array([0.0, 0.0, -1.0])


def _hanging_filter() -> LoadUKF:
    ukf = LoadUKF(LOAD, UKF)
    ukf.reset(HANG, 0.0)
    ukf.add_input(0.0, M_KG * G, np.zeros(3))
    return ukf


def test_slack_cable_falls_freely() -> None:
    """A load cell reading below zero is a slack cable: n_ddot = -g e3 / l, so from n0 with
    rate ndot0 the state is n0 + ndot0 t - g t^2 / (2 l) e3, reported normalised."""
    ukf = LoadUKF(LOAD, UKF)
    ndot0 = np.array([0.5, 0.0, 0.0])
    ukf.reset(HANG, 0.0, ndot_I=ndot0)
    ukf.add_input(0.0, -0.3, np.zeros(3))
    t = 0.2
    est = ukf.estimate(t)
    assert est is not None
    x = HANG + ndot0 * t - G * t * t / (2.0 * L_M) * E3
    assert est.n_I == pytest.approx(x / np.linalg.norm(x), abs=1e-12)


@pytest.mark.parametrize(
    ("t", "tension_n", "a_I"),
    [
        (0.1, math.nan, (0.0, 0.0, 0.0)),
        (0.1, M_KG * G, (math.inf, 0.0, 0.0)),
        (math.nan, M_KG * G, (0.0, 0.0, 0.0)),
    ],
    ids=["nan-tension", "inf-acceleration", "nan-time"],
)
def test_non_finite_inputs_are_rejected(t: float, tension_n: float, a_I: tuple[float, ...]) -> None:
    ukf = _hanging_filter()
    ukf.add_input(t, tension_n, a_I)
    assert ukf.counters.rejected_inputs == 1
    est = ukf.estimate(0.5)
    assert est is not None
    assert est.n_I == pytest.approx(HANG, abs=1e-12)  # nothing leaked into the state
    assert est.tension_n == pytest.approx(M_KG * G)


@pytest.mark.parametrize(
    ("t", "n_I"),
    [
        (0.1, (math.nan, 0.0, -1.0)),
        (math.inf, (0.0, 0.0, -1.0)),
        (0.1, (0.0, 0.0, -2.0)),
        (0.1, (0.0, 0.0, 0.0)),
    ],
    ids=["nan-component", "inf-time", "not-unit", "zero"],
)
def test_bad_measurements_are_rejected(t: float, n_I: tuple[float, ...]) -> None:
    ukf = _hanging_filter()
    ukf.add_measurement(t, n_I)
    assert ukf.counters.rejected_measurements == 1
    est = ukf.estimate(0.5)
    assert est is not None
    assert est.n_I == pytest.approx(HANG, abs=1e-12)
    assert est.t == 0.0  # still the reset's stamp: nothing was fused


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda u: u.add_input(0.0, 1.0, (0.0, 0.0)), "a_I must be a 3-vector"),
        (lambda u: u.add_measurement(0.0, np.zeros((3, 1))), "n_I must be a 3-vector"),
        (lambda u: u.reset((0.0, 0.0, 0.0), 0.0), "finite non-zero vector"),
        (lambda u: u.reset(HANG, 0.0, ndot_I=(math.nan, 0.0, 0.0)), "ndot_I .* must be finite"),
    ],
    ids=["acceleration-shape", "measurement-shape", "reset-zero", "reset-nan-rate"],
)
def test_programming_errors_raise(call: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call(LoadUKF(LOAD, UKF))  # type: ignore[operator]


def test_first_measurement_initialises() -> None:
    ukf = LoadUKF(LOAD, UKF)
    ukf.add_input(0.0, M_KG * G, np.zeros(3))
    assert ukf.estimate(0.0) is None
    assert not ukf.initialised
    assert not ukf.healthy
    n = cable_unit_vector(0.1, -0.2)
    ukf.add_measurement(0.05, n)
    est = ukf.estimate(0.05)
    assert est is not None
    assert est.t == 0.05
    assert est.eta_L == pytest.approx((0.1, -0.2), abs=1e-12)
    assert ukf.healthy


def test_frames_older_than_the_history_are_dropped() -> None:
    ukf = _hanging_filter()
    for t in np.arange(0.0, 1.0, 1.0 / TENSION_HZ):
        ukf.add_input(t, M_KG * G, np.zeros(3))
    ukf.add_measurement(1.0 - UKF.history_s - 0.05, cable_unit_vector(0.2, 0.0))
    assert ukf.counters.dropped_late == 1
    est = ukf.estimate(1.0)
    assert est is not None
    assert est.n_I == pytest.approx(HANG, abs=1e-12)


def test_blown_up_covariance_is_unhealthy_and_recovers() -> None:
    """A slack cable and no camera: nothing bounds the covariance; once it passes max_n_std the
    filter says so and gives no estimate, and the next frame starts it afresh."""
    ukf = _hanging_filter()
    for t in np.arange(0.0, 3.0, 1.0 / TENSION_HZ):
        ukf.add_input(t, 0.0, np.zeros(3))
    assert not ukf.healthy
    assert ukf.estimate(3.0) is None
    n = cable_unit_vector(-0.1, 0.3)
    ukf.add_measurement(3.0, n)
    assert ukf.healthy
    assert ukf.counters.reinitialised == 1
    est = ukf.estimate(3.0)
    assert est is not None
    assert est.n_I == pytest.approx(n, abs=1e-12)
    ukf.add_input(2.995, 0.0, np.zeros(3))  # out of order: the restart is replayed, not recounted
    assert ukf.counters.reinitialised == 1
    assert ukf.healthy


def test_a_long_silence_gives_no_estimate_until_the_next_frame() -> None:
    ukf = _hanging_filter()  # its newest input is at t = 0
    assert ukf.estimate(0.9 * UKF.max_gap_s) is not None
    assert ukf.estimate(1.1 * UKF.max_gap_s) is None
    ukf.add_input(2.0 * UKF.max_gap_s, M_KG * G, np.zeros(3))  # the inputs come back
    assert not ukf.healthy
    ukf.add_measurement(2.0 * UKF.max_gap_s, HANG)
    assert ukf.healthy
    assert ukf.counters.reinitialised == 1


@pytest.mark.parametrize(
    "d_true",
    [(0.5, -0.3, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 0.0)],
    ids=["breeze", "gust-1mps2", "calm"],
)
def test_steady_wind_on_the_load_is_estimated_as_its_drag(d_true: tuple[float, ...]) -> None:
    """A load at rest below a still vehicle, blown by a steady wind: its drag d balances gravity
    and the cable, so the cable points along d - g e3 and |T| = m_L |d - g e3| (closed form);
    from noisy camera frames and tension the filter finds d's horizontal part within 0.1 m/s^2."""
    rng = np.random.default_rng(3)
    d = np.array(d_true)
    pull = d - G * E3
    n_true, tension = pull / np.linalg.norm(pull), M_KG * float(np.linalg.norm(pull))
    ukf = LoadUKF(LOAD, UKF)
    ukf.reset(-E3, 0.0)
    for k in range(int(8.0 * TENSION_HZ)):
        t = k / TENSION_HZ
        ukf.add_input(t, tension + 0.02 + rng.normal(0.0, 0.05), rng.normal(0.0, 0.1, 3))
        if k % 3 == 0:  # ~27 Hz
            y = n_true + rng.normal(0.0, 0.01, 3)
            ukf.add_measurement(t, y / np.linalg.norm(y))
    est = ukf.estimate(8.0)
    assert est is not None
    np.testing.assert_allclose(est.d_I[:2], d[:2], atol=0.1)
    assert est.d_std_mps2 < 0.2
