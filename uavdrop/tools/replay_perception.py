"""Replay of perception: the load detector and the target tracker run again on recorded frames.

Each /frames image is decoded and given, with the pose its /perception record names (same
capture time), to a fresh load detector and target tracker (``make_detectors``: the recorded
``[perception] detector`` or another one). What they find is compared with what the flight
found in the same frame: the load pixel and n_I, the target pixel and p_T_I, over the frames
where both found it, and how often each found it. The replayed detections then feed the load
UKF and the Bezier stages of :mod:`uavdrop.tools.replay` in place of the recorded ones.

Differences come from the JPEG compression of the recorded frames and, when frames were recorded
below the camera's rate, from the tracker seeing only the recorded ones. KCF cannot bridge such
gaps (it stays on the old patch while the target moves on), so a frame that follows frames the
flight processed but did not record is searched whole by the detector, as after a lost track.
A frame that cannot be decoded, or has no /perception record, is skipped and named in the
report's notes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from uavdrop.config import Config
from uavdrop.estimation.frame_log import FrameError, decode_frame, frame_time_ns
from uavdrop.log import topics
from uavdrop.log.reader import FlightLog
from uavdrop.perception.cnn import CnnTargetDetector, make_detectors
from uavdrop.perception.detection import NotFound, Pixel
from uavdrop.perception.geometry import CameraModel
from uavdrop.state import Vec
from uavdrop.tools.replay_report import ReplayReport

Detector = Literal["classical", "cnn"]
NAMED_PROBLEMS = 5
"""skipped frames named one by one in the notes; the rest are counted"""


@dataclass
class ReplayedPerception:
    """What the replayed detectors found, by the capture time [s] of each replayed frame (the
    ``t`` of its /perception record); None where they found nothing."""

    n_I: dict[float, Vec | None] = field(default_factory=dict)
    """cable unit vector in I [-]"""
    p_T_I: dict[float, Vec | None] = field(default_factory=dict)
    """box-top centre in I [m]"""

    def __len__(self) -> int:
        return len(self.n_I)


def with_detector(cfg: Config, detector: Detector | None) -> Config:
    """``cfg`` with ``[perception] detector`` set to ``detector`` (None: unchanged)."""
    if detector is None:
        return cfg
    return dataclasses.replace(
        cfg, perception=dataclasses.replace(cfg.perception, detector=detector)
    )


@dataclass
class _Tally:
    """One detector's found counts and differences (replayed vs recorded) over the frames."""

    recorded: int = 0
    """frames where the flight found it"""
    replayed: int = 0
    """frames where the replay found it"""
    both: int = 0
    d_px: list[float] = field(default_factory=list)
    """pixel distances [px]"""
    d_vec: list[float] = field(default_factory=list)
    """distances of the vectors in I (n_I [-] or p_T_I [m])"""

    def add(self, recorded_px: Any, recorded_vec: Any, px: Pixel | None, vec: Vec | None) -> None:
        """Count one frame: the recorded pixel and vector (None: not found), the replayed."""
        self.recorded += recorded_vec is not None
        self.replayed += vec is not None
        if vec is None or px is None or recorded_vec is None:
            return
        self.both += 1
        self.d_px.append(math.dist(px, recorded_px))
        self.d_vec.append(float(np.linalg.norm(vec - np.asarray(recorded_vec, dtype=float))))

    def counts(self) -> dict[str, int]:
        """The found counts as a JSON object."""
        return {"recorded": self.recorded, "replayed": self.replayed, "both": self.both}


def replay_perception(
    log: FlightLog, cfg: Config, report: ReplayReport
) -> ReplayedPerception | None:
    """Re-run the detectors of ``cfg`` on the log's frames; None (with a note) when it has none."""
    frames = log.get(topics.FRAMES)
    if frames is None:
        report.notes.append(
            "perception: not replayed (the log holds no camera frames; record them with "
            "[log] record_frames_hz > 0)"
        )
        return None
    records = log.get(topics.PERCEPTION)
    if records is None:
        report.notes.append(
            "perception: not replayed (the log has /frames but no /perception: the pose each "
            "frame was taken at is unknown)"
        )
        return None
    timed = sorted((float(m["t"]), m) for m in records.messages if m.get("t") is not None)
    by_ns = {log.clock.to_ns(t): (i, m) for i, (t, m) in enumerate(timed)}
    camera = CameraModel.from_config(cfg.camera)
    loads, tracker = make_detectors(cfg, camera)
    out = ReplayedPerception()
    problems: list[str] = []
    load_tally, target_tally = _Tally(), _Tally()
    previous = -1  # index (in the flight's order) of the frame replayed last
    restarts = 0
    for log_t, message in zip(frames.log_t, frames.messages, strict=True):
        try:
            ns = frame_time_ns(message)
            if ns not in by_ns:
                raise FrameError("no /perception record of its capture time (no pose)")
            index, recorded = by_ns[ns]
            image = decode_frame(message)
            if image.shape[:2] != (camera.height_px, camera.width_px):
                raise FrameError(
                    f"{image.shape[1]}x{image.shape[0]} px, but [camera] says "
                    f"{camera.width_px}x{camera.height_px}"
                )
        except FrameError as exc:
            problems.append(f"frame recorded at {float(log_t):.3f} s: {exc}")
            continue
        t = float(recorded["t"])
        p_I = np.asarray(recorded["p_I"], dtype=float)
        R_I_B = np.asarray(recorded["R_I_B"], dtype=float)
        if index != previous + 1:  # the flight's tracker saw frames in between
            tracker.reset()
            restarts += previous >= 0
        previous = index
        load = loads.detect(image, R_I_B)
        target = tracker.update(image, p_I, R_I_B)
        load_px, n_I = (None, None) if isinstance(load, NotFound) else (load.load_px, load.n_I)
        target_px, p_T_I = (
            (None, None) if isinstance(target, NotFound) else (target.centre_px, target.p_T_I)
        )
        out.n_I[t] = n_I
        out.p_T_I[t] = p_T_I
        load_tally.add(recorded["load_px"], recorded["n_I"], load_px, n_I)
        target_tally.add(recorded["target_px"], recorded["p_T_I"], target_px, p_T_I)
    report.add("perception", "load_px", "px", load_tally.d_px)
    report.add("perception", "load_n_I", "-", load_tally.d_vec)
    report.add("perception", "target_px", "px", target_tally.d_px)
    report.add("perception", "target_p_T_I", "m", target_tally.d_vec)
    used = "cnn" if isinstance(tracker.detector, CnnTargetDetector) else "classical"
    report.facts["perception"] = {
        "detector": used,
        "frames_replayed": len(out),
        "frames_skipped": len(problems),
        "frames_processed_in_flight": len(records),
        "track_restarts_at_gaps": restarts,
        "load_found": load_tally.counts(),
        "target_found": target_tally.counts(),
    }
    if used != cfg.perception.detector:
        report.notes.append(
            f"perception: the {cfg.perception.detector} detectors could not be loaded (see the "
            f"warning); replayed with the {used} ones"
        )
    report.notes += [f"perception: skipped the {p}" for p in problems[:NAMED_PROBLEMS]]
    if len(problems) > NAMED_PROBLEMS:
        report.notes.append(f"perception: and {len(problems) - NAMED_PROBLEMS} more frames skipped")
    if len(out) < len(records):
        report.notes.append(
            f"perception: {len(out)} of the {len(records)} frames processed in flight were "
            "replayed (the rest were not recorded): the target was searched afresh after each "
            "gap, and the UKF and Bezier stages take the recorded detections of the others"
        )
    return out
