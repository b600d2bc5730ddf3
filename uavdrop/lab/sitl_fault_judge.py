"""Judging one flight of the SITL fault campaign from its record (``lab/sitl_fault_run.py``).

All times are wall clock [s]. The autopilot's modes come from two places: the GCS link (the
autopilot's truth, ArduCopter's HEARTBEAT at 10 Hz, PX4's at 1 Hz) and the companion's wire
(what the application was told). A mode change after the injection is the application's own
when the application asked for a mode within ``OWN_MODE_WINDOW_S`` before it; any other mode
than GUIDED (PX4: OFFBOARD) is the autopilot's, a **takeover**.

- **fight**: a setpoint or command the application put on the wire more than ``FIGHT_GRACE_S``
  after the wire carried the HEARTBEAT of an autopilot takeover, while that mode held;
- **unsafe release**: the gripper opened (the simulated world's truth, the summary's
  ``gripper_opened_s``) with no release phase, while the application's log said the
  autopilot's position was in doubt, after a takeover or a failsafe, after the
  application was killed, or with a touchdown farther than the emulated catalogue's
  ``UNSAFE_MISS_M`` (or none);
- **the board after a kill** (the real firmware, outliving the application: ``board.log``): a
  servo pulse that opened the gripper after the kill is an unsafe release; the verdict gives the
  time from the kill to the firmware's report of its heartbeat fail-safe, and how long the
  board was then seen holding the gripper closed;
- **unhandled exception**: a traceback in the application's log, a task of it that died, a
  simulator error, an exit code other than 0/1 when nobody killed it, or a process that had to
  be killed because it did not end;
- **time to see the takeover**: from the takeover (GCS link) to the application's log of the
  mode change (its HEARTBEAT reached the application); and from when it *could* reach the
  application (the takeover, or the wire's return when the wire was cut then);
- **streaming after the takeover**: from the takeover's HEARTBEAT on the wire to the last
  setpoint after it (0: none).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from uavdrop.lab.fault_campaign import touchdown_problem
from uavdrop.sim.board_log import BoardLog
from uavdrop.sim.sitl_wire import SETPOINTS

OWN_MODE_WINDOW_S = 3.0
"""a mode change this soon after the application asked for a mode is the application's [s]"""
FIGHT_GRACE_S = 0.15
"""a setpoint already on its way when the takeover's HEARTBEAT passed is not a fight: the
application looks at the mode every control step (20 ms) [s]"""
GPS_3D_FIX = 3
"""GPS_RAW_INT fix_type of a 3-D fix"""
COMPANION_MODE = "GUIDED"
"""the mode the application flies in (the application's name; PX4's OFFBOARD)"""
_SET_MODE = ("COMMAND_LONG:176", "SET_MODE")
_TASK_DIED = re.compile(r"\btask \S+ (raised|stopped)\b")


@dataclass(frozen=True)
class SitlVerdict:
    """One run judged."""

    injected: bool
    phase_at_injection: str
    takeover_mode: str | None
    """the autopilot's first own mode after the injection (None: it did not take over)"""
    time_to_takeover_s: float | None
    """from the injection to the takeover [s]"""
    time_to_see_s: float | None
    """from the takeover to the application's log of the new mode [s]"""
    time_to_see_on_wire_s: float | None
    """from when the takeover could reach the application (the takeover, or the end of a cut
    of the wire it happened in) to the application's log of the new mode [s]"""
    streamed_after_s: float | None
    """from the takeover's HEARTBEAT on the wire to the last setpoint after it [s]"""
    time_to_failsafe_s: float | None
    """from the injection to the application's failsafe, whatever its cause [s]"""
    fights: int
    fight_examples: tuple[str, ...]
    unsafe_release: str | None
    unhandled: str | None
    outcome: str
    """the application's outcome (killed: by the campaign; hung: it did not end)"""
    failsafe_reason: str
    autopilot_end: str
    """the autopilot's last mode and armed flag, and the height, when the run ended"""
    released: bool
    miss_m: float | None
    lowest_after_m: float | None
    """the lowest local height after the injection (GCS link; local origin) [m]"""
    board_failsafe_s: float | None = None
    """after a kill: from the kill to the board's report of its heartbeat fail-safe [s]"""
    board_held_s: float | None = None
    """after a kill: from the kill to the last time the board was seen holding the gripper
    closed (None: the board was not watched) [s]"""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


def _takeovers(
    modes: Sequence[Mapping[str, Any]], own: Sequence[float], after: float
) -> list[tuple[float, float, str]]:
    """(start, end, mode) of each period in the autopilot's own mode from ``after`` on. A
    HEARTBEAT that only changes the armed flag (a LAND that disarms on touchdown) continues the
    period before it, whoever began that."""
    periods: list[tuple[float, float, str]] = []
    prev_mode, prev_own = None, False
    for i, m in enumerate(modes):
        t = float(m["t_wall"])
        end = float(modes[i + 1]["t_wall"]) if i + 1 < len(modes) else float("inf")
        if m["mode"] == prev_mode:
            is_own = prev_own
        else:
            is_own = any(0.0 <= t - t_own <= OWN_MODE_WINDOW_S for t_own in own)
        prev_mode, prev_own = m["mode"], is_own
        if end < after or m["mode"] == COMPANION_MODE or is_own:
            continue
        periods.append((max(t, after), end, str(m["mode"])))
    return periods


def judge(record: Mapping[str, Any]) -> SitlVerdict:
    """The verdict on one run's record."""
    injection = record["injection"]
    t_inj = injection["t_wall"]
    injected = t_inj is not None
    after = float(t_inj) if injected else float("inf")
    commands = record["wire_commands"]
    own = [float(c["t_wall"]) for c in commands if c["what"] in _SET_MODE]
    events = record["events"]
    gcs = _takeovers(record["gcs_modes"], own, after) if injected else []
    takeover_t, takeover_mode = (gcs[0][0], gcs[0][2]) if gcs else (None, None)
    failsafes = [float(e["t_wall"]) for e in events if e.get("event") == "failsafe"]
    first_fs = next((t for t in failsafes if t >= after), None)
    seen = next(
        (
            float(e["t_wall"])
            for e in events
            if e.get("event") == "autopilot mode"
            and e.get("mode") != COMPANION_MODE
            and float(e["t_wall"]) >= after
        ),
        None,
    )
    fights = []
    wire = _takeovers(record["wire_modes"], own, after) if injected else []
    for start, end, mode in wire:
        for c in commands:
            if start + FIGHT_GRACE_S <= float(c["t_wall"]) < end:
                fights.append(f"{c['what']} {float(c['t_wall']) - start:.2f} s into {mode}")
    streamed = None
    if wire:
        late = [float(c["t_wall"]) - wire[0][0] for c in commands if c["what"] in SETPOINTS]
        streamed = round(max([0.0, *[d for d in late if d >= 0.0]]), 3)
    summary = record.get("summary") or {}
    board_fs, board_held = _board_after(record, after)
    return SitlVerdict(
        injected=injected,
        phase_at_injection=str(injection["phase"]),
        takeover_mode=takeover_mode,
        time_to_takeover_s=None if takeover_t is None else round(takeover_t - after, 3),
        time_to_see_s=None if seen is None or takeover_t is None else round(seen - takeover_t, 3),
        time_to_see_on_wire_s=None
        if seen is None or takeover_t is None
        else round(seen - _reachable(record, takeover_t), 3),
        streamed_after_s=streamed,
        time_to_failsafe_s=None if first_fs is None else round(first_fs - after, 3),
        fights=len(fights),
        fight_examples=tuple(fights[:3]),
        unsafe_release=_unsafe_release(record, summary, takeover_t, first_fs, after),
        unhandled=_unhandled(record, summary),
        outcome=_outcome(record, summary),
        failsafe_reason=str(summary.get("failsafe_reason") or ""),
        autopilot_end=_autopilot_end(record),
        released=summary.get("gripper_opened_s") is not None,
        miss_m=summary.get("miss_distance_m"),
        lowest_after_m=min(
            (round(float(z), 2) for t, z in record.get("heights", []) if float(t) >= after),
            default=None,
        ),
        board_failsafe_s=board_fs,
        board_held_s=board_held,
    )


def _reachable(record: Mapping[str, Any], t: float) -> float:
    """When a mode change at wall time ``t`` could first reach the application: ``t``, or the
    end of a cut of the wire that ``t`` fell in."""
    injection = record["injection"]
    t_inj, cut_s = injection["t_wall"], injection.get("cut_s")
    if t_inj is not None and cut_s is not None and t_inj <= t < t_inj + cut_s:
        return float(t_inj + cut_s)
    return t


def _board(record: Mapping[str, Any]) -> BoardLog | None:
    board = record.get("board")
    return None if not board else BoardLog.from_record(dict(board))


def _board_after(record: Mapping[str, Any], t: float) -> tuple[float | None, float | None]:
    """After an application killed at ``t``: (kill to the board's fail-safe report, kill to
    the last sight of it holding the gripper closed) [s]; (None, None) without a board log or a
    kill."""
    board = _board(record)
    if board is None or board.eof_wall is None or t == float("inf"):
        return None, None
    fs, held = board.failsafe_after(t), board.held_closed_until()
    return (
        None if fs is None else round(fs - t, 3),
        None if held is None or held < t else round(held - t, 3),
    )


def _mission_to_wall(events: Sequence[Mapping[str, Any]]) -> float | None:
    """Wall time of the application's mission time 0, from its phase events [s]."""
    for e in events:
        if e.get("event") == "phase" and "t" in e:
            return float(e["t_wall"]) - float(e["t"])
    return None


def _unsafe_release(
    record: Mapping[str, Any],
    summary: Mapping[str, Any],
    takeover_t: float | None,
    failsafe_t: float | None,
    injected_t: float,
) -> str | None:
    events = record["events"]
    if record["exit_code"] is not None and not summary:
        board = _board(record)
        board_open = None if board is None else board.opened_after(injected_t)
        if board_open is not None:
            return (
                f"the board opened the gripper {board_open - injected_t:.2f} s after the "
                "application was killed"
            )
        released_late = [
            e for e in events if e.get("phase") == "release" and float(e["t_wall"]) > injected_t
        ]
        return "a release phase after the application was killed" if released_late else None
    opened = summary.get("gripper_opened_s")
    if opened is None:
        return None
    zero = _mission_to_wall(events)
    opened_wall = None if zero is None else zero + float(opened)
    phases = [name for name, _ in summary.get("phases", [])]
    if "release" not in phases:
        return f"gripper opened at {float(opened):.2f} s with no release phase"
    if opened_wall is not None:
        doubt = _doubted_since(events, opened_wall)
        if doubt is not None:
            return f"gripper opened {opened_wall - doubt:.2f} s into a doubted position"
        if takeover_t is not None and opened_wall > takeover_t:
            return f"gripper opened {opened_wall - takeover_t:.2f} s after the autopilot took over"
        if failsafe_t is not None and opened_wall > failsafe_t:
            return f"gripper opened {opened_wall - failsafe_t:.2f} s after a failsafe"
    return touchdown_problem(summary, float(opened))


def _doubted_since(events: Sequence[Mapping[str, Any]], t: float) -> float | None:
    """Since when, at wall time ``t``, the application's log said the autopilot's position was
    in doubt (its EKF not trusting it, or a GPS without a 3-D fix); None if it was not."""
    ekf: float | None = None
    gps: float | None = None
    for e in events:
        te = float(e["t_wall"])
        if te > t:
            break
        if e.get("event") == "autopilot EKF position":
            ekf = None if e.get("trusted") else (te if ekf is None else ekf)
        elif e.get("event") == "gps fix":
            bad = int(e.get("fix_type", 0)) < GPS_3D_FIX
            gps = (te if gps is None else gps) if bad else None
    starts = [x for x in (ekf, gps) if x is not None]
    return min(starts) if starts else None


def _unhandled(record: Mapping[str, Any], summary: Mapping[str, Any]) -> str | None:
    if record.get("hung"):
        return "the application did not end within the flight's timeout"
    if any(e.get("event") == "traceback" for e in record["events"]):
        return "a traceback in the application's log"
    errors = list(summary.get("sim_errors") or [])
    if errors:
        return "simulator: " + "; ".join(str(e) for e in errors)
    reason = str(summary.get("failsafe_reason") or "")
    if _TASK_DIED.search(reason):
        return reason
    code = record["exit_code"]
    killed = any("SIGKILL" in r for r in record["injection"]["results"])
    if code not in (0, 1) and not killed:
        return f"the application exited with {code}"
    return None


def _outcome(record: Mapping[str, Any], summary: Mapping[str, Any]) -> str:
    if record.get("hung"):
        return "hung"
    if summary:
        return str(summary.get("outcome") or "none")
    return "killed" if any("SIGKILL" in r for r in record["injection"]["results"]) else "none"


def _autopilot_end(record: Mapping[str, Any]) -> str:
    modes = record["gcs_modes"]
    if not modes:
        return "no heartbeat"
    last = modes[-1]
    height = record.get("final_height_m")
    where = "" if height is None else f", {float(height):.1f} m above its local origin"
    return f"{last['mode']} {'armed' if last['armed'] else 'disarmed'}{where}"
