"""Whole missions against the real autopilots (ArduCopter SITL, PX4 SIH SITL), in real time, as
``uavdrop fly mission --sitl ardupilot|px4`` (and each run of ``uavdrop campaign --sitl``) flies
them: a fresh SITL, the load, target, camera and Arduino simulated around it. Skipped, saying
why, where the SITLs are absent (a user's machine); CI has them. One SITL at a time: each runs
in real time (ArduCopter ~45 s to be armable, PX4 ~5 s; a mission ~60 s).

What must hold on both firmwares: the mode the mission needs is confirmed by the autopilot's
HEARTBEAT before arming, take-off height is measured from where the vehicle armed, the flight
ends as planned (landed, no failsafe), no MAVLink error (messages of newer dialects counted
apart), the world laid around the vehicle where it armed, and the camera's frames geo-referenced
at their capture time (no frame without a pose once telemetry flows).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uavdrop import cli
from uavdrop.log import topics
from uavdrop.log.reader import read_log
from uavdrop.sim.sitl_process import ENV_VAR, SitlKind, sitl_dir

needs_sitl = pytest.mark.skipif(
    sitl_dir() is None, reason=f"no SITL folder (set ${ENV_VAR} or provide ../shared/sitl)"
)
FRAMES_BEFORE_TELEMETRY = 5
"""frames the camera may deliver before the first pose arrives (the camera starts first) [-]"""


@needs_sitl
@pytest.mark.timeout(400)
@pytest.mark.parametrize("kind", ["ardupilot", "px4"], ids=["arducopter", "px4"])
def test_a_whole_mission_on_the_real_autopilot(kind: SitlKind, tmp_path: Path) -> None:
    code = cli.main(["fly", "mission", "--sitl", kind, "--seed", "3", "--out", str(tmp_path)])
    summary = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    log_path = tmp_path / "flight.mcap"
    phases = [name for name, _ in summary["phases"]]
    print(
        kind,
        summary["outcome"],
        "released",
        summary["released"],
        "miss",
        summary["miss_distance_m"],
        "swing",
        summary["max_load_angle_deg"],
        "phases",
        phases,
    )
    assert summary["outcome"] == "landed", summary["failsafe_reason"] or summary["end_reason"]
    assert code == cli.EXIT_OK
    assert not summary["failsafe_reason"]
    assert {"arm", "takeoff", "search", "approach", "track"} <= set(phases)
    assert summary["link_errors"]["mavlink"] == 0
    assert summary["estimation"]["frames_without_pose"] <= FRAMES_BEFORE_TELEMETRY
    log = read_log(log_path)
    vehicle = log[topics.VEHICLE].messages
    armed_at = next(i for i, m in enumerate(vehicle) if m["armed"])
    # heights from where it armed: on the ground there within 5 cm, whatever the local origin
    # (PX4's is 0.05-0.56 m off). Judged when arming was asked for: the take-off follows the
    # arming at once and PX4's 1 Hz HEARTBEAT may report the arming only once it is climbing.
    arm_asked_t = next(m["t"] for m in log[topics.PHASE].messages if m["phase"] == "arm")
    standing = [m for m in vehicle if m["t"] is not None and m["t"] <= arm_asked_t][-1]
    assert not standing["armed"]
    assert abs(standing["p_I"][2]) < 0.05
    # the mode the mission flies in was reported by the autopilot before it armed
    assert vehicle[armed_at - 1]["mode"] == "GUIDED"
    # the world was laid around the vehicle where it armed
    offset = summary["sitl_world_offset_xy_I"]
    assert offset == pytest.approx(vehicle[armed_at]["p_I"][:2], abs=0.05)
