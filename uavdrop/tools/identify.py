"""System identification of the autopilot's inner loops (Eq. 7-8) from a flight log.

Each axis is modelled as a first-order lag with a dead time, the input held between setpoints:

    tau * y'(t) = K * u(t - L) - y(t)

with u the setpoint and y the response: roll, pitch and yaw [rad] from ``/setpoint`` against the
autopilot's attitude on ``/vehicle`` (at its own measurement times ``t_attitude``), and the climb
rate [m/s] against the vertical velocity v_I[2] (at ``t_position``). Yaw is fitted as the
deviation from the first setpoint of each segment, so that K_psi is a gain, not an offset.

The model is solved exactly on a fine grid for the input averaged over each cell (so the cost is
smooth in L), and K, tau, L are fitted by ``scipy.optimize.least_squares`` over every stretch of
the log in which setpoints streamed without a gap, each starting from its measured response.
Confidence intervals come from the Jacobian at the optimum (cov = s^2 (J^T J)^-1): they assume
white residuals, so read them as a lower bound on the uncertainty when the model is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.signal import lfilter

from uavdrop.log import topics
from uavdrop.log.reader import FlightLog
from uavdrop.model.held_input import cell_average

Array = NDArray[np.float64]

AXES = ("roll", "pitch", "yaw", "climb")
"""identified axes, in the order of Eq. 7-8"""
CONFIG_KEYS = {
    "yaw": ("k_yaw", "tau_yaw_s"),
    "climb": ("k_climb", "tau_climb_s"),
}
"""[vehicle] keys of the first-order axes' gain and lumped time constant (roll and pitch are the
tilt loops of :mod:`uavdrop.tools.identify_tilt`)"""
SEGMENT_GAP_S = 0.25
"""a pause between setpoints longer than this splits the log into segments [s]"""
MIN_SEGMENT_S = 3.0
"""shorter segments are left out of the fit [s]"""
MAX_DELAY_S = 1.0
"""largest dead time searched [s]"""
GRID_S = 0.001
"""step of the grid the model is solved on [s]"""
Z95 = 1.959964
"""two-sided 95 % quantile of the standard normal"""


class IdentifyError(ValueError):
    """A log that cannot be identified from; the message says what is missing."""


@dataclass(frozen=True)
class AxisData:
    """One axis' input and response over one segment, times on the loop clock [s]."""

    t_u: Array
    """setpoint times [s]"""
    u: Array
    """setpoints [rad or m/s], held until the next"""
    t_y: Array
    """response sample times [s], within the segment"""
    y: Array
    """response samples [rad or m/s]"""


@dataclass(frozen=True)
class AxisFit:
    """The fitted first-order-plus-dead-time model of one axis, with 95 % intervals."""

    axis: str
    k: float
    """gain K [-]"""
    tau_s: float
    """time constant tau [s]"""
    delay_s: float
    """dead time L [s]"""
    k_ci: float
    """half-width of the 95 % interval of K [-]"""
    tau_ci_s: float
    """half-width of the 95 % interval of tau [s]"""
    delay_ci_s: float
    """half-width of the 95 % interval of L [s]"""
    rms: float
    """residual RMS [rad or m/s]"""
    fit_percent: float
    """100 (1 - |residual| / |y - mean y|): 100 is a perfect fit [%]"""
    samples: int
    """response samples used"""
    segments: int
    """segments used"""

    @property
    def tau_lumped_s(self) -> float:
        """Dead time folded into the lag (e^-sL / (tau s + 1) ~ 1 / ((tau + L) s + 1)) [s]:
        the time constant the controller's Eq. 7-8 uses for yaw and climb."""
        return self.tau_s + self.delay_s

    def as_dict(self) -> dict[str, float | int | str]:
        """The fit as JSON-ready numbers."""
        return {
            "axis": self.axis,
            "k": self.k,
            "k_ci95": self.k_ci,
            "tau_s": self.tau_s,
            "tau_ci95_s": self.tau_ci_s,
            "delay_s": self.delay_s,
            "delay_ci95_s": self.delay_ci_s,
            "tau_lumped_s": self.tau_lumped_s,
            "rms": self.rms,
            "fit_percent": self.fit_percent,
            "samples": self.samples,
            "segments": self.segments,
        }


def simulate(data: AxisData, k: float, tau: float, delay: float) -> Array:
    """The model's response at ``data.t_y`` from y(t_y[0]) = data.y[0], the input held
    between setpoints and delayed by ``delay`` [s].

    Solved exactly on a grid of ``GRID_S`` for the input averaged over each grid cell
    (:func:`~uavdrop.model.held_input.cell_average`), then interpolated.
    """
    t_y = data.t_y
    h = GRID_S
    n = max(1, math.ceil((t_y[-1] - t_y[0]) / h))
    t_g = t_y[0] + h * np.arange(n + 1)
    u_bar = cell_average(data.t_u, data.u, delay, t_g)
    a = math.exp(-h / tau)
    y0 = float(data.y[0])
    w, _ = lfilter([(1.0 - a) * k], [1.0, -a], u_bar, zi=[a * y0])
    y_g: Array = np.concatenate([[y0], w])
    return np.interp(t_y, t_g, y_g)


def _residuals(params: Array, segments: list[AxisData]) -> Array:
    k, tau, delay = (float(p) for p in params)
    return np.concatenate([simulate(d, k, tau, delay) - d.y for d in segments])


def _jacobian(x: Array, r0: Array, segments: list[AxisData]) -> Array:
    """Forward differences with absolute steps (a dead time at its bound 0 still has a slope)."""
    cols = []
    for i, h in enumerate((1e-5, 1e-5, 1e-5)):
        dx = np.zeros(3)
        dx[i] = h
        cols.append((_residuals(x + dx, segments) - r0) / h)
    return np.stack(cols, axis=1)


def fit_axis(axis: str, segments: list[AxisData], *, max_delay_s: float = MAX_DELAY_S) -> AxisFit:
    """Fit K, tau, L of one axis over its segments (least squares), with 95 % intervals."""
    if not segments:
        raise IdentifyError(f"{axis}: no segment with streamed setpoints to fit")
    y_all = np.concatenate([d.y for d in segments])
    excitation = float(np.ptp(np.concatenate([d.u for d in segments])))
    if not excitation > 0.0:
        raise IdentifyError(
            f"{axis}: the setpoint never changes, nothing to identify; fly the plan of "
            "`uavdrop identify --plan`"
        )
    # the dead time makes the cost multi-modal: start from the best of a coarse grid
    starts = [
        np.array([1.0, tau, delay])
        for tau in (0.1, 0.3, 0.8)
        for delay in np.linspace(0.0, max_delay_s * 0.8, 9)
    ]
    start = min(starts, key=lambda p: float(np.sum(_residuals(p, segments) ** 2)))
    result = least_squares(
        _residuals,
        start,
        args=(segments,),
        bounds=([1e-3, 1e-3, 0.0], [10.0, 10.0, max_delay_s]),
        x_scale=[1.0, 0.1, 0.05],
        diff_step=1e-4,
    )
    k, tau, delay = (float(p) for p in result.x)
    res = result.fun
    dof = max(1, len(res) - 3)
    s2 = float(res @ res) / dof
    jac = _jacobian(result.x, res, segments)
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
        ci = Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        ci = np.full(3, math.inf)
    spread = float(np.linalg.norm(y_all - y_all.mean()))
    return AxisFit(
        axis=axis,
        k=k,
        tau_s=tau,
        delay_s=delay,
        k_ci=float(ci[0]),
        tau_ci_s=float(ci[1]),
        delay_ci_s=float(ci[2]),
        rms=float(np.sqrt(np.mean(res**2))),
        fit_percent=100.0 * (1.0 - float(np.linalg.norm(res)) / spread) if spread else 0.0,
        samples=len(res),
        segments=len(segments),
    )


def _segments(t_sp: Array) -> list[tuple[float, float]]:
    """(start, end) of each stretch of setpoints without a pause longer than SEGMENT_GAP_S."""
    if len(t_sp) == 0:
        return []
    cuts = np.flatnonzero(np.diff(t_sp) > SEGMENT_GAP_S)
    starts = np.concatenate([[0], cuts + 1])
    ends = np.concatenate([cuts, [len(t_sp) - 1]])
    return [
        (float(t_sp[a]), float(t_sp[b]))
        for a, b in zip(starts, ends, strict=True)
        if t_sp[b] - t_sp[a] >= MIN_SEGMENT_S
    ]


def _unique_samples(t: Array, y: Array) -> tuple[Array, Array]:
    """Samples at distinct, finite times (the vehicle topic repeats a sample per message)."""
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    t_u, first = np.unique(t, return_index=True)
    return t_u, y[first]


def extract_axes(log: FlightLog) -> dict[str, list[AxisData]]:
    """Each axis' segments of input and response from ``/setpoint`` and ``/vehicle``."""
    sp = log.get(topics.SETPOINT)
    veh = log.get(topics.VEHICLE)
    if sp is None or veh is None:
        raise IdentifyError(
            f"{log.path}: needs /setpoint and /vehicle messages; was it recorded in flight "
            "with setpoints streaming?"
        )
    t_sp = sp.field("t")
    order = np.argsort(t_sp, kind="stable")
    t_sp = t_sp[order]
    rpy = veh.field("rpy")
    responses = {
        "roll": _unique_samples(veh.field("t_attitude"), rpy[:, 0]),
        "pitch": _unique_samples(veh.field("t_attitude"), rpy[:, 1]),
        "yaw": _unique_samples(veh.field("t_attitude"), np.unwrap(rpy[:, 2])),
        "climb": _unique_samples(veh.field("t_position"), veh.field("v_I")[:, 2]),
    }
    inputs = {
        "roll": sp.field("roll")[order],
        "pitch": sp.field("pitch")[order],
        "yaw": np.unwrap(sp.field("yaw")[order]),
        "climb": sp.field("climb_mps")[order],
    }
    out: dict[str, list[AxisData]] = {axis: [] for axis in AXES}
    for start, end in _segments(t_sp):
        in_seg = (t_sp >= start) & (t_sp <= end)
        for axis in AXES:
            t_y, y = responses[axis]
            # before start + MAX_DELAY_S the autopilot may still answer inputs not logged here
            sel = (t_y >= start + MAX_DELAY_S) & (t_y <= end)
            if np.count_nonzero(sel) < 10:
                continue
            u = inputs[axis][in_seg]
            y_seg = y[sel]
            if axis == "yaw":  # deviations, with the response unwrapped onto the setpoint's turn
                y_seg = y_seg + 2 * math.pi * round((u[0] - y_seg[0]) / (2 * math.pi))
                y_seg, u = y_seg - u[0], u - u[0]
            out[axis].append(AxisData(t_sp[in_seg], u, t_y[sel], y_seg))
    return out


def identify(log: FlightLog, *, max_delay_s: float = MAX_DELAY_S) -> dict[str, AxisFit]:
    """Every axis of Eq. 7-8 fitted from ``log``; raises IdentifyError naming what is missing."""
    data = extract_axes(log)
    return {axis: fit_axis(axis, data[axis], max_delay_s=max_delay_s) for axis in AXES}


def config_fragment(fits: dict[str, AxisFit], source: str) -> str:
    """A ``[vehicle]`` fragment of config.toml with the yaw and climb gains and lumped time
    constants (their dead times folded in: the NMPC's Eq. 8 has none for them)."""
    lines = [f"# identified by `uavdrop identify {source}`", "[vehicle]"]
    for axis, (k_key, tau_key) in CONFIG_KEYS.items():
        fit = fits.get(axis)
        if fit is None:
            continue
        lines.append(f"{k_key} = {fit.k:.3f}".ljust(32) + f"# +- {fit.k_ci:.3f} (95 %)")
        lines.append(
            f"{tau_key} = {fit.tau_lumped_s:.3f}".ljust(32)
            + f"# lag {fit.tau_s:.3f} +- {fit.tau_ci_s:.3f} s + dead time "
            f"{fit.delay_s:.3f} +- {fit.delay_ci_s:.3f} s, fit {fit.fit_percent:.0f} %"
        )
    return "\n".join(lines) + "\n"


def report_lines(fits: dict[str, AxisFit]) -> list[str]:
    """A human table of the fits."""
    unit = {"roll": "rad", "pitch": "rad", "yaw": "rad", "climb": "m/s"}
    lines = [f"{'axis':<6} {'K':>14} {'tau [s]':>16} {'dead time [s]':>16} {'rms':>12} {'fit':>6}"]
    for axis, f in fits.items():
        lines.append(
            f"{axis:<6} {f.k:7.3f} ±{f.k_ci:5.3f} {f.tau_s:8.3f} ±{f.tau_ci_s:6.3f} "
            f"{f.delay_s:8.3f} ±{f.delay_ci_s:6.3f} {f.rms:8.4f} {unit[axis]:<3} "
            f"{f.fit_percent:5.1f}%"
        )
    return lines
