"""Timing of the Bezier prediction (Eq. 11-14) with the repository's config.toml.

Not collected by the default test pattern; run it explicitly:
``.venv/bin/pytest tests/bench_bezier.py --benchmark-enable`` for the figures, or without
``--benchmark-enable`` (the suite's default ``--benchmark-disable``) to run each case once.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from pytest_benchmark.fixture import BenchmarkFixture

from uavdrop.config import load_config
from uavdrop.lab.prediction_bench import CAMERA_HZ, GRID_S, bench_bezier, manoeuvring_path
from uavdrop.prediction.bezier import BezierPredictor
from uavdrop.state import TargetPrediction


@pytest.mark.parametrize("speed_scale", [1.0, 2.0], ids=["manoeuvring", "beyond_the_speed_bound"])
def test_bench_add_and_predict(benchmark: BenchmarkFixture, speed_scale: float) -> None:
    # At twice the speed the target breaks u_max = 3 m/s, so every call needs clarabel.
    cfg = load_config()
    predictor = BezierPredictor(cfg.bezier, cfg.target.height_m)
    rounds = 2000
    t_true, xy_true = manoeuvring_path((rounds + cfg.bezier.window + 1) / CAMERA_HZ, seed=0)
    step = round(1.0 / (CAMERA_HZ * (t_true[1] - t_true[0])))
    frames = itertools.count()

    def add_and_predict() -> TargetPrediction:
        i = next(frames) * step
        t = float(t_true[i])
        predictor.add(t, speed_scale * xy_true[i])
        return predictor.predict(t + GRID_S)

    for _ in range(cfg.bezier.window):
        add_and_predict()
    prediction = benchmark.pedantic(add_and_predict, rounds=rounds, iterations=1)
    assert prediction.method == "bezier", predictor.last_reason


def test_bench_bezier_reports_its_figures() -> None:
    result = bench_bezier(n_calls=50, seed=0)
    print(result)
    assert set(result) >= {"median_ms", "p99_ms", "bezier_rms_1s_m", "const_vel_rms_1s_m"}
    assert all(math.isfinite(v) for v in result.values())
    assert np.isclose(result["fallback_rate"], 0.0)
