"""How well the Bezier prediction foresees the simulated driver over a fall (``uavdrop bench
prediction``): the figure behind the choice of z_des (docs/campaigns.md).

Drives of the simulator's target (:class:`~uavdrop.sim.target.GroundTarget`) with the peak
speed, mean speed and turn rate that ``uavdrop campaign --seed`` draws for its first runs
(:func:`~uavdrop.lab.campaign.draw_params`; 1 m/s^2), each with its run's seed, are measured
at 30 Hz with Gaussian position noise and fed to the
:class:`~uavdrop.prediction.bezier.BezierPredictor` of ``[bezier]``. Every 7th frame after the
first 5 s, its prediction ``T`` ahead is compared with where the target then is, for each fall
time ``T``; so is the oracle that extrapolates the true position at the true velocity (the
error no estimate of the present can remove). Errors are horizontal, in I [m]. No wall time is
measured: the numbers depend only on the seed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uavdrop.config import Config, load_config
from uavdrop.lab.campaign import draw_params, run_seeds
from uavdrop.prediction.bezier import BezierPredictor
from uavdrop.sim.target import GroundTarget, TargetMotion

CAMERA_HZ = 30.0
STEP_S = 0.005
"""the drive's integration step [s]"""
DRIVE_S = 40.0
WARMUP_S = 5.0
EVERY_FRAMES = 7
FALL_TIMES_S = (0.4, 0.5, 0.65, 0.85)
"""falls from z_des = 0.6, 1, 1.7 and 3 m with the 0.05 s gripper latency [s]"""


@dataclass(frozen=True)
class DriverBench:
    """Settings of one run of the bench."""

    drives: int = 60
    noise_m: float = 0.015
    """position noise per axis (the classical detector's in flight: 1.0-1.6 cm) [m]"""
    seed: int = 0


def bench_driver(cfg: Config, bench: DriverBench) -> dict[str, object]:
    """Per fall time: the prediction's error p50 / p95 [m] and its share above 0.2 m, and the
    oracle's p95 and share above 0.2 m; the predicted velocity's RMS error [m/s]."""
    rng = np.random.default_rng(bench.seed)
    sub = round(1.0 / (CAMERA_HZ * STEP_S))
    errors: dict[float, list[float]] = {t: [] for t in FALL_TIMES_S}
    oracle: dict[float, list[float]] = {t: [] for t in FALL_TIMES_S}
    v_errors: list[float] = []
    for seed in run_seeds(bench.seed, bench.drives):
        drawn = draw_params(seed, cfg)
        motion = TargetMotion(
            mean_speed_mps=drawn.target_mean_speed_mps,
            peak_speed_mps=drawn.target_peak_speed_mps,
            max_accel_mps2=cfg.sim.target.max_accel_mps2,
            max_turn_rate_dps=drawn.target_turn_rate_dps,
            seed=seed,
        )
        target = GroundTarget(motion, cfg.target.box_size_m, cfg.target.height_m)
        steps = round(DRIVE_S / STEP_S)
        t = np.empty(steps)
        p = np.empty((steps, 2))
        v = np.empty((steps, 2))
        for k in range(steps):
            t[k], p[k], v[k] = target.t, target.p_I[:2], target.v_I[:2]
            target.step(STEP_S)
        predictor = BezierPredictor(cfg.bezier, cfg.target.height_m)
        last = steps - 1 - round(max(FALL_TIMES_S) / STEP_S)
        for k in range(0, last, sub):
            predictor.add(float(t[k]), [*(p[k] + rng.normal(0.0, bench.noise_m, 2)), 0.0])
            if t[k] < WARMUP_S or k % (sub * EVERY_FRAMES):
                continue
            prediction = predictor.predict(t[k] + np.array([0.0, *FALL_TIMES_S]))
            v_errors.append(float(np.linalg.norm(prediction.v_T_I[0, :2] - v[k])))
            for j, fall in enumerate(FALL_TIMES_S):
                later = k + round(fall / STEP_S)
                errors[fall].append(float(np.linalg.norm(prediction.p_T_I[j + 1, :2] - p[later])))
                oracle[fall].append(float(np.linalg.norm(p[k] + v[k] * fall - p[later])))
    result: dict[str, object] = {
        "drives": bench.drives,
        "noise_m": bench.noise_m,
        "seed": bench.seed,
        "samples": len(v_errors),
        "velocity_rms_mps": round(float(np.sqrt(np.mean(np.square(v_errors)))), 4),
    }
    for fall in FALL_TIMES_S:
        e, o = np.array(errors[fall]), np.array(oracle[fall])
        result[f"fall_{fall:g}s"] = {
            "p50_m": round(float(np.median(e)), 4),
            "p95_m": round(float(np.percentile(e, 95)), 4),
            "share_over_0p2m": round(float(np.mean(e > 0.2)), 4),
            "oracle_p95_m": round(float(np.percentile(o, 95)), 4),
            "oracle_share_over_0p2m": round(float(np.mean(o > 0.2)), 4),
        }
    return result


def main(*, as_json: bool, drives: int, seed: int, config_path: Path | None = None) -> int:
    """``uavdrop bench prediction``: print the figures as JSON or as lines; exit 0. The
    ``[bezier]`` settings (and the campaign's drive ranges) come from ``config_path``."""
    result = bench_driver(load_config(config_path), DriverBench(drives=drives, seed=seed))
    if as_json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        f"Bezier prediction of the simulated driver: {result['drives']} drives, "
        f"{result['samples']} predictions, velocity RMS error {result['velocity_rms_mps']} m/s"
    )
    for fall in FALL_TIMES_S:
        f = result[f"fall_{fall:g}s"]
        assert isinstance(f, dict)
        print(
            f"  {fall:4.2f} s ahead: p50 {f['p50_m']:.3f} m, p95 {f['p95_m']:.3f} m, "
            f"{100 * f['share_over_0p2m']:.1f} % over 0.2 m "
            f"(true velocity: p95 {f['oracle_p95_m']:.3f} m, "
            f"{100 * f['oracle_share_over_0p2m']:.1f} % over 0.2 m)"
        )
    return 0
