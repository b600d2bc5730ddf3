"""The search for a target: the expanding square, its speed limit, and where a lost target is
looked for again."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavdrop.app.mission import WaypointController, expanding_square, lost_target_guess
from uavdrop.config import Config, load_config
from uavdrop.control.pid import CascadedPid
from uavdrop.state import LoadEstimate, SharedState, TargetPrediction, TargetTrack, VehicleState


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


def test_expanding_square_corners_around_its_centre() -> None:
    points = expanding_square(np.array([10.0, -2.0, 0.0]), leg_m=3.0, legs=6)
    corners = [(13, -2), (13, 1), (7, 1), (7, -5), (16, -5), (16, 4)]  # legs 3, 3, 6, 6, 9, 9
    np.testing.assert_allclose([p[:2] for p in points], corners)


def _flying_east(speed_mps: float, t: float = 1.0) -> tuple[VehicleState, LoadEstimate]:
    vehicle = VehicleState(
        t=t,
        p_I=np.array([0.0, 0.0, 5.0]),
        v_I=np.array([speed_mps, 0.0, 0.0]),
        rpy=(0.0, 0.0, math.pi / 2),
        t_position=t,
        t_attitude=t,
    )
    load = LoadEstimate(
        t=t,
        n_I=np.array([0.0, 0.0, -1.0]),
        ndot_I=np.zeros(3),
        eta_L=(0.0, 0.0),
        etadot_L=(0.0, 0.0),
    )
    return vehicle, load


@pytest.mark.parametrize(
    ("limit", "speed", "braking"),
    [(3.0, 3.0, False), (3.0, 4.0, True), (None, 4.0, False)],
    ids=["at-search-speed", "faster-than-search", "default-pid-limit"],
)
def test_waypoint_speed_limit(
    cfg: Config, limit: float | None, speed: float, braking: bool
) -> None:
    """Flying east at the limit towards a far point east, the velocity error is zero: level;
    faster than the limit, it tilts back (ENU, yaw north: a negative roll brakes eastward)."""
    pid = CascadedPid(cfg, limit)
    vehicle, load = _flying_east(speed)
    far_east = TargetTrack(t=1.0, p_T_I=np.array([100.0, 0.0, cfg.target.height_m]))
    sp = pid.update(1.0, vehicle, load, far_east)
    if braking:
        assert sp.roll < -math.radians(1.0)
    else:
        assert abs(sp.roll) < 1e-9 and abs(sp.pitch) < 1e-9
    if limit is None:
        assert cfg.control.pid.max_speed_mps == speed


def _state(prediction: bool, target: bool) -> SharedState:
    s = SharedState()
    s.vehicle, _ = _flying_east(0.0)
    if prediction:
        times = 1.0 + 0.05 * np.arange(31)
        p = np.column_stack([2.0 * (times - 1.0), np.full(31, 4.0), np.full(31, 0.4)])
        v = np.tile([2.0, 0.0, 0.0], (31, 1))
        s.prediction = TargetPrediction(t=1.0, times=times, p_T_I=p, v_T_I=v)
    if target:
        s.target = TargetTrack(t=1.0, p_T_I=np.array([-3.0, 4.0, 0.4]))
    return s


@pytest.mark.parametrize(
    ("prediction", "target", "t", "expected"),
    [
        (True, True, 1.5, (1.0, 4.0)),  # inside the horizon: 2 m/s for 0.5 s
        (True, True, 10.0, (3.0, 4.0)),  # held at the horizon's end (1.5 s)
        (False, True, 10.0, (-3.0, 4.0)),  # no prediction: the last position
        (False, False, 10.0, (0.0, 0.0)),  # nothing: where the vehicle is
    ],
    ids=["in-horizon", "after-horizon", "track-only", "nothing"],
)
def test_lost_target_guess(
    prediction: bool, target: bool, t: float, expected: tuple[float, float]
) -> None:
    guess = lost_target_guess(_state(prediction, target), t)
    np.testing.assert_allclose(guess[:2], expected, atol=1e-12)


@pytest.mark.parametrize(
    ("above_takeoff_m", "sign"),
    [(-3.6, 1.0), (0.0, 0.0), (2.0, -1.0)],
    ids=["climbs-from-tracking-height", "holds-takeoff-height", "descends-from-above"],
)
def test_waypoints_fly_at_the_takeoff_height(
    cfg: Config, above_takeoff_m: float, sign: float
) -> None:
    """The search and return hold [mission] takeoff_alt_m (6.5 m), not the tracking height (the
    load z_des above the box top: 2.9 m for the vehicle): climb below it, hold at it, descend
    above it."""
    controller = WaypointController(cfg, [np.array([100.0, 0.0, 0.0])])
    s = SharedState()
    s.vehicle, s.load = _flying_east(0.0)
    s.vehicle.p_I[2] = cfg.mission.takeoff_alt_m + above_takeoff_m
    climb = controller.update(1.0, s).climb_mps
    assert climb == pytest.approx(0.0, abs=1e-9) if sign == 0.0 else climb * sign > 0.5


def test_lost_target_guess_ignores_a_non_finite_prediction() -> None:
    s = _state(prediction=True, target=False)
    assert s.prediction is not None
    s.prediction.p_T_I[:] = np.nan
    np.testing.assert_array_equal(lost_target_guess(s, 1.2), s.vehicle.p_I)


@pytest.mark.parametrize(
    ("accel", "tilt_deg"),
    [(1.0, math.degrees(math.atan(1.0 / 9.80665))), (None, 25.0)],
    ids=["waypoint-accel-limit", "tilt-limit"],
)
def test_waypoint_acceleration_limit(cfg: Config, accel: float | None, tilt_deg: float) -> None:
    """At rest, a far point east asks for full acceleration: the tilt is atan(a_max / g), with
    a_max the given limit or, without one, the vehicle's 25 deg tilt limit (ENU, yaw north: a
    positive roll accelerates east)."""
    pid = CascadedPid(cfg, 10.0, accel)  # a 10 m/s speed error saturates either limit
    vehicle, load = _flying_east(0.0)
    far_east = TargetTrack(t=1.0, p_T_I=np.array([100.0, 0.0, cfg.target.height_m]))
    sp = pid.update(1.0, vehicle, load, far_east)
    assert math.degrees(sp.roll) == pytest.approx(tilt_deg, abs=1e-6)
    assert abs(sp.pitch) < 1e-9
