"""The target's box in the image (Section V-A): a detector seeds KCF, which tracks between checks.

Pipeline (:class:`TargetTracker`), one call per frame with the vehicle pose at capture time:

1. no track: the detector model searches the whole frame; a detection seeds OpenCV's KCF tracker;
2. otherwise KCF updates the track. The detector re-checks the whole frame every
   ``redetect_every_frames`` frames, and at once when KCF reports a failure or its box leaves the
   image. A re-detection that disagrees with the track by more than ``drift_px`` counts as drift;
   every re-detection re-seeds KCF (it resets the accumulated error, as in the paper);
3. with ``roi_check`` the detector also looks inside the tracked ROI on every frame (cheap for
   the classical model, ~0.3 ms): KCF alone drifts onto the load, which hangs over the box and
   moves with the camera, not with the target. A ROI detection is the frame's measurement; when
   it disagrees with KCF by more than ``drift_px`` it re-seeds KCF. When the detector finds no
   box inside the ROI (the load hides it, or it has left the view), the frame has no
   measurement: KCF carries the ROI to the next frame, but its box is not reported. In the
   50-run campaign such KCF-only positions were 12-17 cm off (median; p90 0.3-0.9 m), against
   about 1 cm for detections, and once, with the box gone out of the view, KCF held on to the
   ground for a dozen frames and put the target 1.5 m off. Without ``roi_check`` KCF's box is
   the measurement between checks, as in the paper.

The box-top centre pixel (u_T, v_T) meets the plane z = h (``ground_point_from_pixel``) in p_T_I.

KCF tracks the frame itself, or, given a source of the frame at half resolution (the CNN's
input, already made for the net; with the classical detectors a ``HalfFrame`` that their
whole-frame search, which works at half resolution, shares), that image: its cost is mostly its
patch (twice the box, in double-precision colour-name features and FFTs), which halving shrinks
fourfold (on the held-out frames 1.8 -> 1.05 ms per update). KCF only carries the ROI between
detections.

The classical model (:class:`ClassicalTargetDetector`) finds the box top by its colour in HSV,
then fits a rectangle of the expected size (from the pose, the camera and ``[target]``) to the
visible top, counting load- and cable-coloured pixels and the outside of the image as unknown,
not as background: the load bites into the box, and the fit must not follow the bite.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from uavdrop.config import PerceptionConfig, TargetConfig
from uavdrop.perception.detection import (
    Image,
    NotFound,
    PerFrame,
    Pixel,
    Rect,
    TargetDetection,
    TargetDetectorModel,
    covering_blocks,
    half_resolution,
    to_hsv,
)
from uavdrop.perception.geometry import CameraModel, NoIntersection

Vec = NDArray[np.float64]

MIN_VISIBLE = 0.2
"""a candidate shows at least this fraction of the expected box-top area [-]"""
MAX_AREA = 2.5
"""a candidate blob is at most this multiple of the expected box-top area (sides included) [-]"""
MIN_CONFIDENCE = 0.3
"""weaker rectangle fits are no detection in a whole-frame search [-]"""
MIN_CONFIDENCE_ROI = 0.15
"""inside a tracked ROI a weaker fit still counts: the box is there, the load hides most of it"""
_CLOSE = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
_SCORES = np.array([-1.0, 0.0, 1.0, 1.0], dtype=np.float32)
"""the box-top fit's score of a pixel by its code: 0 background, 1 occluder, 3 box top"""


def percentile_of_counts(counts: ArrayLike, q: float) -> float:
    """``np.percentile(values, q)`` (its linear interpolation, bit for bit) of the whole values
    0 .. len(counts) - 1 that occur ``counts`` times (a histogram, at least one value)."""
    cumulative = np.cumsum(np.asarray(counts).astype(np.int64))
    n = int(cumulative[-1])
    virtual = (n - 1) * (q / 100.0)
    below = math.floor(virtual)
    gamma = virtual - below
    a = int(np.searchsorted(cumulative, below, side="right"))
    b = int(np.searchsorted(cumulative, min(below + 1, n - 1), side="right"))
    diff = b - a
    return b - diff * (1.0 - gamma) if gamma >= 0.5 else a + diff * gamma


class ClassicalTargetDetector:
    """Box-top colour in HSV, contours, and an occlusion-aware rectangle fit (see the module doc).

    Blue pixels (``target_hsv_min`` .. ``target_hsv_max``) are the box, top and sides; the top is
    the part at least ``target_top_value_ratio`` as bright as the brightest decile (the sides are
    the same hue, shaded darker). Occluders: load-coloured pixels and dark (cable) pixels.
    """

    def __init__(
        self,
        cfg: PerceptionConfig,
        half_frame: Callable[[Image], Image] | None = None,
        hsv_frame: PerFrame | None = None,
    ) -> None:
        """``half_frame`` gives the frame at half resolution for the whole-frame search (a
        :class:`~uavdrop.perception.detection.HalfFrame` shared with KCF makes it once per
        frame); None: the search halves the frame itself, the same way. ``hsv_frame`` gives
        the whole frame's HSV when the cable segmenter made it (an
        :class:`~uavdrop.perception.detection.HsvFrame` shared with it), the fit's window of it;
        otherwise the fit converts its window itself."""
        self.cfg = cfg
        self.half_frame = half_frame
        self.hsv_frame = hsv_frame
        self._lo = np.array(cfg.target_hsv_min, dtype=np.uint8)
        self._hi = np.array(cfg.target_hsv_max, dtype=np.uint8)
        self._load_lo = np.array(cfg.load_hsv_min, dtype=np.uint8)
        self._load_hi = np.array(cfg.load_hsv_max, dtype=np.uint8)

    def detect(
        self, image: Image, expected_size_px: tuple[float, float], roi: Rect | None = None
    ) -> TargetDetection | None:
        """The best box top in ``image`` (or only within ``roi``), or None."""
        h_img, w_img = image.shape[:2]
        length, width = expected_size_px
        area = length * width
        if roi is None:
            # candidates on a half-size image: the box is tens of pixels, a quarter of the work
            small = half_resolution(image) if self.half_frame is None else self.half_frame(image)
            blobs = self._blobs(small, 0.25 * area, scale=2.0)
        else:
            x, y, w, h = _clip(roi, w_img, h_img)
            if w <= 0 or h <= 0:
                return None
            blobs = [(x, y, w, h)]
        best: TargetDetection | None = None
        min_confidence = MIN_CONFIDENCE if roi is None else MIN_CONFIDENCE_ROI
        for rect in blobs:
            found = self._fit(image, rect, length, width, min_confidence)
            if found is not None and (best is None or found.confidence > best.confidence):
                best = found
        return best

    def _blobs(self, image: Image, area: float, scale: float) -> list[Rect]:
        """Bounding boxes (in full-image pixels) of plausibly sized box-coloured blobs."""
        mask = cv2.inRange(cv2.cvtColor(image, cv2.COLOR_BGR2HSV), self._lo, self._hi)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _CLOSE)  # heal the cable across the top
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        rects: list[Rect] = []
        for c in contours:
            a = cv2.contourArea(c)
            if MIN_VISIBLE * area <= a <= MAX_AREA * area:
                x, y, w, h = cv2.boundingRect(c)
                rects.append(
                    (round(x * scale), round(y * scale), round(w * scale), round(h * scale))
                )
        return rects

    def _fit(
        self, image: Image, rect: Rect, length: float, width: float, min_confidence: float
    ) -> TargetDetection | None:
        """Fit the expected rectangle to the box top near ``rect``."""
        h_img, w_img = image.shape[:2]
        pad = math.ceil(0.75 * math.hypot(length, width)) + 4
        x0, y0 = rect[0] - pad, rect[1] - pad
        x1, y1 = rect[0] + rect[2] + pad, rect[1] + rect[3] + pad
        cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(w_img, x1), min(h_img, y1)
        if cx1 - cx0 < 4 or cy1 - cy0 < 4:
            return None
        frame_hsv = None if self.hsv_frame is None else self.hsv_frame.cached(image)
        # HSV is per pixel: the window of the frame's is the window's
        crop = (slice(cy0, cy1), slice(cx0, cx1))
        hsv = to_hsv(image[crop]) if frame_hsv is None else frame_hsv[crop]
        blue = cv2.inRange(hsv, self._lo, self._hi)
        value = cv2.extractChannel(hsv, 2)
        n_blue = cv2.countNonZero(blue)
        if n_blue < min_confidence * length * width:
            return None
        counts = cv2.calcHist([value], [0], blue, [256], [0, 256]).ravel()
        v_ref = percentile_of_counts(counts, 90.0)
        # value >= ratio * v_ref, for whole values: value > ceil(ratio * v_ref) - 1
        at_least = math.ceil(self.cfg.target_top_value_ratio * v_ref) - 1
        bright = cv2.threshold(value, at_least, 255, cv2.THRESH_BINARY)[1]
        top = cast(NDArray[np.uint8], cv2.bitwise_and(blue, bright))
        n_top = cv2.countNonZero(top)
        if n_top < min_confidence * length * width:
            return None
        dark = cv2.threshold(value, self.cfg.cable_max_value_dn, 255, cv2.THRESH_BINARY_INV)[1]
        occluder = cast(
            NDArray[np.uint8], cv2.bitwise_or(cv2.inRange(hsv, self._load_lo, self._load_hi), dark)
        )
        # +1 box top, 0 unknown (occluded), -1 anything else: codes 3 / 1 / 0 in _SCORES
        score = _SCORES[(top >> 6) | (occluder >> 7)]
        return fit_box_top(
            score,
            (x0, y0, x1, y1),
            length,
            width,
            min_confidence=min_confidence,
            image_wh=(w_img, h_img),
        )


def fit_box_top(
    score: NDArray[np.float32],
    window_px: tuple[int, int, int, int],
    length: float,
    width: float,
    *,
    min_confidence: float,
    image_wh: tuple[int, int],
) -> TargetDetection | None:
    """The ``length`` x ``width`` [px] rectangle, at any heading, that best covers the box top
    in the image window ``window_px`` = (x0, y0, x1, y1), which may reach beyond the image.
    ``score`` covers the window's part inside the image: positive on the box top, about 0 where
    the top may be hidden (occluders) and negative elsewhere; beyond the image counts 0 too.
    The confidence is the score covered per pixel of the rectangle; None below
    ``min_confidence`` or when the window shows no box top."""
    w_img, h_img = image_wh
    x0, y0, x1, y1 = window_px
    score = cast(
        NDArray[np.float32],
        cv2.copyMakeBorder(
            score,
            max(0, -y0),
            max(0, y1 - h_img),
            max(0, -x0),
            max(0, x1 - w_img),
            cv2.BORDER_CONSTANT,
            value=0.0,
        ),
    )
    top = score > 0.0
    if np.count_nonzero(top) < 3:
        return None
    angle = float(cv2.minAreaRect(_row_ends(top))[2])
    best: tuple[float, float, float, float] | None = None
    for theta in (angle, angle + 90.0):
        fit = _best_rectangle(score, theta, length, width)
        if best is None or fit[0] > best[0]:
            best = (*fit, theta)
    assert best is not None
    value_best, cu, cv, theta = best
    confidence = max(0.0, min(1.0, value_best / (length * width)))
    if confidence < min_confidence:
        return None
    centre = (cu + x0, cv + y0)
    corners = cv2.boxPoints((centre, (length, width), theta))
    bx0 = max(0, math.floor(float(corners[:, 0].min())))
    by0 = max(0, math.floor(float(corners[:, 1].min())))
    bx1 = min(w_img, math.ceil(float(corners[:, 0].max())) + 1)
    by1 = min(h_img, math.ceil(float(corners[:, 1].max())) + 1)
    if bx1 <= bx0 or by1 <= by0:
        return None
    return TargetDetection(
        centre_px=centre, box=(bx0, by0, bx1 - bx0, by1 - by0), confidence=confidence
    )


def _row_ends(mask: NDArray[np.bool_]) -> NDArray[np.float32]:
    """(x, y) of the first and the last set pixel of each row of ``mask`` that has one: they
    span the same convex hull as all its set pixels (so the same minimum-area rectangle), with
    a few hundred points instead of thousands."""
    rows = np.flatnonzero(mask.any(axis=1))
    hit = mask[rows]
    first = np.argmax(hit, axis=1)
    last = mask.shape[1] - 1 - np.argmax(hit[:, ::-1], axis=1)
    ys = np.concatenate([rows, rows])
    return np.column_stack([np.concatenate([first, last]), ys]).astype(np.float32)


def _best_rectangle(
    score: NDArray[np.float32], theta_deg: float, length: float, width: float
) -> tuple[float, float, float]:
    """Sum of ``score`` in the best placed ``length`` x ``width`` rectangle turned by ``theta``,
    and its centre in ``score``'s pixels (sub-pixel by parabolic peak interpolation)."""
    h, w = score.shape
    centre = (0.5 * (w - 1), 0.5 * (h - 1))
    A = cv2.getRotationMatrix2D(centre, theta_deg, 1.0)  # image -> frame aligned with the rect
    rotated = cv2.warpAffine(
        score, A, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
    )
    kw, kh = max(1, round(length)), max(1, round(width))
    summed = cast(
        NDArray[np.float32], cv2.boxFilter(rotated, cv2.CV_32F, (kw, kh), normalize=False)
    )
    # the box filter centres an even kernel half a pixel off: shift back to the true centre
    off_x = 0.5 if kw % 2 == 0 else 0.0
    off_y = 0.5 if kh % 2 == 0 else 0.0
    peak_flat = int(np.argmax(summed))
    py, px = divmod(peak_flat, w)
    value = float(summed[py, px])
    du = _parabola(summed, py, px, axis=1)
    dv = _parabola(summed, py, px, axis=0)
    u_rot, v_rot = px + du - off_x, py + dv - off_y
    inverse = cv2.invertAffineTransform(A)
    u = inverse[0, 0] * u_rot + inverse[0, 1] * v_rot + inverse[0, 2]
    v = inverse[1, 0] * u_rot + inverse[1, 1] * v_rot + inverse[1, 2]
    return value, float(u), float(v)


def _parabola(a: NDArray[np.float32], y: int, x: int, *, axis: int) -> float:
    """Sub-pixel offset of a peak of ``a`` at (y, x) along ``axis``; 0 at an edge or a plateau.

    On a plateau (the rectangle slides freely where the box is hidden on both sides) the offset
    is the plateau's middle.
    """
    line = a[y, :] if axis == 1 else a[:, x]
    i = x if axis == 1 else y
    peak = line[i]
    lo, hi = i, i
    while lo > 0 and line[lo - 1] >= peak:
        lo -= 1
    while hi < len(line) - 1 and line[hi + 1] >= peak:
        hi += 1
    if hi > lo:
        return 0.5 * (lo + hi) - i
    if i == 0 or i == len(line) - 1:
        return 0.0
    left, right = float(line[i - 1]), float(line[i + 1])
    denom = left - 2.0 * float(peak) + right
    return 0.0 if denom >= 0.0 else 0.5 * (left - right) / denom


def _clip(rect: Rect, w: int, h: int) -> Rect:
    x0, y0 = max(0, rect[0]), max(0, rect[1])
    x1, y1 = min(w, rect[0] + rect[2]), min(h, rect[1] + rect[3])
    return (x0, y0, x1 - x0, y1 - y0)


@dataclass(frozen=True)
class TargetObservation:
    """The target in one frame."""

    centre_px: Pixel
    """box-top centre (u_T, v_T) [px]"""
    p_T_I: Vec
    """box-top centre in I on the plane z = h [m]"""
    box: Rect
    """tracked ROI [px]"""
    confidence: float
    """in [0, 1]: the detection's, or the last detection's decayed while only KCF tracks"""
    source: Literal["detector", "tracker"]
    """whether the centre came from a detection in this frame or from KCF"""


@dataclass
class TrackerStats:
    """Counters since start."""

    frames: int = 0
    detections: int = 0
    """frames whose measurement came from the detector"""
    redetections: int = 0
    """whole-frame detector runs while a track existed (scheduled, failure, drift, left image)"""
    reseeds: int = 0
    """times KCF was (re-)initialised"""
    drifts: int = 0
    """detections that disagreed with KCF by more than ``drift_px``"""
    failures: int = 0
    """KCF failures and boxes that left the image"""
    lost: int = 0
    """frames with no target"""


class TargetTracker:
    """The detector + KCF pipeline of Section V-A; see the module doc."""

    def __init__(
        self,
        camera: CameraModel,
        target: TargetConfig,
        cfg: PerceptionConfig,
        detector: TargetDetectorModel | None = None,
        half_frame: Callable[[Image], Image] | None = None,
    ) -> None:
        """``detector`` defaults to :class:`ClassicalTargetDetector` with ``cfg``'s thresholds;
        ``half_frame`` gives a frame at half its resolution (each pixel a 2x2 block): KCF then
        tracks on it (see the module doc); None: on the frame."""
        self.camera = camera
        self.target = target
        self.cfg = cfg
        self.detector: TargetDetectorModel = detector or ClassicalTargetDetector(cfg)
        self.stats = TrackerStats()
        self._kcf: cv2.Tracker | None = None
        self.half_frame = half_frame
        """what KCF tracks on: the frame at half resolution, or None for the frame itself"""
        self._kcf_block = 1 if half_frame is None else 2  # frame pixels a side per KCF pixel
        self._since_check = 0
        self._confidence = 0.0
        self._offset = (0.0, 0.0)
        self._focal_px = 0.5 * float(camera.K[0, 0] + camera.K[1, 1])

    def reset(self) -> None:
        """Forget the track; the next frame is searched whole."""
        self._kcf = None

    def update(
        self, image: Image, p_I: ArrayLike, R_I_B: ArrayLike
    ) -> TargetObservation | NotFound:
        """The target in ``image``, taken with the vehicle at ``p_I`` [m] and ``R_I_B``."""
        cam = self.camera
        if image.shape[:2] != (cam.height_px, cam.width_px):
            raise ValueError(
                f"image is {image.shape[1]}x{image.shape[0]} px but [camera] says "
                f"{cam.width_px}x{cam.height_px}; set width_px/height_px to the camera's"
            )
        self.stats.frames += 1
        size = self._expected_size_px(p_I, R_I_B)
        if isinstance(size, NotFound):
            self._kcf = None
            return self._lost(size)
        result = self._measure(image, size)
        if isinstance(result, NotFound):
            return self._lost(result)
        centre, box, source = result
        p_T_I = cam.ground_point_from_pixel(centre, p_I, R_I_B, self.target.height_m)
        if isinstance(p_T_I, NoIntersection):
            return self._lost(NotFound(f"target pixel gives no ground point: {p_T_I.reason}"))
        if source == "detector":
            self.stats.detections += 1
        return TargetObservation(
            centre_px=centre, p_T_I=p_T_I, box=box, confidence=self._confidence, source=source
        )

    def _measure(
        self, image: Image, size: tuple[float, float]
    ) -> tuple[Pixel, Rect, Literal["detector", "tracker"]] | NotFound:
        if self._kcf is None:
            return self._search(image, size, reason="no track")
        self._since_check += 1
        tracked = self._kcf_update(image)
        if tracked is None:
            self.stats.failures += 1
            self.stats.redetections += 1
            return self._search(image, size, reason="the tracker lost the target")
        if self._since_check >= self.cfg.redetect_every_frames:
            self.stats.redetections += 1
            det = self.detector.detect(image, size)
            if det is not None:
                return self._accept(image, det, tracked)
            self._since_check = 0  # the box is hidden; check again after another period
        self._confidence *= 0.5 ** (1.0 / (2.0 * self.cfg.redetect_every_frames))
        if self.cfg.roi_check:
            det = self.detector.detect(image, size, tracked)
            if det is not None:
                return self._accept(image, det, tracked)
            return NotFound(
                "the detector finds no box inside the tracker's (hidden or gone): the tracker "
                "keeps the ROI, no measurement"
            )
        return self._tracked_centre(tracked), tracked, "tracker"

    def _search(
        self, image: Image, size: tuple[float, float], reason: str
    ) -> tuple[Pixel, Rect, Literal["detector", "tracker"]] | NotFound:
        self._kcf = None
        det = self.detector.detect(image, size)
        if det is None:
            return NotFound(f"{reason}, and the detector finds no target in the frame")
        self._seed(image, det)
        return det.centre_px, det.box, "detector"

    def _accept(
        self, image: Image, det: TargetDetection, tracked: Rect
    ) -> tuple[Pixel, Rect, Literal["detector", "tracker"]]:
        """A detection while tracking: re-seed KCF when it disagrees (drift) or is due."""
        kcf_centre = self._tracked_centre(tracked)
        drift = math.dist(kcf_centre, det.centre_px) > self.cfg.drift_px
        if drift:
            self.stats.drifts += 1
        if drift or self._since_check >= self.cfg.redetect_every_frames:
            self._seed(image, det)
        else:
            self._confidence = det.confidence
        return det.centre_px, det.box, "detector"

    def _seed(self, image: Image, det: TargetDetection) -> None:
        self._kcf = _create_kcf(self.cfg.kcf_max_patch_px)
        box = _to_blocks(det.box, self._kcf_block)
        self._kcf.init(self._kcf_image(image), box)
        # the box is clipped to the image and whole pixels: keep where the centre sits in it
        box_u, box_v = _centre(_from_blocks(box, self._kcf_block))
        self._offset = (det.centre_px[0] - box_u, det.centre_px[1] - box_v)
        self.stats.reseeds += 1
        self._since_check = 0
        self._confidence = det.confidence

    def _tracked_centre(self, tracked: Rect) -> Pixel:
        u, v = _centre(tracked)
        return (u + self._offset[0], v + self._offset[1])

    def _kcf_update(self, image: Image) -> Rect | None:
        """KCF's box, or None when it fails or its centre leaves the image."""
        assert self._kcf is not None
        try:
            ok, box = self._kcf.update(self._kcf_image(image))
        except cv2.error:  # OpenCV's KCF can raise on degenerate patches after losing a target
            ok = False
        if not ok:
            return None
        rect = _from_blocks(cast(Rect, tuple(int(b) for b in box)), self._kcf_block)
        u, v = _centre(rect)
        if not (0.0 <= u < self.camera.width_px and 0.0 <= v < self.camera.height_px):
            return None
        return rect

    def _kcf_image(self, image: Image) -> Image:
        """The image KCF tracks on (see ``half_frame``)."""
        return image if self.half_frame is None else self.half_frame(image)

    def _expected_size_px(self, p_I: ArrayLike, R_I_B: ArrayLike) -> tuple[float, float] | NotFound:
        """The box top's (length, width) in pixels as seen along the optical axis."""
        c_I, R_I_C = self.camera.camera_pose_I(p_I, R_I_B)
        height = float(c_I[2]) - self.target.height_m
        down = -float(R_I_C[2, 2])  # cosine between the optical axis and straight down
        if height <= 0.05 or down <= 0.1:
            return NotFound(
                f"the camera does not look down on the box-top plane (height {height:.2f} m "
                f"above it, optical axis {math.degrees(math.acos(max(-1.0, min(1.0, down)))):.0f}"
                " deg from the vertical)"
            )
        distance = height / down
        length, width = self.target.box_size_m
        return (self._focal_px * length / distance, self._focal_px * width / distance)

    def _lost(self, why: NotFound) -> NotFound:
        self.stats.lost += 1
        return why


def _centre(rect: Rect) -> Pixel:
    """Centre of an OpenCV (x, y, w, h) box in pixel-centre coordinates [px]."""
    x, y, w, h = rect
    return (x + 0.5 * (w - 1), y + 0.5 * (h - 1))


def _to_blocks(rect: Rect, block_px: int) -> Rect:
    """The box of pixels of an image shrunk ``block_px``-fold that covers ``rect`` (frame
    px)."""
    x, y, w, h = rect
    q0, r0, q1, r1 = covering_blocks((x, y, x + w, y + h), block_px)
    return (q0, r0, q1 - q0, r1 - r0)


def _from_blocks(rect: Rect, block_px: int) -> Rect:
    """The frame pixels of a box of pixels of an image shrunk ``block_px``-fold."""
    x, y, w, h = rect
    return (block_px * x, block_px * y, block_px * w, block_px * h)


def _create_kcf(max_patch_px: int) -> cv2.Tracker:
    """OpenCV's KCF tracker (opencv-contrib): ``cv2.TrackerKCF.create`` (OpenCV 5) or
    ``cv2.TrackerKCF_create`` / ``cv2.legacy`` (4.x)."""
    params = cv2.TrackerKCF_Params() if hasattr(cv2, "TrackerKCF_Params") else None
    if params is not None:
        params.max_patch_size = max_patch_px
    for factory in (
        getattr(getattr(cv2, "TrackerKCF", None), "create", None),
        getattr(cv2, "TrackerKCF_create", None),
    ):
        if factory is not None:
            return cast(cv2.Tracker, factory(params) if params is not None else factory())
    raise RuntimeError(
        "OpenCV has no KCF tracker: install opencv-contrib-python-headless alone (not beside "
        "opencv-python, which shadows the contrib modules)"
    )
