"""A campaign's figures: the statistics of campaign.json, the console table and report.md.

The statistics are over the runs that have the figure: ``miss_m`` over the runs whose load
touched down, ``max_swing_deg`` over the runs that flew, ``time_to_release_s`` over the runs that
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

    ``success_rate`` counts every run, an errored one as a failure; ``no_release`` counts the
    runs that flew and never released, ``errors`` the runs that raised; ``false_releases`` the
    releases whose predicted miss exceeded ``d_m`` (None when no release carries its predicted
    miss, i.e. the flights' summaries lack ``release_predicted_miss_m``).
    """
    runs = len(results)
    successes = sum(bool(r["success"]) for r in results)
    released = [r for r in results if r["released"]]
    judged = [r for r in released if r["false_release"] is not None]
    release_times = [r["time_to_release_s"] for r in released if r["time_to_release_s"] is not None]
    return {
        "runs": runs,
        "success_radius_m": success_radius_m,
        "d_m": d_m,
        "successes": successes,
        "success_rate": round(successes / runs, 4) if runs else None,
        "miss_m": percentiles([r["miss_m"] for r in results if r["miss_m"] is not None], 50, 95),
        "max_swing_deg": percentiles(
            [r["max_swing_deg"] for r in results if r["max_swing_deg"] is not None], 50, 95
        ),
        "false_releases": sum(bool(r["false_release"]) for r in judged)
        if judged or not released
        else None,
        "released": len(released),
        "no_release": sum(1 for r in results if r["error"] is None and not r["released"]),
        "errors": sum(1 for r in results if r["error"] is not None),
        "time_to_release_s": {"p50": percentiles(release_times, 50)["p50"]},
        **{
            key: percentiles([r[key] for r in results if r.get(key) is not None], 50, 95)
            for key in ("load_error_m", "target_error_m")
        },
    }


def worst_runs(results: Sequence[Mapping[str, Any]], n: int) -> list[Mapping[str, Any]]:
    """The ``n`` worst runs: errors first, then runs without a touchdown, then by largest miss.

    Ties (and runs without a touchdown) are ordered by largest swing.
    """

    def badness(r: Mapping[str, Any]) -> tuple[int, float, float]:
        tier = 2 if r["error"] is not None else 1 if r["miss_m"] is None else 0
        return (tier, r["miss_m"] or 0.0, r["max_swing_deg"] or 0.0)

    return sorted(results, key=badness, reverse=True)[:n]


def refly_command(record: Mapping[str, Any], config: str) -> str:
    """The command that re-flies one run of a campaign alone (its scenario file, seed, config).

    It records a flight log (in the run's folder, under ``refly/``) when the campaign recorded
    the run's, and none otherwise: recording moves the flight's task wake-ups a little, so only
    then is the re-flown flight the campaign's.
    """
    command = (
        f"uavdrop fly mission --sim --fast --seed {record['seed']} "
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
    if r["error"] is not None:
        return f"error: {one_line(r['error'])}"
    if r["miss_m"] is not None:
        return "success" if r["success"] else f"miss > {radius:g} m"
    return "released, no touchdown" if r["released"] else f"no release ({r['outcome']})"


def summary_rows(campaign: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(figure, value) pairs of the summary, shared by the console table and report.md."""
    false = campaign["false_releases"]
    return [
        ("controller", str(campaign["controller"])),
        ("runs", str(campaign["runs"])),
        (
            f"success (miss <= {campaign['success_radius_m']:g} m)",
            f"{campaign['success_rate']:.1%} ({campaign['successes']}/{campaign['runs']})",
        ),
        ("miss [m] p50 / p95 / max", _triple(campaign["miss_m"])),
        ("max swing [deg] p50 / p95 / max", _triple(campaign["max_swing_deg"])),
        ("miss's load error [m] p50 / p95 / max", _triple(campaign["load_error_m"])),
        ("miss's target error [m] p50 / p95 / max", _triple(campaign["target_error_m"])),
        (
            f"false releases (predicted miss > d = {campaign['d_m']:g} m)",
            "n/a (summaries lack release_predicted_miss_m)" if false is None else str(false),
        ),
        ("no release", str(campaign["no_release"])),
        ("errors", str(campaign["errors"])),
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
        _f(r["max_swing_deg"], ".1f"),
        _result(r, radius),
    )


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
    """Write ``out/report.md`` with ``miss_hist.png`` and ``swing_hist.png``; returns its path."""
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
        out / "swing_hist.png",
        [r["max_swing_deg"] for r in results if r["max_swing_deg"] is not None],
        "largest load angle from the vertical during the flight [deg]",
        "Max swing",
        None,
    )
    where = f" from `{campaign['scenario']}`" if campaign["scenario"] else ""
    lines = [
        f"# Campaign: {campaign['runs']} runs, seed {campaign['seed']}{where}",
        "",
        "| figure | value |",
        "|---|---|",
        *(f"| {k} | {v} |" for k, v in summary_rows(campaign)),
        "",
        "![miss distance histogram](miss_hist.png)",
        "",
        "![max swing histogram](swing_hist.png)",
        "",
        "## Worst runs",
        "",
        "Each run's world is its scenario file; the command re-flies it alone. "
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
        lines.append(f"| {cells} | {log} | `{refly_command(r, campaign['config'])}` |")
    lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
