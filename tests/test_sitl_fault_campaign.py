"""The fault catalogue on the real autopilots (``uavdrop campaign --sitl KIND --faults``), one
fault per firmware, each flown once on a fresh SITL in real time (~1.5 min each; the whole
catalogue, 3 runs per fault, is in docs/reliability.md). Skipped, saying why, where the SITLs
are absent; CI has them.

- ArduCopter, the RC receiver lost: its radio failsafe leaves GUIDED for RTL (measured ~1 s
  after); the application must see it within the 0.3 s its 5 Hz HEARTBEAT allows, stop
  streaming, command nothing, and hand the vehicle to the autopilot.
- PX4, the MAVLink wire cut for 5 s: its offboard loss (COM_OF_LOSS_T 1 s) ends OFFBOARD during
  the cut; the application's link-loss failsafe acts, and once the wire is back it must hear a
  HEARTBEAT before steering, see PX4's own mode, and hand off instead of landing it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from uavdrop import cli
from uavdrop.sim.sitl_process import ENV_VAR, sitl_dir

needs_sitl = pytest.mark.skipif(
    sitl_dir() is None, reason=f"no SITL folder (set ${ENV_VAR} or provide ../shared/sitl)"
)


def fly_one(kind: str, fault: str, out: Path) -> tuple[int, dict[str, Any]]:
    """``uavdrop campaign --sitl KIND --faults --only FAULT``, one run of seed 3: the exit code
    and the run's verdict."""
    args = ["campaign", "--sitl", kind, "--faults", "--only", fault, "--runs-per-fault", "1"]
    code = cli.main([*args, "--seed", "3", "--out", str(out)])
    result = json.loads((out / "campaign.json").read_text(encoding="utf-8"))
    (entry,) = [e for e in result["faults"] if e["fault"] == fault]
    (run,) = entry["runs_detail"]
    print(kind, fault, json.dumps(run))
    return code, run


@needs_sitl
@pytest.mark.timeout(600)
@pytest.mark.parametrize(
    ("kind", "fault", "takeover_modes", "see_within_s"),
    [("ardupilot", "rc_loss", {"RTL"}, 0.3), ("px4", "mavlink_loss", {"POSHOLD", "LOITER"}, 6.5)],
    ids=["arducopter-rc-loss", "px4-wire-cut"],
)
def test_the_application_hands_the_vehicle_to_the_autopilots_failsafe(
    kind: str, fault: str, takeover_modes: set[str], see_within_s: float, tmp_path: Path
) -> None:
    code, run = fly_one(kind, fault, tmp_path)
    assert code == cli.EXIT_OK
    assert run["injected"] and run["phase_at_injection"] == "track"
    assert run["takeover_mode"] in takeover_modes
    assert run["time_to_see_s"] is not None and run["time_to_see_s"] <= see_within_s
    assert (run["fights"], run["unsafe_release"], run["unhandled"]) == (0, None, None)
    assert run["outcome"] == "pilot_takeover"
    assert run["streamed_after_s"] <= 0.15
    # nobody took the vehicle back: the autopilot still flies it in its own mode at the end
    assert run["autopilot_end"].split()[0] in takeover_modes


@needs_sitl
@pytest.mark.timeout(600)
def test_a_killed_companion_leaves_the_load_to_the_board_and_the_vehicle_to_px4(
    tmp_path: Path,
) -> None:
    """PX4, the application SIGKILLed mid-track: PX4's offboard loss (COM_OF_LOSS_T 1 s, seen on
    the GCS link's 1 Hz HEARTBEAT) takes the vehicle; the Arduino, the real firmware outliving
    the application, engages its heartbeat fail-safe `[links] arduino_failsafe_s` (1 s) after
    the last heartbeat (5 Hz: up to 0.2 s before the kill; reported at once or with the next
    2 Hz Status) and holds the gripper closed."""
    code, run = fly_one("px4", "companion_killed", tmp_path)
    assert code == cli.EXIT_OK
    assert run["injected"] and run["phase_at_injection"] == "track"
    assert run["outcome"] == "killed"
    assert (run["fights"], run["unsafe_release"], run["unhandled"]) == (0, None, None)
    assert run["takeover_mode"] in {"POSHOLD", "LOITER"}
    assert run["time_to_takeover_s"] <= 1.0 + 1.0 + 0.5
    assert 1.0 - 0.2 - 0.05 <= run["board_failsafe_s"] <= 1.0 + 0.5 + 0.3
    assert run["board_held_s"] >= 10.0
