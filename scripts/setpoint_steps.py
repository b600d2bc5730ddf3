#!/usr/bin/env python3
"""How much the tracking controller's roll and pitch setpoints jump from one step to the next.

Reads the flight logs of a campaign flown with ``--logs`` (``DIR/runs/<seed>/flight.mcap``) and,
per run, averages |change| of the roll and pitch setpoints (``/setpoint``) [deg per control step]
from the first ``track`` phase to the release (or the next search or return). A smooth
controller changes them by a fraction of a degree per 20 ms step; a limit cycle flips them by
tens of degrees.

Usage: ``scripts/setpoint_steps.py DIR [DIR ...]``; prints the median, p90 and largest run
value, and the three worst runs.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from uavdrop.lab.campaign import flight_logs_from_command_line
from uavdrop.log import topics
from uavdrop.log.reader import read_log

ENDS = ("release", "search", "return", "land", "failsafe")
"""phases that end a run's tracking"""


def mean_step_deg(log_path: Path) -> float | None:
    """Mean |roll and pitch setpoint change| per control step while tracking [deg]."""
    log = read_log(log_path)
    phases = [(m["t"], m["phase"]) for m in log[topics.PHASE].messages]
    starts = [t for t, phase in phases if phase == "track"]
    if not starts:
        return None
    t0 = starts[0]
    t1 = min((t for t, phase in phases if phase in ENDS and t > t0), default=math.inf)
    steps = [(m["roll"], m["pitch"]) for m in log[topics.SETPOINT].messages if t0 < m["t"] < t1]
    if len(steps) < 10:
        return None
    return float(np.degrees(np.abs(np.diff(np.array(steps), axis=0)).mean()))


def main() -> int:
    logs = flight_logs_from_command_line(__doc__.splitlines()[0])
    runs = [(step, path.parent.name) for path in logs if (step := mean_step_deg(path)) is not None]
    if not runs:
        raise SystemExit("no run tracked for long enough (10 control steps)")
    values = np.array([step for step, _ in runs])
    print(
        f"{len(runs)} runs: mean setpoint change per step median {np.median(values):.2f} deg, "
        f"p90 {np.percentile(values, 90):.2f} deg, max {values.max():.2f} deg"
    )
    worst = ", ".join(f"{seed} {step:.2f}" for step, seed in sorted(runs)[-3:])
    print(f"worst runs (seed deg): {worst}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
