"""Camera frames in the flight log: what perception made of each frame, and the frames themselves.

:class:`FrameLog` is the estimation pipeline's recording hook. For every processed frame it logs a
:class:`~uavdrop.log.topics.FramePerception` on /perception (the pose given to the detectors and
what they found, about 0.5 kB), and at ``[log] record_frames_hz`` the frame itself as JPEG on
/frames (``foxglove.CompressedImage``, which Foxglove's Image panel shows), stamped with its
capture time. Frames are picked on a grid of capture times, so the same frames are recorded
however fast the machine is and a fast-mode flight stays deterministic. :meth:`FrameLog.jpeg`
encodes where the detectors run (a worker thread in real time); :meth:`FrameLog.record` writes
on the loop. Without an active recorder nothing is encoded or written.

Cost (``tests/bench_frame_log.py``): about 2 ms of CPU and 60 kB of log per 640x480 frame at
quality 90.

:func:`decode_frame` turns a /frames message back into the image and raises :class:`FrameError`,
naming what is wrong, for a frame that is not a whole image.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import math
from typing import Any

import cv2
import numpy as np

from uavdrop.config import LogConfig
from uavdrop.log import topics
from uavdrop.log.recorder import active_recorder
from uavdrop.log.topics import FramePerception
from uavdrop.perception.camera import Frame
from uavdrop.perception.detection import Image, NotFound, Pixel
from uavdrop.perception.load_detector import LoadDetection
from uavdrop.perception.target_detector import TargetObservation
from uavdrop.state import Vec

GRID_TOLERANCE_S = 1e-3
"""a frame this little before its slot on the recording grid still takes the slot [s]"""
_JPEG_START = b"\xff\xd8"
_JPEG_END = b"\xff\xd9"
_PNG_START = b"\x89PNG\r\n\x1a\n"
_FORMATS = ("jpeg", "png")


class FrameError(ValueError):
    """A recorded frame that cannot be turned back into an image; the message says why."""


def perceived(
    t_capture: float,
    p_I: Vec,
    R_I_B: Vec,
    load: LoadDetection | NotFound,
    target: TargetObservation | NotFound,
) -> FramePerception:
    """The /perception record of one frame from the pose and the detectors' results."""
    load_px: Pixel | None = None
    n_I: Vec | None = None
    target_px: Pixel | None = None
    p_T_I: Vec | None = None
    if not isinstance(load, NotFound):
        load_px, n_I = load.load_px, load.n_I
    if not isinstance(target, NotFound):
        target_px, p_T_I = target.centre_px, target.p_T_I
    return FramePerception(
        t=t_capture,
        p_I=np.asarray(p_I, dtype=float),
        R_I_B=np.asarray(R_I_B, dtype=float),
        load_px=load_px,
        n_I=n_I,
        load_missing=load.reason if isinstance(load, NotFound) else "",
        target_px=target_px,
        p_T_I=p_T_I,
        target_confidence=0.0 if isinstance(target, NotFound) else target.confidence,
        target_source="" if isinstance(target, NotFound) else target.source,
        target_missing=target.reason if isinstance(target, NotFound) else "",
    )


class FrameLog:
    """Records the frames of a flight and what perception found in them (see the module doc)."""

    def __init__(self, cfg: LogConfig) -> None:
        hz = cfg.record_frames_hz
        self.period_s = 1.0 / hz if hz > 0 else math.inf
        """spacing of the recording grid [s] (inf: no frames)"""
        self.quality = cfg.frames_jpeg_quality
        self.frames_recorded = 0
        """JPEG frames written to the log"""
        self._next_t = -math.inf

    def jpeg(self, frame: Frame) -> bytes | None:
        """The JPEG of ``frame`` when it takes a slot of the grid and a recorder is active, else
        None (safe to call from the worker thread: one frame at a time)."""
        if math.isinf(self.period_s) or active_recorder() is None:
            return None
        t = frame.t_capture
        if t < self._next_t - GRID_TOLERANCE_S:
            return None
        if math.isinf(self._next_t):
            self._next_t = t
        while self._next_t - GRID_TOLERANCE_S <= t:
            self._next_t += self.period_s
        ok, buffer = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        return bytes(buffer) if ok else None

    def record(self, frame: FramePerception, jpeg: bytes | None) -> None:
        """Log ``frame`` on /perception and ``jpeg`` (its image, if any) on /frames, at the
        loop's time; nothing without an active recorder."""
        recorder = active_recorder()
        if recorder is None:
            return
        now = asyncio.get_running_loop().time()
        recorder.record(topics.PERCEPTION, now, frame)
        if jpeg is not None:
            recorder.record_frame(now, frame.t, jpeg)
            self.frames_recorded += 1


def frame_time_ns(message: dict[str, Any]) -> int:
    """The capture time of a /frames message as MCAP nanoseconds (its ``timestamp``)."""
    stamp = message.get("timestamp")
    sec = stamp.get("sec") if isinstance(stamp, dict) else None
    nsec = stamp.get("nsec") if isinstance(stamp, dict) else None
    if not (isinstance(sec, int) and isinstance(nsec, int)):
        raise FrameError(f"no valid timestamp (sec, nsec): {stamp!r:.80}")
    return sec * 1_000_000_000 + nsec


def decode_frame(message: dict[str, Any]) -> Image:
    """The BGR image of a /frames message; raises :class:`FrameError` for an unknown format,
    data that is not base64, a truncated or corrupt image."""
    kind = str(message.get("format", "")).lower().replace("jpg", "jpeg")
    if kind not in _FORMATS:
        raise FrameError(f"format {message.get('format')!r}: only jpeg and png can be decoded")
    text = message.get("data")
    if not isinstance(text, str):
        raise FrameError("no image data (the data field is missing or not a string)")
    try:
        data = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise FrameError(f"image data is not valid base64 ({exc})") from exc
    if kind == "jpeg":
        if not data.startswith(_JPEG_START):
            raise FrameError(f"not a JPEG: {len(data)} bytes starting {data[:4]!r}")
        if not data.rstrip(b"\x00").endswith(_JPEG_END):
            raise FrameError(f"truncated JPEG: {len(data)} bytes and no end-of-image marker")
    elif not data.startswith(_PNG_START):
        raise FrameError(f"not a PNG: {len(data)} bytes starting {data[:8]!r}")
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise FrameError(f"corrupt {kind}: OpenCV cannot decode its {len(data)} bytes")
    return np.ascontiguousarray(image, dtype=np.uint8)
