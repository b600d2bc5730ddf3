"""Timing of the load UKF (Eq. 9-10) with the repository's config.toml.

Not collected by the default test pattern; run it explicitly:
``.venv/bin/pytest tests/bench_load_ukf.py --benchmark-enable`` for the figures, or without
``--benchmark-enable`` (the suite's default ``--benchmark-disable``) to run each case once.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest
from pytest_benchmark.fixture import BenchmarkFixture
from scipy.constants import g as G

from uavdrop.config import load_config
from uavdrop.estimation.load_ukf import LoadUKF
from uavdrop.lab.load_ukf_bench import bench_ukf
from uavdrop.model.frames import cable_unit_vector

CAMERA_HZ = 30.0


def _swinging_filter() -> tuple[LoadUKF, Callable[[float], np.ndarray]]:
    cfg = load_config()
    omega = math.sqrt(G / cfg.load.cable_length_m)
    rng = np.random.default_rng(0)

    def frame(t: float) -> np.ndarray:
        y = cable_unit_vector(0.2 * math.sin(omega * t), 0.15 * math.cos(omega * t))
        y = y + rng.normal(0.0, 0.01, 3)
        return np.asarray(y / np.linalg.norm(y))

    ukf = LoadUKF(cfg.load, cfg.estimation.ukf)
    ukf.reset(frame(0.0), 0.0)
    ukf.add_input(0.0, cfg.load.mass_kg * G, np.zeros(3))
    return ukf, frame


@pytest.mark.parametrize(
    "call", ["frame", "input", "estimate"], ids=["predict+update", "predict", "estimate"]
)
def test_bench_ukf_calls(benchmark: BenchmarkFixture, call: str) -> None:
    """One public call per round, each at a new time 1/30 s on: a frame on time (one
    prediction step and one update), an input (one prediction step), an estimate."""
    ukf, frame = _swinging_filter()
    ticks = itertools.count(1)
    for _ in range(30):
        t = next(ticks) / CAMERA_HZ
        ukf.add_measurement(t, frame(t))
    tension = load_config().load.mass_kg * G
    calls: dict[str, Callable[[float], object]] = {
        "frame": lambda t: ukf.add_measurement(t, frame(t)),
        "input": lambda t: ukf.add_input(t, tension, np.zeros(3)),
        "estimate": lambda t: ukf.estimate(t_head + 0.02),  # 20 ms ahead of the newest frame
    }
    t_head = t
    benchmark.pedantic(lambda: calls[call](next(ticks) / CAMERA_HZ), rounds=2000, iterations=1)
    assert ukf.healthy


def test_bench_ukf_reports_its_figures() -> None:
    result = bench_ukf(n_steps=100, seed=0)
    print(result)
    calls = ("step", "input", "late", "estimate")
    assert set(result) == {f"{c}_{s}_ms" for c in calls for s in ("median", "p99")}
    assert all(math.isfinite(v) and v > 0.0 for v in result.values())
