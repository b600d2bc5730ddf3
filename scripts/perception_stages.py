#!/usr/bin/env python3
"""Where a detector's time per frame goes: the held-out frames of ``uavdrop bench perception``
run twice through one detector set (the first pass warms up), each stage timed in place.

Usage: ``scripts/perception_stages.py [classical|cnn]`` (default cnn). Prints the mean
milliseconds per frame of the two pipelines and of their stages (a stage inside another is
counted in both). Wall time on one OpenCV thread, as the bench measures it; run it on an idle
machine and compare figures from one run, not across runs.
"""

from __future__ import annotations

import collections
import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import cv2

from uavdrop.config import load_config
from uavdrop.lab import scenes
from uavdrop.perception import cnn, load_detector, target_detector
from uavdrop.perception.geometry import CameraModel

STAGES: list[tuple[Any, str]] = [
    (cnn, "net_input"),
    (cnn, "blob"),
    (cnn.SegLogits, "class_masks"),
    (cnn.CnnTargetDetector, "detect"),
    (cnn, "fit_segmented_top"),
    (load_detector.ClassicalCableSegmenter, "segment"),
    (load_detector.LoadDetector, "_cable_runs"),
    (load_detector.LoadDetector, "_load_blob"),
    (target_detector.ClassicalTargetDetector, "detect"),
    (target_detector.TargetTracker, "_kcf_update"),
    (target_detector.TargetTracker, "_seed"),
]
"""(owner, attribute) of each timed stage"""


def _timed(f: Callable[..., Any], key: str, spent: dict[str, float]) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return f(*args, **kwargs)
        finally:
            spent[key] += time.perf_counter() - t0

    return call


def main() -> int:
    kind = sys.argv[1] if len(sys.argv) > 1 else "cnn"
    if kind not in ("classical", "cnn"):
        print(f"unknown detector {kind!r}: classical or cnn", file=sys.stderr)
        return 2
    spent: dict[str, float] = collections.defaultdict(float)
    for owner, name in STAGES:
        label = f"{getattr(owner, '__name__', '')}.{name}".removeprefix("uavdrop.perception.")
        setattr(owner, name, _timed(getattr(owner, name), label, spent))
    config = load_config()
    cfg = dataclasses.replace(
        config, perception=dataclasses.replace(config.perception, detector=kind)
    )
    frames = list(scenes.sequences(cfg, scenes.HELD_OUT, 12, 30, 2024))
    cv2.setNumThreads(1)
    loads, tracker = cnn.make_detectors(cfg, CameraModel.from_config(cfg.camera))
    if isinstance(tracker.detector, cnn.CnnTargetDetector):
        session = tracker.detector.net._session  # its forward pass, timed alone
        session.run = _timed(session.run, "onnxruntime run", spent)  # type: ignore[method-assign]
    for warm_up in (True, False):
        spent.clear()
        sequence = -1
        for f in frames:
            if f.sequence != sequence:
                tracker.reset()
                sequence = f.sequence
            t0 = time.perf_counter()
            loads.detect(f.image, f.scene.R_I_B)
            t1 = time.perf_counter()
            tracker.update(f.image, f.scene.p_I, f.scene.R_I_B)
            spent["LoadDetector.detect (all)"] += t1 - t0
            spent["TargetTracker.update (all)"] += time.perf_counter() - t1
        if not warm_up:
            print(f"{kind} detectors, {len(frames)} held-out frames, mean ms per frame:")
            for key, seconds in sorted(spent.items(), key=lambda kv: -kv[1]):
                if seconds > 0:
                    print(f"  {1e3 * seconds / len(frames):7.3f}  {key}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
