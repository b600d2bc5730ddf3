"""Benchmark of the Bezier predictor on a manoeuvring target (prints nothing, returns numbers).

The target drives on the ground at 1.5-2.5 m/s with a turn rate that swings between
-0.6 and 0.6 rad/s (lateral acceleration up to 1.5 m/s^2, inside the default bounds), and is
measured at the camera rate with Gaussian position noise. Each call adds the newest
measurement and predicts over the NMPC's horizon, 1 s in 21 points; the time of each such call
(window fill, matrix fill, solve, evaluation) is taken with ``time.perf_counter`` — this runs off
the event loop, so wall time is what we want. Errors are against the true path.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from uavdrop.config import load_config
from uavdrop.prediction.bezier import BezierPredictor
from uavdrop.prediction.window import TargetWindow, predict_const_velocity

Vec = NDArray[np.float64]

CAMERA_HZ = 30.0
NOISE_M = 0.03
SUBSTEPS = 10
GRID_S = np.linspace(0.0, 1.0, 21)
CHECK_OFFSETS = {"0s": 0, "0p5s": 10, "1s": 20}  # indices into GRID_S


def manoeuvring_path(duration_s: float, seed: int) -> tuple[Vec, Vec]:
    """True x, y [m] in I at CAMERA_HZ * SUBSTEPS for ``duration_s``: (times [s], (M, 2) [m])."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / (CAMERA_HZ * SUBSTEPS)
    t = np.arange(0.0, duration_s, dt)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=2)
    speed = 2.0 + 0.5 * np.sin(0.35 * t + phase[0])
    turn_rate = 0.6 * np.sin(0.5 * t + phase[1])
    heading = np.cumsum(turn_rate) * dt
    v = speed[:, None] * np.column_stack((np.cos(heading), np.sin(heading)))
    return t, np.cumsum(v, axis=0) * dt


def bench_bezier(n_calls: int = 2000, seed: int = 0) -> dict[str, float]:
    """Median and p99 time per add + predict [ms] and prediction errors [m] on a manoeuvring target.

    Keys: ``median_ms``, ``p99_ms``, ``bezier_rms_0p5s_m``, ``bezier_rms_1s_m``,
    ``const_vel_rms_0p5s_m``, ``const_vel_rms_1s_m`` and ``fallback_rate`` (share of calls that
    fell back to constant velocity). Uses the [bezier] and [target] sections of config.toml.
    """
    cfg = load_config()
    bz = cfg.bezier
    predictor = BezierPredictor(bz, cfg.target.height_m)
    baseline = TargetWindow(bz.window)
    warmup = bz.window
    frames = n_calls + warmup + int(GRID_S[-1] * CAMERA_HZ) + 1
    t_true, xy_true = manoeuvring_path(frames / CAMERA_HZ + 1.0, seed)
    rng = np.random.default_rng(seed + 1)
    times_ms: list[float] = []
    errors: dict[str, list[float]] = {
        f"{m}_rms_{k}_m": [] for m in ("bezier", "const_vel") for k in CHECK_OFFSETS
    }
    fallbacks = 0
    for frame in range(n_calls + warmup):
        i = frame * SUBSTEPS
        t = float(t_true[i])
        z = xy_true[i] + rng.normal(0.0, NOISE_M, size=2)
        grid = t + GRID_S
        start = time.perf_counter()
        predictor.add(t, z)
        prediction = predictor.predict(grid)
        elapsed = time.perf_counter() - start
        baseline.add(t, z)
        if frame < warmup:
            continue
        times_ms.append(elapsed * 1e3)
        fallbacks += prediction.method != "bezier"
        cv = predict_const_velocity(
            baseline,
            grid,
            height_m=cfg.target.height_m,
            samples=bz.const_vel_samples,
            v_max_mps=bz.v_max_mps,
        )
        for key, k in CHECK_OFFSETS.items():
            truth = xy_true[i + round(GRID_S[k] * CAMERA_HZ * SUBSTEPS)]
            for method, p in (("bezier", prediction.p_T_I), ("const_vel", cv.p_T_I)):
                errors[f"{method}_rms_{key}_m"].append(float(np.linalg.norm(p[k, :2] - truth)))
    result = {
        "median_ms": float(np.median(times_ms)),
        "p99_ms": float(np.percentile(times_ms, 99)),
        "fallback_rate": fallbacks / n_calls,
    }
    result.update({key: float(np.sqrt(np.mean(np.square(e)))) for key, e in errors.items()})
    return result
