"""A synthetic recorded flight for the log tests: known kinematics, the real estimators.

A target drives a curve at z = h, the UAV follows it 1 m behind at 6 m with a swinging load;
the load UKF, the Bezier predictor and the release rule run on it live, exactly as a flight
would run them, and everything is recorded with the flight recorder.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from uavdrop.app.recording import RecordedReleaseRule
from uavdrop.config import Config
from uavdrop.control.release import make_release_rule
from uavdrop.estimation.load_ukf import LoadUKF
from uavdrop.log import topics
from uavdrop.log.recorder import FlightRecorder
from uavdrop.log.topics import LoadMeasurement, LoadTruth, PhaseChange, TargetTruth, VehicleTruth
from uavdrop.model.frames import cable_unit_vector
from uavdrop.prediction.bezier import BezierPredictor
from uavdrop.state import Setpoint, TargetTrack, TensionSample, VehicleState

RATE_HZ = 50.0
ALTITUDE_M = 6.0
TRACK_FROM_S = 1.0


def target_at(t: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Target position and velocity in I: 1.5 m/s north, curving east."""
    return np.array([8.0 - 0.05 * t * t, 1.5 * t, h]), np.array([-0.1 * t, 1.5, 0.0])


def angles_at(t: float) -> tuple[float, float]:
    """The load's swing (phi_L, theta_L) [rad]."""
    return 0.1 * math.sin(2.0 * t), 0.05 * math.cos(2.0 * t)


def write_synthetic_flight(
    path: Path, cfg: Config, *, seconds: float = 6.0, prediction_offset_m: float = 0.0
) -> None:
    """Record the synthetic flight at ``path``; ``prediction_offset_m`` shifts every recorded
    prediction east by that much (a flight whose predictor differed from the replay's)."""
    h = cfg.target.height_m
    cable = cfg.load.cable_length_m
    weight = cfg.load.mass_kg * 9.80665
    predictor = BezierPredictor(cfg.bezier, h)
    ukf = LoadUKF(cfg.load, cfg.estimation.ukf)
    with FlightRecorder(path, config=cfg, fsync_period_s=0) as rec:
        rule = RecordedReleaseRule(make_release_rule(cfg), rec)
        rec.record(topics.PHASE, 0.0, PhaseChange(0.0, "preflight", "started"))
        prediction = None
        for i in range(int(seconds * RATE_HZ)):
            t = i / RATE_HZ
            p_T, v_T = target_at(t, h)
            p = p_T + np.array([0.0, -1.0, ALTITUDE_M - h])
            v = v_T.copy()
            a = np.array([-0.1, 0.0, 0.0])
            phi, theta = angles_at(t)
            n_I = cable_unit_vector(phi, theta)
            vehicle = VehicleState(t=t, p_I=p, v_I=v, a_I=a, t_position=t, mode="GUIDED")
            rec.record(topics.VEHICLE, t, vehicle)
            rec.record(topics.TRUTH_VEHICLE, t, VehicleTruth(t, p, v, a))
            rec.record(topics.TRUTH_TARGET, t, TargetTruth(t, p_T, v_T))
            truth = LoadTruth(t, p + cable * n_I, v, n_I, (phi, theta), weight, "taut")
            rec.record(topics.TRUTH_LOAD, t, truth)
            tension = TensionSample(t, weight, i)
            rec.record(topics.TENSION, t, tension)
            ukf.add_input(t, weight, a)
            if i % 2 == 0:  # the camera at 25 Hz: the load's direction and the target
                rec.record(topics.LOAD_MEASUREMENT, t, LoadMeasurement(t, n_I))
                ukf.add_measurement(t, n_I)
                rec.record(topics.TARGET, t, TargetTrack(t, p_T))
                predictor.add(t, p_T)
                prediction = predictor.predict(t + np.linspace(0.0, cfg.bezier.horizon_s, 31))
                if prediction_offset_m:
                    shifted = prediction.p_T_I + np.array([prediction_offset_m, 0.0, 0.0])
                    prediction = type(prediction)(
                        prediction.t, prediction.times, shifted, prediction.v_T_I, prediction.method
                    )
                rec.record(topics.PREDICTION, t, prediction)
            load = ukf.estimate(t)
            if load is not None:
                rec.record(topics.LOAD, t, load)
            if t >= TRACK_FROM_S:
                if i == int(TRACK_FROM_S * RATE_HZ):
                    rec.record(topics.PHASE, t, PhaseChange(t, "track", "synthetic"))
                rule.check(t, vehicle, load, prediction)
                rec.record(topics.SETPOINT, t, Setpoint(t, 0.01, -0.02, math.pi / 2, 0.0))
                rec.record(topics.NMPC, t, {"t": t, "solve_ms": 1.0 + 0.5 * math.sin(7 * t)})
        rec.record(
            topics.TRUTH_LANDING,
            seconds,
            {
                "t": seconds,
                "p_I": (p + cable * n_I).tolist(),
                "box_centre_I": p_T.tolist(),
                "in_box": True,
            },
        )
