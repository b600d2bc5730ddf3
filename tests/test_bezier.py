"""Bezier target prediction (Eq. 11-14) and its constant-velocity fallback, against closed forms."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from uavdrop.config import BezierConfig
from uavdrop.prediction.bezier import BezierPredictor, bernstein
from uavdrop.prediction.window import TargetWindow, predict_const_velocity

H = 0.4  # known target height h [m]
RATE_HZ = 30.0
T0 = 1000.0  # a monotonic clock is far from zero

BASE = BezierConfig(
    window=20,
    order=5,
    horizon_s=1.5,
    v_max_mps=3.0,
    a_max_mps2=3.0,
    recency_s=1.2,
    pin_weight=1.0,
    accel_weight_s3=0.0,
    jerk_weight_s5=0.0,
    const_vel_samples=10,
    max_iterations=50,
)

Path = Callable[[float], tuple[float, float]]


def make(**changes: float) -> BezierPredictor:
    return BezierPredictor(dataclasses.replace(BASE, **changes), height_m=H)


def feed(predictor: BezierPredictor, path: Path, count: int, t0: float = T0) -> float:
    """Add ``count`` samples of ``path`` (time relative to t0) at RATE_HZ; return t_N."""
    t = t0
    for k in range(count):
        t = t0 + k / RATE_HZ
        assert predictor.add(t, path(t - t0))
    return t


def line(p0: tuple[float, float], v: tuple[float, float]) -> Path:
    return lambda s: (p0[0] + v[0] * s, p0[1] + v[1] * s)


def parabola(p0: tuple[float, float], v0: tuple[float, float], a: tuple[float, float]) -> Path:
    return lambda s: tuple(p + w * s + 0.5 * c * s * s for p, w, c in zip(p0, v0, a, strict=True))  # type: ignore[return-value]


def circle(radius: float, speed: float, sign: float) -> Path:
    omega = sign * speed / radius
    return lambda s: (radius * math.cos(omega * s), radius * math.sin(omega * s))


@pytest.mark.parametrize("order", [2, 5, 12], ids=["n2", "n5", "n12"])
def test_bernstein_matches_the_closed_form(order: int) -> None:
    tau = np.linspace(0.0, 1.0, 11)
    got = bernstein(tau, order)
    want = np.array(
        [
            [math.comb(order, i) * x**i * (1 - x) ** (order - i) for i in range(order + 1)]
            for x in tau
        ]
    )
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-12)


REGULARISED = {"accel_weight_s3": 1e-3, "jerk_weight_s5": 1e-2}


@pytest.mark.parametrize(
    ("velocity", "weights"),
    [
        ((1.0, -0.5), {}),
        ((1.0, -0.5), REGULARISED),
        ((0.0, 0.0), {}),
        ((-2.0, 1.5), {}),
        ((3.0, -3.0), REGULARISED),
    ],
    ids=["diagonal", "diagonal_regularised", "standing", "fast", "at_the_bound"],
)
def test_constant_velocity_is_predicted_exactly(
    velocity: tuple[float, float], weights: dict[str, float]
) -> None:
    predictor = make(**weights)
    path = line((5.0, -2.0), velocity)
    t_n = feed(predictor, path, 20)
    prediction = predictor.predict([t_n + 0.5, t_n + 1.0])
    assert prediction.method == "bezier"
    for row, ahead in enumerate((0.5, 1.0)):
        x, y = path(t_n - T0 + ahead)
        np.testing.assert_allclose(prediction.p_T_I[row], [x, y, H], atol=1e-5)
        np.testing.assert_allclose(prediction.v_T_I[row], [*velocity, 0.0], atol=1e-5)


@pytest.mark.parametrize(
    ("order", "jerk_weight"),
    [(2, 0.0), (3, 0.0), (5, 0.0), (5, 1e-2)],
    ids=["n2", "n3", "n5", "n5_jerk_regularised"],
)
def test_constant_acceleration_is_predicted_exactly(order: int, jerk_weight: float) -> None:
    # |v| <= 2.7 m/s and |a| <= 1 m/s^2 over the whole [t_1, t_p]: inside the bounds of Eq. 14.
    v0, a = (0.5, -1.0), (1.0, 0.8)
    predictor = make(order=order, jerk_weight_s5=jerk_weight)
    path = parabola((1.0, 2.0), v0, a)
    t_n = feed(predictor, path, 20)
    times = t_n + np.array([0.0, 0.5, 1.0, 1.5])
    prediction = predictor.predict(times)
    assert prediction.method == "bezier"
    for row, t in enumerate(times):
        s = t - T0
        np.testing.assert_allclose(prediction.p_T_I[row, :2], path(s), atol=1e-5)
        np.testing.assert_allclose(
            prediction.v_T_I[row, :2], [v0[0] + a[0] * s, v0[1] + a[1] * s], atol=1e-5
        )
    curve = predictor.last_curve
    assert curve is not None
    np.testing.assert_allclose(curve.acceleration([t_n]), [a], atol=1e-4)


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["counter_clockwise", "clockwise"])
def test_circle_is_predicted_better_than_constant_velocity(sign: float) -> None:
    # 2 m/s on a 4 m circle: centripetal 1 m/s^2; constant velocity misses by about 0.5 m in 1 s.
    path = circle(4.0, 2.0, sign)
    predictor = make(jerk_weight_s5=1e-2)
    t_n = feed(predictor, path, 20)
    truth = np.array(path(t_n - T0 + 1.0))
    bezier = predictor.predict([t_n + 1.0])
    const_vel = predict_const_velocity(
        predictor.window, [t_n + 1.0], height_m=H, samples=10, v_max_mps=3.0
    )
    err_bezier = np.linalg.norm(bezier.p_T_I[0, :2] - truth)
    err_const_vel = np.linalg.norm(const_vel.p_T_I[0, :2] - truth)
    assert err_const_vel > 0.4
    assert err_bezier < 0.4 * err_const_vel


@pytest.mark.parametrize(
    "path",
    [
        line((0.0, 0.0), (6.0, -4.5)),
        parabola((0.0, 0.0), (0.0, 0.0), (12.0, -9.0)),
        lambda s: (0.4 * math.copysign(1.0, math.sin(40 * s)), 0.0),
        circle(0.5, 2.5, 1.0),
    ],
    ids=["too_fast", "too_sharp", "zigzag", "tight_circle"],
)
def test_eq14_bounds_hold_even_when_the_data_violate_them(path: Path) -> None:
    predictor = make(jerk_weight_s5=1e-2)
    t_n = feed(predictor, path, 20)
    grid = t_n + np.linspace(0.0, 1.5, 31)
    prediction = predictor.predict(grid)
    assert prediction.method == "bezier", predictor.last_reason
    curve = predictor.last_curve
    assert curve is not None
    assert np.abs(curve.control_velocities()).max() <= 3.0 * (1 + 1e-5)
    assert np.abs(curve.control_accelerations()).max() <= 3.0 * (1 + 1e-5)
    # The hull property: the curve's own velocity is bounded too.
    assert np.abs(prediction.v_T_I[:, :2]).max() <= 3.0 * (1 + 1e-5)
    assert np.abs(curve.acceleration(grid)).max() <= 3.0 * (1 + 1e-5)


def test_the_pin_holds_the_curve_at_the_newest_sample() -> None:
    # A straight run whose newest sample jumps 0.3 m sideways.
    def kinked(s: float) -> tuple[float, float]:
        return (1.0 * s, 0.3 if s > 18.5 / RATE_HZ else 0.0)

    gaps = {}
    for pin in (0.0, 1e4):
        predictor = make(pin_weight=pin)
        t_n = feed(predictor, kinked, 20)
        p_n = predictor.predict([t_n]).p_T_I[0, :2]
        gaps[pin] = float(np.linalg.norm(p_n - kinked(t_n - T0)))
    assert gaps[1e4] < 2e-3
    assert gaps[0.0] > 0.05


@pytest.mark.parametrize(
    "weights",
    [{}, {"accel_weight_s3": 3e-5, "jerk_weight_s5": 1e-2}],
    ids=["bounds_only", "regularised"],
)
def test_noise_only_stays_within_the_bounds(weights: dict[str, float]) -> None:
    predictor = make(**weights)
    rng = np.random.default_rng(7)
    for k in range(150):
        t = T0 + k / RATE_HZ
        predictor.add(t, rng.normal(0.0, 0.05, size=2))
        if k < 20:
            continue
        grid = t + np.linspace(0.0, 1.5, 16)
        prediction = predictor.predict(grid)
        curve = predictor.last_curve
        assert curve is not None
        assert np.abs(prediction.v_T_I).max() <= 3.0 * (1 + 1e-5)
        assert np.abs(curve.acceleration(grid)).max() <= 3.0 * (1 + 1e-5)


def test_regularisation_tames_noise() -> None:
    rms = {}
    for name, weights in (
        ("none", {}),
        ("both", {"accel_weight_s3": 3e-5, "jerk_weight_s5": 1e-2}),
    ):
        predictor = make(**weights)
        rng = np.random.default_rng(7)
        errors = []
        for k in range(150):
            t = T0 + k / RATE_HZ
            predictor.add(t, rng.normal(0.0, 0.05, size=2))
            if k >= 20:
                errors.append(np.linalg.norm(predictor.predict([t + 1.0]).p_T_I[0, :2]))
        rms[name] = math.sqrt(np.mean(np.square(errors)))
    assert rms["both"] < 0.5 * rms["none"]


def test_a_saturated_fit_is_the_steepest_allowed_line() -> None:
    # Data at 4.5 m/s against u_max = 3: the QP's optimum is the line of slope 3 m/s through the
    # weighted mean of the samples (every velocity bound active, zero acceleration).
    predictor = make(accel_weight_s3=1e-3)
    t_n = feed(predictor, line((1.0, -1.0), (4.5, 0.0)), 20)
    times = predictor.window.times.copy()
    xy = predictor.window.xy.copy()
    w = np.tanh(1.2 / (t_n - times[:-1]))
    w = np.append(w, 1.0 + BASE.pin_weight)
    t_mean, x_mean = np.average(times, weights=w), np.average(xy[:, 0], weights=w)
    grid = t_n + np.array([0.0, 0.5, 1.0])
    prediction = predictor.predict(grid)
    assert prediction.method == "bezier"
    np.testing.assert_allclose(prediction.p_T_I[:, 0], x_mean + 3.0 * (grid - t_mean), atol=1e-4)
    np.testing.assert_allclose(prediction.p_T_I[:, 1], -1.0, atol=1e-6)
    np.testing.assert_allclose(prediction.v_T_I[:, 0], 3.0, atol=1e-4)


@pytest.mark.parametrize(
    ("weights", "shrinks"),
    [({}, False), ({"accel_weight_s3": 0.1}, True), ({"jerk_weight_s5": 10.0}, False)],
    ids=["none", "acceleration", "jerk"],
)
def test_regularisers_on_a_parabola(weights: dict[str, float], shrinks: bool) -> None:
    # Constant acceleration (1, -0.5) m/s^2: the acceleration penalty pulls it towards zero, the
    # jerk penalty costs nothing on it and leaves the fit exact.
    predictor = make(**weights)
    t_n = feed(predictor, parabola((0.0, 0.0), (0.3, 0.0), (1.0, -0.5)), 20)
    predictor.predict([t_n])
    curve = predictor.last_curve
    assert curve is not None
    accel = curve.control_accelerations()
    if shrinks:
        assert np.abs(accel[:, 0]).max() < 0.8
    else:
        np.testing.assert_allclose(accel, [[1.0, -0.5]] * 4, atol=1e-4)


@pytest.mark.parametrize("count", [1, 2, 5], ids=["one", "two", "five"])
def test_a_short_window_falls_back_to_constant_velocity(count: int) -> None:
    predictor = make()
    path = line((2.0, 1.0), (1.0, -2.0))
    t_n = feed(predictor, path, count)
    prediction = predictor.predict([t_n, t_n + 1.0])
    assert prediction.method == "const_vel"
    assert predictor.last_reason == f"window holds {count} samples, the fit needs order + 1 = 6"
    assert predictor.last_curve is None
    want_v = (0.0, 0.0) if count == 1 else (1.0, -2.0)
    np.testing.assert_allclose(prediction.v_T_I, [[*want_v, 0.0]] * 2, atol=1e-9)
    x, y = path(t_n - T0)
    np.testing.assert_allclose(prediction.p_T_I[0], [x, y, H], atol=1e-9)
    np.testing.assert_allclose(prediction.p_T_I[1], [x + want_v[0], y + want_v[1], H], atol=1e-9)


def test_a_failed_solve_falls_back_to_constant_velocity_and_says_why() -> None:
    # 6 m/s violates u_max = 3, so the solver is needed; one iteration cannot converge.
    predictor = make(max_iterations=1)
    t_n = feed(predictor, line((0.0, 0.0), (6.0, 0.0)), 20)
    prediction = predictor.predict([t_n, t_n + 1.0])
    assert prediction.method == "const_vel"
    assert predictor.last_reason == "clarabel status MaxIterations"
    # The fallback's velocity is clipped to the box of Eq. 14 too.
    np.testing.assert_allclose(prediction.v_T_I[0], [3.0, 0.0, 0.0], atol=1e-9)
    # The line is anchored at the mean of the newest 10 samples, 4.5 frames before t_N.
    lag = 4.5 / RATE_HZ
    np.testing.assert_allclose(
        prediction.p_T_I[1, :2], [6.0 * (t_n - T0 - lag) + 3.0 * (1.0 + lag), 0.0], atol=1e-9
    )


@pytest.mark.parametrize(
    ("dt", "p"),
    [
        (0.1, (math.nan, 0.0)),
        (0.1, (0.0, math.inf)),
        (math.nan, (0.0, 0.0)),
        (0.0, (9.0, 9.0)),
        (-0.2, (9.0, 9.0)),
    ],
    ids=["nan_x", "inf_y", "nan_time", "duplicate_time", "older_time"],
)
def test_bad_samples_are_dropped_and_the_prediction_survives(
    dt: float, p: tuple[float, float]
) -> None:
    predictor = make()
    path = line((0.0, 0.0), (1.0, 0.5))
    t_n = feed(predictor, path, 20)
    assert predictor.add(t_n + dt, p) is False
    assert predictor.window.dropped == 1
    assert len(predictor.window) == 20
    assert predictor.window.newest_t == t_n
    prediction = predictor.predict([t_n + 1.0])
    assert prediction.method == "bezier"
    np.testing.assert_allclose(prediction.p_T_I[0, :2], path(t_n - T0 + 1.0), atol=1e-5)


def test_the_window_keeps_the_newest_samples_in_order() -> None:
    window = TargetWindow(3)
    for k in range(5):
        window.add(float(k), (10.0 * k, -float(k), 99.0))
    np.testing.assert_array_equal(window.times, [2.0, 3.0, 4.0])
    np.testing.assert_array_equal(window.xy, [[20.0, -2.0], [30.0, -3.0], [40.0, -4.0]])
    with pytest.raises(ValueError, match="read-only"):
        window.times[0] = 0.0
    window.clear()
    assert len(window) == 0
    assert window.newest_t == -math.inf


def test_const_velocity_uses_only_the_newest_samples() -> None:
    window = TargetWindow(20)
    for k in range(20):  # 1 m/s east for 14 samples, then 2 m/s north
        t = k / RATE_HZ
        xy = (t, 0.0) if k < 14 else (13 / RATE_HZ, 2.0 * (t - 13 / RATE_HZ))
        window.add(t, xy)
    prediction = predict_const_velocity(
        window, [window.newest_t + 1.0], height_m=H, samples=6, v_max_mps=5.0
    )
    np.testing.assert_allclose(prediction.v_T_I[0], [0.0, 2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(prediction.p_T_I[0], [13 / RATE_HZ, 2.0 * (1 + 6 / RATE_HZ), H])


def test_the_prediction_contract() -> None:
    predictor = make()
    t_n = feed(predictor, line((0.0, 0.0), (1.0, 0.0)), 20)
    times = t_n + np.linspace(0.0, 1.5, 7)
    prediction = predictor.predict(times)
    assert prediction.t == t_n
    np.testing.assert_array_equal(prediction.times, times)
    assert prediction.p_T_I.shape == (7, 3)
    assert prediction.v_T_I.shape == (7, 3)
    np.testing.assert_array_equal(prediction.p_T_I[:, 2], H)
    np.testing.assert_array_equal(prediction.v_T_I[:, 2], 0.0)
    assert prediction.method == "bezier"
    assert predictor.last_reason == ""
    single = predictor.predict(t_n + 0.25)
    assert single.p_T_I.shape == (1, 3)


@pytest.mark.parametrize(
    "offsets",
    [[-0.1, 0.5], [0.0, 1.6], [0.0, math.nan]],
    ids=["before_t_N", "after_t_p", "nan"],
)
def test_times_outside_the_horizon_are_refused(offsets: list[float]) -> None:
    predictor = make()
    t_n = feed(predictor, line((0.0, 0.0), (1.0, 0.0)), 20)
    with pytest.raises(ValueError, match=r"within \[t_N, t_p\]"):
        predictor.predict(t_n + np.array(offsets))


def test_empty_inputs_are_refused() -> None:
    predictor = make()
    with pytest.raises(ValueError, match="no target samples yet"):
        predictor.predict([0.0])
    t_n = feed(predictor, line((0.0, 0.0), (1.0, 0.0)), 20)
    with pytest.raises(ValueError, match="times is empty"):
        predictor.predict([])
    predictor.reset()
    with pytest.raises(ValueError, match="no target samples yet"):
        predictor.predict([t_n])
    with pytest.raises(ValueError, match="target window is empty"):
        predict_const_velocity(TargetWindow(3), [0.0], height_m=H, samples=3, v_max_mps=1.0)


def test_a_window_shorter_than_the_order_is_a_config_error() -> None:
    with pytest.raises(ValueError, match=r"\[bezier\] window = 5 is shorter than order \+ 1 = 6"):
        make(window=5)
