"""The learned detectors (issue 8): one small CNN that segments the cable and the load and finds
the target's box top, run with onnxruntime from the ONNX file shipped in ``models/``.

The net is trained on rendered frames by ``scripts/train_detectors.py`` (``models/training.json``
records how). It sees the frame shrunk to 320x240 with its brightness normalised (an
auto-exposure) and gives, from one shared encoder:

- background, cable, load and box-top logits per pixel of its input (``seg``, as
  :class:`SegLogits`), whose cable and load masks (where each is the most likely class)
  :class:`CnnCableSegmenter` (a :class:`~uavdrop.perception.detection.CableSegmenter`) gives
  at the net's 320x240, each pixel a 2x2 block of the frame (``block_px``); the load detector
  then fits the cable and finds the load on them;
- a CenterNet-style head (``det``) on an 80x60 grid (one cell is ``DET_STRIDE_PX`` frame
  pixels): a heat-map of the box-top centre, its sub-cell offset and the box's bounding size at
  the peak, which :class:`CnnTargetDetector` (a
  :class:`~uavdrop.perception.detection.TargetDetectorModel`) decodes. It seeds and re-checks
  the KCF tracker as the classical detector does; with a ROI it reports the strongest peak
  in and around it.

The heat-map finds the box; it does not place it well when the load hangs over it: its peak
follows the visible part of the top (in flight 8 cm off, median, with the load 40-60 px from
the box's centre, against 2 cm with the load clear). So the centre is then fitted to the
segmented top (:func:`fit_segmented_top`): the expected rectangle, placed where it covers the
most box top and the least background, blind to the cable and the load, as the classical
detector's fit is blind to what its colour rules call occluders.

Both wrap one :class:`CnnNet`, which runs the net once per frame: the load detector and the
tracker asking about the same frame share one forward pass (``make_detectors`` builds them so).

onnxruntime's CPU provider runs the net (checked against PyTorch by the training script's
export and by the tests) on the calling thread alone: the companion computer's other core is
the rest of the application's. It is about 1 ms faster than OpenCV's dnn was (per forward pass
of the held-out frames, paired in one process: 4.7 against 6.1 ms CPU on a loaded machine).
A missing or unreadable model file raises :class:`ModelLoadError`; :func:`make_detectors` then
warns and falls back to the classical detectors.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import onnxruntime as ort
import structlog
from numpy.typing import NDArray
from onnxruntime.capi import onnxruntime_pybind11_state as ort_state

from uavdrop.config import Config
from uavdrop.perception.detection import (
    CableSegmentation,
    HalfFrame,
    HsvFrame,
    Image,
    Rect,
    ScoreMap,
    TargetDetection,
    covering_blocks,
)
from uavdrop.perception.geometry import CameraModel
from uavdrop.perception.load_detector import ClassicalCableSegmenter, LoadDetector
from uavdrop.perception.target_detector import (
    MIN_CONFIDENCE_ROI,
    ClassicalTargetDetector,
    TargetTracker,
    fit_box_top,
)

log = structlog.get_logger(__name__)

MODEL_DIR = Path(__file__).with_name("models")
"""where the shipped ONNX file and its training record live"""
MODEL = "detectors.onnx"
RECORD = "training.json"
FRAME = (640, 480)
"""(width, height) of the camera frames the net was trained on [px]"""
NET_INPUT = (320, 240)
"""(width, height) the net sees [px]"""
SEG_CLASSES = 4
"""the segmentation's classes: background, cable, load, box top"""
INPUT = "image"
"""the net's input: the (1, 3, 240, 320) :func:`blob`"""
OUTPUTS = ("seg", "det")
"""the net's outputs: the (64, 60, 80) blocks of :class:`SegLogits`; (5, 60, 80) target head"""
SEG_BLOCK = 4
"""each cell of the net's ``seg`` output holds a block of this many net pixels a side"""
SEG_GRID = (NET_INPUT[1] // SEG_BLOCK, NET_INPUT[0] // SEG_BLOCK)
"""(rows, cols) of the net's ``seg`` output"""
DET_STRIDE_PX = 8
"""one target heat-map cell is this many frame pixels"""
DET_GRID = (FRAME[1] // DET_STRIDE_PX, FRAME[0] // DET_STRIDE_PX)
"""(rows, cols) of the target heat-map"""
DET_SIZE_SCALE_PX = 64.0
"""the net's size outputs are the box's bounding width and height over this [frame px]"""
NET_MEAN_DN = 100.0
"""mean brightness the net's input is scaled to [DN]"""
DET_THRESHOLD = 0.35
"""a heat-map peak at least this high is a detection [probability]"""
DET_THRESHOLD_ROI = 0.2
"""inside a tracked ROI a weaker peak still counts, as the classical detector's weaker fit
does there: the box is where KCF has it, but the load or the image's edge hides part of it
(a top half out of the image peaks at ~0.3) [probability]"""
_SAMPLE = (slice(None, None, 53), slice(None, None, 61))  # pixels compared to spot a new frame
_LOAD_GROW = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
"""the load's score grown by a net-input pixel (2 frame px) all round: the net leaves the
cable's last few pixels before the load as ground, a gap the load detector would not bridge;
the centroid of a load blob does not move"""


class ModelLoadError(RuntimeError):
    """A model file is missing, unreadable or not the network the code expects."""


def net_input(image: Image) -> Image:
    """The 320x240 BGR image the net sees (before its brightness normalisation)."""
    return cast(Image, cv2.resize(image, NET_INPUT, interpolation=cv2.INTER_AREA))


def blob(small: Image) -> NDArray[np.float32]:
    """The net's (1, 3, 240, 320) input from :func:`net_input`'s image: scaled so that its mean
    over all pixels and channels is ``NET_MEAN_DN``, over 255 (the net is thereby blind to the
    overall exposure gain)."""
    mean = float(np.mean(cv2.mean(small)[:3]))
    scale = NET_MEAN_DN / (255.0 * max(mean, 1.0))
    # what cv2.dnn.blobFromImage(small, scale) gives, bit for bit, in a third of its time;
    # onnxruntime reads this C-contiguous float32 array in place
    out = np.empty((1, 3, *small.shape[:2]), dtype=np.float32)
    np.multiply(small.transpose(2, 0, 1), np.float32(scale), out=out[0])
    return out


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


_ORT_ERRORS = (
    ort_state.Fail,
    ort_state.InvalidArgument,
    ort_state.InvalidGraph,
    ort_state.InvalidProtobuf,
    ort_state.NoModel,
    ort_state.NotImplemented,
    ort_state.RuntimeException,
)
"""what onnxruntime raises on a model it cannot read or run (its errors derive from Exception
only)"""


def load_net(path: Path) -> ort.InferenceSession:
    """An onnxruntime session of the model at ``path`` on the CPU, on the calling thread alone
    (one thread within and across operators), checked on a blank input; ModelLoadError when
    the file is missing, unreadable or its input and outputs are not those of the net
    (one (1, 3, 240, 320) input :data:`INPUT`, :data:`OUTPUTS`)."""
    if not path.is_file():
        raise ModelLoadError(
            f"CNN model {path} does not exist; reinstall uavdrop (the model ships in the "
            "package), train it with scripts/train_detectors.py, or set [perception] "
            'detector = "classical"'
        )
    w, h = NET_INPUT
    expected = [(1, SEG_CLASSES * SEG_BLOCK**2, *SEG_GRID), (1, 5, *DET_GRID)]
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    try:
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        names = [i.name for i in session.get_inputs()]
        if names != [INPUT]:
            raise ModelLoadError(
                f"CNN model {path} takes inputs {names}, expected [{INPUT!r}]: it is not the "
                "network this version of uavdrop expects; retrain it"
            )
        blank = np.zeros((1, 3, h, w), dtype=np.float32)
        shapes = [np.shape(o) for o in session.run(list(OUTPUTS), {INPUT: blank})]
    except _ORT_ERRORS as exc:
        raise ModelLoadError(
            f"CNN model {path} cannot be read by onnxruntime ({str(exc).strip()[:200]}); "
            "the file is corrupt or not the ONNX model of this version of uavdrop: retrain "
            'with scripts/train_detectors.py or set [perception] detector = "classical"'
        ) from exc
    if shapes != expected:
        raise ModelLoadError(
            f"CNN model {path} gives outputs {OUTPUTS} of shapes {shapes}, expected {expected}: "
            "it is not the network this version of uavdrop expects; retrain it"
        )
    return session


@dataclass(frozen=True)
class SegLogits:
    """The class logits (background, cable, load, box top) of the net's 320x240 input pixels,
    as the net gives them: (64, 60, 80) ``blocks``, channel ``16 c + 4 i + j`` holding class
    c of net pixel (row 4 r + i, column 4 q + j) at (r, q) (b = ``SEG_BLOCK`` = 4).

    That is the (4, 240, 320) image before its depth-to-space (pixel shuffle). The net leaves
    it undone: onnxruntime took 1.1 ms of a 4.4 ms forward pass for it (the net of 2x2 blocks
    before this one); the class masks are computed on the blocks and :meth:`window` shuffles
    the few pixels a fit needs.
    """

    blocks: NDArray[np.float32]
    """(SEG_CLASSES * SEG_BLOCK**2, 60, 80) logits, laid out as the class doc says"""

    @classmethod
    def from_logits(cls, logits: NDArray[np.float32]) -> SegLogits:
        """The blocks of a (4, 240, 320) logit image (space-to-depth)."""
        rows, cols = SEG_GRID
        b = SEG_BLOCK
        shaped = logits.reshape(SEG_CLASSES, rows, b, cols, b).transpose(0, 2, 4, 1, 3)
        return cls(np.ascontiguousarray(shaped.reshape(SEG_CLASSES * b * b, rows, cols)))

    def window(self, x0: int, y0: int, x1: int, y1: int) -> NDArray[np.float32]:
        """(4, y1 - y0, x1 - x0) logits of net pixels x0 <= x < x1, y0 <= y < y1 (within
        the net's input)."""
        b = SEG_BLOCK
        q0, r0, q1, r1 = covering_blocks((x0, y0, x1, y1), b)
        cells = self.blocks[:, r0:r1, q0:q1].reshape(SEG_CLASSES, b, b, r1 - r0, q1 - q0)
        image = cells.transpose(0, 3, 1, 4, 2).reshape(SEG_CLASSES, b * (r1 - r0), b * (q1 - q0))
        return image[:, y0 - b * r0 : y1 - b * r0, x0 - b * q0 : x1 - b * q0]

    def class_masks(self) -> tuple[ScoreMap, ScoreMap]:
        """(240, 320) cable and load masks: 255 where the class is the most likely, else 0.

        A class's probability against the strongest of the others reaches one half exactly
        where it is the most likely class; the training's class weights leave a thin cable
        the most likely class at softmax probabilities below one half. The load detector only
        asks whether a score reaches ``SCORE_THRESHOLD`` (one half): these masks answer it
        without the probabilities."""
        rows, cols = SEG_GRID
        b = SEG_BLOCK
        # each class's b*b sub-pixel planes stacked: one 2-D image per class for OpenCV
        background, cable, load, top = self.blocks.reshape(SEG_CLASSES, b * b * rows, cols)
        ground = cv2.max(background, top)
        masks = (
            cast(ScoreMap, cv2.compare(cable, cv2.max(ground, load), cv2.CMP_GE)),
            cast(ScoreMap, cv2.compare(load, cv2.max(ground, cable), cv2.CMP_GE)),
        )
        return _unblock(masks[0]), _unblock(masks[1])


def _unblock(mask: ScoreMap) -> ScoreMap:
    """A (16 * 60, 80) mask of :meth:`SegLogits.class_masks`'s sub-pixel planes as the
    (240, 320) image: OpenCV's merge interleaves the columns (6x faster than numpy's
    transposed copy), numpy stacks the rows."""
    rows, cols = SEG_GRID
    b = SEG_BLOCK
    planes = mask.reshape(b, b, rows, cols)
    lines = [cv2.merge(list(planes[i])).reshape(rows, b * cols) for i in range(b)]
    return cast(ScoreMap, np.stack(lines, axis=1).reshape(b * rows, b * cols))


@dataclass(frozen=True)
class NetOutputs:
    """The net's outputs for one frame, and what it saw."""

    net_input: Image
    """(240, 320, 3) the frame shrunk to the net's input (:func:`net_input`), before its
    brightness normalisation: the tracker's KCF tracks on it"""
    seg: SegLogits
    """the class logits: background, cable, load, box top"""
    det: NDArray[np.float32]
    """(5, 60, 80) target head: heat logit, offset logits (x, y), size / ``DET_SIZE_SCALE_PX``"""


class CnnNet:
    """The shipped net, run once per frame (see the module doc)."""

    def __init__(self, model_dir: Path = MODEL_DIR) -> None:
        self._session = load_net(model_dir / MODEL)
        self._outputs = list(OUTPUTS)
        self._last: tuple[Image, Image, NetOutputs] | None = None

    def half_frame(self, image: Image) -> Image:
        """The 320x240 :func:`net_input` of a 640x480 BGR frame, as :meth:`run` made it (the
        tracker's KCF tracks on it)."""
        return self.run(image).net_input

    def run(self, image: Image) -> NetOutputs:
        """The outputs for a 640x480 BGR frame; those of the last call when it is the same
        frame (the same array with the same content)."""
        h_img, w_img = image.shape[:2]
        if (w_img, h_img) != FRAME:
            raise ValueError(
                f"the CNN was trained on {FRAME[0]}x{FRAME[1]} frames, got {w_img}x{h_img}; "
                'use [perception] detector = "classical" or retrain it'
            )
        last = self._last
        if last is not None and last[0] is image and np.array_equal(last[1], image[_SAMPLE]):
            return last[2]
        small = net_input(image)
        seg, det = (o[0] for o in self._session.run(self._outputs, {INPUT: blob(small)}))
        out = NetOutputs(net_input=small, seg=SegLogits(seg), det=det)
        self._last = (image, image[_SAMPLE].copy(), out)
        return out


class CnnCableSegmenter:
    """Cable and load masks from the net; see the module doc."""

    def __init__(self, net: CnnNet | None = None) -> None:
        """``net`` defaults to the shipped one."""
        self.net = net or CnnNet()

    def segment(self, image: Image) -> CableSegmentation:
        """Cable and load masks (0 or 255) of a 640x480 BGR frame at the net's 320x240, each
        pixel a 2x2 block of the frame's."""
        cable, load = self.net.run(image).seg.class_masks()
        load = cast(ScoreMap, cv2.dilate(load, _LOAD_GROW))
        return CableSegmentation(cable=cable, load=load, block_px=FRAME[0] // NET_INPUT[0])


class CnnTargetDetector:
    """The box top from the net's CenterNet-style head; see the module doc."""

    def __init__(
        self,
        net: CnnNet | None = None,
        threshold: float = DET_THRESHOLD,
        roi_threshold: float = DET_THRESHOLD_ROI,
    ) -> None:
        """``net`` defaults to the shipped one; ``threshold`` is the heat-map's detection
        threshold on the whole frame, ``roi_threshold`` inside a tracked ROI."""
        self.net = net or CnnNet()
        self.threshold = threshold
        self.roi_threshold = roi_threshold

    def detect(
        self, image: Image, expected_size_px: tuple[float, float], roi: Rect | None = None
    ) -> TargetDetection | None:
        """The strongest box-top centre in ``image`` (near ``roi`` when given), or None.

        A ``roi`` (the tracker's box) is searched with a margin of 3/4 of the box top's
        diagonal + 4 px all round, as the classical detector's rectangle fit does: KCF's box
        lags a fast-moving target by more than half its size, and the re-check must still find
        the box to re-seed it; there a peak of ``roi_threshold`` suffices. The box's size is
        the net's, kept between what ``expected_size_px`` (the box top's length and width in
        pixels) allows at any heading.
        """
        length, width = expected_size_px
        if roi is not None:
            pad = math.ceil(0.75 * math.hypot(length, width)) + 4
            roi = (roi[0] - pad, roi[1] - pad, roi[2] + 2 * pad, roi[3] + 2 * pad)
        out = self.net.run(image)
        found = decode_centre(out.det, roi, self.threshold if roi is None else self.roi_threshold)
        if found is None:
            return None
        (u, v), (bw, bh), confidence = found
        fitted = fit_segmented_top(out.seg, (u, v), length, width)
        if fitted is not None:
            return dataclasses.replace(fitted, confidence=confidence)
        # the axis-aligned box of a length x width rectangle at any heading has sides between
        # min(length, width) and its diagonal: keep the net's size within that
        lo, hi = min(length, width), math.hypot(length, width)
        bw, bh = min(max(bw, lo), hi), min(max(bh, lo), hi)
        w_img, h_img = FRAME
        x0, y0 = max(0, math.floor(u - 0.5 * bw)), max(0, math.floor(v - 0.5 * bh))
        x1, y1 = min(w_img, math.ceil(u + 0.5 * bw)), min(h_img, math.ceil(v + 0.5 * bh))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None
        return TargetDetection(
            centre_px=(u, v), box=(x0, y0, x1 - x0, y1 - y0), confidence=confidence
        )


def fit_segmented_top(
    seg: SegLogits, guess_px: tuple[float, float], length: float, width: float
) -> TargetDetection | None:
    """The box top of ``length`` x ``width`` [frame px] near ``guess_px`` (frame px), fitted
    by :func:`~uavdrop.perception.target_detector.fit_box_top` to the net's class logits
    ``seg``: the score is P(box top) - P(background). Cable and load pixels
    score about 0 (neither), so the fit is blind to what hides the top, as the classical fit
    is; the heat-map's centre is not (it follows the visible part). None when the window
    shows too little of the top for a fit.

    The fit runs on the net's grid (the rectangle halved), not on the score enlarged to the
    frame: a quarter of the pixels, and the enlarged score held no more detail (on the held-out
    frames the median centre error went from 2.45 to 2.46 px, 0.45 ms less per frame)."""
    s = FRAME[0] // NET_INPUT[0]
    reach = 1.25 * math.hypot(length, width) + 4.0  # the rectangle and the fit's margin
    u, v = guess_px
    nx0, ny0 = math.floor((u - reach) / s), math.floor((v - reach) / s)
    nx1, ny1 = math.ceil((u + reach) / s) + 1, math.ceil((v + reach) / s) + 1
    w_net, h_net = NET_INPUT
    cx0, cy0, cx1, cy1 = max(0, nx0), max(0, ny0), min(w_net, nx1), min(h_net, ny1)
    if cx1 - cx0 < 2 or cy1 - cy0 < 2:
        return None
    logits = seg.window(cx0, cy0, cx1, cy1)
    e = np.exp(logits - logits.max(axis=0))
    p_bg, p_top = e[0], e[3]
    score_net = ((p_top - p_bg) / e.sum(axis=0)).astype(np.float32)
    found = fit_box_top(
        score_net,
        (nx0, ny0, nx1, ny1),
        length / s,
        width / s,
        min_confidence=MIN_CONFIDENCE_ROI,
        image_wh=NET_INPUT,
    )
    if found is None:
        return None
    x, y, w, h = found.box
    return TargetDetection(
        centre_px=(s * found.centre_px[0] + 0.5 * (s - 1), s * found.centre_px[1] + 0.5 * (s - 1)),
        box=(s * x, s * y, s * w, s * h),
        confidence=found.confidence,
    )


def make_detectors(cfg: Config, camera: CameraModel) -> tuple[LoadDetector, TargetTracker]:
    """The load detector and target tracker that ``[perception] detector`` asks for.

    With ``"cnn"`` both share one :class:`CnnNet`, and KCF tracks on the net's half-resolution
    input (:meth:`CnnNet.half_frame`); with the classical detectors KCF tracks on a
    :class:`HalfFrame` that the target detector's whole-frame search shares (the same image:
    ``cv2.INTER_AREA``, a quarter of KCF's cost on the full frame), and the cable segmenter and
    the box-top fit share one :class:`HsvFrame`, and the load detector follows the load (a
    window around the last frame's first, ``track``); a model that cannot be loaded is reported (a
    warning naming the file and the fix) and the classical detectors take its place.
    """
    p = cfg.perception
    segmenter: CnnCableSegmenter | None = None
    detector: CnnTargetDetector | None = None
    half_frame: Callable[[Image], Image] | None = None
    if p.detector == "cnn":
        model_dir = Path(p.cnn_model_dir) if p.cnn_model_dir else MODEL_DIR
        try:
            net = CnnNet(model_dir)
        except ModelLoadError as exc:
            message = f"{exc}; using the classical detectors instead"
            warnings.warn(message, RuntimeWarning, stacklevel=2)
            log.warning("cnn_detectors_unavailable", error=message)
        else:
            segmenter, detector = CnnCableSegmenter(net), CnnTargetDetector(net)
            half_frame = net.half_frame
    if segmenter is None or detector is None:  # classical: each frame halved once, and its HSV
        half, hsv = HalfFrame(), HsvFrame()
        segmenter_ = ClassicalCableSegmenter(p, hsv)
        loads = LoadDetector(camera, cfg.load.cable_length_m, p, segmenter=segmenter_, track=True)
        classical = ClassicalTargetDetector(p, half_frame=half, hsv_frame=hsv)
        tracker = TargetTracker(camera, cfg.target, p, detector=classical, half_frame=half)
        return loads, tracker
    loads = LoadDetector(camera, cfg.load.cable_length_m, p, segmenter=segmenter)
    tracker = TargetTracker(camera, cfg.target, p, detector=detector, half_frame=half_frame)
    return loads, tracker
