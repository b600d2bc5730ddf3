"""A short scenario for campaign tests (shared by test_campaign*.py)."""

from __future__ import annotations

from pathlib import Path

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
