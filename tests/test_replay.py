"""Replay: the same code on the same log reproduces the flight; a difference is measured."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from flight_rig import write_synthetic_flight

from uavdrop.cli import main
from uavdrop.config import Config, load_config
from uavdrop.control.release import make_release_rule
from uavdrop.log import topics
from uavdrop.log.reader import read_log
from uavdrop.log.recorder import FlightRecorder
from uavdrop.log.topics import ReleaseDecision, ReleaseInputs
from uavdrop.state import LoadEstimate, TargetPrediction, VehicleState
from uavdrop.tools.replay import replay

QUANTITIES = [
    ("prediction", "p_T_I"),
    ("prediction", "v_T_I"),
    ("release", "t_h"),
    ("release", "p_land_I"),
    ("release", "miss_m"),
    ("load_ukf", "n_I"),
    ("load_ukf", "eta_L"),
]


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory, cfg: Config) -> Path:
    path = tmp_path_factory.mktemp("flight") / "flight.mcap"
    write_synthetic_flight(path, cfg, seconds=4.0)
    return path


def test_replay_with_the_same_code_reproduces_every_estimate(flight: Path) -> None:
    report = replay(read_log(flight))  # the recorded configuration
    for stage, quantity in QUANTITIES:
        d = report.get(stage, quantity)
        assert d is not None and d.samples > 10, (stage, quantity)
        assert d.rms == 0.0 and d.max == 0.0, d
    assert report.facts["prediction_method_mismatches"] == 0
    assert report.facts["release_fire_mismatches"] == 0
    fired = report.facts["release_fired_at_s"]
    assert fired["recorded"] == fired["replayed"]


def test_a_shifted_recorded_prediction_shows_as_that_shift(tmp_path: Path, cfg: Config) -> None:
    path = tmp_path / "shifted.mcap"
    write_synthetic_flight(path, cfg, seconds=2.0, prediction_offset_m=0.1)
    report = replay(read_log(path))
    p = report.get("prediction", "p_T_I")
    assert p is not None and p.rms == pytest.approx(0.1, abs=1e-9)
    v = report.get("prediction", "v_T_I")
    assert v is not None and v.rms == 0.0
    release = report.get("release", "t_h")  # the rule saw the recorded (shifted) prediction
    assert release is not None and release.rms == 0.0


def test_a_changed_setting_is_measured(flight: Path, cfg: Config) -> None:
    slower = dataclasses.replace(
        cfg,
        release=dataclasses.replace(
            cfg.release, gripper_latency_s=cfg.release.gripper_latency_s + 0.1
        ),
    )
    report = replay(read_log(flight), slower)
    t_h = report.get("release", "t_h")
    # level flight, the load barely moving vertically: the fall itself hardly changes
    assert t_h is not None and t_h.rms == pytest.approx(0.1, abs=0.01)
    assert report.get("release", "miss_m") is not None
    assert report.get("prediction", "p_T_I").rms == 0.0  # type: ignore[union-attr]


def test_checks_without_inputs_and_missing_topics_are_explained(
    tmp_path: Path, cfg: Config
) -> None:
    path = tmp_path / "plain.mcap"
    rule = make_release_rule(cfg)
    with FlightRecorder(path, config=cfg, fsync_period_s=0) as rec:
        vehicle = VehicleState(t=1.0, p_I=np.array([0.0, 0.0, 5.0]), t_position=1.0)
        check = rule.check(1.0, vehicle, None, None)
        rec.record(topics.RELEASE_CHECK, 1.0, {"t": 1.0, "check": check, "inputs": None})
    report = replay(read_log(path))
    assert report.differences == []
    notes = "\n".join(report.notes)
    assert "1 checks were logged without their inputs" in notes
    assert "prediction: not replayed (the log needs /target and /prediction)" in notes
    assert "load_ukf: not replayed (the log has no /tension, /load_measurement" in notes


def test_a_prediction_from_an_unrecorded_target_sample_is_skipped(
    tmp_path: Path, cfg: Config
) -> None:
    path = tmp_path / "gap.mcap"
    times = 0.5 + np.linspace(0.0, 1.0, 5)
    with FlightRecorder(path, config=cfg, fsync_period_s=0) as rec:
        pred = TargetPrediction(0.5, times, np.zeros((5, 3)), np.zeros((5, 3)))
        rec.record(topics.TARGET, 0.4, {"t": 0.4, "p_T_I": [0.0, 0.0, 0.4]})
        rec.record(topics.PREDICTION, 0.5, pred)
    report = replay(read_log(path))
    assert report.get("prediction", "p_T_I") is None
    assert any("1 of 1 predictions" in n for n in report.notes)


def test_replay_command_prints_json(flight: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(flight), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    rows = {(d["stage"], d["quantity"]): d for d in data["differences"]}
    assert set(rows) == set(QUANTITIES)
    assert all(d["rms"] == 0.0 for d in rows.values())


def test_a_check_logged_before_the_prediction_it_used_is_replayed(
    tmp_path: Path, cfg: Config
) -> None:
    """The rule logs its check at once; the observer logs a new prediction on its next look."""
    path = tmp_path / "order.mcap"
    rule = make_release_rule(cfg)
    vehicle = VehicleState(t=1.0, p_I=np.array([0.0, 0.0, 5.0]), t_position=1.0)
    load = LoadEstimate(1.0, np.array([0.0, 0.0, -1.0]), np.zeros(3), (0.0, 0.0), (0.0, 0.0))
    times = 1.0 + np.linspace(0.0, 1.5, 31)
    prediction = TargetPrediction(1.0, times, np.zeros((31, 3)), np.zeros((31, 3)))
    check = rule.check(1.0, vehicle, load, prediction)
    assert check.p_land_I is not None
    inputs = ReleaseInputs(1.0, vehicle.p_I, vehicle.v_I, load, prediction.t)
    with FlightRecorder(path, config=cfg, fsync_period_s=0) as rec:
        rec.record(topics.RELEASE_CHECK, 1.0, ReleaseDecision(1.0, check, inputs))
        rec.record(topics.PREDICTION, 1.001, prediction)
    d = replay(read_log(path)).get("release", "p_land_I")
    assert d is not None and d.samples == 1 and d.max == 0.0
