"""The learned detectors (issue 8): a cable/load segmentation CNN and a CenterNet-style target
detector, run with OpenCV's dnn module from the ONNX files shipped in ``models/``.

Both nets are trained on rendered frames by ``scripts/train_detectors.py`` (``models/
training.json`` records how). They sit behind the protocols of ``detection.py``:

- :class:`CnnCableSegmenter` (:class:`~uavdrop.perception.detection.CableSegmenter`): the frame
  shrunk to 320x240, per-pixel softmax of (background, cable, load) logits, the two scores
  enlarged back to the frame; the load detector then fits the cable and finds the load on them;
- :class:`CnnTargetDetector` (:class:`~uavdrop.perception.detection.TargetDetectorModel`): the
  frame shrunk to 160x120 and its brightness normalised, a heat-map of the box-top centre on an
  80x60 grid (one cell is ``DET_STRIDE_PX`` pixels of the frame), the sub-cell offset and the
  box's bounding size at the peak. It seeds and re-checks the KCF tracker as the classical
  detector does; with a ROI it reports the strongest peak inside it. The heat-map of the last
  image is reused when the tracker asks about the same image again (whole frame, then ROI).

OpenCV's dnn runs these nets (checked against PyTorch by the training script's export and by
the tests), so no new dependency is needed. A missing or unreadable model file raises
:class:`ModelLoadError`; :func:`make_detectors` then warns and falls back to the classical
detectors.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import structlog
from numpy.typing import NDArray

from uavdrop.config import Config
from uavdrop.perception.detection import (
    CableSegmentation,
    Image,
    Rect,
    ScoreMap,
    TargetDetection,
)
from uavdrop.perception.geometry import CameraModel
from uavdrop.perception.load_detector import LoadDetector
from uavdrop.perception.target_detector import TargetTracker

log = structlog.get_logger(__name__)

MODEL_DIR = Path(__file__).with_name("models")
"""where the shipped ONNX files and their training record live"""
SEG_MODEL = "cable_seg.onnx"
DET_MODEL = "target_det.onnx"
RECORD = "training.json"
SEG_INPUT = (320, 240)
"""(width, height) the segmentation net sees [px]"""
DET_INPUT = (160, 120)
"""(width, height) the target net sees [px]"""
FRAME = (640, 480)
"""(width, height) of the camera frames the nets were trained on [px]"""
DET_STRIDE_PX = 8
"""one heat-map cell is this many frame pixels"""
DET_GRID = (FRAME[1] // DET_STRIDE_PX, FRAME[0] // DET_STRIDE_PX)
"""(rows, cols) of the target heat-map"""
DET_SIZE_SCALE_PX = 64.0
"""the net's size outputs are the box's bounding width and height over this [frame px]"""
ROI_CROP_IN = (64, 48)
"""window of the target net's input searched around a tracked ROI [input px] (256x192 of the
frame): a sixth of the whole frame's cost"""
ROI_MAX_PX = (160, 120)
"""a tracked ROI larger than this [frame px] is searched in the whole frame"""
_IN_PER_CELL = DET_INPUT[0] // DET_GRID[1]  # input px per heat-map cell (2)
_ALIGN_IN = 8  # the target net's coarsest stride [input px]
DET_MEAN_DN = 100.0
"""mean brightness the target net's input is scaled to [DN]"""
DET_THRESHOLD = 0.35
"""a heat-map peak at least this high is a detection [probability]"""


class ModelLoadError(RuntimeError):
    """A model file is missing, unreadable or not the network the code expects."""


def seg_input(image: Image) -> Image:
    """The 320x240 BGR image the segmentation net sees."""
    return cast(Image, cv2.resize(image, SEG_INPUT, interpolation=cv2.INTER_AREA))


def det_input(image: Image) -> Image:
    """The 160x120 BGR image the target net sees, brightness normalised."""
    return normalise_brightness(
        cast(Image, cv2.resize(image, DET_INPUT, interpolation=cv2.INTER_AREA))
    )


def normalise_brightness(image: Image) -> Image:
    """``image`` scaled so that its mean over all pixels and channels is ``DET_MEAN_DN``
    (an auto-exposure: the target net is thereby blind to the overall exposure gain)."""
    mean = float(np.mean(cv2.mean(image)[:3]))
    return cast(Image, cv2.convertScaleAbs(image, alpha=DET_MEAN_DN / max(mean, 1.0)))


def decode_centre(
    out: NDArray[np.float32], roi: Rect | None = None, threshold: float = DET_THRESHOLD
) -> tuple[tuple[float, float], tuple[float, float], float] | None:
    """The strongest box-top centre in the target net's output (5, rows, cols): its frame pixel,
    its bounding size [px] and its confidence; within ``roi`` (frame px) when given; None
    when no peak reaches ``threshold``."""
    heat = out[0]
    if roi is not None:
        x, y, w, h = roi
        s = DET_STRIDE_PX
        c0, r0 = max(0, x // s), max(0, y // s)
        c1, r1 = min(heat.shape[1], -(-(x + w) // s)), min(heat.shape[0], -(-(y + h) // s))
        if c1 <= c0 or r1 <= r0:
            return None
        window = heat[r0:r1, c0:c1]
    else:
        r0 = c0 = 0
        window = heat
    flat = int(np.argmax(window))
    r, c = divmod(flat, window.shape[1])
    r, c = r + r0, c + c0
    confidence = _sigmoid(float(heat[r, c]))
    if confidence < threshold:
        return None
    u = (c + _sigmoid(float(out[1, r, c]))) * DET_STRIDE_PX - 0.5
    v = (r + _sigmoid(float(out[2, r, c]))) * DET_STRIDE_PX - 0.5
    size = (
        max(1.0, float(out[3, r, c]) * DET_SIZE_SCALE_PX),
        max(1.0, float(out[4, r, c]) * DET_SIZE_SCALE_PX),
    )
    return (u, v), size, confidence


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def load_net(path: Path, input_wh: tuple[int, int], out_shape: tuple[int, int, int]) -> cv2.dnn.Net:
    """An OpenCV dnn net read from ``path`` and checked on a blank input of ``input_wh``;
    ModelLoadError when the file is missing, unreadable or its output is not ``out_shape``
    (channels, rows, cols)."""
    if not path.is_file():
        raise ModelLoadError(
            f"CNN model {path} does not exist; reinstall uavdrop (the models ship in the "
            "package), train them with scripts/train_detectors.py, or set [perception] "
            'detector = "classical"'
        )
    try:
        net = cv2.dnn.readNetFromONNX(str(path))
        net.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
        w, h = input_wh
        net.setInput(np.zeros((1, 3, h, w), dtype=np.float32))
        out: NDArray[np.float32] = np.asarray(net.forward(), dtype=np.float32)
    except cv2.error as exc:
        raise ModelLoadError(
            f"CNN model {path} cannot be read by OpenCV's dnn ({str(exc).strip()[:200]}); "
            "the file is corrupt or not an ONNX model: retrain with scripts/train_detectors.py "
            'or set [perception] detector = "classical"'
        ) from exc
    if out.shape != (1, *out_shape):
        raise ModelLoadError(
            f"CNN model {path} gives outputs of shape {out.shape}, expected {(1, *out_shape)}: "
            "it is not the network this version of uavdrop expects; retrain it"
        )
    return net


def _forward(net: cv2.dnn.Net, image: Image) -> NDArray[np.float32]:
    net.setInput(cv2.dnn.blobFromImage(image, scalefactor=1.0 / 255.0))
    out: NDArray[np.float32] = np.asarray(net.forward(), dtype=np.float32)[0]
    return out


class CnnCableSegmenter:
    """Cable and load scores from the segmentation CNN; see the module doc."""

    def __init__(self, model_dir: Path = MODEL_DIR) -> None:
        self._net = load_net(model_dir / SEG_MODEL, SEG_INPUT, (3, SEG_INPUT[1], SEG_INPUT[0]))

    def segment(self, image: Image) -> CableSegmentation:
        """Cable and load scores (probability x 255) of a BGR frame, at its resolution."""
        logits = _forward(self._net, seg_input(image))
        e = np.exp(logits - logits.max(axis=0, keepdims=True))
        scale = 255.0 / e.sum(axis=0)
        size = (image.shape[1], image.shape[0])
        cable = cast(ScoreMap, cv2.resize((e[1] * scale).astype(np.uint8), size))
        load = cast(ScoreMap, cv2.resize((e[2] * scale).astype(np.uint8), size))
        return CableSegmentation(cable=cable, load=load)


class CnnTargetDetector:
    """The box top from the CenterNet-style CNN; see the module doc."""

    def __init__(self, model_dir: Path = MODEL_DIR, threshold: float = DET_THRESHOLD) -> None:
        self._net = load_net(model_dir / DET_MODEL, DET_INPUT, (5, *DET_GRID))
        # the same net on a window around the tracked ROI: its own instance, so that neither
        # is reshaped between calls
        crop_grid = (ROI_CROP_IN[1] // _IN_PER_CELL, ROI_CROP_IN[0] // _IN_PER_CELL)
        self._crop_net = load_net(model_dir / DET_MODEL, ROI_CROP_IN, (5, *crop_grid))
        self.threshold = threshold
        self._last: tuple[Image, NDArray[np.float32]] | None = None

    def detect(
        self, image: Image, expected_size_px: tuple[float, float], roi: Rect | None = None
    ) -> TargetDetection | None:
        """The strongest box-top centre in ``image`` (inside ``roi`` when given), or None.

        The box's size is the net's, kept between what ``expected_size_px`` (the box top's
        length and width in pixels) allows at any heading.
        """
        h_img, w_img = image.shape[:2]
        if (w_img, h_img) != FRAME:
            raise ValueError(
                f"the target CNN was trained on {FRAME[0]}x{FRAME[1]} frames, got "
                f'{w_img}x{h_img}; use [perception] detector = "classical" or retrain it'
            )
        if self._last is not None and self._last[0] is image:
            out = self._last[1]
        elif roi is not None and roi[2] <= ROI_MAX_PX[0] and roi[3] <= ROI_MAX_PX[1]:
            out = self._around(det_input(image), roi)
        else:
            out = _forward(self._net, det_input(image))
            self._last = (image, out)
        found = decode_centre(out, roi, self.threshold)
        if found is None:
            return None
        (u, v), (bw, bh), confidence = found
        # the axis-aligned box of a length x width rectangle at any heading has sides between
        # min(length, width) and its diagonal: keep the net's size within that
        length, width = expected_size_px
        lo, hi = min(length, width), math.hypot(length, width)
        bw, bh = min(max(bw, lo), hi), min(max(bh, lo), hi)
        x0, y0 = max(0, math.floor(u - 0.5 * bw)), max(0, math.floor(v - 0.5 * bh))
        x1, y1 = min(w_img, math.ceil(u + 0.5 * bw)), min(h_img, math.ceil(v + 0.5 * bh))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None
        return TargetDetection(
            centre_px=(u, v), box=(x0, y0, x1 - x0, y1 - y0), confidence=confidence
        )

    def _around(self, small: Image, roi: Rect) -> NDArray[np.float32]:
        """The net's output on a ``ROI_CROP_IN`` window of its input ``small`` around ``roi``,
        as a whole-frame output whose cells outside the window never peak."""
        scale = FRAME[0] // DET_INPUT[0]  # frame px per input px
        cw, ch = ROI_CROP_IN
        # window corners on multiples of the net's coarsest stride: the window's features are
        # then the whole frame's (up to the context the window cuts off)
        cx = (roi[0] + 0.5 * roi[2]) / scale
        cy = (roi[1] + 0.5 * roi[3]) / scale
        x0 = min(max(0, round((cx - 0.5 * cw) / _ALIGN_IN) * _ALIGN_IN), DET_INPUT[0] - cw)
        y0 = min(max(0, round((cy - 0.5 * ch) / _ALIGN_IN) * _ALIGN_IN), DET_INPUT[1] - ch)
        part = _forward(self._crop_net, np.ascontiguousarray(small[y0 : y0 + ch, x0 : x0 + cw]))
        out = np.zeros((5, *DET_GRID), dtype=np.float32)
        out[0] = -30.0
        r0, c0 = y0 // _IN_PER_CELL, x0 // _IN_PER_CELL
        out[:, r0 : r0 + part.shape[1], c0 : c0 + part.shape[2]] = part
        return out


def make_detectors(cfg: Config, camera: CameraModel) -> tuple[LoadDetector, TargetTracker]:
    """The load detector and target tracker that ``[perception] detector`` asks for.

    With ``"cnn"``, a model that cannot be loaded is reported (a warning naming the file and
    the fix) and the classical detector takes its place.
    """
    p = cfg.perception
    segmenter: CnnCableSegmenter | None = None
    detector: CnnTargetDetector | None = None
    if p.detector == "cnn":
        model_dir = Path(p.cnn_model_dir) if p.cnn_model_dir else MODEL_DIR
        try:
            segmenter = CnnCableSegmenter(model_dir)
            detector = CnnTargetDetector(model_dir)
        except ModelLoadError as exc:
            segmenter = detector = None
            message = f"{exc}; using the classical detectors instead"
            warnings.warn(message, RuntimeWarning, stacklevel=2)
            log.warning("cnn_detectors_unavailable", error=message)
    loads = LoadDetector(camera, cfg.load.cable_length_m, p, segmenter=segmenter)
    tracker = TargetTracker(camera, cfg.target, p, detector=detector)
    return loads, tracker
