"""config/consistency.py: settings that contradict each other, refused or warned at load time
with the keys named; preflight's messages give the threshold and the measured value."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import pytest
import structlog

from uavdrop.app import preflight
from uavdrop.config import (
    ConfigError,
    camera_check_failure,
    consistency,
    frames_needed,
    load_config,
)
from uavdrop.sim.flight import fly_sim
from uavdrop.sim.scenario import load_scenario


def test_the_shipped_config_is_consistent() -> None:
    assert consistency(load_config()) == ([], [])


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"bezier": {"v_max_mps": 2.2}},
            r"\[campaign\] target_peak_speed_mps = \[2\.0, 2\.5\] reaches 2\.5 m/s, above the "
            r"predictor's bound \[bezier\] v_max_mps = 2\.2",
        ),
        (
            {"sim": {"target": {"mean_speed_mps": 3.0}}},
            r"\[sim\.target\] mean_speed_mps = 3\.0 exceeds \[sim\.target\] peak_speed_mps = 2\.5",
        ),
        (
            {"camera": {"latency_s": 0.2}},
            r"\[camera\] latency_s = 0\.2 reaches \[release\] max_estimate_age_s = 0\.15",
        ),
        (
            {"campaign": {"camera_latency_s": [0.02, 0.16]}},
            r"\[campaign\] camera_latency_s = \[0\.02, 0\.16\] reaches \[release\] "
            r"max_estimate_age_s",
        ),
        (
            {"release": {"max_telemetry_age_s": 0.01}},
            r"\[release\] max_telemetry_age_s = 0\.01 s is below the telemetry period "
            r"1 / \[links\] telemetry_hz = 0\.020 s",
        ),
    ],
    ids=[
        "campaign-peak-above-predictor",
        "mean-above-peak",
        "latency",
        "campaign-latency",
        "telemetry-age",
    ],
)
def test_contradictions_are_refused_naming_the_keys(
    overrides: dict[str, Any], message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=overrides)


def _warned(overrides: dict[str, Any]) -> list[str]:
    with structlog.testing.capture_logs() as logs:
        load_config(overrides=overrides)
    return [e["problem"] for e in logs if e.get("log_level") == "warning"]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"sim": {"target": {"peak_speed_mps": 3.5, "mean_speed_mps": 3.0}}},
            "[sim.target] peak_speed_mps = 3.5 is above the predictor's bound [bezier] "
            "v_max_mps = 3.0",
        ),
        (
            {"sim": {"target": {"max_accel_mps2": 4.0}}},
            "[sim.target] max_accel_mps2 = 4.0 is above the predictor's bound [bezier] a_max_mps2",
        ),
        (
            {"sim": {"camera": {"drop_probability": 0.15}}},
            "[sim.camera] drop_probability = 0.15 fails preflight's camera check in 15.3%",
        ),
        (
            {"camera": {"latency_s": 0.13}},
            "[camera] latency_s = 0.13 plus the frame period 1 / [camera] rate_hz = 0.033 s "
            "exceeds [release] max_estimate_age_s = 0.15 s",
        ),
    ],
    ids=["peak-above-predictor", "accel-above-predictor", "frame-drops", "latency-and-period"],
)
def test_doubtful_settings_are_warned_about_once_naming_the_keys(
    overrides: dict[str, Any], message: str
) -> None:
    cfg = load_config(overrides=overrides)
    refused, warned = consistency(cfg)
    assert refused == [] and len(warned) == 1 and warned[0].startswith(message), warned
    assert _warned(overrides) == [], "each warning is logged once per process"


def test_the_camera_checks_failure_rate_is_the_binomial_tail() -> None:
    # 30 frames in the 1 s window, 24 needed: it fails on 7 or more drops
    assert frames_needed(30.0) == 24
    p = 0.15
    tail = sum(math.comb(30, k) * p**k * (1 - p) ** (30 - k) for k in range(7, 31))
    assert camera_check_failure(30.0, p) == pytest.approx(tail)
    assert camera_check_failure(30.0, 0.15) == pytest.approx(0.153, abs=0.001), "1 flight in 6.5"
    assert camera_check_failure(30.0, 0.01) < 1e-7, "the default drop rate"
    assert camera_check_failure(30.0, 0.0) == 0.0


def test_preflight_messages_give_the_threshold_and_the_measured_value(tmp_path: Path) -> None:
    """A simulated camera that drops most frames fails preflight's camera check; the message
    says how many frames came and how many were needed."""
    path = tmp_path / "drops.toml"
    path.write_text(
        "duration_s = 5.0\n[config.sim.camera]\ndrop_probability = 0.7\n"
        "[config.sim.autopilot]\nekf_ready_s = 0.5\n",
        encoding="utf-8",
    )
    summary = fly_sim(load_scenario(path), fast=True).as_dict()
    assert summary["outcome"] == "preflight_failed"
    assert summary["end_cause"] == "preflight_refused"
    names = [name for name, _ in summary["phases"]]
    why = summary["phase_reasons"][names.index("aborted")]
    assert re.search(
        r"camera: \d+ frames in 1 s, below the 24 needed \(80% of \[camera\] rate_hz = 30\)", why
    ), why


def test_the_controller_check_states_its_limit() -> None:
    cfg = load_config()
    checks: list[tuple[str, bool, str]] = []

    def add(name: str, ok: bool, message: str) -> bool:
        checks.append((name, ok, message))
        return ok

    preflight._controller(cfg, add, judge_time=False)
    [(name, ok, message)] = checks
    assert name == "controller" and ok
    assert re.search(
        r"solves in \d+\.\d\d ms at worst \(limit \[nmpc\] time_limit_ms = 10\.0 ms", message
    )


def test_config_check_lists_the_warnings_and_refuses_contradictions(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from uavdrop.cli import main
    from uavdrop.config import default_config_path

    text = default_config_path().read_text(encoding="utf-8")
    doubtful = tmp_path / "drops.toml"
    doubtful.write_text(
        text.replace("drop_probability = 0.01", "drop_probability = 0.12", 1), encoding="utf-8"
    )
    assert main(["config", "check", str(doubtful)]) == 0
    err = capsys.readouterr().err
    assert "# warning: [sim.camera] drop_probability = 0.12 fails preflight's camera check" in err
    assert "OK, 1 warning(s)" in err
    bad = tmp_path / "bound.toml"
    bad.write_text(text.replace("v_max_mps = 3.0", "v_max_mps = 2.0", 1), encoding="utf-8")
    assert main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "settings that contradict each other" in err and "[bezier] v_max_mps = 2.0" in err
