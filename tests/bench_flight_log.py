"""Cost of recording on the control path: encoding one snapshot, and record() with the flushes.

Not collected by the default test pattern; run it explicitly:
``.venv/bin/pytest tests/bench_flight_log.py --benchmark-enable`` for the figures.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from pytest_benchmark.fixture import BenchmarkFixture

from uavdrop.log import topics
from uavdrop.log.recorder import FlightRecorder, encode
from uavdrop.state import LoadEstimate, TargetPrediction, TensionSample, VehicleState

SNAPSHOTS = {
    "vehicle": VehicleState(
        t=1.0, p_I=np.array([1.0, 2.0, 3.0]), rpy=(0.1, 0.2, 0.3), t_position=1.0
    ),  # battery_v and t_attitude non-finite: the null path
    "tension": TensionSample(1.0, 9.81, 7),
    "load": LoadEstimate(1.0, np.array([0.0, 0.0, -1.0]), np.zeros(3), (0.0, 0.0), (0.0, 0.0)),
    "prediction": TargetPrediction(
        1.0, np.linspace(1.0, 2.5, 31), np.random.default_rng(0).random((31, 3)), np.zeros((31, 3))
    ),
}


@pytest.mark.parametrize("name", list(SNAPSHOTS))
def test_bench_encode(benchmark: BenchmarkFixture, name: str) -> None:
    data = benchmark(encode, SNAPSHOTS[name])
    assert data.startswith(b"{")


def test_bench_record_at_50hz_with_flushes(benchmark: BenchmarkFixture, tmp_path: Path) -> None:
    """Six topics per 20 ms step; a chunk is compressed and written every ~60 ms of log time."""
    rec = FlightRecorder(tmp_path / "bench.mcap", fsync_period_s=1.0)
    steps = itertools.count()
    vehicle, tension, load = SNAPSHOTS["vehicle"], SNAPSHOTS["tension"], SNAPSHOTS["load"]

    def one_step() -> None:
        t = next(steps) / 50.0
        for topic, datum in (
            (topics.VEHICLE, vehicle),
            (topics.TENSION, tension),
            (topics.TENSION, tension),
            (topics.LOAD, load),
            (topics.SETPOINT, tension),
            (topics.TARGET, load),
        ):
            rec.record(topic, t, datum)

    benchmark(one_step)
    rec.close()
