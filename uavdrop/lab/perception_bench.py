"""Cost and accuracy of the load detector and the target tracker on rendered 640x480 frames.

``python -m uavdrop.lab.perception_bench [n_frames] [seed]`` prints the JSON of
:func:`bench_detectors`. The frames come from the simulator's renderer with the shipped camera
and image formation (noise, exposure drift, motion blur): a vehicle 5 m above a box that drives
with a wandering heading at up to about 2 m/s, following it with a lag, the load swinging under
it and often over the box. Frames are rendered first; only the detectors are timed, on one
OpenCV thread. ``timing_ms`` is wall time; ``cpu_ms_total`` is the CPU time this thread used
(on a shared, busy machine the wall time also counts waiting for a core).
"""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

import cv2
import numpy as np

from uavdrop.config import Config, load_config
from uavdrop.model.frames import euler_to_matrix
from uavdrop.perception.detection import NotFound
from uavdrop.perception.geometry import CameraModel
from uavdrop.perception.load_detector import LoadDetector
from uavdrop.perception.target_detector import TargetTracker
from uavdrop.sim.renderer import RenderedFrame, Renderer, SceneSnapshot

FRAME_RATE_HZ = 30.0
HEIGHT_ABOVE_BOX_M = 5.0


def bench_frames(
    config: Config, n_frames: int, seed: int
) -> list[tuple[SceneSnapshot, RenderedFrame]]:
    """A labelled sequence of a target followed by the vehicle, its load swinging."""
    rng = np.random.default_rng(seed)
    camera = CameraModel.from_config(config.camera)
    renderer = Renderer(camera, config.sim.camera, seed=seed)
    length = config.load.cable_length_m
    dt = 1.0 / FRAME_RATE_HZ
    xy, heading, speed = np.zeros(2), 0.0, 1.5
    turn = 0.0
    veh_xy = np.array([-0.3, 0.0])
    swing = rng.uniform(0.05, 0.25, size=2)
    phase = rng.uniform(0.0, 2.0 * math.pi, size=2)
    frames = []
    for k in range(n_frames):
        t = k * dt
        if rng.random() < dt / 2.0:  # new joystick input every ~2 s
            turn = rng.uniform(-0.8, 0.8)
            speed = rng.uniform(0.5, 2.0)
        heading += turn * dt
        v_T = speed * np.array([math.cos(heading), math.sin(heading)])
        xy = xy + v_T * dt
        v_veh = 2.0 * (xy - veh_xy)  # first-order follower, 0.5 s lag
        veh_xy = veh_xy + v_veh * dt
        p_I = np.array([*veh_xy, config.target.height_m + HEIGHT_ABOVE_BOX_M])
        ox, oy = swing * np.sin(2.5 * t + phase)
        n_I = np.array([ox, oy, -math.sqrt(1.0 - ox * ox - oy * oy)])
        p_L = p_I + length * n_I
        scene = SceneSnapshot(
            t=t,
            p_I=p_I,
            R_I_B=euler_to_matrix(0.3 * oy, -0.3 * ox, 0.0),
            target_xy_I=xy.copy(),
            target_heading=heading,
            box_size_m=config.target.box_size_m,
            box_height_m=config.target.height_m,
            target_colour_bgr=config.sim.camera.target_colour_bgr,
            p_L_I=p_L,
            cable_end_I=p_L,
            v_I=np.array([*v_veh, 0.0]),
        )
        frames.append((scene, renderer.render(scene, labels=True)))
    return frames


def bench_detectors(n_frames: int = 300, seed: int = 0) -> dict[str, Any]:
    """Median/p99 ms per frame of ``load_detect`` and ``target_track``, detection rates and
    pixel errors against the renderer's labels."""
    config = load_config()
    camera = CameraModel.from_config(config.camera)
    frames = bench_frames(config, n_frames, seed)
    loads = LoadDetector(camera, config.load.cable_length_m, config.perception)
    tracker = TargetTracker(camera, config.target, config.perception)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    load_ms, track_ms, load_err, target_err, ious = [], [], [], [], []
    cpu_ms = []
    load_seen = target_seen = load_found = target_found = 0
    try:
        for scene, frame in frames:
            labels = frame.labels
            assert labels is not None
            c0 = time.thread_time()
            t0 = time.perf_counter()
            load = loads.detect(frame.image, scene.R_I_B)
            t1 = time.perf_counter()
            target = tracker.update(frame.image, scene.p_I, scene.R_I_B)
            t2 = time.perf_counter()
            cpu_ms.append(1e3 * (time.thread_time() - c0))
            load_ms.append(1e3 * (t1 - t0))
            track_ms.append(1e3 * (t2 - t1))
            if labels.load_px is not None and _inside(labels.load_px, camera):
                load_seen += 1
                if not isinstance(load, NotFound):
                    load_found += 1
                    load_err.append(math.dist(load.load_px, labels.load_px))
                    truth = labels.cable_mask
                    union = np.count_nonzero(truth | load.cable_mask)
                    if union:
                        ious.append(np.count_nonzero(truth & load.cable_mask) / union)
            if labels.target_centre_px is not None and _inside(labels.target_centre_px, camera):
                target_seen += 1
                if not isinstance(target, NotFound):
                    target_found += 1
                    target_err.append(math.dist(target.centre_px, labels.target_centre_px))
    finally:
        cv2.setNumThreads(threads)
    total = np.add(load_ms, track_ms)
    return {
        "frames": n_frames,
        "seed": seed,
        "timing_ms": {
            "load_detect": _median_p99(load_ms),
            "target_track": _median_p99(track_ms),
            "total": _median_p99(list(total)),
        },
        "cpu_ms_total": _median_p99(cpu_ms),
        "load_detection_rate": load_found / max(1, load_seen),
        "load_px_err": _median_p99(load_err),
        "cable_iou_median": float(np.median(ious)) if ious else math.nan,
        "target_detection_rate": target_found / max(1, target_seen),
        "target_center_px_err": _median_p99(target_err),
        "redetections": tracker.stats.redetections,
        "tracker": vars(tracker.stats),
    }


def _inside(px: tuple[float, float], camera: CameraModel) -> bool:
    return 0.0 <= px[0] < camera.width_px and 0.0 <= px[1] < camera.height_px


def _median_p99(values: list[float]) -> dict[str, float]:
    if not values:
        return {"median": math.nan, "p99": math.nan}
    return {
        "median": round(float(np.median(values)), 3),
        "p99": round(float(np.percentile(values, 99)), 3),
    }


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:3]]
    print(json.dumps(bench_detectors(*args), indent=2))
