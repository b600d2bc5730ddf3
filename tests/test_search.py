"""The search for a target: the expanding square, its speed limit, and where a lost target is
looked for again."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from release_rig import hanging_load

from uavdrop.app.mission import Drift, WaypointController, expanding_square, lost_target_guess
from uavdrop.config import Config, load_config
from uavdrop.control.pid import CascadedPid
from uavdrop.sim.flight import fly_sim
from uavdrop.sim.scenario import load_scenario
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
    load = hanging_load(t)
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
    ("prediction", "target", "t", "expected", "velocity"),
    [
        (True, True, 1.5, (1.0, 4.0), (2.0, 0.0)),  # inside the horizon: 2 m/s for 0.5 s
        (True, True, 10.0, (3.0, 4.0), (2.0, 0.0)),  # held at the horizon's end (1.5 s)
        (False, True, 10.0, (-3.0, 4.0), (0.0, 0.0)),  # no prediction: the last position
        (False, False, 10.0, (0.0, 0.0), (0.0, 0.0)),  # nothing: where the vehicle is
    ],
    ids=["in-horizon", "after-horizon", "track-only", "nothing"],
)
def test_lost_target_guess(
    prediction: bool,
    target: bool,
    t: float,
    expected: tuple[float, float],
    velocity: tuple[float, float],
) -> None:
    guess, v = lost_target_guess(_state(prediction, target), t)
    np.testing.assert_allclose(guess[:2], expected, atol=1e-12)
    np.testing.assert_allclose(v[:2], velocity, atol=1e-12)


@pytest.mark.parametrize(
    ("t", "expected"),
    [(4.0, (10.0, 2.0)), (6.5, (15.0, 4.5)), (30.0, (18.0, 6.0))],
    ids=["at-the-loss", "2.5-s-later", "after-the-chase"],
)
def test_a_lost_target_is_searched_for_where_its_velocity_takes_it(
    cfg: Config, t: float, expected: tuple[float, float]
) -> None:
    """Lost at 4 s at (10, 2) going 2 m/s east and 1 m/s north, chased for 4 s: the search's
    point moves with it, 2.5 s later to (15, 4.5), and stops 4 s on at (18, 6)."""
    drift = Drift(np.array([2.0, 1.0, 0.0]), 4.0, 4.0)
    search = WaypointController(cfg, [np.array([10.0, 2.0, 0.0])], drift=drift)
    np.testing.assert_allclose(search.point_at(t)[:2], expected, atol=1e-12)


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
    guess, velocity = lost_target_guess(s, 1.2)
    np.testing.assert_array_equal(guess, s.vehicle.p_I)
    np.testing.assert_array_equal(velocity, np.zeros(3))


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


@pytest.mark.parametrize(
    ("chase_s", "found_again"),
    [(4.0, True), (0.0, False)],
    ids=["chased-found-again", "not-chased-lost"],
)
def test_a_target_hidden_while_it_drives_on_is_found_where_it_went(
    tmp_path: Path, chase_s: float, found_again: bool
) -> None:
    """Tracked at 1.8 m/s on a near-straight drive, the target is hidden for 6 s (it drives
    10.8 m, out of the 9 x 7 m view). Searched for where its velocity takes it, it is in the
    camera's view when it shows again and tracked within 4 s; searched for where it was lost,
    the expanding square flies away from it (its first leg goes east) and it is not seen again
    within the flight's 35 s. The camera pipeline runs (the truth estimates see the target at
    any distance)."""
    path = tmp_path / "hidden.toml"
    path.write_text(
        "duration_s = 35.0\nseed = 2\n"
        "[config.sim.wind]\nmean_mps = [0.0, 0.0, 0.0]\ngust_intensity_mps = 0.0\n"
        "[config.sim.target]\nmean_speed_mps = 1.8\npeak_speed_mps = 1.8\n"
        "circle_turn_rate_dps = 2.0\n"
        f"[config.mission]\nsearch_chase_s = {chase_s}\n"
        '[[faults]]\nt_s = 14.0\nkind = "target_occluded"\nduration_s = 6.0\n'
    )
    summary = fly_sim(load_scenario(path), fast=True).as_dict()
    phases = [(name, t) for name, t in summary["phases"]]
    lost_at = next(t for name, t in phases if name == "search" and t > 14.0)
    assert lost_at < 20.0  # lost while hidden
    seen_again = [t for name, t in phases if name == "approach" and t > lost_at]
    tracked_again = [t for name, t in phases if name == "track" and t > lost_at]
    if found_again:
        assert seen_again and seen_again[0] < 21.0  # in view as it shows again at 20 s
        assert tracked_again and tracked_again[0] < 24.0
    else:
        assert not seen_again
