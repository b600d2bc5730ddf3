"""The NMPC tracker on stale telemetry: the state is predicted forward at most
MAX_PREDICTION_S from the newest measurements. A link going silent once made it predict 0.8 s
of the model per step, which overran the 10 ms budget before the telemetry-loss failsafe could
say what had happened (a SITL wire cut, issue 26)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavdrop.config import load_config
from uavdrop.control.tracking import MAX_PREDICTION_S, NmpcTracker
from uavdrop.state import SharedState, TargetPrediction, Vec, VehicleState


def _state(t: float, age_s: float) -> SharedState:
    """Hovering over a target standing still, measured ``age_s`` before ``t``."""
    cfg = load_config()
    s = SharedState()
    z = cfg.target.height_m + cfg.nmpc.z_des_m + cfg.load.cable_length_m
    s.vehicle = VehicleState(
        t=t - age_s,
        p_I=np.array([0.0, 0.0, z]),
        rpy=(0.0, 0.0, math.pi / 2),
        t_position=t - age_s,
        t_attitude=t - age_s,
        mode="GUIDED",
    )
    times = t + 0.05 * np.arange(31)
    p = np.tile([0.0, 0.0, cfg.target.height_m], (31, 1))
    s.prediction = TargetPrediction(t=t, times=times, p_T_I=p, v_T_I=np.zeros((31, 3)))
    return s


@pytest.mark.parametrize(
    ("age_s", "capped"), [(0.02, False), (0.8, True), (30.0, True)], ids=["fresh", "0.8s", "30s"]
)
def test_the_state_is_predicted_at_most_max_prediction_ahead(age_s: float, capped: bool) -> None:
    tracker = NmpcTracker(load_config())
    horizons: list[float] = []
    predict = tracker.nmpc.predict_state

    def spy(x: Vec, u: Vec, dt: float) -> Vec:
        horizons.append(dt)
        return predict(x, u, dt)

    tracker.nmpc.predict_state = spy  # type: ignore[method-assign]
    sp = tracker.update(10.0, _state(10.0, age_s))
    assert all(math.isfinite(v) for v in (sp.roll, sp.pitch, sp.yaw, sp.climb_mps))
    (dt,) = horizons
    if capped:
        assert dt == MAX_PREDICTION_S
    else:
        assert age_s < dt < MAX_PREDICTION_S
