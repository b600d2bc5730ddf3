"""preflight.config_sanity: settings that each validate alone but cannot fly together."""

from __future__ import annotations

import dataclasses
import re

import pytest

from uavdrop.app.preflight import config_sanity, config_warnings
from uavdrop.config import Config, load_config


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


def test_the_shipped_config_is_consistent(cfg: Config) -> None:
    assert config_sanity(cfg) == []


@pytest.mark.parametrize(
    ("section", "changes", "message"),
    [
        # the fall from z_des = 0.6 m takes sqrt(1.2 / g) + 0.05 = 0.40 s; the vehicle tracks
        # at h + z_des + l = 0.4 + 0.6 + 1.5 = 2.5 m
        (
            "release",
            {"max_fall_s": 0.35},
            r"max_fall_s = 0.35 s is shorter than the fall .*0\.40 s",
        ),
        (
            "release",
            {"min_height_m": 3.0},
            r"min_height_m = 3.0 m is above the tracking height 2\.5",
        ),
        ("bezier", {"horizon_s": 0.3}, r"horizon_s = 0.3 s is shorter than the fall .*0\.40 s"),
        ("nmpc", {"approach_brake_mps2": 0.5}, r"approach_brake_mps2 = 0.5 m/s\^2 is below"),
    ],
    ids=[
        "fall-cap-below-the-fall",
        "release-height-above-tracking",
        "horizon-below-the-fall",
        "brake-below-the-gentle-cap",
    ],
)
def test_settings_that_cannot_fly_together(
    cfg: Config, section: str, changes: dict[str, float], message: str
) -> None:
    bad = dataclasses.replace(
        cfg, **{section: dataclasses.replace(getattr(cfg, section), **changes)}
    )
    problems = config_sanity(bad)
    assert len(problems) == 1, problems
    assert re.search(message, problems[0]), problems


def test_a_combined_tilt_too_near_the_tilt_failsafe_is_warned_about(cfg: Config) -> None:
    assert config_warnings(cfg) == []
    # the tilt failsafe is at 35 deg: a 32 deg combined tilt leaves 3 deg for the overshoot
    near = dataclasses.replace(
        cfg, vehicle=dataclasses.replace(cfg.vehicle, max_combined_tilt_deg=32.0)
    )
    (warning,) = config_warnings(near)
    assert re.search(r"max_combined_tilt_deg = 32.0 deg leaves 3 deg under the tilt fail", warning)
    assert config_sanity(near) == []  # it still flies
