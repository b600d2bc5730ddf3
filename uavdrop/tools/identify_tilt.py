"""Identification of the autopilot's tilt loops (:mod:`uavdrop.model.tilt_loop`,
``[vehicle.ardupilot]`` / ``[vehicle.px4]``) from roll and pitch responses: a flight log's
segments (:func:`uavdrop.tools.identify.extract_axes`) or recorded SITL traces
(``tests/data/sitl/<autopilot>``).

The loop's form is the autopilot's: ArduCopter's shaping (free: the gain K, 1/ATC_INPUT_TC,
ATC_ACCEL_x_MAX, the vehicle's lag behind its target and the dead time), PX4's P loop (free: K,
MC_ROLL_P, the rate cap, the rate loop's lag and the dead time); the other two parameters are
0. One K serves roll and pitch (the loops are symmetric). The model is the NMPC's own
(:func:`~uavdrop.model.tilt_loop.response`: the setpoint averaged over each sub-step after the
dead time, smooth in it), from the first response sample at rest.
``scipy.optimize.least_squares`` fits every segment at once, each scaled by its spread so that
a 5 deg step weighs as much as a 25 deg reversal; each segment's fit is reported (1 - NRMSE,
as ``uavdrop bench autopilot``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from uavdrop.config import TiltLoopConfig
from uavdrop.model.tilt_loop import TiltLoop, response
from uavdrop.model.traces import fit_score, load_traces
from uavdrop.tools.identify import AxisData, IdentifyError

Array = NDArray[np.float64]

FREE: dict[str, tuple[str, ...]] = {
    "ardupilot": ("k", "tilt_gain_ps", "tilt_accel_max_dps2", "tau_tilt_s", "tilt_delay_s"),
    "px4": ("k", "tilt_gain_ps", "tilt_rate_max_dps", "tau_tilt_rate_s", "tilt_delay_s"),
}
"""the parameters fitted for each autopilot's form (``k``: k_roll = k_pitch); the rest are 0"""
BOUNDS: dict[str, tuple[float, float]] = {
    "k": (0.5, 1.5),
    "tilt_gain_ps": (0.5, 50.0),
    "tilt_accel_max_dps2": (50.0, 20000.0),
    "tilt_rate_max_dps": (10.0, 2000.0),
    "tau_tilt_rate_s": (0.002, 1.0),
    "tau_tilt_s": (0.002, 1.0),
    "tilt_delay_s": (0.0, 0.5),
}
"""search bounds, in ``[vehicle.<autopilot>]`` units"""
START: dict[str, dict[str, float]] = {
    "ardupilot": {
        "k": 1.0,
        "tilt_gain_ps": 6.67,
        "tilt_accel_max_dps2": 1100.0,
        "tau_tilt_s": 0.02,
        "tilt_delay_s": 0.02,
    },
    "px4": {
        "k": 1.0,
        "tilt_gain_ps": 6.5,
        "tilt_rate_max_dps": 220.0,
        "tau_tilt_rate_s": 0.05,
        "tilt_delay_s": 0.05,
    },
}
"""where the fit starts: the firmware's defaults (ATC_INPUT_TC 0.15 s, ATC_ACCEL_R_MAX 1100
deg/s^2; MC_ROLL_P 6.5, MC_ROLLRATE_MAX 220 deg/s)"""


@dataclass(frozen=True)
class TiltFit:
    """The fitted loop and how well it explains each segment."""

    autopilot: str
    loop: TiltLoopConfig
    """the fitted ``[vehicle.<autopilot>]`` table"""
    fits: dict[str, float]
    """per segment (``roll[0]``, a trace's name, ...): 1 - NRMSE [-]"""
    samples: int
    """response samples used"""

    def as_dict(self) -> dict[str, object]:
        """The fit as JSON-ready values."""
        c = self.loop
        return {
            "autopilot": self.autopilot,
            "loop": {name: getattr(c, name) for name in c.__dataclass_fields__},
            "fits": self.fits,
            "samples": self.samples,
        }


def _loop_config(autopilot: str, values: dict[str, float]) -> TiltLoopConfig:
    full = {
        "tilt_gain_ps": 1.0,
        "tilt_accel_max_dps2": 0.0,
        "tilt_rate_max_dps": 0.0,
        "tau_tilt_rate_s": 0.0,
        "tau_tilt_s": 0.0,
        "tilt_delay_s": 0.0,
    }
    full.update({k: v for k, v in values.items() if k != "k"})
    return TiltLoopConfig(k_roll=values["k"], k_pitch=values["k"], **full)


def simulate(data: AxisData, loop: TiltLoopConfig) -> Array:
    """The tilt loop's response (k_roll's gain) at ``data.t_y`` [rad], from rest at
    ``data.y[0]``, the setpoints held and delayed by ``loop.tilt_delay_s``."""
    return response(
        data.t_u,
        data.u,
        data.t_y,
        float(data.y[0]),
        loop=TiltLoop.from_config(loop),
        gain=loop.k_roll,
        delay_s=loop.tilt_delay_s,
    )


def fit_tilt(segments: dict[str, AxisData], autopilot: str) -> TiltFit:
    """Fit ``autopilot``'s tilt loop to the named roll and pitch ``segments`` (module doc)."""
    if autopilot not in FREE:
        raise IdentifyError(f"no tilt loop form for autopilot {autopilot!r}: ardupilot or px4")
    moving = {name: d for name, d in segments.items() if np.ptp(d.u) > 0.0}
    if not moving:
        raise IdentifyError(
            "roll/pitch: the setpoint never changes, nothing to identify; fly the plan of "
            "`uavdrop identify --plan`"
        )
    names = FREE[autopilot]
    lower = np.array([BOUNDS[n][0] for n in names])
    upper = np.array([BOUNDS[n][1] for n in names])
    scale = {name: float(np.linalg.norm(d.y - d.y.mean())) or 1.0 for name, d in moving.items()}

    def config_of(p: Array) -> TiltLoopConfig:
        return _loop_config(autopilot, dict(zip(names, (float(v) for v in p), strict=True)))

    def residuals(p: Array) -> Array:
        loop = config_of(p)
        return np.concatenate(
            [(simulate(d, loop) - d.y) / scale[name] for name, d in moving.items()]
        )

    # the saturated reversals make the cost multi-modal in the lag and the dead time: start
    # from the best of a coarse grid of them around the firmware's defaults
    base = np.clip([START[autopilot][n] for n in names], lower, upper)
    lag = names.index("tau_tilt_s" if autopilot == "ardupilot" else "tau_tilt_rate_s")
    delay = names.index("tilt_delay_s")
    starts = []
    for lag_s in (0.5, 1.0, 2.0):
        for delay_s in (0.0, 0.01, 0.02, 0.04, 0.08):
            p = base.copy()
            p[lag], p[delay] = base[lag] * lag_s, delay_s
            starts.append(np.clip(p, lower, upper))
    start = min(starts, key=lambda p: float(np.sum(residuals(p) ** 2)))
    result = least_squares(
        residuals, start, bounds=(lower, upper), x_scale=np.abs(start) + 1e-3, diff_step=1e-3
    )
    loop = config_of(result.x)
    fits = {name: fit_score(d.y, simulate(d, loop)) for name, d in moving.items()}
    samples = sum(len(d.y) for d in moving.values())
    return TiltFit(autopilot, loop, fits, samples)


def log_segments(axes: dict[str, list[AxisData]]) -> dict[str, AxisData]:
    """The roll and pitch segments of :func:`~uavdrop.tools.identify.extract_axes`, named
    ``roll[i]``, ``pitch[i]``."""
    return {
        f"{axis}[{i}]": d for axis in ("roll", "pitch") for i, d in enumerate(axes.get(axis, []))
    }


def trace_segments(folder: Path) -> dict[str, AxisData]:
    """The roll and pitch traces of a recorded SITL folder, by name (setpoints at their ticks,
    responses when measured; both from the trace's start, [rad])."""
    out = {}
    for trace in load_traces(folder):
        if trace.axis in ("roll", "pitch"):
            out[trace.name] = AxisData(
                trace.t, trace.setpoint(), trace.measured_at, trace.response()
            )
    if not out:
        raise IdentifyError(f"{folder}: no roll or pitch traces")
    return out


def fragment_lines(fit: TiltFit) -> list[str]:
    """The ``[vehicle.<autopilot>]`` table of config.toml, with each segment's fit."""
    c = fit.loop
    lines = [f"[vehicle.{fit.autopilot}]"]
    for name in c.__dataclass_fields__:
        lines.append(f"{name} = {getattr(c, name):.4g}")
    worst = min(fit.fits.values())
    lines.append(f"# fit on {len(fit.fits)} segments: worst {100 * worst:.1f} %")
    return lines


def report_lines(fit: TiltFit) -> list[str]:
    """A human table: the fitted loop, then each segment's fit."""
    c = fit.loop
    lines = [f"tilt loops ({fit.autopilot} form), {fit.samples} samples:"]
    lines += [f"  {name} = {getattr(c, name):.4g}" for name in c.__dataclass_fields__]
    lines.append(f"  {'segment':24} {'fit':>7}")
    lines += [f"  {name:24} {100 * f:6.1f}%" for name, f in fit.fits.items()]
    return lines
