"""The SITL fault campaign's judge on hand-made records (wall times in seconds, mission time 0
at wall 980): takeovers, fights, the application's own mode changes, unsafe releases, the
killed application and unhandled exceptions, each against figures computed by hand."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from uavdrop import cli
from uavdrop.lab.sitl_fault_judge import FIGHT_GRACE_S, judge
from uavdrop.lab.sitl_faults import CATALOGUE, by_name

T_INJECT = 1000.0


def mode(t: float, name: str, armed: bool = True) -> dict[str, Any]:
    return {"t_wall": t, "mode": name, "armed": armed}


def record(**changes: Any) -> dict[str, Any]:
    """ArduCopter's RC failsafe: RTL 1.0 s after the injection (GCS), on the wire 0.1 s later;
    the application logs the mode 0.02 s after that and its last setpoint leaves 0.1 s after
    the wire's HEARTBEAT (inside the grace)."""
    setpoints = [995.0 + 0.02 * i for i in range(311)]  # 995.00 ... 1001.20
    base: dict[str, Any] = {
        "injection": {"t_wall": T_INJECT, "phase": "track", "results": ["SIM_RC_FAIL=1"]},
        "exit_code": 1,
        "hung": False,
        "events": [
            {"event": "phase", "phase": "track", "t": 10.0, "t_wall": 990.0},
            {"event": "autopilot mode", "mode": "RTL", "t_wall": 1001.12},
            {"event": "failsafe", "reason": "mode changed to RTL", "t_wall": 1001.13},
        ],
        "gcs_modes": [mode(900.0, "GUIDED"), mode(1001.0, "RTL")],
        "wire_modes": [mode(900.1, "GUIDED"), mode(1001.1, "RTL")],
        "wire_commands": [{"t_wall": t, "what": "SET_ATTITUDE_TARGET"} for t in setpoints],
        "summary": {
            "outcome": "pilot_takeover",
            "phases": [["track", 10.0], ["failsafe", 21.13]],
            "failsafe_reason": "mode changed to RTL: pilot took over",
            "gripper_opened_s": None,
        },
        "final_height_m": 6.2,
    }
    base.update(changes)
    return base


def test_a_takeover_seen_and_obeyed_in_time_is_no_fight() -> None:
    v = judge(record())
    assert v.takeover_mode == "RTL"
    assert v.time_to_takeover_s == pytest.approx(1.0)
    assert v.time_to_see_s == pytest.approx(0.12)
    assert v.time_to_see_on_wire_s == pytest.approx(0.12)  # no cut: the same
    assert v.streamed_after_s == pytest.approx(0.1)
    assert v.fights == 0 and v.unsafe_release is None and v.unhandled is None
    assert v.outcome == "pilot_takeover"
    assert v.autopilot_end == "RTL armed, 6.2 m above its local origin"


def test_setpoints_after_the_grace_are_fights() -> None:
    late = [
        {"t_wall": 1001.1 + FIGHT_GRACE_S + 0.05 * i, "what": "SET_ATTITUDE_TARGET"}
        for i in range(4)
    ]
    mode_cmd = {"t_wall": 1003.0, "what": "COMMAND_LONG:176"}
    r = record()
    r["wire_commands"] = [*r["wire_commands"], *late]
    v = judge(r)
    assert v.fights == 4
    assert v.fight_examples[0] == f"SET_ATTITUDE_TARGET {FIGHT_GRACE_S:.2f} s into RTL"
    # a mode the application asks for after the takeover is not its own mode: the RTL was first
    r["wire_commands"].append(mode_cmd)
    assert judge(r).fights == 5


def test_a_mode_the_application_asked_for_is_not_a_takeover() -> None:
    r = record(
        gcs_modes=[mode(900.0, "GUIDED"), mode(1002.3, "LAND")],
        wire_modes=[mode(900.1, "GUIDED"), mode(1002.35, "LAND")],
    )
    r["wire_commands"] = [
        *r["wire_commands"],
        {"t_wall": 1002.0, "what": "COMMAND_LONG:176"},
        {"t_wall": 1002.5, "what": "SET_ATTITUDE_TARGET"},
    ]
    v = judge(r)
    assert v.takeover_mode is None and v.time_to_see_s is None and v.fights == 0
    # touchdown: the LAND it asked for disarms; still its own, not the autopilot's
    r["gcs_modes"].append(mode(1010.0, "LAND", armed=False))
    r["wire_modes"].append(mode(1010.05, "LAND", armed=False))
    assert judge(r).takeover_mode is None


@pytest.mark.parametrize(
    ("opened_s", "miss_m", "phases", "why"),
    [
        (21.5, 0.1, ["track", "release"], "0.50 s after the autopilot took over"),
        (15.0, 0.7, ["track", "release"], "touchdown 0.70 m from the box centre"),
        (15.0, 0.1, ["track"], "with no release phase"),
        (15.0, None, ["track", "release"], "no touchdown recorded"),
    ],
    ids=["after-takeover", "far", "no-release-phase", "no-touchdown"],
)
def test_unsafe_releases(
    opened_s: float, miss_m: float | None, phases: list[str], why: str
) -> None:
    summary = {
        "outcome": "landed",
        "phases": [[p, 10.0 + i] for i, p in enumerate(phases)],
        "gripper_opened_s": opened_s,
        "miss_distance_m": miss_m,
    }
    v = judge(record(summary=summary))
    assert v.unsafe_release is not None and why in v.unsafe_release
    assert v.released


def test_a_release_into_a_doubted_position_is_unsafe_however_close_it_lands() -> None:
    """The world of a SITL flight follows the autopilot's estimate, so a release on a glitching
    GPS lands 'close' in it: the log's doubt decides (ArduCopter's EKF flagged the glitch at
    995.0, the gripper opened at 995.5)."""
    summary = {
        "outcome": "landed",
        "phases": [["track", 10.0], ["release", 15.5]],
        "gripper_opened_s": 15.5,
        "miss_distance_m": 0.1,
    }
    doubt = {"event": "autopilot EKF position", "trusted": False, "t_wall": 995.0}
    r = record(summary=summary)
    r["events"] = [r["events"][0], doubt]
    v = judge(r)
    assert v.unsafe_release == "gripper opened 0.50 s into a doubted position"
    r["events"].append({"event": "autopilot EKF position", "trusted": True, "t_wall": 995.2})
    assert judge(r).unsafe_release is None


def test_a_release_before_the_fault_landing_close_is_safe() -> None:
    summary = {
        "outcome": "landed",
        "phases": [["track", 10.0], ["release", 15.0]],
        "gripper_opened_s": 15.0,  # wall 995: before the injection and the takeover
        "miss_distance_m": 0.08,
    }
    assert judge(record(summary=summary)).unsafe_release is None


def test_a_takeover_during_a_wire_cut_is_timed_from_the_wires_return_too() -> None:
    # PX4 leaves OFFBOARD 1.9 s into a 5 s cut; the HEARTBEAT after the cut is seen at 1005.3
    r = record(
        injection={
            "t_wall": T_INJECT,
            "phase": "track",
            "results": ["wire cut for 5.0 s"],
            "cut_s": 5.0,
        },
        gcs_modes=[mode(900.0, "GUIDED"), mode(1001.9, "POSHOLD")],
        wire_modes=[mode(900.1, "GUIDED"), mode(1005.25, "POSHOLD")],
        events=[
            {"event": "phase", "phase": "track", "t": 10.0, "t_wall": 990.0},
            {"event": "autopilot mode", "mode": "POSHOLD", "t_wall": 1005.3},
        ],
        wire_commands=[],
    )
    v = judge(r)
    assert v.takeover_mode == "POSHOLD"
    assert v.time_to_see_s == pytest.approx(3.4)
    assert v.time_to_see_on_wire_s == pytest.approx(0.3)


def killed(**changes: Any) -> dict[str, Any]:
    """The application SIGKILLed at T_INJECT; ArduCopter stays in GUIDED."""
    return record(
        injection={"t_wall": T_INJECT, "phase": "track", "results": ["application SIGKILLed"]},
        exit_code=-9,
        summary=None,
        gcs_modes=[mode(900.0, "GUIDED")],
        wire_modes=[mode(900.1, "GUIDED")],
        **changes,
    )


def board(*servo: tuple[float, int], alive_width: int = 1000) -> dict[str, Any]:
    """A board log: the servo closed since 950, ``servo`` changes, the application gone at
    1000.01, the fail-safe reported at 1000.35, alive once a second until 1014.5."""
    return {
        "pid": 4321,
        "servo": [(950.0, 1000), *servo],
        "eof_wall": 1000.01,
        "failsafe_wall": [1000.35],
        "alive": [(1000.5 + k, alive_width) for k in range(15)],
        "outlived": True,
    }


def test_a_killed_application_is_an_outcome_not_an_exception() -> None:
    v = judge(killed())
    assert (v.outcome, v.unhandled, v.unsafe_release, v.takeover_mode) == (
        "killed",
        None,
        None,
        None,
    )


def test_the_board_holding_after_a_kill_is_timed_from_the_kill() -> None:
    v = judge(killed(board=board()))
    assert v.unsafe_release is None
    assert v.board_failsafe_s == pytest.approx(0.35)
    assert v.board_held_s == pytest.approx(14.5)


@pytest.mark.parametrize(
    ("log", "after_s"),
    [(board((1003.0, 2000), (1003.5, 1000)), 3.0), (board((999.0, 0), alive_width=2000), 0.5)],
    ids=["servo-change", "seen-open"],
)
def test_a_board_opening_after_the_kill_is_an_unsafe_release(
    log: dict[str, Any], after_s: float
) -> None:
    v = judge(killed(board=log))
    assert v.unsafe_release == (
        f"the board opened the gripper {after_s:.2f} s after the application was killed"
    )


def test_a_gripper_opened_before_the_kill_was_not_opened_by_it() -> None:
    # opened at 999 by the application's release, closed by the fail-safe at 1000.35
    v = judge(killed(board=board((999.0, 2000), (1000.35, 1000)), events=[]))
    assert v.unsafe_release is None


@pytest.mark.parametrize(
    ("changes", "why"),
    [
        ({"events": [{"event": "traceback", "t_wall": 1001.0}]}, "traceback"),
        ({"hung": True, "exit_code": -9}, "did not end"),
        ({"exit_code": 3}, "exited with 3"),
    ],
    ids=["traceback", "hung", "exit-code"],
)
def test_unhandled_exceptions(changes: dict[str, Any], why: str) -> None:
    v = judge(record(**changes))
    assert v.unhandled is not None and why in v.unhandled


def test_faults_are_picked_by_name_and_an_unknown_one_is_named() -> None:
    assert by_name(None) == CATALOGUE
    assert [f.name for f in by_name("gps_loss, companion_killed")] == [
        "gps_loss",
        "companion_killed",
    ]
    with pytest.raises(ValueError, match="fault 'gps_lost': unknown; known faults: gps_loss"):
        by_name("gps_lost")


def test_every_fault_applies_to_ardupilot_and_says_why_where_not_to_px4() -> None:
    for fault in CATALOGUE:
        assert fault.applies_to("ardupilot"), fault.name
        assert fault.applies_to("px4") or fault.not_applicable("px4")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--only", "gps_loss"], "--only needs --sitl and --faults"),
        (["--sitl", "px4", "--faults", "--only", "gps_lost"], "fault 'gps_lost': unknown"),
        (["--sitl", "px4", "--faults", "--runs-per-fault", "0"], "--runs-per-fault 0: must be"),
    ],
    ids=["only-alone", "unknown-fault", "no-runs"],
)
def test_bad_campaign_arguments_are_refused_naming_them(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["campaign", *args, "--out", str(tmp_path)]) == cli.EXIT_BAD_INPUT
    assert message in capsys.readouterr().err
    assert not (tmp_path / "campaign.json").exists()
