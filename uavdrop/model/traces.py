"""Recorded autopilot responses (``tests/data/sitl/<autopilot>/*.csv``, see its README) and the
fit of a replay to them.

A trace is one 50 Hz setpoint sequence and the response telemetry; :func:`replay` holds each
setpoint from its tick, steps a caller's loop at a fixed rate and samples it when each response
row was measured (``t - att_age_ms``). Every axis is replayed on its own in the wire's frame
(NED/FRD; the loops are symmetric, so the sign convention does not matter), angles relative to
the trace's start [rad], the climb rate up positive [m/s].
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from uavdrop.model.dynamics import ModelParams
from uavdrop.model.scalar_ops import FLOAT_OPS, clip
from uavdrop.model.tilt_loop import response

Vec = NDArray[np.float64]

AXES = ("roll", "pitch", "yaw", "climb")
LARGE_PREFIXES = ("roll_step_20", "pitch_step_20", "roll_reversals", "pitch_reversals")
"""the large-amplitude traces (20 deg steps, 25 deg reversals)"""
ARDUPILOT_CLIMB_UP_MPS = 2.5
ARDUPILOT_CLIMB_DN_MPS = 1.5
"""the recorder's ArduCopter thrust mapping (WPNAV_SPEED_UP/DN defaults) [m/s]"""
MODEL_RATE_HZ = 200.0
"""step rate of :func:`model_response` [Hz]"""


@dataclass(frozen=True)
class Trace:
    """One recorded trace: its name, autopilot and columns (README units: s, rad, m, m/s, ms)."""

    name: str
    autopilot: str
    columns: dict[str, Vec]

    @property
    def axis(self) -> str:
        """The axis the trace excites: roll, pitch, yaw or climb."""
        return next(a for a in AXES if self.name.startswith(a))

    @property
    def large(self) -> bool:
        """Whether it is a large-amplitude trace (20 deg steps, 25 deg reversals)."""
        return self.name.startswith(LARGE_PREFIXES)

    @property
    def t(self) -> Vec:
        """Setpoint tick times [s]."""
        return self.columns["t"]

    @property
    def measured_at(self) -> Vec:
        """When each row's response was measured [s]: ``t - att_age_ms/1000``."""
        return self.columns["t"] - self.columns["att_age_ms"] / 1000.0

    def setpoint(self) -> Vec:
        """The axis setpoint per tick: angle from the start [rad]; climb: ArduCopter's climb rate
        [m/s up] or PX4's normalized thrust [-]."""
        if self.axis != "climb":
            sp: Vec = np.unwrap(self.columns[f"{self.axis}_sp"])
            start: Vec = sp - sp[0]
            return start
        thrust = self.columns["thrust_sp"]
        if self.autopilot == "px4":
            return thrust
        up = (thrust - 0.5) * 2.0
        return np.where(up > 0, up * ARDUPILOT_CLIMB_UP_MPS, up * ARDUPILOT_CLIMB_DN_MPS)

    def response(self) -> Vec:
        """The measured axis: angle from the setpoint's start [rad], or the climb rate [m/s up]."""
        if self.axis == "climb":
            return -self.columns["vz"]
        sp0 = float(np.unwrap(self.columns[f"{self.axis}_sp"])[0])
        return np.unwrap(self.columns[self.axis]) - sp0


def load_trace(path: Path, autopilot: str) -> Trace:
    """Read one trace CSV (empty cells as NaN)."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no rows")
    columns = {
        key: np.array([float(r[key]) if r[key] else math.nan for r in rows]) for key in rows[0]
    }
    return Trace(path.stem, autopilot, columns)


def load_traces(folder: Path) -> list[Trace]:
    """Every trace of one autopilot's folder (``.../ardupilot`` or ``.../px4``), by name."""
    paths = sorted(folder.glob("*.csv"))
    if not paths:
        raise FileNotFoundError(f"{folder}: no trace CSVs")
    return [load_trace(p, folder.name) for p in paths]


def fit_score(measured: Vec, predicted: Vec) -> float:
    """1 - NRMSE, NRMSE = ||y - y_hat|| / ||y - mean(y)|| [-] (1: perfect, 0: the mean's)."""
    spread = float(np.linalg.norm(measured - measured.mean()))
    return 1.0 - float(np.linalg.norm(measured - predicted)) / spread


def replay(
    trace: Trace, step: Callable[[float, float], float], rate_hz: float, initial: float = 0.0
) -> Vec:
    """Drive ``step(setpoint, dt) -> output`` at ``rate_hz`` from ``initial`` with the trace's
    setpoints held from their ticks; the output sampled at :attr:`Trace.measured_at` (linear
    interpolation)."""
    t, sp = trace.t, trace.setpoint()
    dt = 1.0 / rate_hz
    n = math.ceil((float(t[-1]) - float(t[0])) / dt) + 1
    times = float(t[0]) + dt * np.arange(n + 1)
    held = sp[np.clip(np.searchsorted(t, times[:-1] + 1e-9, side="right") - 1, 0, len(t) - 1)]
    out = np.empty(n + 1)
    out[0] = initial
    for i in range(n):
        out[i + 1] = step(float(held[i]), dt)
    return np.interp(trace.measured_at, times, out)


class Delay:
    """A dead time of ``delay_s`` [s] on a held setpoint stream stepped at a fixed dt."""

    def __init__(self, delay_s: float, initial: float) -> None:
        self._delay = delay_s
        self._queue: list[tuple[float, float]] = []
        self._t = 0.0
        self.value = initial
        """the setpoint that has come through"""

    def step(self, value: float, dt: float) -> float:
        """Feed ``value`` for the next ``dt`` [s]; the delayed value now in force."""
        self._queue.append((self._t, value))
        self._t += dt
        while self._queue and self._queue[0][0] <= self._t - self._delay + 1e-9:
            self.value = self._queue.pop(0)[1]
        return self.value


def model_response(trace: Trace, prm: ModelParams, tilt_delay_s: float) -> Vec:
    """The controller's model on ``trace``'s setpoints, at its measurement times: roll and pitch
    through the tilt loop of ``prm`` after ``tilt_delay_s`` [s]
    (:func:`uavdrop.model.tilt_loop.response`); yaw Eq. 8's first-order loop; the climb Eq. 8's
    with its acceleration limit. PX4's climb trace sets thrust, which the model does not take:
    NaNs."""
    if trace.axis == "climb" and trace.autopilot == "px4":
        return np.full(len(trace.t), math.nan)
    y0 = float(trace.response()[0])
    if trace.axis in ("roll", "pitch"):
        gain = prm.k_roll if trace.axis == "roll" else prm.k_pitch
        return response(
            trace.t,
            trace.setpoint(),
            trace.measured_at,
            y0,
            loop=prm.tilt,
            gain=gain,
            delay_s=tilt_delay_s,
        )
    state = [y0]

    def first_order(sp: float, dt: float) -> float:
        if trace.axis == "yaw":
            state[0] += (prm.k_yaw * sp - state[0]) * (1.0 - math.exp(-dt / prm.tau_yaw_s))
        else:
            acc = (prm.k_climb * sp - state[0]) / prm.tau_climb_s
            if prm.climb_accel_max_mps2 > 0.0:
                acc = clip(acc, prm.climb_accel_max_mps2, FLOAT_OPS)
            state[0] += acc * dt
        return state[0]

    return replay(trace, first_order, MODEL_RATE_HZ, initial=y0)
