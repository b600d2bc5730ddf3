"""Integral action of the NMPC (control/nmpc_integral.py): the closed form of the integrator, its
limits, and the steady lag it removes from a plant with the drag the model does not know."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uavdrop.config import Config, load_config
from uavdrop.control.nmpc_integral import TrackingIntegral
from uavdrop.control.tracking import NmpcTracker
from uavdrop.model import dynamics as dyn
from uavdrop.state import LoadEstimate, SharedState, TargetPrediction, VehicleState


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


def with_integral(cfg: Config, **kw: float) -> Config:
    return dataclasses.replace(cfg, nmpc=dataclasses.replace(cfg.nmpc, **kw))


def test_a_constant_lag_integrates_linearly_then_saturates(cfg: Config) -> None:
    """b(t) = k e t for a constant error e (k = 0.5 1/s, e = 0.2 m south): 0.1 m after 1 s;
    it stops at the 0.6 m limit (after 6 s) and stays there."""
    integral = TrackingIntegral(
        with_integral(cfg, integral_gain_ps=0.5, integral_limit_m=0.6, integral_band_m=0.5)
    )
    load, ref = np.array([3.0, -0.2, 1.4]), np.array([3.0, 0.0, 1.4])
    b = [integral.update(0.02 * k, load, ref, 0.0) for k in range(501)]
    np.testing.assert_allclose(b[0], [0.0, 0.0], atol=1e-15)  # the first call has no interval
    np.testing.assert_allclose(b[50], [0.0, -0.5 * 0.2 * 1.0], atol=1e-12)
    np.testing.assert_allclose(b[500], [0.0, -0.6], atol=1e-12)
    np.testing.assert_allclose(integral.bias, b[500], atol=0.0)


@pytest.mark.parametrize(
    ("load", "approach_offset_m"),
    [
        (np.array([0.0, -0.8, 1.4]), 0.0),
        (np.array([np.nan, 0.0, 1.4]), 0.0),
        (np.array([0.0, -0.1, 1.4]), 0.25),
    ],
    ids=["outside-the-band", "not-finite", "reference-still-closing-in"],
)
def test_b_holds_when_the_error_is_not_a_steady_lag(
    cfg: Config, load: np.ndarray, approach_offset_m: float
) -> None:
    integral = TrackingIntegral(
        with_integral(cfg, integral_gain_ps=0.5, integral_band_m=0.5, integral_settle_m=0.2)
    )
    ref = np.zeros(3)
    integral.update(0.0, np.array([0.0, -0.1, 1.4]), ref, 0.19)
    held = integral.update(1.0, np.array([0.0, -0.1, 1.4]), ref, 0.19)
    np.testing.assert_allclose(held, [0.0, -0.05], atol=1e-12)
    np.testing.assert_allclose(integral.update(2.0, load, ref, approach_offset_m), held, atol=0.0)
    integral.reset()
    np.testing.assert_allclose(integral.bias, [0.0, 0.0], atol=0.0)


DRAG_NSPM = 0.3
"""linear drag on the vehicle, as in the simulator's [sim] drag_vehicle_nspm [N s/m]"""


def _state(t: float, x: np.ndarray, cfg: Config, target_speed: float) -> SharedState:
    """The estimates of a perfect observer of the model state x, and a target driving north
    at ``target_speed`` from the origin (predicted exactly)."""
    model = dyn.ModelParams.from_config(cfg)
    length = cfg.load.cable_length_m
    s = SharedState()
    s.vehicle = VehicleState(
        t=t,
        p_I=x[0:3].copy(),
        v_I=x[3:6].copy(),
        rpy=(float(x[6]), float(x[7]), float(x[8])),
        t_position=t,
        t_attitude=t,
        mode="GUIDED",
    )
    s.load = LoadEstimate(
        t=t,
        n_I=(dyn.load_position(x, model) - x[0:3]) / length,
        ndot_I=(dyn.load_velocity(x, model) - x[3:6]) / length,
        eta_L=(float(x[9]), float(x[10])),
        etadot_L=(float(x[11]), float(x[12])),
    )
    times = t + 0.05 * np.arange(31)
    p = np.column_stack([np.zeros(31), target_speed * times, np.full(31, cfg.target.height_m)])
    v = np.tile([0.0, target_speed, 0.0], (31, 1))
    s.prediction = TargetPrediction(t=t, times=times, p_T_I=p, v_T_I=v)
    return s


def _steady_lag(cfg: Config, seconds: float = 20.0, target_speed: float = 1.5) -> float:
    """Mean northward lag of the load behind the target over the last 3 s [m]: the NMPC flies
    the model's RK4 twin with the vehicle's drag added, which the model does not know."""
    model = dyn.ModelParams.from_config(cfg)
    tracker = NmpcTracker(cfg)
    dt = 1.0 / cfg.control.rate_hz
    z = cfg.target.height_m + cfg.nmpc.z_des_m + cfg.load.cable_length_m
    x = dyn.hover_state(np.array([0.0, 0.0, z]), math.pi / 2)
    x[4] = target_speed  # flying along with the target from the start
    lags = []
    steps = round(seconds / dt)
    for k in range(steps):
        t = k * dt
        sp = tracker.update(t, _state(t, x, cfg, target_speed))
        u = np.array([sp.roll, sp.pitch, sp.yaw, sp.climb_mps])
        x = dyn.predict_state(x, u, dt, model)
        x[3:5] -= (DRAG_NSPM / cfg.vehicle.mass_kg) * x[3:5] * dt
        if k * dt >= seconds - 3.0:
            lags.append(target_speed * (t + dt) - float(dyn.load_position(x, model)[1]))
    return float(np.mean(lags))


@pytest.mark.parametrize(
    ("gain", "lag_min", "lag_max"),
    [(0.0, 0.05, 1.0), (0.5, -0.02, 0.02)],
    ids=["without-integral-lags", "with-integral-on-target"],
)
def test_integral_action_removes_the_steady_lag_of_unmodelled_drag(
    cfg: Config, gain: float, lag_min: float, lag_max: float
) -> None:
    """At 1.5 m/s the drag (0.45 N) the model lacks leaves the load behind the target; the
    integral action brings it onto the target within 20 s."""
    lag = _steady_lag(with_integral(cfg, integral_gain_ps=gain))
    assert lag_min < lag < lag_max
