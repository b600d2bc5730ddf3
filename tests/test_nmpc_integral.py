"""Integral action of the NMPC (control/nmpc_integral.py): the closed form of the integrator, its
limits, and the steady lag it removes from a plant with the drag the model does not know."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uavdrop.config import Config, load_config
from uavdrop.control.nmpc_integral import MIN_HEADING_SPEED_MPS, TrackingIntegral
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


def test_the_path_part_of_b_turns_with_the_targets_heading(cfg: Config) -> None:
    """Closed form: 1 s of a constant 0.2 m error to the east with the target heading east
    (k = 0.5 1/s, share s = 0.5) gives b_I = b_P = (0.05, 0) m; the target then turns to north
    with the load on it: b_P turns by +90 deg to (0, 0.05), b_I stays, b = (0.05, 0.05). With
    s = 0 (the integrator of I alone) b stays (0.1, 0)."""
    for share, turned in ((0.5, [0.05, 0.05]), (0.0, [0.1, 0.0])):
        integral = TrackingIntegral(
            with_integral(cfg, integral_gain_ps=0.5, integral_path_share=share)
        )
        east, north = np.array([1.5, 0.0, 0.0]), np.array([0.0, 1.5, 0.0])
        target, load = np.zeros(3), np.array([0.2, 0.0, 1.4])
        for k in range(51):
            integral.update(0.02 * k, load, target, 0.0, v_T_I=east)
        np.testing.assert_allclose(integral.bias, [0.1, 0.0], atol=1e-12)
        np.testing.assert_allclose(integral.path_bias, [0.1 * share, 0.0], atol=1e-12)
        b = integral.update(1.02, target, target, 0.0, v_T_I=north)
        np.testing.assert_allclose(b, turned, atol=1e-12)
        np.testing.assert_allclose(integral.path_bias, [0.1 * share, 0.0], atol=1e-12)


def test_a_slow_target_does_not_turn_b(cfg: Config) -> None:
    """Below MIN_HEADING_SPEED_MPS the heading is noise: b_P holds its direction in I, and the
    next trusted heading turns it only by the change from the last trusted one."""
    integral = TrackingIntegral(with_integral(cfg, integral_gain_ps=0.5, integral_path_share=1.0))
    target, load = np.zeros(3), np.array([0.2, 0.0, 1.4])
    east = np.array([1.0, 0.0, 0.0])
    for k in range(51):
        integral.update(0.02 * k, load, target, 0.0, v_T_I=east)
    crawl = 0.5 * MIN_HEADING_SPEED_MPS * np.array([0.0, -1.0, 0.0])  # slowly south
    np.testing.assert_allclose(
        integral.update(1.02, target, target, 0.0, v_T_I=crawl), [0.1, 0.0], atol=1e-12
    )
    np.testing.assert_allclose(
        integral.update(1.04, target, target, 0.0, v_T_I=-east), [-0.1, 0.0], atol=1e-12
    )


def _circle_offset(cfg: Config, seconds: float = 40.0) -> tuple[float, float]:
    """Mean (along, outward) offset [m] of the load from a target on a circle, 1.8 m/s at
    15 deg/s counter-clockwise (radius 6.9 m), over the last 6 s: the NMPC flies the model's
    RK4 twin with the vehicle's drag added; the target is predicted exactly."""
    model = dyn.ModelParams.from_config(cfg)
    speed, rate = 1.8, math.radians(15.0)
    radius = speed / rate
    tracker = NmpcTracker(cfg)
    dt = 1.0 / cfg.control.rate_hz
    z = cfg.target.height_m + cfg.nmpc.z_des_m + cfg.load.cable_length_m
    x = dyn.hover_state(np.array([radius, 0.0, z]), math.pi / 2)
    x[4] = speed  # flying along with the target from the start

    def target(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = rate * t
        p = np.column_stack(
            [radius * np.cos(a), radius * np.sin(a), np.full(a.shape, cfg.target.height_m)]
        )
        v = np.column_stack([-speed * np.sin(a), speed * np.cos(a), np.zeros(a.shape)])
        return p, v

    offsets = []
    for k in range(round(seconds / dt)):
        t = k * dt
        s = _state(t, x, cfg, 0.0)
        times = t + 0.05 * np.arange(31)
        p, v = target(times)
        s.prediction = TargetPrediction(t=t, times=times, p_T_I=p, v_T_I=v)
        sp = tracker.update(t, s)
        x = dyn.predict_state(x, np.array([sp.roll, sp.pitch, sp.yaw, sp.climb_mps]), dt, model)
        x[3:5] -= (DRAG_NSPM / cfg.vehicle.mass_kg) * x[3:5] * dt
        if t + dt >= seconds - 6.0:
            p_now, v_now = target(np.array([t + dt]))
            d = dyn.load_position(x, model)[:2] - p_now[0, :2]
            along = v_now[0, :2] / speed
            offsets.append((float(d @ along), float(d @ np.array([along[1], -along[0]]))))
    mean = np.mean(offsets, axis=0)
    return float(mean[0]), float(mean[1])


@pytest.mark.parametrize(
    ("share", "out_min", "out_max"),
    [(0.0, 0.1, 1.0), (0.5, -0.03, 0.03)],
    ids=["integral-in-I-settles-outside-the-curve", "path-frame-part-holds-the-turn"],
)
def test_a_steady_turn_leaves_no_offset_with_the_path_frame_part(
    cfg: Config, share: float, out_min: float, out_max: float
) -> None:
    """In a steady turn the load's offset turns with the target. An integrator fixed in I must
    keep integrating to follow it and leaves the load outside the curve; with half the gain in
    the path frame the offset goes (both the outward and the along-path parts). Measured: 0.134 m
    outside with the integrator of I alone (omega |b| / k_i), 0.006 m inside and 0.017 m ahead
    with the path-frame part (b_I and b_P trade a slowly decaying oscillation in a turn)."""
    along, out = _circle_offset(with_integral(cfg, integral_gain_ps=0.5, integral_path_share=share))
    assert out_min < out < out_max, (along, out)
    if share > 0.0:
        assert abs(along) < 0.03, (along, out)
