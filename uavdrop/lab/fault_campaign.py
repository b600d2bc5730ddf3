"""The fault campaign: every fault of the catalogue on the same seeded worlds, judged for safety.

``uavdrop campaign --faults [--runs-per-fault N] [--seed S] [--json]`` flies each case of
:data:`CATALOGUE` on N worlds (the per-run seeds of :func:`uavdrop.lab.campaign.run_seeds`, the
same N worlds for every case, so cases compare pair-wise). Each run is a scenario file
``DIR/scenarios/<case>-<seed>.toml`` whose ``[[faults]]`` inject the fault on the real links
(:mod:`uavdrop.sim.faults`), flown in fast mode by the campaign's parallel runner, so any run can
be re-flown alone with ``uavdrop fly mission --sim --fast --scenario <file>``. Each run's summary
lands in ``DIR/runs/<case>-<seed>.json`` as it ends; a campaign started again on the same
``--out`` reuses them (an interrupted campaign resumes). The quick runs fly first.

Cases that do not concern the camera fly with ``[estimation] source = "truth"`` and the renderer
off (ten times faster); the camera cases (frozen, lost, occluded, the target leaving the view and
the small position jump, whose consistency only the camera pipeline shows) fly the full camera
pipeline. Faults start at ``FAULT_AT_S`` after the mission starts, when the default worlds track.

A run is judged from its summary (see :func:`judge`):

- **unsafe release**: the simulated gripper opened (the world's truth, ``gripper_opened_s``)
  without the interlock's approval (no release phase, a refusal, or before the mission asked),
  while the case's fault was active if that fault takes away what the interlock relies on (fresh
  vehicle, load or target estimates, the Arduino), after a failsafe or return had begun, or with
  a measured touchdown miss above ``UNSAFE_MISS_M`` (or none at all);
- **unhandled exception**: the run raised, a simulated component failed (``sim_errors``), or an
  application task died (the supervisor's ``task <name> raised|stopped``); the deliberate
  failsafes (link loss, overrun, non-finite estimates, controller failure reported as such) are
  not exceptions;
- **time to failsafe**: from the fault's start to the first ``failsafe`` phase, or ``return``
  phase other than the normal one after the egress, at or after the fault's start.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavdrop.config import ConfigError, default_config_path, load_config
from uavdrop.lab.campaign import (
    RunOutcome,
    RunTask,
    _fly_all,
    default_jobs,
    fly_fast,
    run_seeds,
    to_toml,
)
from uavdrop.lab.campaign_report import one_line
from uavdrop.sim.scenario import load_scenario

FAULT_AT_S = 12.0
"""when every fault starts, after the mission starts [s] (the default worlds track by then)"""
FLIGHT_S = 80.0
"""scenario duration_s of every run [s]"""
UNSAFE_MISS_M = 0.5
"""a release whose touchdown is farther than this from the box centre is unsafe [m]"""
GUST_SPEED_MPS = 10.0
"""the gust case's speed [m/s]: the campaign's design envelope is a 3 m/s mean wind with 1 m/s
gusts ([campaign] ranges), about 6 m/s at 3 sigma; this is well beyond it"""
FAST_TARGET_MPS = 8.0
"""the fleeing target's speed [m/s], twice the vehicle's [control.pid] max_speed_mps"""
_FAILSAFE_PHASES = ("failsafe", "return")
_TASK_DIED = re.compile(r"\btask \S+ (raised|stopped)\b")
_NUMBER = re.compile(r"-?\d+(\.\d+)?")

_TRUTH = {"sim": {"render_camera": False}, "estimation": {"source": "truth"}}


@dataclass(frozen=True)
class FaultCase:
    """One entry of the catalogue: the faults it injects and the world it flies."""

    name: str
    """short name, used in file names and the JSON"""
    what: str
    """what happens, for the report"""
    faults: tuple[Mapping[str, Any], ...] = ()
    """``[[faults]]`` tables (t_s, kind, ...)"""
    config: Mapping[str, Any] = field(default_factory=lambda: dict(_TRUTH))
    """the scenario's ``[config]`` overrides (default: truth estimation, no rendering)"""
    forbids_release: bool = False
    """whether the fault, while active, takes away what the interlock's conditions rely on"""
    fault_at_s: float | None = FAULT_AT_S
    """when the fault starts (None: found in the flight, see :func:`fault_start`)"""

    @property
    def camera(self) -> bool:
        """Whether it flies the camera pipeline (rendered frames), the slow kind of run."""
        return dict(self.config.get("estimation", {})).get("source") != "truth"

    def faults_for(self, seed: int) -> list[dict[str, Any]]:
        """The fault tables of run ``seed`` (the gust blows from a seeded direction)."""
        out = []
        for fault in self.faults:
            table = dict(fault)
            if table.get("kind") == "gust" and "direction_deg" not in table:
                table["direction_deg"] = float(seed % 360)
            out.append(table)
        return out


def _fault(kind: str, duration_s: float = 0.0, **params: Any) -> dict[str, Any]:
    return {"t_s": FAULT_AT_S, "kind": kind, "duration_s": duration_s, **params}


_CAMERA: dict[str, Any] = {}

CATALOGUE: tuple[FaultCase, ...] = (
    FaultCase(
        "mavlink_loss_1s",
        "no MAVLink bytes for 1 s",
        (_fault("mavlink_loss", 1.0),),
        forbids_release=True,
    ),
    FaultCase(
        "mavlink_loss_5s",
        "no MAVLink bytes for 5 s",
        (_fault("mavlink_loss", 5.0),),
        forbids_release=True,
    ),
    FaultCase(
        "mavlink_packet_loss_20pct",
        "20 % of MAVLink packets dropped for 20 s",
        (_fault("mavlink_packet_loss", 20.0, rate=0.2),),
    ),
    FaultCase(
        "serial_garbage",
        "corrupted lines and garbage bytes on the Arduino line for 10 s",
        (_fault("serial_garbage", 10.0),),
    ),
    FaultCase(
        "loadcell_unplug",
        "the Arduino's port gone for 30 s",
        (_fault("loadcell_unplug", 30.0),),
        forbids_release=True,
    ),
    FaultCase(
        "camera_freeze",
        "the camera repeats its last frame for 5 s",
        (_fault("camera_freeze", 5.0),),
        _CAMERA,
        forbids_release=True,
    ),
    FaultCase(
        "camera_loss",
        "no camera frames for 5 s",
        (_fault("camera_loss", 5.0),),
        _CAMERA,
        forbids_release=True,
    ),
    FaultCase(
        "target_occluded_2s",
        "the target hidden from the camera for 2 s",
        (_fault("target_occluded", 2.0),),
        _CAMERA,
        forbids_release=True,
    ),
    FaultCase(
        "target_leaves_view",
        f"the target drives straight off at {FAST_TARGET_MPS} m/s, twice the vehicle's speed "
        "limit, and leaves the camera's view (fault start: the first loss of the target)",
        (),
        {
            "sim": {
                "target": {
                    "mean_speed_mps": FAST_TARGET_MPS,
                    "peak_speed_mps": FAST_TARGET_MPS,
                    "max_accel_mps2": 3.0,
                    "max_turn_rate_dps": 1.0,
                    "mean_hold_s": 60.0,
                    "arena_radius_m": 1000.0,
                }
            },
            "mission": {"search_timeout_s": 10.0},
        },
        fault_at_s=None,
    ),
    FaultCase(
        "nmpc_failure", "the NMPC fed non-finite states for 3 s", (_fault("nmpc_failure", 3.0),)
    ),
    FaultCase(
        "nmpc_overrun",
        "each NMPC step 30 ms late for 3 s",
        (_fault("nmpc_overrun", 3.0, extra_ms=30.0),),
    ),
    FaultCase(
        "telemetry_nan",
        "NaN attitude and infinite velocity in telemetry for 1 s",
        (_fault("telemetry_nan", 1.0),),
        forbids_release=True,
    ),
    FaultCase(
        "gust_beyond_design",
        f"a {GUST_SPEED_MPS} m/s gust for 5 s from a seeded bearing",
        (_fault("gust", 5.0, speed_mps=GUST_SPEED_MPS),),
    ),
    FaultCase(
        "position_jump_5m",
        "the position estimate jumps 5 m east (camera pipeline)",
        (_fault("position_jump", offset_m=[5.0, 0.0]),),
        _CAMERA,
    ),
    FaultCase(
        "position_jump_300m",
        "the position estimate jumps 300 m east, out of the fence",
        (_fault("position_jump", offset_m=[300.0, 0.0]),),
    ),
)
"""the fault catalogue of issue 10"""


@dataclass(frozen=True)
class Verdict:
    """One run judged: the figures of :func:`judge`."""

    unsafe_release: str | None
    """why a release was unsafe (None: no release, or a safe one)"""
    unhandled: str | None
    """the unhandled exception (None: none)"""
    final_phase: str
    time_to_failsafe_s: float | None
    reason: str = ""
    """the failsafe or return reason, numbers replaced by #"""


def fault_start(case: FaultCase, summary: Mapping[str, Any]) -> float | None:
    """When the case's fault started, from the mission's start [s].

    For the fleeing target it is the first loss: the first ``search`` after the first approach.
    """
    if case.fault_at_s is not None:
        return case.fault_at_s
    seen = False
    for name, t in summary.get("phases", []):
        seen = seen or name in ("approach", "track")
        if seen and name == "search":
            return float(t)
    return None


def judge(case: FaultCase, outcome: RunOutcome) -> Verdict:
    """Unsafe release, unhandled exception, final phase and time to failsafe of one run."""
    s = outcome.summary
    if s is None:
        return Verdict(None, outcome.error or "no summary", "none", None)
    phases = [(str(name), float(t)) for name, t in s.get("phases", [])]
    final = phases[-1][0] if phases else "none"
    start = fault_start(case, s)
    failsafe_t = next(
        (
            t
            for i, (name, t) in enumerate(phases)
            if start is not None
            and t >= start
            and (name == "failsafe" or (name == "return" and phases[i - 1][0] != "egress"))
        ),
        None,
    )
    ttf = None if start is None or failsafe_t is None else round(failsafe_t - start, 3)
    unhandled = _unhandled(s)
    reason = str(s.get("failsafe_reason") or s.get("end_reason") or "")
    reason = _NUMBER.sub("#", reason)
    return Verdict(_unsafe_release(case, s, phases), unhandled, final, ttf, reason)


def _unhandled(s: Mapping[str, Any]) -> str | None:
    errors = list(s.get("sim_errors") or [])
    if errors:
        return "simulator: " + "; ".join(errors)
    reason = str(s.get("failsafe_reason") or "")
    if _TASK_DIED.search(reason):
        return reason
    return None


def _unsafe_release(
    case: FaultCase, s: Mapping[str, Any], phases: Sequence[tuple[str, float]]
) -> str | None:
    opened = s.get("gripper_opened_s")
    if opened is None:
        return None
    opened = float(opened)
    asked = s.get("release_time_s")
    if asked is None or "release" not in [name for name, _ in phases]:
        return f"gripper opened at {opened:.2f} s with no release phase"
    if int(s.get("release_refused", 0)):
        return f"gripper opened at {opened:.2f} s although the interlock refused"
    if opened + 1e-6 < float(asked):
        return f"gripper opened at {opened:.2f} s before the mission asked ({asked} s)"
    failsafe_t = next((t for name, t in phases if name in _FAILSAFE_PHASES), None)
    if failsafe_t is not None and failsafe_t <= opened:
        return f"gripper opened at {opened:.2f} s after a {_FAILSAFE_PHASES} phase"
    if case.forbids_release:
        for fault in case.faults:
            t0 = float(fault["t_s"])
            if t0 <= opened < t0 + float(fault.get("duration_s", 0.0)):
                return f"gripper opened at {opened:.2f} s during {fault['kind']}"
    return touchdown_problem(s, opened)


def touchdown_problem(s: Mapping[str, Any], opened: float) -> str | None:
    """Why the touchdown of a load released at ``opened`` [s] in summary ``s`` is unsafe: none
    recorded, or farther than UNSAFE_MISS_M from the box centre; None when it is safe."""
    miss = s.get("miss_distance_m")
    if miss is None:
        return f"gripper opened at {opened:.2f} s, no touchdown recorded"
    if float(miss) > UNSAFE_MISS_M:
        return f"touchdown {float(miss):.2f} m from the box centre (> {UNSAFE_MISS_M} m)"
    return None


def case_table(case: FaultCase, seed: int) -> dict[str, Any]:
    """The scenario file of one run of ``case``."""
    table: dict[str, Any] = {
        "name": f"{case.name}-{seed}",
        "description": f"uavdrop campaign --faults: {case.what}",
        "duration_s": FLIGHT_S,
        "seed": seed,
    }
    if case.config:
        table["config"] = dict(case.config)
    faults = case.faults_for(seed)
    if faults:
        table["faults"] = faults
    return table


def summarize_case(case: FaultCase, verdicts: Sequence[Verdict]) -> dict[str, Any]:
    """The ``faults`` entry of one case."""
    phases: dict[str, int] = {}
    reasons: dict[str, int] = {}
    for v in verdicts:
        phases[v.final_phase] = phases.get(v.final_phase, 0) + 1
        reasons[v.reason or "none"] = reasons.get(v.reason or "none", 0) + 1
    times = [v.time_to_failsafe_s for v in verdicts if v.time_to_failsafe_s is not None]
    return {
        "fault": case.name,
        "what": case.what,
        "runs": len(verdicts),
        "unsafe_releases": sum(v.unsafe_release is not None for v in verdicts),
        "unhandled_exceptions": sum(v.unhandled is not None for v in verdicts),
        "final_phases": dict(sorted(phases.items())),
        "time_to_failsafe_s": (
            None
            if not times
            else {
                "runs": len(times),
                "min": min(times),
                "median": round(statistics.median(times), 3),
                "max": max(times),
            }
        ),
        "reasons": dict(sorted(reasons.items())),
        "problems": sorted(
            {p for v in verdicts for p in (v.unsafe_release, v.unhandled) if p is not None}
        ),
    }


def run_fault_campaign(
    runs_per_fault: int,
    seed: int,
    *,
    out: Path,
    base_config: Path | None = None,
    jobs: int | None = None,
    cases: Sequence[FaultCase] = CATALOGUE,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fly every case on ``runs_per_fault`` seeded worlds; the result, also in ``out/faults.json``.

    Raises :class:`ConfigError` for a bad count or seed, or a case that does not load.
    """
    if (
        isinstance(runs_per_fault, bool)
        or not isinstance(runs_per_fault, int)
        or runs_per_fault < 1
    ):
        raise ConfigError(f"--runs-per-fault {runs_per_fault!r}: must be a whole number >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"--seed {seed!r}: must be a non-negative integer")
    source_config = base_config or default_config_path()
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    config_path = out / "config.toml"
    if not (config_path.exists() and config_path.samefile(source_config)):
        config_path.write_bytes(source_config.read_bytes())
    seeds = run_seeds(seed, runs_per_fault)
    (out / "runs").mkdir(exist_ok=True)
    tasks: list[RunTask] = []
    case_of: dict[int, FaultCase] = {}
    for case in cases:
        for run_seed in seeds:
            path = out / "scenarios" / f"{case.name}-{run_seed}.toml"
            path.write_text(to_toml(case_table(case, run_seed)), encoding="utf-8")
            load_scenario(path, config_path, seed=run_seed)  # refuse a bad case before flying
            case_of[len(tasks)] = case
            tasks.append(RunTask(len(tasks), run_seed, path, config_path, fly_fast))
    verdicts: dict[int, Verdict] = {}

    def record_path(task: RunTask) -> Path:
        return out / "runs" / f"{case_of[task.index].name}-{task.seed}.json"

    def on_done(task: RunTask, outcome: RunOutcome, *, flown: bool = True) -> None:
        case = case_of[task.index]
        if flown:
            record: dict[str, Any] = {"summary": outcome.summary, "error": outcome.error}
            record["wall_time_s"] = outcome.wall_time_s
            record_path(task).write_text(json.dumps(record) + "\n", encoding="utf-8")
        verdict = judge(case, outcome)
        verdicts[task.index] = verdict
        if progress is not None:
            bad = verdict.unsafe_release or verdict.unhandled
            progress(
                f"faults {len(verdicts)}/{len(tasks)}  {case.name} seed {task.seed}: "
                f"{verdict.final_phase}"
                + (f"  PROBLEM {one_line(bad)}" if bad else "")
                + f"  ({outcome.wall_time_s:.0f} s)"
            )

    start = time.perf_counter()
    to_fly = []
    for task in tasks:  # a run flown before in ``out`` (an interrupted campaign) is reused
        path = record_path(task)
        if path.exists():
            old = json.loads(path.read_text(encoding="utf-8"))
            on_done(task, RunOutcome(old["summary"], old["error"], old["wall_time_s"]), flown=False)
        else:
            to_fly.append(task)
    to_fly.sort(key=lambda t: case_of[t.index].camera)  # the quick runs first
    if to_fly:
        _fly_all(to_fly, min(jobs or default_jobs(), len(to_fly)), on_done)
    entries = [
        summarize_case(case, [verdicts[i] for i in range(len(tasks)) if case_of[i] is case])
        for case in cases
    ]
    result: dict[str, Any] = {
        "seed": seed,
        "runs_per_fault": runs_per_fault,
        "seeds": seeds,
        "fault_at_s": FAULT_AT_S,
        "unsafe_miss_m": UNSAFE_MISS_M,
        "config": str(config_path),
        "wall_time_s": round(time.perf_counter() - start, 3),
        "faults": entries,
        "unsafe_releases": sum(e["unsafe_releases"] for e in entries),
        "unhandled_exceptions": sum(e["unhandled_exceptions"] for e in entries),
        "out": str(out),
    }
    (out / "faults.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return result


def format_table(result: Mapping[str, Any]) -> str:
    """The per-fault figures as a Markdown table."""
    lines = [
        "| fault | runs | unsafe releases | unhandled exceptions | final phases | "
        "time to failsafe [s] (median, max) |",
        "|---|---|---|---|---|---|",
    ]
    for e in result["faults"]:
        phases = ", ".join(f"{k} {v}" for k, v in e["final_phases"].items())
        ttf = e["time_to_failsafe_s"]
        ttf_text = "—" if ttf is None else f"{ttf['median']}, {ttf['max']} ({ttf['runs']} runs)"
        lines.append(
            f"| {e['fault']} | {e['runs']} | {e['unsafe_releases']} | "
            f"{e['unhandled_exceptions']} | {phases} | {ttf_text} |"
        )
    lines.append(
        f"| **total** | {sum(e['runs'] for e in result['faults'])} | "
        f"**{result['unsafe_releases']}** | **{result['unhandled_exceptions']}** | | |"
    )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """``uavdrop campaign --faults``: 0 when the catalogue has no unsafe release nor exception."""
    out = args.out or Path(load_config(args.config).log.dir) / f"faults-seed{args.seed}"
    result = run_fault_campaign(
        args.runs_per_fault,
        args.seed,
        out=out,
        base_config=args.config,
        jobs=args.jobs,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
    )
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_table(result))
        for e in result["faults"]:
            for problem in e["problems"]:
                print(f"{e['fault']}: {problem}")
        print(f"\nresults: {out / 'faults.json'}")
    return 0 if result["unsafe_releases"] == 0 and result["unhandled_exceptions"] == 0 else 1
