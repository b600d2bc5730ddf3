"""Cost of recording camera frames: JPEG encoding at 640x480, the /frames write, and decoding.

Not collected by the default test pattern; run it explicitly:
``.venv/bin/pytest tests/bench_frame_log.py --benchmark-enable -s`` for the figures (the sizes
are printed).
"""

from __future__ import annotations

import base64
import dataclasses
import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest
from pytest_benchmark.fixture import BenchmarkFixture

from uavdrop.config import load_config
from uavdrop.estimation.frame_log import FrameLog, decode_frame
from uavdrop.lab.scenes import HELD_OUT, sequences
from uavdrop.log import topics
from uavdrop.log.reader import read_log
from uavdrop.log.recorder import FlightRecorder
from uavdrop.perception.camera import Frame
from uavdrop.perception.detection import Image


@pytest.fixture(scope="module")
def images() -> list[Image]:
    """Rendered 640x480 frames of the load and the target over textured ground."""
    cv2.setNumThreads(1)  # as in fast mode and on the companion
    return [f.image for f in sequences(load_config(), HELD_OUT, 2, 10, seed=1)]


@pytest.mark.parametrize("quality", [75, 90, 95])
def test_bench_jpeg_and_record(
    benchmark: BenchmarkFixture, images: list[Image], quality: int, tmp_path: Path
) -> None:
    """One frame: FrameLog.jpeg (encode) and FlightRecorder.record_frame (base64, JSON, chunk)."""
    cfg = load_config()
    log_cfg = dataclasses.replace(cfg.log, record_frames_hz=1e3, frames_jpeg_quality=quality)
    rec = FlightRecorder(tmp_path / "frames.mcap", fsync_period_s=1.0).activate()
    frame_log = FrameLog(log_cfg)
    steps = itertools.count()

    def one_frame() -> int:
        k = next(steps)
        t = k / 30.0
        jpeg = frame_log.jpeg(Frame(t_capture=t, image=images[k % len(images)], seq=k))
        assert jpeg is not None
        rec.record_frame(t, t, jpeg)
        return len(jpeg)

    size = benchmark(one_frame)
    rec.close()
    per_frame_kb = rec.path.stat().st_size / 1e3 / rec.stats.messages
    print(f"\nquality {quality}: JPEG {size / 1e3:.1f} kB, {per_frame_kb:.1f} kB of log per frame")


def test_bench_decode(benchmark: BenchmarkFixture, images: list[Image], tmp_path: Path) -> None:
    """One /frames message back to an image (what replay does before the detectors)."""
    ok, jpeg = cv2.imencode(".jpg", images[0], [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    message = {
        "timestamp": {"sec": 0, "nsec": 0},
        "format": "jpeg",
        "data": base64.b64encode(bytes(jpeg)).decode("ascii"),
    }
    image = benchmark(decode_frame, message)
    assert image.shape == images[0].shape
    assert float(np.abs(image.astype(float) - images[0]).mean()) < 3.0  # DN, quality 90


def test_bench_read_back(benchmark: BenchmarkFixture, images: list[Image], tmp_path: Path) -> None:
    """Reading a log of 60 frames (what replay pays per frame before decoding)."""
    path = tmp_path / "sixty.mcap"
    with FlightRecorder(path, fsync_period_s=0) as rec:
        for k in range(60):
            _, jpeg = cv2.imencode(".jpg", images[k % len(images)])
            rec.record_frame(k / 30.0, k / 30.0, bytes(jpeg))
    log = benchmark(read_log, path)
    assert len(log[topics.FRAMES]) == 60
