"""Jumps of the position estimate: detected against the velocity, and the held track shifted."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from uavdrop.config import load_config
from uavdrop.control.nmpc_approach import ApproachReference
from uavdrop.estimation.pipeline import EstimationPipeline
from uavdrop.estimation.pose_history import PoseHistory
from uavdrop.estimation.position_jump import MAX_SAMPLE_GAP_S, position_jump
from uavdrop.prediction.window import TargetWindow
from uavdrop.state import SharedState, TargetPrediction, TargetTrack, VehicleState


def sample(t: float, p: tuple[float, float, float], v: tuple[float, float, float]) -> VehicleState:
    return VehicleState(
        t=t,
        p_I=np.array(p),
        v_I=np.array(v),
        rpy=(0.0, 0.0, 0.0),
        t_position=t,
        t_attitude=t,
        has_position=True,
    )


@pytest.mark.parametrize(
    ("p1", "v1", "expected"),
    [
        ((2.1, 0.0, 5.0), (2.0, 0.0, 0.0), None),  # 2 m/s for 0.05 s: 0.1 m, as flown
        ((2.9, 0.0, 5.0), (2.0, 0.0, 0.0), None),  # 0.8 m off: within the 1 m limit
        ((7.1, 0.0, 5.0), (2.0, 0.0, 0.0), (5.0, 0.0, 0.0)),  # the fault campaign's 5 m east
        ((2.05, -3.0, 5.0), (0.0, 0.0, 0.0), (0.0, -3.0, 0.0)),  # braking 2 -> 0 m/s, 3 m south
    ],
    ids=["moving", "below-limit", "jump-east", "jump-south-while-braking"],
)
def test_jump_is_the_departure_from_the_mean_velocity(
    p1: tuple[float, float, float],
    v1: tuple[float, float, float],
    expected: tuple[float, float, float] | None,
) -> None:
    previous = sample(10.0, (2.0, 0.0, 5.0), (2.0, 0.0, 0.0))
    jump = position_jump(previous, sample(10.05, p1, v1), limit_m=1.0)
    if expected is None:
        assert jump is None
    else:
        assert jump is not None
        np.testing.assert_allclose(jump, expected, atol=1e-12)


def test_no_jump_without_a_fix_a_new_time_finite_values_or_after_a_gap() -> None:
    previous = sample(10.0, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    far = sample(10.05, (50.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    no_fix = VehicleState(t=10.05, p_I=np.array([50.0, 0.0, 5.0]), t_position=10.05)
    stale = sample(10.0, (50.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    nan = sample(10.05, (math.nan, 0.0, 5.0), (0.0, 0.0, 0.0))
    after_gap = sample(10.0 + MAX_SAMPLE_GAP_S + 0.01, (50.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    assert position_jump(previous, far, 1.0) is not None
    for new in (no_fix, stale, nan, after_gap):
        assert position_jump(previous, new, 1.0) is None


def test_window_and_pose_history_shift_with_the_jump() -> None:
    window = TargetWindow(4)
    for k in range(3):
        window.add(0.1 * k, [1.0 + k, 2.0, 0.4])
    window.shift([5.0, -1.0, 9.0])  # the vertical part is not the window's
    np.testing.assert_allclose(window.xy, [[6.0, 1.0], [7.0, 1.0], [8.0, 1.0]])
    poses = PoseHistory()
    poses.add(sample(0.0, (0.0, 0.0, 5.0), (1.0, 0.0, 0.0)))
    poses.add(sample(0.1, (0.1, 0.0, 5.0), (1.0, 0.0, 0.0)))
    poses.shift(np.array([5.0, 0.0, 0.0]))
    pose = poses.at(0.05)
    assert pose is not None
    np.testing.assert_allclose(pose[0], [5.05, 0.0, 5.0], atol=1e-12)


async def test_pipeline_shifts_the_held_track_by_a_jump_and_only_then() -> None:
    """The estimation stage's input loop: a 5 m east EKF reset moves the published target and
    prediction and the Bezier window by (5, 0, 0); a sample carried on by its velocity moves
    nothing."""
    state = SharedState()
    pipeline = EstimationPipeline(load_config(), state, fast=True)
    for k in range(3):
        pipeline.predictor.add(0.1 * k, [1.0 + k, 2.0, 0.4])
    state.target = TargetTrack(t=0.2, p_T_I=np.array([3.0, 2.0, 0.4]))
    times = 0.2 + 0.05 * np.arange(4)
    p = np.column_stack([3.0 + times, np.full(4, 2.0), np.full(4, 0.4)])
    state.prediction = TargetPrediction(0.2, times, p, np.tile([1.0, 0.0, 0.0], (4, 1)))
    target, prediction = state.target, state.prediction

    async def telemetry(*samples: VehicleState) -> None:
        for s in samples:
            state.vehicle = s
            for _ in range(5):  # a few turns of the input loop
                await asyncio.sleep(0.01)

    task = asyncio.create_task(pipeline.run())
    try:
        await telemetry(
            sample(1.0, (2.0, 0.0, 5.0), (2.0, 0.0, 0.0)),
            sample(1.05, (2.1, 0.0, 5.0), (2.0, 0.0, 0.0)),  # as flown: no jump
        )
        assert pipeline.position_jumps == 0 and state.target is target
        await telemetry(sample(1.1, (7.2, 0.0, 5.0), (2.0, 0.0, 0.0)))  # 5 m east
    finally:
        task.cancel()
    assert pipeline.position_jumps == 1
    np.testing.assert_allclose(state.position_shift_I, [5.0, 0.0, 0.0], atol=1e-9)  # for the NMPC
    assert state.target is not None and state.prediction is not None
    np.testing.assert_allclose(state.target.p_T_I, [8.0, 2.0, 0.4], atol=1e-12)
    np.testing.assert_allclose(state.prediction.p_T_I, p + np.array([5.0, 0.0, 0.0]), atol=1e-12)
    np.testing.assert_allclose(state.prediction.times, prediction.times)
    np.testing.assert_allclose(pipeline.predictor.window.xy, [[6.0, 2.0], [7.0, 2.0], [8.0, 2.0]])
    pose = pipeline.poses.at(1.025)  # between the two samples before the jump, now shifted
    assert pose is not None
    np.testing.assert_allclose(pose[0], [7.05, 0.0, 5.0], atol=1e-9)


def test_the_approach_reference_follows_a_jump() -> None:
    """A reference settled on a still target: after a 5 m east jump of the position estimate
    (target and load now reported 5 m east) it stays on the target when told of the jump, and
    is dragged up to approach_max_lag_m the other way when not."""
    cfg = load_config()
    p_T = np.tile([0.0, 0.0, 0.4], (21, 1))
    v_T = np.zeros((21, 3))
    load = np.array([0.0, 0.0, 3.4])
    offsets = []
    for told in (True, False):
        ref = ApproachReference(cfg)
        for k in range(50):
            ref.reference(0.02 * k, load, np.zeros(3), p_T, v_T)
        jump = np.array([5.0, 0.0, 0.0])
        if told:
            ref.shift(jump)
        p_ref, _ = ref.reference(1.0, load + jump, np.zeros(3), p_T + jump, v_T)
        offsets.append(float(np.linalg.norm(p_ref[0, :2] - (p_T[0, :2] + jump[:2]))))
    assert offsets[0] < 1e-6
    assert offsets[1] == pytest.approx(cfg.nmpc.approach_max_lag_m, rel=1e-6)
