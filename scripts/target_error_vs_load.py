#!/usr/bin/env python3
"""The target detector's in-flight error against how near the load hangs to the box in the image.

Reads the flight logs of a campaign flown with ``--logs`` (``DIR/runs/<seed>/flight.mcap``) and,
for every frame in which both the load and the target were found (``/perception``), compares the
measured box-top centre ``p_T_I`` with the simulator's ``/truth/target`` at that time
(interpolated between the truth's samples). Frames
are binned by the image distance between the load pixel and the target pixel [px]: below ~60 px
the load hangs over the box top at the tracking height and hides part of it.

Usage: ``scripts/target_error_vs_load.py DIR [DIR ...]``; prints one line per bin: frames,
median and p90 of the horizontal error [m], median vehicle height [m].
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from uavdrop.lab.campaign import flight_logs_from_command_line
from uavdrop.log import topics
from uavdrop.log.reader import read_log

BINS_PX = (0, 20, 40, 60, 90, 150, 1000)
"""edges of the load-to-target image distance bins [px]"""


def frame_errors(log_path: Path) -> list[tuple[float, float, float]]:
    """(load-target distance [px], horizontal target error [m], vehicle height [m]) per frame."""
    log = read_log(log_path)
    truth = log[topics.TRUTH_TARGET].messages
    t_truth = np.array([m["t"] for m in truth])
    xy_truth = np.array([m["p_I"][:2] for m in truth])
    rows = []
    for m in log[topics.PERCEPTION].messages:
        if m["p_T_I"] is None or m["load_px"] is None:
            continue
        # the truth at the frame's capture time, interpolated between its 50 Hz samples
        xy = [float(np.interp(m["t"], t_truth, xy_truth[:, k])) for k in range(2)]
        error = math.dist(m["p_T_I"][:2], xy)
        apart = math.dist(m["load_px"], m["target_px"])
        rows.append((apart, error, float(m["p_I"][2])))
    return rows


def main() -> int:
    logs = flight_logs_from_command_line(__doc__.splitlines()[0])
    rows = np.array([row for path in logs for row in frame_errors(path)])
    print(f"{len(logs)} flight logs, {len(rows)} frames with the load and the target")
    for lo, hi in itertools.pairwise(BINS_PX):
        sel = rows[(rows[:, 0] >= lo) & (rows[:, 0] < hi)]
        if len(sel):
            print(
                f"load {lo:4d}-{hi:4d} px from the target: {len(sel):6d} frames, error median "
                f"{np.median(sel[:, 1]):.3f} m, p90 {np.percentile(sel[:, 1], 90):.3f} m "
                f"(height {np.median(sel[:, 2]):.1f} m)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
