"""The model of Eq. 1-8 against closed forms: hover, steady tilt, pendulum period, inner loops."""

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
    """RK4 trajectory of the NumPy twin: times and states."""
    steps = round(t_end / dt)
    xs = [np.array(x, dtype=float)]
    for _ in range(steps):
        xs.append(dyn.rk4(lambda a, b: dyn.rhs_numpy(a, b, prm), xs[-1], u, dt))
    return np.arange(steps + 1) * dt, np.array(xs)


@pytest.mark.parametrize("yaw", [0.0, 1.2, -2.5], ids=["east", "yaw1.2", "yaw-2.5"])
@pytest.mark.parametrize("load_kg", [0.5, 2.0], ids=["light", "heavy"])
def test_hover_is_an_equilibrium(prm: dyn.ModelParams, yaw: float, load_kg: float) -> None:
    p = dataclasses.replace(prm, load_mass_kg=load_kg)
    x = dyn.hover_state(np.array([1.0, -2.0, 5.0]), yaw)
    u = np.array([0.0, 0.0, yaw / p.k_yaw, 0.0])
    assert dyn.rhs_numpy(x, u, p) == pytest.approx(np.zeros(13), abs=1e-12)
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
    x = np.zeros(13)
    x[6:9] = (roll, pitch, yaw)
    x[9:11] = (phi_l, theta_l)
    u = np.array([roll / prm.k_roll, pitch / prm.k_pitch, yaw / prm.k_yaw, 0.0])
    xdot = dyn.rhs_numpy(x, u, prm)
    assert xdot[3:6] == pytest.approx(a_expected, abs=1e-10)
    assert xdot[6:13] == pytest.approx(np.zeros(7), abs=1e-10)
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
    x[7] = pitch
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


@pytest.mark.parametrize(
    ("index", "u_index", "gain", "tau"),
    [
        (6, 0, "k_roll", "tau_roll_s"),
        (7, 1, "k_pitch", "tau_pitch_s"),
        (8, 2, "k_yaw", "tau_yaw_s"),
    ],
    ids=["roll", "pitch", "yaw"],
)
def test_attitude_first_order_reaches_63_percent_at_tau(
    prm: dyn.ModelParams, index: int, u_index: int, gain: str, tau: str
) -> None:
    p = dataclasses.replace(prm, **{gain: 0.9, tau: 0.2})
    u = np.zeros(4)
    u[u_index] = 0.1
    x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, 0.2, p, max_step_s=0.002)
    assert x[index] == pytest.approx(0.9 * 0.1 * (1 - math.exp(-1)), rel=1e-6)


def test_climb_response_with_the_load_inertia(prm: dyn.ModelParams) -> None:
    """Level, load hanging: v_z follows K_z v_ref with time constant tau_z (m + m_L)/m.

    The hover thrust carries the load's weight; the extra command accelerates both masses.
    """
    tau_eff = prm.tau_climb_s * (prm.mass_kg + prm.load_mass_kg) / prm.mass_kg
    u = np.array([0.0, 0.0, 0.0, 1.0])
    x = dyn.predict_state(dyn.hover_state(np.zeros(3)), u, tau_eff, prm, max_step_s=0.002)
    assert x[5] == pytest.approx(prm.k_climb * (1 - math.exp(-1)), rel=1e-6)
    assert x[9:13] == pytest.approx(np.zeros(4), abs=1e-12)


def test_casadi_and_numpy_twins_agree(prm: dyn.ModelParams) -> None:
    xs, us = ca.SX.sym("x", 13), ca.SX.sym("u", 4)
    p_l, v_l = dyn.load_state_casadi(xs, prm)
    f = ca.Function("f", [xs, us], [dyn.rhs_casadi(xs, us, prm), p_l, v_l])
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.uniform(-0.5, 0.5, 13) * np.r_[20, 20, 20, 5, 5, 5, 1, 1, 6, 1, 1, 4, 4]
        u = rng.uniform(-0.4, 0.4, 4)
        xdot, pl, vl = (np.asarray(o).ravel() for o in f(x, u))
        assert xdot == pytest.approx(dyn.rhs_numpy(x, u, prm), rel=1e-12, abs=1e-12)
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
