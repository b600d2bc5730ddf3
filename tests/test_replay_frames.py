"""Frames in the flight log: recorded as the application flies, perception re-run on them.

One short simulated flight (fast mode, rendered camera at 15 Hz, every frame recorded) is flown
once for the module. The replayed load detector and target tracker see the same frames the
flight's did, JPEG-compressed, so their results must agree with the flight's to within the
compression's effect (bounds below); a changed setting must show as its closed-form effect; bad
frames are named and skipped.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flight_rig import write_synthetic_flight

from uavdrop.app.application import FlightSummary
from uavdrop.cli import main
from uavdrop.config import Config, load_config
from uavdrop.estimation.frame_log import FrameLog, decode_frame
from uavdrop.log import topics
from uavdrop.log.reader import FlightLog, read_log
from uavdrop.log.recorder import FlightRecorder
from uavdrop.perception.camera import Frame
from uavdrop.sim.flight import fly_sim
from uavdrop.sim.scenario import load_scenario
from uavdrop.tools.replay import ReplayReport, replay

CAMERA_HZ = 15.0
SCENARIO = f"""\
name = "frames"
description = "a short rendered flight that records every camera frame"
duration_s = 3.0
seed = 2

[config.mission]
takeoff_alt_m = 3.0

[config.camera]
rate_hz = {CAMERA_HZ}

[config.log]
record_frames_hz = {CAMERA_HZ}

[config.sim.autopilot]
land_speed_mps = 2.5
boot_s = 0.0
ekf_ready_s = 0.5

[config.sim.wind]
mean_mps = [0.0, 0.0, 0.0]
gust_intensity_mps = 0.0

[config.sim.target]
# The UGV drives off once the UAV is over it. ArduCopter's take-off climbs at no more than
# WPNAV_ACCEL_Z = 1 m/s^2 (AC_PosControl's shaping; the unshaped emulator reached 5 m/s^2), so
# 0.95 of 3 m takes 3.75 s, not 2.75 s, and the search starts at 6.75 s: with the config's 8 s the
# target would be seen only at 8.6 s, 0.6 s after it drove off, and leave the 3 m-high camera's
# view within 0.5 s. 9 s keeps the vehicle over the target before it drives off, as before.
start_delay_s = 9.0
mean_speed_mps = 1.5
peak_speed_mps = 1.5
max_turn_rate_dps = 1.0
mean_hold_s = 60.0
"""

# Bounds of the replay on JPEG (quality 90) frames against the flight's raw ones. Measured on
# this flight: load 0.11 px rms / 0.25 px max, n_I 2.5e-4 rms, target 0.48 px rms / 1.4 px max,
# p_T 4.6 mm rms / 12 mm max; the load UKF's angles 0.04 deg rms.
LOAD_PX_RMS, LOAD_PX_MAX = 0.5, 2.0
N_I_RMS = 2e-3
TARGET_PX_RMS, TARGET_PX_MAX = 2.0, 8.0
P_T_RMS_M = 0.03


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FlightSummary]:
    folder = tmp_path_factory.mktemp("frames")
    scenario_path = folder / "frames.toml"
    scenario_path.write_text(SCENARIO, encoding="utf-8")
    log_path = folder / "flight.mcap"
    summary = fly_sim(load_scenario(scenario_path), fast=True, log_path=log_path)
    assert summary.outcome == "landed", summary
    return log_path, summary


@pytest.fixture(scope="module")
def flight(flown: tuple[Path, FlightSummary]) -> Path:
    return flown[0]


@pytest.fixture(scope="module")
def log(flight: Path) -> FlightLog:
    return read_log(flight)


@pytest.fixture(scope="module")
def report(log: FlightLog) -> ReplayReport:
    return replay(log)


def test_every_frame_is_recorded_with_its_pose(
    log: FlightLog, flown: tuple[Path, FlightSummary]
) -> None:
    frames, records = log[topics.FRAMES], log[topics.PERCEPTION]
    estimation = flown[1].extra["estimation"]
    assert len(records) == estimation["frames"] - estimation["frames_without_pose"] > 100
    assert len(frames) == len(records), "record_frames_hz = the camera rate records every frame"
    assert estimation["frames_recorded"] == len(frames)
    image = decode_frame(frames.messages[0])
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    R = np.asarray(records.messages[-1]["R_I_B"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)


def test_replayed_perception_agrees_with_the_flight(report: ReplayReport) -> None:
    facts = report.facts["perception"]
    assert facts["frames_skipped"] == 0 and facts["track_restarts_at_gaps"] == 0
    for name, least in (("load_found", 100), ("target_found", 20)):
        found = facts[name]
        assert found["both"] >= least, (name, found)
        assert found["both"] >= 0.97 * max(found["recorded"], found["replayed"]), (name, found)
    bounds = {
        "load_px": (LOAD_PX_RMS, LOAD_PX_MAX),
        "load_n_I": (N_I_RMS, 5 * N_I_RMS),
        "target_px": (TARGET_PX_RMS, TARGET_PX_MAX),
        "target_p_T_I": (P_T_RMS_M, 5 * P_T_RMS_M),
    }
    for quantity, (rms, largest) in bounds.items():
        d = report.get("perception", quantity)
        assert d is not None and d.rms <= rms and d.max <= largest, d
    # the replayed detections feed the downstream stages: they stay close to the flight's
    ukf = report.get("load_ukf", "eta_L")
    assert ukf is not None and ukf.samples > 100 and ukf.rms < 0.2, ukf
    assert "prediction, load_ukf: fed the replayed detections" in "\n".join(report.notes)


def test_a_changed_box_height_moves_the_replayed_target_by_it(log: FlightLog) -> None:
    """p_T is the ray's crossing of the plane z = h: raising h by dh moves it up by dh and
    along the ray by dh * tan(off-nadir angle), well under 30 % more within this view."""
    cfg = log.config()
    dh = 0.1
    higher = dataclasses.replace(
        cfg, target=dataclasses.replace(cfg.target, height_m=cfg.target.height_m + dh)
    )
    d = replay(_subset(log, "target_px", 40), higher).get("perception", "target_p_T_I")
    assert d is not None and d.samples >= 20
    assert dh <= d.rms <= 1.3 * dh, d


def _subset(log: FlightLog, found: str, n: int) -> FlightLog:
    """A log of the first ``n`` frames whose record has ``found``, with their records."""
    records = [m for m in log[topics.PERCEPTION].messages if m[found] is not None][:n]
    by_ns = {log.clock.to_ns(m["t"]): m for m in records}
    frames = [m for m in log[topics.FRAMES].messages if _ns(m) in by_ns]
    return _write(log.path.with_name(f"subset-{found}.mcap"), log.config(), records, frames)


def _ns(message: dict[str, Any]) -> int:
    return int(message["timestamp"]["sec"]) * 1_000_000_000 + int(message["timestamp"]["nsec"])


def _write(
    path: Path, cfg: Config, records: list[dict[str, Any]], frames: list[dict[str, Any]]
) -> FlightLog:
    with FlightRecorder(path, config=cfg, fsync_period_s=0) as rec:
        for record in records:
            rec.record(topics.PERCEPTION, record["t"], record)
        for i, frame in enumerate(frames):
            rec.record(topics.FRAMES, 100.0 + i, frame)
    return read_log(path)


def _with_data(frame: dict[str, Any], data: bytes | str, **changes: Any) -> dict[str, Any]:
    text = data if isinstance(data, str) else base64.b64encode(data).decode("ascii")
    return {**frame, "data": text, **changes}


def test_bad_frames_are_named_and_skipped(log: FlightLog) -> None:
    records = log[topics.PERCEPTION].messages[60:66]
    by_ns = {log.clock.to_ns(m["t"]): m for m in records}
    good = [m for m in log[topics.FRAMES].messages if _ns(m) in by_ns]
    assert len(good) == 6
    jpeg = base64.b64decode(good[1]["data"])
    stamp = good[5]["timestamp"]
    frames = [
        good[0],
        _with_data(good[1], jpeg[: len(jpeg) // 2]),
        _with_data(good[2], "not base64 at all!"),
        _with_data(good[3], b"\xff\xd8garbage, not a JPEG stream\xff\xd9"),
        {**good[4], "format": "h264"},
        {**good[5], "timestamp": {"sec": stamp["sec"] + 1000, "nsec": stamp["nsec"]}},
    ]
    report = replay(_write(log.path.with_name("bad.mcap"), log.config(), records, frames))
    assert report.facts["perception"]["frames_replayed"] == 1
    assert report.facts["perception"]["frames_skipped"] == 5
    notes = "\n".join(report.notes)
    for reason in (
        "truncated JPEG",
        "image data is not valid base64",
        "corrupt jpeg: OpenCV cannot decode",
        "format 'h264': only jpeg and png can be decoded",
        "no /perception record of its capture time",
    ):
        assert reason in notes, (reason, notes)


def test_a_log_cut_short_replays_the_frames_it_holds(
    flight: Path, log: FlightLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = tmp_path / "cut.mcap"
    data = flight.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.4)])  # SIGKILL: no summary, a chunk cut short
    assert main(["replay", str(cut), "--json"]) == 0
    captured = capsys.readouterr()
    assert "using what was recorded" in captured.err
    facts = json.loads(captured.out)["perception"]
    assert 0 < facts["frames_replayed"] < len(log[topics.FRAMES])


def test_a_log_without_frames_says_so(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    write_synthetic_flight(path, load_config(), seconds=1.0)
    notes = replay(read_log(path)).notes
    assert "perception: not replayed (the log holds no camera frames; record them with " in (
        "\n".join(notes)
    )


@pytest.mark.parametrize(
    ("hz", "expected"),
    [(5.0, list(range(0, 60, 6))), (30.0, list(range(60))), (100.0, list(range(60))), (0.0, [])],
    ids=["5Hz-every-6th", "camera-rate-every-frame", "above-camera-rate", "off"],
)
def test_frames_are_picked_on_a_grid_of_capture_times(
    hz: float, expected: list[int], tmp_path: Path
) -> None:
    cfg = load_config()
    frame_log = FrameLog(dataclasses.replace(cfg.log, record_frames_hz=hz))
    image = np.zeros((48, 64, 3), dtype=np.uint8)
    frames = [Frame(t_capture=10.0 + k / 30.0, image=image, seq=k) for k in range(60)]
    assert all(frame_log.jpeg(f) is None for f in frames), "no recorder active: nothing encoded"
    with FlightRecorder(tmp_path / "grid.mcap", fsync_period_s=0).activate():
        frame_log = FrameLog(dataclasses.replace(cfg.log, record_frames_hz=hz))
        picked = [k for k, f in enumerate(frames) if frame_log.jpeg(f) is not None]
    assert picked == expected
    assert math.isinf(frame_log.period_s) == (hz == 0.0)
