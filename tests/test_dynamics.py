"""The model of Eq. 1-8 against closed forms: hover, steady tilt, pendulum period, inner loops
(the tilt loops' lags, rate cap and acceleration limit, the climb's acceleration limit)."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from uavdrop.config import load_config
from uavdrop.model import dynamics as dyn
from uavdrop.model.frames import load_angles

G = dyn.GRAVITY_MPS2


@pytest.fixture(scope="module")
def prm() -> dyn.ModelParams:
    return dyn.ModelParams.from_config(load_config())


def integrate(x: np.ndarray, u: np.ndarray, prm: dyn.ModelParams, t_end: float, dt: float):
    """Trajectory of the NumPy twin: times and states."""
    steps = round(t_end / dt)
    xs = [np.array(x, dtype=float)]
    for _ in range(steps):
        xs.append(dyn.step_numpy(xs[-1], u, prm, dt))
    return np.arange(steps + 1) * dt, np.array(xs)


@pytest.mark.parametrize("yaw", [0.0, 1.2, -2.5], ids=["east", "yaw1.2", "yaw-2.5"])
@pytest.mark.parametrize("load_kg", [0.5, 2.0], ids=["light", "heavy"])
def test_hover_is_an_equilibrium(prm: dyn.ModelParams, yaw: float, load_kg: float) -> None:
    p = dataclasses.replace(prm, load_mass_kg=load_kg)
    x = dyn.hover_state(np.array([1.0, -2.0, 5.0]), yaw)
    u = np.array([0.0, 0.0, yaw / p.k_yaw, 0.0])
    assert dyn.rhs_numpy(x, u, p) == pytest.approx(np.zeros(dyn.NX), abs=1e-12)
    assert dyn.step_numpy(x, u, p, 0.05) == pytest.approx(x, abs=1e-12)
    assert dyn.cable_tension(x, u, p) == pytest.approx(load_kg * G, rel=1e-12)
    assert dyn.load_position(x, p) == pytest.approx([1.0, -2.0, 5.0 - p.cable_length_m])


@pytest.mark.parametrize(
    ("roll", "pitch", "yaw"),
    [(0.0, 0.15, 0.0), (0.2, 0.0, 0.0), (0.0, 0.3, 1.0), (0.1, -0.2, -2.0)],
    ids=["pitch", "roll", "pitch-yawed", "both-yawed"],
)
def test_steady_tilt_trails_the_load_along_the_thrust(
    prm: dyn.ModelParams, roll: float, pitch: float, yaw: float
) -> None:
    """Held tilt, climb held at 0, load aligned with the thrust axis: a relative equilibrium.

    The whole system then accelerates horizontally with a = g tan(tilt) along the thrust's
    horizontal projection, the cable lies at atan(|a|/g) from the vertical and |T| = m_L g/cos.
    """
    b3 = np.array(
        [
            math.cos(yaw) * math.sin(pitch) * math.cos(roll) + math.sin(yaw) * math.sin(roll),
            math.sin(yaw) * math.sin(pitch) * math.cos(roll) - math.cos(yaw) * math.sin(roll),
            math.cos(pitch) * math.cos(roll),
        ]
    )
    a_expected = G * b3 / b3[2]
    a_expected[2] = 0.0
    phi_l, theta_l = load_angles(-b3)
    x = np.zeros(dyn.NX)
    x[6:9] = (roll, pitch, yaw)
    x[9:11] = (phi_l, theta_l)
    x[dyn.ITARGET] = (roll, pitch)
    u = np.array([roll / prm.k_roll, pitch / prm.k_pitch, yaw / prm.k_yaw, 0.0])
    xdot = dyn.rhs_numpy(x, u, prm)
    assert xdot[3:6] == pytest.approx(a_expected, abs=1e-10)
    assert xdot[6:] == pytest.approx(np.zeros(dyn.NX - 6), abs=1e-10)
    # the tilt loops hold a setpoint they have reached
    x_next = dyn.step_numpy(x, u, prm, 0.05)
    assert x_next[6:8] == pytest.approx([roll, pitch], abs=1e-12)
    assert x_next[dyn.ITILTRATE] == pytest.approx([0.0, 0.0], abs=1e-12)
    tilt = math.acos(b3[2])
    assert math.atan2(float(np.hypot(*a_expected[:2])), G) == pytest.approx(tilt)
    assert dyn.cable_tension(x, u, prm) == pytest.approx(prm.load_mass_kg * G / b3[2])


@pytest.mark.parametrize("load_kg", [0.5, 2.0, 1e-4], ids=["paper", "heavy", "massless"])
@pytest.mark.parametrize("axis", [9, 10], ids=["phi_L", "theta_L"])
def test_small_swing_period(prm: dyn.ModelParams, load_kg: float, axis: int) -> None:
    """Pendulum on a free pivot: omega^2 = (g/l)(1 + m_L/m); 2 pi sqrt(l/g) as m_L -> 0."""
    p = dataclasses.replace(prm, load_mass_kg=load_kg)
    x = dyn.hover_state(np.zeros(3))
    x[axis] = 0.01
    t, xs = integrate(x, np.zeros(4), p, t_end=12.0, dt=0.005)
    angle = xs[:, axis]
    up = np.nonzero((angle[:-1] < 0.0) & (angle[1:] >= 0.0))[0]
    crossings = t[up] - angle[up] * 0.005 / (angle[up + 1] - angle[up])
    period = float(np.mean(np.diff(crossings)))
    ell = p.cable_length_m
    expected = 2 * math.pi * math.sqrt(ell / (G * (1.0 + load_kg / p.mass_kg)))
    assert period == pytest.approx(expected, rel=2e-3)
    if load_kg < 1e-3:
        assert period == pytest.approx(2 * math.pi * math.sqrt(ell / G), rel=2e-3)


def test_step_tilt_swings_about_the_trailing_angle(prm: dyn.ModelParams) -> None:
    """From hanging, a held pitch swings the load about atan(a/g) = pitch; the mean is that."""
    pitch = 0.12
    x = dyn.hover_state(np.zeros(3))
    x[7] = x[dyn.ITARGET.start + 1] = pitch
    u = np.array([0.0, pitch / prm.k_pitch, 0.0, 0.0])
    omega = math.sqrt(G / prm.cable_length_m * (1 + prm.load_mass_kg / prm.mass_kg))
    periods = 6
    t, xs = integrate(x, u, prm, t_end=periods * 2 * math.pi / omega, dt=0.005)
    theta_l = xs[:, 10]
    assert float(np.mean(theta_l[:-1])) == pytest.approx(pitch, rel=0.03)
    assert float(np.max(theta_l)) == pytest.approx(2 * pitch, rel=0.05)
    # Centre-of-mass velocity grows with g tan(pitch): the cable force is internal.
    frac = prm.load_fraction
    com_vx = (1 - frac) * xs[:, 3] + frac * np.array([dyn.load_velocity(s, prm)[0] for s in xs])
    assert com_vx[-1] / t[-1] == pytest.approx(G * math.tan(pitch), rel=0.01)


def _loop(prm: dyn.ModelParams, **changes: float) -> dyn.ModelParams:
    return dataclasses.replace(prm, tilt=dataclasses.replace(prm.tilt, **changes))


@pytest.mark.parametrize("axis", [0, 1], ids=["roll", "pitch"])
def test_tilt_loop_linear_is_two_lags_in_series(prm: dyn.ModelParams, axis: int) -> None:
    """No limits: the target is a lag of 1/p behind the setpoint, the angle a lag of tau_tilt
    behind the target: y(t) = K u (1 - (t1 e^(-t/t1) - t2 e^(-t/t2)) / (t1 - t2))."""
    p = _loop(prm, gain_ps=5.0, accel_max_radps2=0.0, rate_max_radps=0.0, tau_tilt_s=0.05)
    p = dataclasses.replace(p, k_roll=0.9, k_pitch=0.9)
    u = np.zeros(4)
    u[axis] = 0.1
    t1, t2 = 0.2, 0.05
    for t in (0.1, 0.3, 0.6):
        x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, t, p, max_step_s=0.002)
        expected = 0.09 * (1 - (t1 * math.exp(-t / t1) - t2 * math.exp(-t / t2)) / (t1 - t2))
        # the target steps semi-implicitly (as the firmware): it leads by one 1 ms sub-step
        assert x[6 + axis] == pytest.approx(expected, rel=5e-3)


def test_tilt_loop_rate_loop_is_a_damped_second_order(prm: dyn.ModelParams) -> None:
    """PX4's form (tau_tilt 0): tau_r y'' + y' + p y = p u; p = 5, tau_r = 0.04 gives the real
    poles -6.91 and -18.09 [1/s]: y(t) = u (1 - (s2 e^(s1 t) - s1 e^(s2 t)) / (s2 - s1))."""
    p = _loop(prm, gain_ps=5.0, accel_max_radps2=0.0, rate_max_radps=0.0, tau_rate_s=0.04)
    p = dataclasses.replace(p, tilt=dataclasses.replace(p.tilt, tau_tilt_s=0.0), k_roll=1.0)
    root = math.sqrt(1 - 4 * 0.04 * 5)
    s1, s2 = (-1 + root) / 0.08, (-1 - root) / 0.08
    u = np.array([0.1, 0.0, 0.0, 0.0])
    for t in (0.1, 0.3, 0.6):
        x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, t, p, max_step_s=0.002)
        expected = 0.1 * (1 - (s2 * math.exp(s1 * t) - s1 * math.exp(s2 * t)) / (s2 - s1))
        assert x[6] == pytest.approx(expected, rel=3e-3)


def test_tilt_loop_caps_the_rate(prm: dyn.ModelParams) -> None:
    """A 0.5 rad step at p = 10 asks 5 rad/s; capped at 1 rad/s the angle moves at 1 rad/s."""
    p = _loop(prm, gain_ps=10.0, accel_max_radps2=0.0, rate_max_radps=1.0, tau_tilt_s=0.0)
    u = np.array([0.5, 0.0, 0.0, 0.0])
    x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, 0.2, p, max_step_s=0.002)
    # the cap's rounded corner (scalar_ops.CLIP_KNEE) costs e^2/8 (x - L) here: 1.6e-4
    assert x[dyn.ITILTRATE.start] == pytest.approx(1.0, rel=3e-4)
    assert x[6] == pytest.approx(0.2, abs=1e-3)  # within the first 1 ms sub-step's ramp


def test_tilt_loop_limits_the_acceleration(prm: dyn.ModelParams) -> None:
    """ArduCopter's ATC_ACCEL_R_MAX 1100 deg/s^2: from rest towards 0.4 rad the target's rate
    grows at exactly that (the square-root controller asks 2.66 rad/s, far more) for 0.1 s,
    so the target has moved a t^2 / 2 by then."""
    a = math.radians(1100.0)
    p = _loop(prm, gain_ps=6.67, accel_max_radps2=a, rate_max_radps=0.0, tau_rate_s=0.0)
    u = np.array([0.4 / p.k_roll, 0.0, 0.0, 0.0])
    x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, 0.1, p, max_step_s=0.002)
    assert x[dyn.ITILTRATE.start] == pytest.approx(a * 0.1, rel=1e-4)  # the rounded corner
    assert x[dyn.ITARGET.start] == pytest.approx(a * 0.1**2 / 2, rel=0.01)


def test_tilt_loop_stops_a_large_step_without_overshoot(prm: dyn.ModelParams) -> None:
    """The square-root controller decelerates within the acceleration limit: a 0.4 rad step
    settles on it without passing it (the target; the angle follows it)."""
    p = _loop(prm, gain_ps=6.67, accel_max_radps2=math.radians(1100.0), tau_tilt_s=0.02)
    u = np.array([0.4 / p.k_roll, 0.0, 0.0, 0.0])
    x, peak = dyn.hover_state(np.zeros(3)), 0.0
    for _ in range(200):
        x = dyn.step_numpy(x, u, p, 0.01)
        peak = max(peak, float(x[dyn.ITARGET.start]))
    assert peak == pytest.approx(0.4, abs=1e-3)
    assert x[6] == pytest.approx(0.4, abs=1e-3)


def test_yaw_first_order_reaches_63_percent_at_tau(prm: dyn.ModelParams) -> None:
    p = dataclasses.replace(prm, k_yaw=0.9, tau_yaw_s=0.2)
    u = np.array([0.0, 0.0, 0.1, 0.0])
    x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, 0.2, p, max_step_s=0.002)
    assert x[8] == pytest.approx(0.9 * 0.1 * (1 - math.exp(-1)), rel=1e-6)


def test_climb_response_with_the_load_inertia(prm: dyn.ModelParams) -> None:
    """Level, load hanging, no acceleration limit: v_z follows K_z v_ref with time constant
    tau_z (m + m_L)/m. The hover thrust carries the load's weight; the extra command
    accelerates both masses."""
    p = dataclasses.replace(prm, climb_accel_max_mps2=0.0)
    tau_eff = p.tau_climb_s * (p.mass_kg + p.load_mass_kg) / p.mass_kg
    u = np.array([0.0, 0.0, 0.0, 1.0])
    x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, tau_eff, p, max_step_s=0.002)
    assert x[5] == pytest.approx(p.k_climb * (1 - math.exp(-1)), rel=1e-6)
    assert x[9:13] == pytest.approx(np.zeros(4), abs=1e-12)


def test_climb_acceleration_is_limited(prm: dyn.ModelParams) -> None:
    """WPNAV_ACCEL_Z 1 m/s^2: a 1.5 m/s climb asked from hover accelerates the vehicle and its
    hanging load at a m/(m + m_L) until the lag asks for less (after 0.2 s it still does)."""
    p = dataclasses.replace(prm, climb_accel_max_mps2=1.0, tau_climb_s=0.3)
    u = np.array([0.0, 0.0, 0.0, 1.5])
    x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, 0.2, p, max_step_s=0.002)
    ramp = 1.0 * p.mass_kg / (p.mass_kg + p.load_mass_kg) * 0.2
    assert x[5] == pytest.approx(ramp, rel=1e-3)  # the limit's rounded corner: 6e-5


def test_casadi_and_numpy_twins_agree(prm: dyn.ModelParams) -> None:
    xs, us = ca.SX.sym("x", dyn.NX), ca.SX.sym("u", 4)
    p_l, v_l = dyn.load_state_casadi(xs, prm)
    f = ca.Function("f", [xs, us], [dyn.step_casadi(xs, us, prm, 0.05), p_l, v_l])
    rng = np.random.default_rng(3)
    scale = np.r_[20, 20, 20, 5, 5, 5, 1, 1, 6, 1, 1, 4, 4, 1, 1, 6, 6]
    for _ in range(20):
        x = rng.uniform(-0.5, 0.5, dyn.NX) * scale
        u = rng.uniform(-0.4, 0.4, 4)
        x_next, pl, vl = (np.asarray(o).ravel() for o in f(x, u))
        assert x_next == pytest.approx(dyn.step_numpy(x, u, prm, 0.05), rel=1e-12, abs=1e-12)
        assert pl == pytest.approx(dyn.load_position(x, prm), abs=1e-12)
        assert vl == pytest.approx(dyn.load_velocity(x, prm), abs=1e-12)


def test_load_velocity_is_the_derivative_of_the_load_position(prm: dyn.ModelParams) -> None:
    x = dyn.hover_state(np.zeros(3))
    x[3:6] = (0.5, -0.2, 0.1)
    x[9:13] = (0.2, -0.3, 0.4, 0.7)
    h = 1e-6
    xp = x.copy()
    xp[0:3] += h * x[3:6]
    xp[9:11] += h * x[11:13]
    fd = (dyn.load_position(xp, prm) - dyn.load_position(x, prm)) / h
    assert dyn.load_velocity(x, prm) == pytest.approx(fd, abs=1e-5)


@pytest.mark.parametrize("dt", [-0.1, math.nan], ids=["negative", "nan"])
def test_predict_state_rejects_bad_dt(prm: dyn.ModelParams, dt: float) -> None:
    with pytest.raises(ValueError, match="dt"):
        dyn.predict_state(dyn.hover_state(np.zeros(3)), np.zeros(4), dt, prm)


def test_predict_state_zero_dt_is_identity(prm: dyn.ModelParams) -> None:
    x = dyn.hover_state(np.array([1.0, 2.0, 3.0]), 0.4)
    assert dyn.predict_state(x, np.ones(4), 0.0, prm) == pytest.approx(x)
