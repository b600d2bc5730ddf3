"""Timing of the load UKF on a synthetic swinging load (printed figures, never asserted).

The load swings about the vertical at the pendulum's frequency; the camera gives n_I at 30 Hz
with noise 0.01, the load cell and the autopilot give tension and acceleration at 80 and 50 Hz.
Each figure is the wall time of one public call, in milliseconds, median and 99th percentile:

- ``step``: a camera frame on time, one prediction step plus one update (the budget's figure);
- ``input``: one tension or acceleration sample, one prediction step;
- ``late``: a frame 50 ms late: rewind, update, replay of the inputs since its capture;
- ``estimate``: the state predicted to a query time, with angles and rates (Eq. 2-3).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from scipy import constants

from uavdrop.config import Config, load_config
from uavdrop.estimation.load_ukf import LoadUKF
from uavdrop.model.frames import cable_unit_vector

_CAMERA_HZ, _TENSION_HZ, _ACCEL_HZ = 30.0, 80.0, 50.0
_LATE_S = 0.05


def bench_ukf(n_steps: int = 5000, seed: int = 0, config: Config | None = None) -> dict[str, float]:
    """Run ``n_steps`` camera frames on time and as many 50 ms late; keys ``<call>_median_ms``
    and ``<call>_p99_ms`` for call in step, input, late, estimate."""
    if n_steps < 1:
        raise ValueError(f"n_steps = {n_steps}: must be at least 1")
    cfg = config or load_config()
    rng = np.random.default_rng(seed)
    omega = math.sqrt(constants.g / cfg.load.cable_length_m)
    tension = cfg.load.mass_kg * constants.g
    times: dict[str, list[float]] = {"step": [], "input": [], "late": [], "estimate": []}

    def timed(name: str, call: Callable[..., object], *args: object) -> None:
        t0 = time.perf_counter()
        call(*args)
        times[name].append(time.perf_counter() - t0)

    def frame(t: float) -> np.ndarray:
        n = cable_unit_vector(0.2 * math.sin(omega * t), 0.15 * math.cos(omega * t))
        y = n + rng.normal(0.0, 0.01, 3)
        return np.asarray(y / np.linalg.norm(y))

    for late in (False, True):
        ukf = LoadUKF(cfg.load, cfg.estimation.ukf)
        ukf.reset(frame(0.0), 0.0)
        inputs = sorted(
            [float(t) for t in np.arange(0.0, n_steps / _CAMERA_HZ, 1.0 / _TENSION_HZ)]
            + [float(t) for t in np.arange(0.0, n_steps / _CAMERA_HZ, 1.0 / _ACCEL_HZ)]
        )
        j = 0
        for k in range(1, n_steps + 1):
            t_cap = k / _CAMERA_HZ
            t_arrive = t_cap + _LATE_S if late else t_cap
            while j < len(inputs) and inputs[j] < t_arrive:
                timed("input", ukf.add_input, inputs[j], tension, rng.normal(0.0, 0.1, 3))
                j += 1
            timed("late" if late else "step", ukf.add_measurement, t_cap, frame(t_cap))
            if not late:
                timed("estimate", ukf.estimate, t_arrive + 0.01)
    out: dict[str, float] = {}
    for name, samples in times.items():
        ms = np.asarray(samples) * 1e3
        out[f"{name}_median_ms"] = float(np.median(ms))
        out[f"{name}_p99_ms"] = float(np.percentile(ms, 99))
    return out


if __name__ == "__main__":
    for key, value in bench_ukf().items():
        print(f"{key:20s} {value:.4f}")
