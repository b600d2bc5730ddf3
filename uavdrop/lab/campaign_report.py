"""A campaign's figures: the statistics of campaign.json, the console table and report.md.

Every run falls in one outcome class (:data:`OUTCOME_CLASSES`, decided by
:func:`uavdrop.lab.campaign.make_record`), and a run without a release has its cause
(:data:`NO_RELEASE_CAUSES`). The statistics are over the runs that have the figure: ``miss_m``
over the runs whose load touched down, ``track_swing_deg`` over the runs that tracked (the swing
in the track phase, before the release), ``max_swing_deg`` over the runs that flew (the whole
flight: search, return and landing included), ``time_to_release_s`` over the runs that
released, ``load_error_m`` and ``target_error_m`` (the miss split into the release's errors in
predicting the load's touch-down and the target) over the runs whose load touched down.
Percentiles interpolate linearly between order statistics (``numpy.percentile``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

TABLE_ALL_RUNS = 20
"""campaigns of at most this many runs list every run in the table; larger ones the worst"""
UNSAFE_MISS_M = 0.5
"""a release whose touchdown is farther than this from the box centre is unsafe [m]"""
SITL_NAMES = {"ardupilot": "ArduCopter SITL", "px4": "PX4 SITL (SIH)"}
"""how the report names the real autopilot a ``--sitl`` campaign flew against"""
OUTCOME_CLASSES: dict[str, str] = {
    "unsafe_release": f"released and landed beyond {UNSAFE_MISS_M:g} m (or not measured), or "
    "released without the mission's release or after the autopilot took over",
    "error": "the run raised",
    "missed_release": "released and landed outside the success radius",
    "no_release": "flew and never released",
    "success": "released and landed within the success radius",
}
"""each run's ``outcome_class``, worst first (the order of the worst-runs list)"""
NO_RELEASE_CAUSES: dict[str, str] = {
    "failsafe": "a failsafe, a pilot taking over or a safety limit ended the mission",
    "target_lost": "the target was seen, lost and not found again",
    "target_never_found": "the target was never seen",
    "no_release_opportunity": "the target was tracked to the end; the rule never fired",
    "aborted": "arming, the take-off or the load check failed",
    "preflight_refused": "a preflight check failed: nothing flew",
}
"""why a run that flew never released, worst first"""


def percentiles(values: Sequence[float], *qs: float) -> dict[str, float | None]:
    """``{"p50": ..., "p95": ..., "max": ...}`` for ``qs`` = (50, 95) plus the maximum.

    Every entry is None when ``values`` is empty.
    """
    data = np.asarray(values, dtype=float)
    out: dict[str, float | None] = {}
    for q in qs:
        out[f"p{q:g}"] = round(float(np.percentile(data, q)), 4) if data.size else None
    out["max"] = round(float(data.max()), 4) if data.size else None
    return out


def summarize(
    results: Sequence[Mapping[str, Any]], success_radius_m: float, d_m: float
) -> dict[str, Any]:
    """The campaign.json statistics of the per-run ``results`` (records of ``make_record``).

    ``success_rate`` counts every run, an errored one as a failure; ``missed_releases``,
    ``unsafe_releases`` and ``no_release`` (an object: cause → count, every cause of
    :data:`NO_RELEASE_CAUSES` present) count the runs of each outcome class, ``errors`` the runs
    that raised; ``false_releases`` the releases the rule fired (predicting a hit) whose load
    missed the box (None when no release could be judged: no release by the rule with a
    touchdown). ``outcome_classes`` counts every class of :data:`OUTCOME_CLASSES`.
    """
    runs = len(results)
    classes = {name: 0 for name in OUTCOME_CLASSES}
    causes = {name: 0 for name in NO_RELEASE_CAUSES}
    for r in results:
        name = _outcome_class(r)
        classes[name] = classes.get(name, 0) + 1
        if name == "no_release":
            cause = r.get("no_release_cause") or "no_release_opportunity"
            causes[cause] = causes.get(cause, 0) + 1
    successes = classes["success"]
    released = [r for r in results if r["released"]]
    judged = [r for r in released if r["false_release"] is not None]
    release_times = [r["time_to_release_s"] for r in released if r["time_to_release_s"] is not None]
    return {
        "runs": runs,
        "success_radius_m": success_radius_m,
        "unsafe_miss_m": UNSAFE_MISS_M,
        "d_m": d_m,
        "successes": successes,
        "success_rate": round(successes / runs, 4) if runs else None,
        "missed_releases": classes["missed_release"],
        "unsafe_releases": classes["unsafe_release"],
        "outcome_classes": classes,
        "miss_m": percentiles([r["miss_m"] for r in results if r["miss_m"] is not None], 50, 95),
        "track_swing_deg": percentiles(
            [r["track_swing_deg"] for r in results if r.get("track_swing_deg") is not None],
            50,
            95,
        ),
        "max_swing_deg": percentiles(
            [r["max_swing_deg"] for r in results if r["max_swing_deg"] is not None], 50, 95
        ),
        "false_releases": sum(bool(r["false_release"]) for r in judged)
        if judged or not released
        else None,
        "released": len(released),
        "no_release": causes,
        "no_releases": classes["no_release"],
        "errors": classes["error"],
        "failsafes": sum(bool(r.get("failsafe_reason")) for r in results),
        "link_errors": sum(r.get("link_errors") or 0 for r in results),
        "time_to_release_s": {"p50": percentiles(release_times, 50)["p50"]},
        **{
            key: percentiles([r[key] for r in results if r.get(key) is not None], 50, 95)
            for key in ("load_error_m", "target_error_m")
        },
    }


def _outcome_class(r: Mapping[str, Any]) -> str:
    """A record's class (records without one, from older code, are classed from their figures)."""
    name = r.get("outcome_class")
    if name:
        return str(name)
    if r["error"] is not None:
        return "error"
    if not r["released"]:
        return "no_release"
    if r["miss_m"] is None or r["miss_m"] > UNSAFE_MISS_M:
        return "unsafe_release"
    return "success" if r["success"] else "missed_release"


def worst_runs(results: Sequence[Mapping[str, Any]], n: int) -> list[Mapping[str, Any]]:
    """The ``n`` worst runs, in the order of :data:`OUTCOME_CLASSES`: unsafe releases, runs that
    raised, missed releases, runs without a release by cause (:data:`NO_RELEASE_CAUSES`' order),
    then the successes. Within a class the largest miss comes first, then the largest swing."""
    order = {name: i for i, name in enumerate(OUTCOME_CLASSES)}
    cause_order = {name: i for i, name in enumerate(NO_RELEASE_CAUSES)}

    def badness(r: Mapping[str, Any]) -> tuple[int, int, float, float]:
        name = _outcome_class(r)
        cause = cause_order.get(str(r.get("no_release_cause")), len(cause_order))
        swing = r.get("track_swing_deg") or r["max_swing_deg"] or 0.0
        return (order.get(name, len(order)), cause, -(r["miss_m"] or 0.0), -swing)

    return sorted(results, key=badness)[:n]


def refly_command(record: Mapping[str, Any], config: str, sitl: str | None = None) -> str:
    """The command that re-flies one run of a campaign alone (its scenario file, seed, config),
    in fast mode, or in real time against a fresh ``sitl`` SITL (``ardupilot`` or ``px4``).

    It records a flight log (in the run's folder, under ``refly/``) when the campaign recorded
    the run's, and none otherwise: recording moves the flight's task wake-ups a little, so only
    then is the re-flown flight the campaign's.
    """
    command = (
        f"uavdrop fly mission {f'--sitl {sitl}' if sitl else '--sim --fast'} "
        f"--seed {record['seed']} "
        f"--scenario {record['scenario']} --config {config}"
    )
    log = record.get("log")
    return f"{command} --out {Path(log).parent / 'refly'}" if log else f"{command} --no-log"


def one_line(text: str, width: int = 160) -> str:
    """A (multi-line) error message on one line, cut to ``width`` characters."""
    line = " ".join(part.strip() for part in text.splitlines())
    return line if len(line) <= width else line[: width - 3] + "..."


def _f(value: float | None, fmt: str = ".2f") -> str:
    return "-" if value is None else format(value, fmt)


def _triple(stats: Mapping[str, float | None]) -> str:
    return " / ".join(_f(stats[k]) for k in ("p50", "p95", "max"))


def _result(r: Mapping[str, Any], radius: float) -> str:
    name = _outcome_class(r)
    if name == "error":
        return f"error: {one_line(r['error'] or '')}"
    if name == "unsafe_release":
        return f"UNSAFE: {r.get('unsafe_why') or 'unsafe release'}"
    if name == "success":
        return "success"
    if name == "missed_release":
        return f"missed (> {radius:g} m)"
    cause = str(r.get("no_release_cause") or "").replace("_", " ")
    why = r.get("end_reason") or r.get("failsafe_reason") or r.get("outcome")
    return f"no release: {cause} ({why})" if cause else f"no release ({why})"


def _causes(campaign: Mapping[str, Any]) -> str:
    causes: Mapping[str, int] = campaign["no_release"]
    total = sum(causes.values())
    shown = ", ".join(f"{name.replace('_', ' ')} {n}" for name, n in causes.items() if n)
    return f"{total}" + (f" ({shown})" if shown else "")


def summary_rows(campaign: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(figure, value) pairs of the summary, shared by the console table and report.md."""
    false = campaign["false_releases"]
    runs = campaign["runs"]
    unsafe = campaign.get("unsafe_miss_m", UNSAFE_MISS_M)
    return [
        ("controller", str(campaign["controller"])),
        ("runs", str(runs)),
        (
            f"success (released, miss <= {campaign['success_radius_m']:g} m)",
            f"{campaign['success_rate']:.1%} ({campaign['successes']}/{runs})",
        ),
        (
            f"missed releases (miss > {campaign['success_radius_m']:g} m)",
            str(campaign["missed_releases"]),
        ),
        (
            f"unsafe releases (miss > {unsafe:g} m, or after a takeover)",
            str(campaign["unsafe_releases"]),
        ),
        ("no release, by cause", _causes(campaign)),
        ("errors", str(campaign["errors"])),
        ("runs with a failsafe", str(campaign.get("failsafes", "n/a"))),
        ("link errors (MAVLink and Arduino, all runs)", str(campaign.get("link_errors", "n/a"))),
        (
            "false releases (the rule fired, the load missed the box)",
            "n/a (no release by the rule touched down)" if false is None else str(false),
        ),
        ("miss [m] p50 / p95 / max", _triple(campaign["miss_m"])),
        ("swing while tracking [deg] p50 / p95 / max", _triple(campaign["track_swing_deg"])),
        ("swing, whole flight [deg] p50 / p95 / max", _triple(campaign["max_swing_deg"])),
        ("miss's load error [m] p50 / p95 / max", _triple(campaign["load_error_m"])),
        ("miss's target error [m] p50 / p95 / max", _triple(campaign["target_error_m"])),
        ("time to release [s] p50", _f(campaign["time_to_release_s"]["p50"])),
        ("wall time [s]", f"{campaign['wall_time_s']:.1f} (--jobs {campaign['jobs']})"),
    ]


_RUN_HEADER = (
    "seed",
    "released",
    "t_rel s",
    "miss m",
    "pred m",
    "load err m",
    "target err m",
    "track swing deg",
    "swing deg",
    "result",
)


def _run_row(r: Mapping[str, Any], radius: float) -> tuple[str, ...]:
    return (
        str(r["seed"]),
        "yes" if r["released"] else "no",
        _f(r["time_to_release_s"], ".1f"),
        _f(r["miss_m"], ".3f"),
        _f(r["predicted_miss_m"], ".3f"),
        _f(r.get("load_error_m"), ".3f"),
        _f(r.get("target_error_m"), ".3f"),
        _f(r.get("track_swing_deg"), ".1f"),
        _f(r["max_swing_deg"], ".1f"),
        _result(r, radius),
    )


_DRAWN_NAMES = {
    "target_mean_speed_mps": ("target mean speed", "m/s"),
    "target_peak_speed_mps": ("target peak speed", "m/s"),
    "target_turn_rate_dps": ("target turn rate", "deg/s"),
    "target_start_m": ("target start distance", "m"),
    "wind_mean_mps": ("mean wind speed", "m/s"),
    "gust_intensity_mps": ("gust intensity", "m/s"),
    "tension_noise_n": ("load-cell noise", "N"),
    "camera_noise_std_dn": ("camera noise", "DN"),
    "camera_latency_s": ("camera latency", "s"),
}


def drawn_lines(campaign: Mapping[str, Any]) -> list[str]:
    """report.md's table of the drawn values: each range and what the runs flew."""
    drawn: Mapping[str, Mapping[str, Any]] = campaign.get("drawn") or {}
    if not drawn:
        return []
    lines = [
        "| drawn value | key | range | flown min / mean / max |",
        "|---|---|---|---|",
    ]
    for name, (what, unit) in _DRAWN_NAMES.items():
        d = drawn.get(name)
        if d is None:
            continue
        lo, hi = d["range"]
        flown = " / ".join(_f(d[k], ".3g") for k in ("min", "mean", "max"))
        lines.append(f"| {what} [{unit}] | `{d['key']}` | {lo:g} - {hi:g} | {flown} |")
    return lines


def format_table(campaign: Mapping[str, Any]) -> str:
    """The readable console table: the summary, then every run (small campaigns) or the worst."""
    rows = summary_rows(campaign)
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    results = campaign["results"]
    radius = campaign["success_radius_m"]
    if len(results) <= TABLE_ALL_RUNS:
        shown, title = results, "runs"
    else:
        shown = worst_runs(results, campaign["worst_runs"])
        title = f"worst {len(shown)} runs"
    table = [_RUN_HEADER, *(_run_row(r, radius) for r in shown)]
    widths = [max(len(row[i]) for row in table) for i in range(len(_RUN_HEADER) - 1)]
    lines += ["", f"{title}:"]
    for row in table:
        cells = [f"{c:>{w}}" for c, w in zip(row[:-1], widths, strict=False)]
        lines.append("  ".join([*cells, row[-1]]))
    return "\n".join(lines)


def _histogram(
    path: Path, values: Sequence[float], xlabel: str, title: str, mark: float | None
) -> None:
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.subplots()
    if values:
        ax.hist(values, bins=min(30, max(5, len(values) // 2)), color="tab:blue", edgecolor="white")
    else:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    if mark is not None:
        ax.axvline(mark, color="tab:red", linestyle="--", label=f"success radius {mark:g} m")
        ax.legend()
    ax.set_xlim(left=0.0)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(xlabel)
    ax.set_ylabel("runs")
    ax.set_title(title)
    fig.savefig(path, dpi=100)


def write_report(campaign: Mapping[str, Any], out: Path) -> Path:
    """Write ``out/report.md`` with ``miss_hist.png``, ``track_swing_hist.png`` and
    ``swing_hist.png``; returns its path."""
    results = campaign["results"]
    radius = campaign["success_radius_m"]
    out.mkdir(parents=True, exist_ok=True)
    _histogram(
        out / "miss_hist.png",
        [r["miss_m"] for r in results if r["miss_m"] is not None],
        "touchdown distance from the box centre [m]",
        "Miss distance",
        radius,
    )
    _histogram(
        out / "track_swing_hist.png",
        [r["track_swing_deg"] for r in results if r.get("track_swing_deg") is not None],
        "largest load angle from the vertical while tracking, before the release [deg]",
        "Swing while tracking",
        None,
    )
    _histogram(
        out / "swing_hist.png",
        [r["max_swing_deg"] for r in results if r["max_swing_deg"] is not None],
        "largest load angle from the vertical during the whole flight [deg]",
        "Max swing, whole flight",
        None,
    )
    where = f" from `{campaign['scenario']}`" if campaign["scenario"] else ""
    if campaign.get("sitl"):
        name = SITL_NAMES.get(campaign["sitl"], campaign["sitl"])
        where += f", in real time against the real {name}"
    fixed = campaign.get("scenario_fixed") or []
    lines = [
        f"# Campaign: {campaign['runs']} runs, seed {campaign['seed']}{where}",
        "",
        "| figure | value |",
        "|---|---|",
        *(f"| {k} | {v} |" for k, v in summary_rows(campaign)),
        "",
        "Outcome classes: "
        + "; ".join(f"**{k.replace('_', ' ')}**: {w}" for k, w in OUTCOME_CLASSES.items())
        + ". No release, by cause: "
        + "; ".join(f"**{k.replace('_', ' ')}**: {w}" for k, w in NO_RELEASE_CAUSES.items())
        + ".",
        "",
        "## What was drawn",
        "",
        "Each run drew these values uniformly within the `[campaign]` ranges of "
        f"`{campaign['config']}`"
        + (
            "; the base scenario's own values win over the draw: "
            + ", ".join(f"`{k}`" for k in fixed)
            + " (held at the scenario's value in every run)."
            if fixed
            else "; the base scenario sets none of them."
        ),
        "",
        *drawn_lines(campaign),
        "",
    ]
    warnings = campaign.get("config_warnings") or []
    if warnings:
        lines += ["## Configuration warnings", "", *(f"- {w}" for w in warnings), ""]
    lines += [
        "![miss distance histogram](miss_hist.png)",
        "",
        "![swing while tracking histogram](track_swing_hist.png)",
        "",
        "![max swing histogram](swing_hist.png)",
        "",
        "## Worst runs",
        "",
        "Unsafe releases first, then runs that raised, missed releases, runs without a release "
        "(by cause), then the largest misses. Each run's world is its scenario file; the command "
        "re-flies it alone. "
        + (
            "Its flight log opens with `uavdrop plot LOG` and `uavdrop replay LOG`."
            if campaign.get("logs")
            else "Run the campaign with `--logs` to keep each run's flight log."
        ),
        "",
        "| " + " | ".join(_RUN_HEADER) + " | flight log | re-fly |",
        "|" + "---|" * (len(_RUN_HEADER) + 2),
    ]
    for r in worst_runs(results, campaign["worst_runs"]):
        cells = " | ".join(_run_row(r, radius))
        log = f"`{r['log']}`" if r.get("log") else "-"
        refly = refly_command(r, campaign["config"], campaign.get("sitl"))
        lines.append(f"| {cells} | {log} | `{refly}` |")
    lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
