"""A short scenario for campaign tests (shared by test_campaign*.py)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

QUICK_SCENARIO = """\
name = "quick"
description = "a short flight: low, no camera rendering, quick EKF and landing"
duration_s = 1.0

[config.mission]
takeoff_alt_m = 3.0

[config.sim]
render_camera = false

[config.sim.autopilot]
land_speed_mps = 2.5
ekf_ready_s = 0.5
"""


def write_quick(folder: Path) -> Path:
    """QUICK_SCENARIO written to ``folder/quick.toml``; its path."""
    path = folder / "quick.toml"
    path.write_text(QUICK_SCENARIO, encoding="utf-8")
    return path


def write_truth(folder: Path) -> Path:
    """QUICK_SCENARIO with truth estimates (no perception at all), as ``folder/truth.toml``:
    the cheapest real flight, for campaigns flown on worker processes."""
    path = folder / "truth.toml"
    path.write_text(QUICK_SCENARIO + '\n[config.estimation]\nsource = "truth"\n', encoding="utf-8")
    return path


def comparable(record: Mapping[str, Any]) -> dict[str, Any]:
    """A campaign result without what differs between two folders or two runs of one flight
    (its wall time and the paths of its scenario file and flight log)."""
    return {k: v for k, v in record.items() if k not in {"wall_time_s", "scenario", "log"}}
