"""``uavdrop bench perception``: the classical and the CNN detectors on the held-out frames.

The frames are :data:`~uavdrop.lab.scenes.HELD_OUT` sequences (texture seeds, lighting,
box-top shade and heights the CNNs were never trained on), 30 Hz each, the tracker reset at the
start of every sequence. Per detector (the full :class:`LoadDetector` and
:class:`TargetTracker` pipelines, built by :func:`~uavdrop.perception.cnn.make_detectors`;
the load detector searches each frame whole, not following the load as in flight):

- ``cable_iou``: pooled over the frames whose labels hold a cable, intersection over union of
  the detected cable mask and the labelled one (a missed cable adds its label to the union);
- ``load_px_err`` / ``target_center_px_err``: median distance [px] of the detections from the
  label, over frames whose labelled centre lies in the image;
- ``detection_rate``: share of frames with the box-top centre in the image where the tracker
  reports the target (``load_detection_rate`` likewise for the load);
- ``false_detections``: reports with no such object in the image, or further than
  ``FALSE_PX`` from its label (target and load together; ``false_target`` / ``false_load``);
- ``ms_median`` / ``ms_p99``: wall time per 640x480 frame of both pipelines on one OpenCV
  thread; ``cpu_ms_median`` is this thread's CPU time (on a busy machine the wall time also
  counts waiting for a core).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from typing import Any, Literal

import cv2
import numpy as np

from uavdrop.config import Config, load_config
from uavdrop.lab.scenes import HELD_OUT, LabelledFrame, sequences
from uavdrop.perception.cnn import make_detectors
from uavdrop.perception.detection import NotFound
from uavdrop.perception.geometry import CameraModel

FALSE_PX = 25.0
"""a detection further than this from its label is a false detection [px]"""
DetectorKind = Literal["classical", "cnn"]
DETECTORS: tuple[DetectorKind, ...] = ("classical", "cnn")


def bench_perception(
    n_sequences: int = 12, frames_per_sequence: int = 30, seed: int = 2024
) -> dict[str, Any]:
    """The scores of the module doc for each of :data:`DETECTORS`, on the same frames."""
    config = load_config()
    frames = list(sequences(config, HELD_OUT, n_sequences, frames_per_sequence, seed))
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        scores = {kind: _score(config, kind, frames) for kind in DETECTORS}
    finally:
        cv2.setNumThreads(threads)
    return {
        "frames": len(frames),
        "sequences": n_sequences,
        "seed": seed,
        "set": "uavdrop.perception.scenes.HELD_OUT",
        "detectors": scores,
    }


def _score(config: Config, kind: DetectorKind, frames: list[LabelledFrame]) -> dict[str, Any]:
    cfg = dataclasses.replace(
        config, perception=dataclasses.replace(config.perception, detector=kind)
    )
    camera = CameraModel.from_config(cfg.camera)
    loads, tracker = make_detectors(cfg, camera)
    # every frame searched whole: following the load (flight) finds the same load pixel, but
    # its cable mask is the window's part of the cable, which cable_iou would count as missed
    loads.track = False
    wall_ms: list[float] = []
    cpu_ms: list[float] = []
    load_err: list[float] = []
    target_err: list[float] = []
    inter = union = 0
    load_seen = load_found = target_seen = target_found = false_load = false_target = 0
    sequence = -1
    for f in frames:
        if f.sequence != sequence:
            tracker.reset()
            sequence = f.sequence
        c0, t0 = time.thread_time(), time.perf_counter()
        load = loads.detect(f.image, f.scene.R_I_B)
        target = tracker.update(f.image, f.scene.p_I, f.scene.R_I_B)
        wall_ms.append(1e3 * (time.perf_counter() - t0))
        cpu_ms.append(1e3 * (time.thread_time() - c0))
        labels = f.labels
        truth_cable = labels.cable_mask
        if truth_cable.any():
            mask = truth_cable if isinstance(load, NotFound) else truth_cable | load.cable_mask
            union += int(np.count_nonzero(mask))
            if not isinstance(load, NotFound):
                inter += int(np.count_nonzero(truth_cable & load.cable_mask))
        load_in = labels.load_px is not None and _inside(labels.load_px, camera)
        if load_in:
            load_seen += 1
        if not isinstance(load, NotFound):
            if load_in and labels.load_px is not None:
                err = math.dist(load.load_px, labels.load_px)
                load_found += err <= FALSE_PX
                false_load += err > FALSE_PX
                load_err.append(err)
            else:
                false_load += 1
        target_in = labels.target_centre_px is not None and _inside(labels.target_centre_px, camera)
        if target_in:
            target_seen += 1
        if not isinstance(target, NotFound):
            if target_in and labels.target_centre_px is not None:
                err = math.dist(target.centre_px, labels.target_centre_px)
                target_found += err <= FALSE_PX
                false_target += err > FALSE_PX
                target_err.append(err)
            else:
                false_target += 1
    return {
        "cable_iou": round(inter / max(1, union), 4),
        "load_px_err": _median(load_err),
        "target_center_px_err": _median(target_err),
        "detection_rate": round(target_found / max(1, target_seen), 4),
        "false_detections": false_load + false_target,
        "ms_median": _median(wall_ms),
        "ms_p99": round(float(np.percentile(wall_ms, 99)), 3),
        "cpu_ms_median": _median(cpu_ms),
        "load_detection_rate": round(load_found / max(1, load_seen), 4),
        "false_load": false_load,
        "false_target": false_target,
        "frames_with_target": target_seen,
        "frames_with_load": load_seen,
        "detector_in_use": type(tracker.detector).__name__,
    }


def _inside(px: tuple[float, float], camera: CameraModel) -> bool:
    return 0.0 <= px[0] < camera.width_px and 0.0 <= px[1] < camera.height_px


def _median(values: list[float]) -> float:
    return round(float(np.median(values)), 3) if values else math.nan


def print_report(result: dict[str, Any], as_json: bool) -> None:
    """``result`` of :func:`bench_perception` as JSON or as one line per detector."""
    if as_json:
        print(json.dumps(result, indent=2))
        return
    print(f"held-out set: {result['frames']} frames in {result['sequences']} sequences")
    for kind, s in result["detectors"].items():
        print(
            f"{kind:>9}: cable IoU {s['cable_iou']:.3f}, load {s['load_px_err']:.2f} px "
            f"(found {100 * s['load_detection_rate']:.1f} %), target "
            f"{s['target_center_px_err']:.2f} px (found {100 * s['detection_rate']:.1f} %), "
            f"{s['false_detections']} false, {s['ms_median']:.2f} / {s['ms_p99']:.2f} ms "
            f"median/p99 (CPU {s['cpu_ms_median']:.2f} ms)"
        )
