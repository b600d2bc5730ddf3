"""Figures of a recorded flight, after the paper's Fig. 4 and 5, as PNG files (Matplotlib, Agg).

- ``position.png``, ``velocity.png`` (Fig. 4a-d): the UAV's and the target's x and y position
  and velocity in I against time; the target as estimated by the Bezier regression (the first
  sample of each prediction), as measured, and, in simulation, its truth;
- ``load_angles.png`` (Fig. 4e): phi_L and theta_L in degrees, estimated and true;
- ``release.png`` (Fig. 5a): at the release (else at the check that came closest), the predicted
  landing point p_L(t_h) against the predicted target p_T(t_h), with the circle of radius d,
  green when the release condition (Eq. 18) held; the true touchdown when there was one;
- ``map.png``: the whole flight from above: UAV, load and target tracks, release and touchdown;
- ``nmpc_solve_time.png``: the NMPC solve-time histogram, when the log has /nmpc.

Time axes are seconds since the log's first message; phase changes are marked on them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from numpy.typing import NDArray

from uavdrop.log import topics
from uavdrop.log.reader import FlightLog, Series

Arr = NDArray[Any]
UAV_COLOUR = "tab:blue"
TARGET_COLOUR = "tab:red"
LOAD_COLOUR = "tab:green"
_AXES = ("x", "y")


def _new_figure(rows: int, cols: int = 1, height: float = 3.0) -> tuple[Figure, Arr]:
    fig = Figure(figsize=(9.0, height * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False).ravel())
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path


def _finite_t(series: Series) -> tuple[Arr, Arr]:
    """Datum times and the mask of messages that have one."""
    t = series.t.astype(float)
    return t, np.isfinite(t)


class _Flight:
    """What the figures share: the log, its time origin, the phases and a few settings."""

    def __init__(self, log: FlightLog) -> None:
        self.log = log
        start, _ = log.time_span
        self.t0 = 0.0 if math.isnan(start) else start
        cfg = log.config_data() or {}
        self.cable_m: float | None = cfg.get("load", {}).get("cable_length_m")
        self.d_m: float | None = cfg.get("release", {}).get("d_m")
        self.phases: list[tuple[float, str]] = []
        phase = log.get(topics.PHASE)
        if phase is not None:
            self.phases = [(float(m["t"]), str(m["phase"])) for m in phase.messages]

    def rel(self, t: Arr) -> Arr:
        return t - self.t0

    def phase_time(self, name: str) -> float | None:
        return next((t for t, p in self.phases if p == name), None)

    def mark_phases(self, ax: Axes) -> None:
        merged: list[tuple[float, str]] = []
        for t, name in self.phases:  # phases entered within 0.3 s share one label
            if merged and t - merged[-1][0] < 0.3:
                merged[-1] = (merged[-1][0], f"{merged[-1][1]}/{name}")
            else:
                merged.append((t, name))
        for t, name in merged:
            ax.axvline(t - self.t0, color="0.6", lw=0.7, ls=":")
            ax.annotate(
                name,
                (t - self.t0, 1.0),
                xycoords=("data", "axes fraction"),
                rotation=90,
                va="top",
                ha="right",
                fontsize=7,
                color="0.4",
            )

    def time_axes(self, axes: Arr) -> None:
        for ax in axes:
            self.mark_phases(ax)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="lower right", fontsize=8)
        axes[-1].set_xlabel("time since the log's start [s]")


def _target_estimate(log: FlightLog) -> tuple[Arr, Arr, Arr] | None:
    """Times, positions and velocities (K, 3) of the Bezier estimate at each prediction's t_N."""
    pred = log.get(topics.PREDICTION)
    if pred is None:
        return None
    t = pred.field("t").astype(float)
    p = np.array([np.asarray(m["p_T_I"], dtype=float)[0] for m in pred.messages])
    v = np.array([np.asarray(m["v_T_I"], dtype=float)[0] for m in pred.messages])
    return t, p, v


def plot_states(f: _Flight, out: Path, quantity: str) -> Path | None:
    """Fig. 4a-b (``quantity`` "position") or 4c-d ("velocity"): x and y against time."""
    log = f.log
    vehicle = log.get(topics.VEHICLE)
    if vehicle is None:
        return None
    key, unit, symbol = ("p_I", "m", "p") if quantity == "position" else ("v_I", "m/s", "v")
    fig, axes = _new_figure(2)
    t, ok = _finite_t(vehicle)
    uav = vehicle.field(key)
    estimate = _target_estimate(log)
    truth = log.get(topics.TRUTH_TARGET)
    target = log.get(topics.TARGET)
    for k, ax in enumerate(axes):
        ax.plot(f.rel(t[ok]), uav[ok, k], color=UAV_COLOUR, label=f"UAV {symbol} (autopilot)")
        if estimate is not None:
            values = estimate[1] if quantity == "position" else estimate[2]
            ax.plot(
                f.rel(estimate[0]),
                values[:, k],
                color=TARGET_COLOUR,
                label=f"target {symbol}_T (Bézier estimate)",
            )
        if quantity == "position" and target is not None:
            tt, tok = _finite_t(target)
            ax.plot(
                f.rel(tt[tok]),
                target.field("p_T_I")[tok, k],
                ".",
                ms=2,
                color=TARGET_COLOUR,
                alpha=0.3,
                label="target measured",
            )
        if truth is not None:
            ax.plot(
                f.rel(truth.t),
                truth.field("p_I" if quantity == "position" else "v_I")[:, k],
                "--",
                color="k",
                lw=0.8,
                label=f"target {symbol}_T (truth)",
            )
        ax.set_ylabel(f"{quantity} {_AXES[k]} in I [{unit}]")
    axes[0].set_title(f"UAV and target {quantity} (cf. paper Fig. 4)")
    f.time_axes(axes)
    return _save(fig, out / f"{quantity}.png")


def plot_load_angles(f: _Flight, out: Path) -> Path | None:
    """Fig. 4e: the load angles phi_L, theta_L (Eq. 2) in degrees."""
    load = f.log.get(topics.LOAD)
    truth = f.log.get(topics.TRUTH_LOAD)
    if load is None and truth is None:
        return None
    fig, axes = _new_figure(2)
    names = ("φ_L", "θ_L")
    for k, ax in enumerate(axes):
        if load is not None:
            t, ok = _finite_t(load)
            eta = np.degrees(load.field("eta_L")[ok, k])
            ax.plot(f.rel(t[ok]), eta, color=LOAD_COLOUR, label=f"{names[k]} estimate")
        if truth is not None:
            taut = truth.field("mode") == "taut"
            eta_true = np.degrees(truth.field("eta_L")[:, k].astype(float))
            eta_true[~taut.astype(bool)] = np.nan
            ax.plot(f.rel(truth.t), eta_true, "--", color="k", lw=0.8, label=f"{names[k]} truth")
        ax.set_ylabel(f"{names[k]} [deg]")
    axes[0].set_title("load angles η_L = [φ_L θ_L] (cf. paper Fig. 4e)")
    f.time_axes(axes)
    return _save(fig, out / "load_angles.png")


def _release_message(log: FlightLog) -> dict[str, Any] | None:
    """The check that fired, else the one with the smallest predicted miss."""
    checks = log.get(topics.RELEASE_CHECK)
    if checks is None:
        return None
    msgs: list[dict[str, Any]] = [
        m["check"] for m in checks.messages if m["check"].get("miss_m") is not None
    ]
    fired = [m for m in msgs if m.get("fire")]
    if fired:
        return fired[0]
    best: dict[str, Any] | None = min(msgs, key=lambda m: float(m["miss_m"]), default=None)
    return best


def release_axes(
    points: Arr, centre: Arr, d_m: float | None
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The x and y limits of ``release.png``: a square about ``centre`` (the predicted target)
    of at least 2.5 d either side, widened to hold every point of ``points`` (N, 2) with a
    margin of a fifth of the span, so a far touchdown is always drawn."""
    half = 2.5 * (d_m or 0.5)
    reach = float(np.max(np.abs(points - centre))) if len(points) else 0.0
    half = max(half, 1.2 * reach)
    cx, cy = float(centre[0]), float(centre[1])
    return (cx - half, cx + half), (cy - half, cy + half)


def plot_release(f: _Flight, out: Path) -> Path | None:
    """Fig. 5a: predicted landing point against the predicted target at t_h, circle of radius d."""
    check = _release_message(f.log)
    if check is None:
        return None
    fig, axes = _new_figure(1, height=6.0)
    ax = axes[0]
    p_land = np.asarray(check["p_land_I"], dtype=float)
    p_T = np.asarray(check["p_T_I"], dtype=float)
    ok = bool(check["satisfied"])
    if f.d_m is not None:
        colour = "tab:green" if ok else "tab:red"
        ax.add_patch(
            Circle(
                (p_T[0], p_T[1]),
                f.d_m,
                fill=False,
                color=colour,
                lw=2,
                label=f"d = {f.d_m:.2f} m ({'Eq. 18 met' if ok else 'Eq. 18 not met'})",
            )
        )
    pred = f.log.get(topics.PREDICTION)
    if pred is not None:
        m = pred.latest(float(check["t"]) + 1e-9) or pred.messages[0]
        path = np.asarray(m["p_T_I"], dtype=float)
        ax.plot(path[:, 0], path[:, 1], color=TARGET_COLOUR, lw=1, label="predicted target path")
    ax.plot(*p_T[:2], "o", color=TARGET_COLOUR, label="target p_T(t_h), predicted")
    ax.plot(*p_land[:2], "x", color=LOAD_COLOUR, ms=10, mew=2, label="load p_L(t_h), predicted")
    shown = [p_T[:2], p_land[:2]]  # the axes span these (and the circle) whatever the miss
    landing = f.log.get(topics.TRUTH_LANDING)
    if landing is not None:
        touch = landing.messages[0]
        box = np.asarray(touch["box_centre_I"], dtype=float)
        p_touch = np.asarray(touch["p_I"], dtype=float)
        ax.plot(*p_touch[:2], "*", color="k", ms=12, label="touchdown (truth)")
        ax.plot(*box[:2], "s", mfc="none", color="k", label="box centre at touchdown (truth)")
        shown += [p_touch[:2], box[:2]]
    ax.set_aspect("equal", adjustable="box")
    (x0, x1), (y0, y1) = release_axes(np.array(shown), p_T[:2], f.d_m)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x in I [m]")
    ax.set_ylabel("y in I [m]")
    when = float(check["t"]) - f.t0
    ax.set_title(
        f"release check at t = {when:.2f} s: predicted miss {float(check['miss_m']):.3f} m, "
        f"fall {float(check['t_h']) - float(check['t']):.2f} s (cf. paper Fig. 5a)"
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    return _save(fig, out / "release.png")


def _load_track(f: _Flight) -> Arr | None:
    truth = f.log.get(topics.TRUTH_LOAD)
    if truth is not None:
        p: Arr = truth.field("p_L_I")
        return p
    load, vehicle = f.log.get(topics.LOAD), f.log.get(topics.VEHICLE)
    if load is None or vehicle is None or f.cable_m is None:
        return None
    t_v, ok = _finite_t(vehicle)
    p_v = vehicle.field("p_I")[ok]
    t_l = load.log_t
    at = np.column_stack([np.interp(t_l, t_v[ok], p_v[:, k]) for k in range(3)])
    track: Arr = at + f.cable_m * load.field("n_I")
    return track


def plot_map(f: _Flight, out: Path) -> Path | None:
    """The whole flight from above: UAV, load and target tracks, release and touchdown."""
    log = f.log
    vehicle = log.get(topics.TRUTH_VEHICLE) or log.get(topics.VEHICLE)
    if vehicle is None:
        return None
    fig, axes = _new_figure(1, height=7.0)
    ax = axes[0]
    p = vehicle.field("p_I")
    ax.plot(p[:, 0], p[:, 1], color=UAV_COLOUR, label="UAV")
    load = _load_track(f)
    if load is not None:
        ax.plot(load[:, 0], load[:, 1], color=LOAD_COLOUR, lw=0.8, label="load")
    target = log.get(topics.TRUTH_TARGET)
    tp = target.field("p_I") if target is not None else None
    if tp is None and log.get(topics.TARGET) is not None:
        tp = log[topics.TARGET].field("p_T_I")
    if tp is not None:
        ax.plot(tp[:, 0], tp[:, 1], color=TARGET_COLOUR, label="target")
    release_t = f.phase_time("release")
    if release_t is not None:
        t = vehicle.t.astype(float)
        at = [float(np.interp(release_t, t, p[:, k])) for k in range(2)]
        ax.plot(*at, "v", color="k", ms=9, label="UAV at release")
    landing = log.get(topics.TRUTH_LANDING)
    if landing is not None:
        touch = np.asarray(landing.messages[0]["p_I"], dtype=float)
        ax.plot(*touch[:2], "*", color="k", ms=13, label="touchdown (truth)")
    ax.plot(p[0, 0], p[0, 1], "o", mfc="none", color=UAV_COLOUR, label="take-off")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x in I (east) [m]")
    ax.set_ylabel("y in I (north) [m]")
    ax.set_title("the flight from above")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / "map.png")


def plot_nmpc_solve_times(f: _Flight, out: Path) -> Path | None:
    """Histogram of the NMPC solve times, with the median and the 99th percentile."""
    nmpc = f.log.get(topics.NMPC)
    if nmpc is None:
        return None
    ms = nmpc.field("solve_ms").astype(float)
    ms = ms[np.isfinite(ms)]
    if ms.size == 0:
        return None
    fig, axes = _new_figure(1, height=4.0)
    ax = axes[0]
    ax.hist(ms, bins=min(60, max(10, ms.size // 20)), color=UAV_COLOUR, alpha=0.8)
    for q, style in ((50, "-"), (99, "--")):
        value = float(np.percentile(ms, q))
        ax.axvline(value, color="k", ls=style, label=f"p{q} = {value:.2f} ms")
    ax.set_xlabel("NMPC step solve time [ms]")
    ax.set_ylabel("steps [-]")
    ax.set_title(f"NMPC solve time, {ms.size} steps")
    ax.legend(fontsize=8)
    return _save(fig, out / "nmpc_solve_time.png")


def plot_flight(log: FlightLog, out_dir: Path) -> list[Path]:
    """Write every figure the log has data for into ``out_dir``; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    f = _Flight(log)
    made = [
        plot_states(f, out_dir, "position"),
        plot_states(f, out_dir, "velocity"),
        plot_load_angles(f, out_dir),
        plot_release(f, out_dir),
        plot_map(f, out_dir),
        plot_nmpc_solve_times(f, out_dir),
    ]
    return [p for p in made if p is not None]
