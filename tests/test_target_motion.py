"""The simulated ground target: limits over long seeded runs, repeatability, scripts, its box."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavdrop.config import load_config
from uavdrop.sim.target import DriveSegment, GroundTarget, TargetMotion

BOX = (0.6, 0.45)
H = 0.4


def drive(target: GroundTarget, seconds: float, dt: float) -> dict[str, np.ndarray]:
    """Step the target and record time, position, velocity, heading, speed, turn rate."""
    rows = []
    for _ in range(round(seconds / dt)):
        target.step(dt)
        rows.append(
            (
                target.t,
                *target.p_I[:2],
                *target.v_I[:2],
                target.heading_rad,
                target.speed_mps,
                target.turn_rate_rps,
            )
        )
    a = np.array(rows)
    names = ("t", "x", "y", "vx", "vy", "psi", "speed", "rate")
    return {n: a[:, i] for i, n in enumerate(names)}


LIMITS = [
    TargetMotion(seed=1),
    TargetMotion(seed=2, mean_speed_mps=1.0, peak_speed_mps=2.0, max_accel_mps2=0.5),
    TargetMotion(seed=3, mean_speed_mps=2.0, peak_speed_mps=3.0, max_turn_rate_dps=120.0),
]


@pytest.mark.parametrize("motion", LIMITS, ids=["defaults", "slow-gentle", "fast-twisty"])
def test_random_drive_stays_within_its_limits_and_averages_the_mean_speed(
    motion: TargetMotion,
) -> None:
    dt = 0.02
    run = drive(GroundTarget(motion, BOX, H), 3000.0, dt)
    speed = np.hypot(run["vx"], run["vy"])
    assert speed.max() <= motion.peak_speed_mps + 1e-12
    assert speed.max() >= 0.95 * motion.peak_speed_mps  # it does reach its peaks
    assert run["speed"].min() >= 0.0
    accel = np.hypot(np.diff(run["vx"]), np.diff(run["vy"])) / dt
    assert accel.max() <= motion.max_accel_mps2 * (1 + 1e-9)
    turn = np.abs(np.remainder(np.diff(run["psi"]) + math.pi, 2 * math.pi) - math.pi) / dt
    assert turn.max() <= math.radians(motion.max_turn_rate_dps) * (1 + 1e-9)
    assert float(speed.mean()) == pytest.approx(motion.mean_speed_mps, abs=0.06)
    # the driver turns back beyond the arena: it never wanders off
    dist = np.hypot(run["x"] - motion.start_I[0], run["y"] - motion.start_I[1])
    assert dist.max() <= motion.arena_radius_m + 15.0


def test_position_integrates_the_velocity() -> None:
    dt = 0.01
    run = drive(GroundTarget(TargetMotion(seed=4), BOX, H), 200.0, dt)
    # trapezoidal integral of the velocity samples vs the recorded path
    x = (
        run["x"][0]
        + np.concatenate([[0.0], np.cumsum(0.5 * (run["vx"][1:] + run["vx"][:-1]))]) * dt
    )
    assert np.abs(x - run["x"]).max() < 0.01


def test_same_seed_same_drive_other_seed_other_drive() -> None:
    a, b, c = (drive(GroundTarget(TargetMotion(seed=s), BOX, H), 60.0, 0.05) for s in (9, 9, 10))
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["y"], b["y"])
    assert not np.allclose(a["x"], c["x"])


def test_scripted_straight_run_ramps_at_the_acceleration_limit() -> None:
    motion = TargetMotion(
        max_accel_mps2=1.0, segments=(DriveSegment(5.0, 2.0, 0.0),), start_I=(1.0, 2.0)
    )
    target = GroundTarget(motion, BOX, H)  # heading north by default
    run = drive(target, 5.0, 0.01)
    # 2 s ramp to 2 m/s (2 m), then 3 s at 2 m/s (6 m)
    assert run["speed"][-1] == pytest.approx(2.0)
    assert run["y"][-1] == pytest.approx(2.0 + 8.0, abs=0.02)
    assert run["x"][-1] == pytest.approx(1.0, abs=1e-9)
    drive(target, 5.0, 0.01)  # after the script it stops, braking at 1 m/s^2: 2 m more
    assert target.speed_mps == 0.0
    assert target.y == pytest.approx(2.0 + 10.0, abs=0.03)


def test_scripted_turn_drives_a_circle_of_radius_speed_over_rate() -> None:
    speed, rate_dps = 1.0, 30.0
    motion = TargetMotion(segments=(DriveSegment(100.0, speed, rate_dps),))
    target = GroundTarget(motion, BOX, H)
    drive(target, 5.0, 0.005)  # past the ramp
    lap = drive(target, 360.0 / rate_dps, 0.005)
    centre = np.array([lap["x"].mean(), lap["y"].mean()])
    radius = np.hypot(lap["x"] - centre[0], lap["y"] - centre[1])
    assert radius.mean() == pytest.approx(speed / math.radians(rate_dps), rel=1e-4)
    assert radius.std() < 1e-4
    assert lap["rate"] == pytest.approx(math.radians(rate_dps))


def test_fast_turn_is_limited_by_the_lateral_acceleration() -> None:
    motion = TargetMotion(max_accel_mps2=1.0, segments=(DriveSegment(20.0, 2.5, 60.0),))
    run = drive(GroundTarget(motion, BOX, H), 20.0, 0.01)
    # 60 deg/s at 2.5 m/s would need 2.6 m/s^2 centripetal
    assert (run["speed"] * np.abs(run["rate"])).max() <= 1.0 + 1e-9
    assert run["speed"][-1] == pytest.approx(2.5)  # braking is not needed: the turn widens
    assert np.abs(run["rate"][-1]) < math.radians(20.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mean_speed_mps": 3.0}, "mean_speed_mps"),
        ({"max_accel_mps2": 0.0}, "max_accel_mps2"),
        ({"segments": (DriveSegment(1.0, 3.0, 0.0),)}, "segment 0: speed_mps"),
        (
            {"segments": (DriveSegment(1.0, 1.0, 0.0), DriveSegment(0.0, 1.0, 0.0))},
            "segment 1: duration_s",
        ),
        ({"segments": (DriveSegment(1.0, 1.0, 90.0),)}, "max_turn_rate_dps"),
    ],
    ids=["mean-above-peak", "no-accel", "segment-too-fast", "empty-segment", "segment-turns-fast"],
)
def test_bad_motion_is_refused_with_a_clear_message(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TargetMotion(**kwargs)  # type: ignore[arg-type]


def test_box_corners_follow_position_and_heading() -> None:
    motion = TargetMotion(segments=(DriveSegment(10.0, 0.0, 0.0),), start_I=(3.0, 4.0))
    target = GroundTarget(motion, BOX, H)  # heading north: length along y
    corners = target.box_corners_I
    assert corners == pytest.approx(
        np.array([[2.775, 4.3, H], [2.775, 3.7, H], [3.225, 3.7, H], [3.225, 4.3, H]])
    )
    assert target.box_contains(3.2, 4.25)
    assert not target.box_contains(3.25, 4.0)  # beyond the half-width 0.225 east
    assert target.box_contains(3.0, 4.29)
    assert target.p_I == pytest.approx([3.0, 4.0, H])


def test_box_of_a_diagonal_heading() -> None:
    motion = TargetMotion(segments=(DriveSegment(10.0, 0.0, 0.0),), start_heading_deg=45.0)
    target = GroundTarget(motion, BOX, H)
    d = 0.29 / math.sqrt(2)
    assert target.box_contains(d, d)  # 0.29 along the heading
    assert not target.box_contains(d, -d)  # 0.29 across it
    assert not target.box_contains(0.31 / math.sqrt(2), 0.31 / math.sqrt(2))


def test_target_from_the_shipped_config() -> None:
    cfg = load_config()
    target = GroundTarget.from_config(cfg)
    assert target.p_I == pytest.approx([*cfg.sim.target.start_m, cfg.target.height_m])
    assert target.heading_rad == pytest.approx(math.radians(cfg.sim.target.start_heading_deg))
    assert target.box_size_m == cfg.target.box_size_m
    drive(target, 10.0, 0.05)
    assert target.speed_mps <= cfg.sim.target.peak_speed_mps
