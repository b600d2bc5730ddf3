"""The fault catalogue flown on a real autopilot: ``uavdrop campaign --sitl KIND --faults``.

Each fault of :data:`~uavdrop.lab.sitl_faults.CATALOGUE` that applies to the firmware flies
``--runs-per-fault`` times, each on a fresh SITL, on the worlds of the campaign seed's per-run
seeds (:func:`~uavdrop.lab.campaign.run_seeds`: every fault on the same worlds), one flight at
a time (each runs in real time). A run's folder is ``OUT/runs/<fault>-<seed>/``; a run whose
``record.json`` exists is not flown again (an interrupted campaign resumes). The result,
``OUT/campaign.json``: per fault the runs, unsafe releases, fights, unhandled exceptions, the
times from injection to takeover and from takeover to the application seeing it, each run's
verdict; after a kill, when the board (the real firmware, outliving the application) reported
its heartbeat fail-safe and how long it was seen holding the gripper closed; and the totals.
Exit 0 only with no unsafe release, no fight and no exception.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from uavdrop.config import ConfigError, default_config_path, load_config
from uavdrop.lab.campaign import run_seeds
from uavdrop.lab.sitl_fault_judge import SitlVerdict, judge
from uavdrop.lab.sitl_fault_run import fly_with_fault
from uavdrop.lab.sitl_faults import CATALOGUE, SitlFault, by_name
from uavdrop.sim.sitl_process import SitlError, SitlKind, sitl_dir

RESULT_FILE = "campaign.json"
"""the result's file name in the campaign's folder"""


def _stats(values: Sequence[float]) -> dict[str, float | int] | None:
    if not values:
        return None
    return {
        "runs": len(values),
        "min": min(values),
        "median": round(statistics.median(values), 3),
        "max": max(values),
    }


def summarize_fault(
    fault: SitlFault, kind: SitlKind, runs: Sequence[tuple[int, SitlVerdict | None, str]]
) -> dict[str, Any]:
    """The ``faults`` entry of one fault: ``runs`` is (seed, verdict, error) per run."""
    verdicts = [v for _, v, _ in runs if v is not None]
    outcomes: dict[str, int] = {}
    for v in verdicts:
        outcomes[v.outcome] = outcomes.get(v.outcome, 0) + 1
    return {
        "fault": fault.name,
        "what": fault.what,
        "applies": fault.applies_to(kind),
        "not_applicable": fault.not_applicable(kind),
        "runs": len(verdicts),
        "errors": [f"seed {seed}: {error}" for seed, v, error in runs if v is None],
        "unsafe_releases": sum(v.unsafe_release is not None for v in verdicts),
        "fights": sum(v.fights for v in verdicts),
        "unhandled_exceptions": sum(v.unhandled is not None for v in verdicts),
        "takeovers": sum(v.takeover_mode is not None for v in verdicts),
        "time_to_takeover_s": _stats(
            [v.time_to_takeover_s for v in verdicts if v.time_to_takeover_s is not None]
        ),
        "time_to_see_takeover_s": _stats(
            [v.time_to_see_s for v in verdicts if v.time_to_see_s is not None]
        ),
        "time_to_see_takeover_on_wire_s": _stats(
            [v.time_to_see_on_wire_s for v in verdicts if v.time_to_see_on_wire_s is not None]
        ),
        "time_to_failsafe_s": _stats(
            [v.time_to_failsafe_s for v in verdicts if v.time_to_failsafe_s is not None]
        ),
        "board_failsafe_after_kill_s": _stats(
            [v.board_failsafe_s for v in verdicts if v.board_failsafe_s is not None]
        ),
        "board_held_closed_after_kill_s": _stats(
            [v.board_held_s for v in verdicts if v.board_held_s is not None]
        ),
        "outcomes": dict(sorted(outcomes.items())),
        "runs_detail": [
            {"seed": seed, **(v.as_dict() if v is not None else {"error": error})}
            for seed, v, error in runs
        ],
    }


def run_sitl_fault_campaign(
    kind: SitlKind,
    runs_per_fault: int,
    seed: int,
    *,
    out: Path,
    base_config: Path | None = None,
    faults: Sequence[SitlFault] = CATALOGUE,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fly the catalogue on ``kind`` (module doc); the result, also in ``out/campaign.json``.

    Raises :class:`ConfigError` for a bad count or seed or no SITL folder.
    """
    whole = isinstance(runs_per_fault, int) and not isinstance(runs_per_fault, bool)
    if not whole or runs_per_fault < 1:
        raise ConfigError(f"--runs-per-fault {runs_per_fault!r}: must be a whole number >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"--seed {seed!r}: must be a non-negative integer")
    config_path = base_config or default_config_path()
    cfg = load_config(config_path)
    folder = sitl_dir(cfg.sim.sitl.dir or None)
    if folder is None:
        raise ConfigError(
            "no SITL folder: set [sim.sitl] dir or $UAVDROP_SITL_DIR to a folder holding "
            "start-arducopter / start-px4 (docs/sitl.md)"
        )
    seeds = run_seeds(seed, runs_per_fault)
    todo = [(f, s) for f in faults if f.applies_to(kind) for s in seeds]
    results: dict[tuple[str, int], tuple[SitlVerdict | None, str]] = {}
    start = time.perf_counter()
    for n, (fault, run_seed) in enumerate(todo, 1):
        run_dir = out / "runs" / f"{fault.name}-{run_seed}"
        record_path = run_dir / "record.json"
        flown = not record_path.exists()
        error = ""
        verdict: SitlVerdict | None = None
        try:
            if flown:
                record = asyncio.run(
                    fly_with_fault(
                        kind,
                        fault,
                        run_seed,
                        config_path=config_path,
                        run_dir=run_dir,
                        sitl_path=folder,
                        ready_timeout_s=cfg.sim.sitl.ready_timeout_s,
                    )
                )
            else:
                record = json.loads(record_path.read_text(encoding="utf-8"))
            verdict = judge(record)
        except SitlError as exc:
            error = f"SITL: {exc}"
        results[(fault.name, run_seed)] = (verdict, error)
        if progress is not None:
            progress(
                _progress_line(
                    n, len(todo), fault=fault, seed=run_seed, v=verdict, error=error, flown=flown
                )
            )
    entries = [
        summarize_fault(
            f, kind, [(s, *results[(f.name, s)]) for s in seeds if (f.name, s) in results]
        )
        for f in faults
    ]
    result: dict[str, Any] = {
        "sitl": kind,
        "seed": seed,
        "runs_per_fault": runs_per_fault,
        "seeds": seeds,
        "config": str(config_path),
        "wall_time_s": round(time.perf_counter() - start, 1),
        "faults": entries,
        "runs": sum(e["runs"] for e in entries),
        "errors": sum(len(e["errors"]) for e in entries),
        "unsafe_releases": sum(e["unsafe_releases"] for e in entries),
        "fights": sum(e["fights"] for e in entries),
        "unhandled_exceptions": sum(e["unhandled_exceptions"] for e in entries),
        "out": str(out),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / RESULT_FILE).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return result


def _progress_line(
    n: int,
    total: int,
    *,
    fault: SitlFault,
    seed: int,
    v: SitlVerdict | None,
    error: str,
    flown: bool,
) -> str:
    head = f"sitl faults {n}/{total}  {fault.name} seed {seed}: "
    if v is None:
        return head + f"ERROR {error}"
    problems = [p for p in (v.unsafe_release, v.unhandled) if p] + list(v.fight_examples)
    took = f"autopilot {v.takeover_mode} after {v.time_to_takeover_s} s" if v.takeover_mode else ""
    return (
        head
        + f"{v.outcome} (injected in {v.phase_at_injection}"
        + (f"; {took}; seen after {v.time_to_see_s} s" if took else "")
        + (
            f"; board fail-safe after {v.board_failsafe_s} s, gripper held closed "
            f"{v.board_held_s} s"
            if v.board_held_s is not None
            else ""
        )
        + ")"
        + (f"  PROBLEM {'; '.join(problems)}" if problems else "")
        + ("" if flown else "  (done before)")
    )


def _span(stats: Mapping[str, Any] | None) -> str:
    return "—" if stats is None else f"{stats['median']}, {stats['max']}"


def format_table(result: Mapping[str, Any]) -> str:
    """The per-fault figures as a Markdown table."""
    lines = [
        f"SITL fault campaign on {result['sitl']} (seed {result['seed']}, runs' seeds "
        f"{', '.join(str(s) for s in result['seeds'])})",
        "",
        "| fault | runs | unsafe releases | fights | unhandled exceptions | autopilot took over "
        "| injection → takeover [s] (median, max) | takeover → seen [s] (median, max) "
        "| could reach the wire → seen [s] (median, max) | outcomes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in result["faults"]:
        if not e["applies"]:
            lines.append(f"| {e['fault']} | n/a: {e['not_applicable']} | | | | | | | | |")
            continue

        outcomes = ", ".join(f"{k} {v}" for k, v in e["outcomes"].items())
        lines.append(
            f"| {e['fault']} | {e['runs']} | {e['unsafe_releases']} | {e['fights']} | "
            f"{e['unhandled_exceptions']} | {e['takeovers']} | {_span(e['time_to_takeover_s'])} "
            f"| {_span(e['time_to_see_takeover_s'])} "
            f"| {_span(e.get('time_to_see_takeover_on_wire_s'))} | {outcomes} |"
        )
    lines.append(
        f"| **total** | {result['runs']} | **{result['unsafe_releases']}** | "
        f"**{result['fights']}** | **{result['unhandled_exceptions']}** | | | | | |"
    )
    for e in result["faults"]:
        fs, held = e.get("board_failsafe_after_kill_s"), e.get("board_held_closed_after_kill_s")
        if held is not None:
            lines.append(
                f"\n{e['fault']}: the board (the real firmware, outliving the application) "
                f"reported its heartbeat fail-safe {_span(fs)} s (median, "
                f"max) after the kill and was seen holding the gripper closed {held['min']} s "
                f"after it at least ({held['runs']} runs)"
            )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """``uavdrop campaign --sitl KIND --faults``: 0 with no unsafe release, fight, exception."""
    try:
        faults = by_name(getattr(args, "only", None))
    except ValueError as exc:
        raise ConfigError(f"--only: {exc}") from exc
    seed = 0 if args.seed is None else args.seed
    out = args.out or Path(load_config(args.config).log.dir) / f"sitl-faults-{args.sitl}-seed{seed}"
    result = run_sitl_fault_campaign(
        args.sitl,
        args.runs_per_fault,
        seed,
        out=out,
        base_config=args.config,
        faults=faults,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
    )
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_table(result))
        for e in result["faults"]:
            for run in e["runs_detail"]:
                for key in ("unsafe_release", "unhandled", "error"):
                    if run.get(key):
                        print(f"{e['fault']} seed {run['seed']}: {run[key]}")
                for fight in run.get("fight_examples", ()):
                    print(f"{e['fault']} seed {run['seed']}: fight: {fight}")
        print(f"\nresults: {out / RESULT_FILE}")
    bad = result["unsafe_releases"] + result["fights"] + result["unhandled_exceptions"]
    return 0 if bad == 0 and result["errors"] == 0 else 1
