"""A frame whose pose has not arrived yet (telemetry later than the camera: a SITL starved of
CPU, a busy link) waits for it in real time instead of being dropped; one whose pose never
comes is dropped after POSE_WAIT_S."""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

from uavdrop.config import load_config
from uavdrop.estimation.pipeline import POSE_WAIT_S, EstimationPipeline
from uavdrop.perception.camera import Frame
from uavdrop.state import SharedState


def _pose(state: SharedState, t: float) -> None:
    state.vehicle = dataclasses.replace(
        state.vehicle, t=t, t_attitude=t, t_position=t, p_I=np.array([0.0, 0.0, 2.5])
    )


@pytest.mark.parametrize(
    ("late_s", "dropped"), [(0.06, 0), (POSE_WAIT_S + 0.2, 1)], ids=["late", "never"]
)
async def test_a_frame_waits_for_its_pose_in_real_time(late_s: float, dropped: int) -> None:
    cfg = load_config(overrides={"estimation": {"source": "camera"}})
    state = SharedState()
    pipeline = EstimationPipeline(cfg, state, fast=False)
    feeder = asyncio.get_running_loop().create_task(pipeline.run())
    try:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        _pose(state, t0)
        await asyncio.sleep(0.03)
        frame = Frame(t_capture=t0 + 0.2, image=np.zeros((480, 640, 3), np.uint8), seq=1)
        # the telemetry covering the capture arrives late_s after the frame
        loop.call_later(late_s, _pose, state, t0 + 0.21)
        await pipeline.on_frame(frame)
        assert pipeline.no_pose == dropped
        assert pipeline.frames == 1
    finally:
        feeder.cancel()
        await asyncio.gather(feeder, return_exceptions=True)
