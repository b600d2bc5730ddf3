"""The load in the image (Section IV-A, Fig. 3a): the cable's far end, refined on the load blob.

Pipeline, for any :class:`~uavdrop.perception.detection.CableSegmenter`:

1. segment the image into cable and load scores (the classical segmenter here: a dark, thin line
   by black-hat contrast and brightness; the load by its colour in HSV);
2. the cable is a straight segment from the vehicle's body origin B (its upper end) to the load.
   Seen from the camera centre, every such segment lies in a plane through the camera centre and
   B, whatever the attitude and swing, so in the image it lies on a line through B's projection
   (a projective point that may sit behind the camera, as with the shipped mount). Each pixel's
   ray is given, once at start-up, an angle ``phi`` about the camera->B axis; cable pixels share
   one ``phi``. A histogram of ``phi`` over the segmented pixels finds the cable's plane, a
   least-squares fit refines it, and the pixels within ``CABLE_BAND_PX`` of it are the cable;
3. along the cable, pixels are ordered by their angle from B's direction: the segment runs from
   B's side to the far end, so the contiguous run with the most pixels ends at the load;
4. the load blob that touches that far end gives the load pixel: its centroid, or a circle fit
   to its free rim when the image border cuts it;
5. the pixel's ray meets the sphere of radius l around B (``CameraModel.cable_vector_from_pixel``)
   in the load position, hence n_I (Eq. 1).

A detector that follows the load (``track``, as in flight) segments a frame first only in a
window of ``TRACK_WINDOW_PX`` around the last frame's load pixel (the classical segmenter's
masks there are bit for bit the whole frame's) and searches the whole frame when that finds no
load, or a load blob that reaches the window's edge: about a fifth of the segmentation's cost
while the load is in view, and the same load pixel on every frame of a flight checked.

Working in undistorted ray directions makes the straight-line model exact through the lens.
Only the attitude R_I_B matters for n_I (the cable's upper end is the body origin and the camera
is body-fixed), so the detector takes no position.

Step 2 needs the mount: B's projection lies far off the optical axis (with the shipped p_C_B,
behind the camera), where a mount error of a few degrees moves it by hundreds of pixels, and
then no line through it follows the cable. To calibrate the mount (``uavdrop calibrate mount``),
``mount_known=False`` takes the cable as the strongest straight line anywhere in the frame
instead (a Hough vote over the undistorted image, refined by a free plane fit); its far end is
still the end away from B's nominal direction, which a few degrees do not change, and the load
pixel found does not depend on the mount.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from uavdrop.config import PerceptionConfig
from uavdrop.perception.detection import (
    SCORE_THRESHOLD,
    CableSegmentation,
    CableSegmenter,
    Image,
    NotFound,
    Pixel,
    ScoreMap,
    covering_blocks,
    to_hsv,
)
from uavdrop.perception.geometry import CameraModel, NoIntersection

Vec = NDArray[np.float64]

CABLE_BAND_PX = 2.5
"""largest distance of a cable pixel from the fitted cable line [px] (2 px line, anti-aliased)"""
MIN_CABLE_PX = 15
"""fewer cable pixels on the line than this: no cable [px]"""
MAX_GAP_PX = 12.0
"""a larger gap between cable pixels along the line splits the cable into separate runs [px]"""
TOUCH_PX = 5.0
"""the load blob must come this close to the cable's far end [px]"""
LOAD_SEARCH_PX = 110
"""half-size of the window around the cable's far end searched for the load blob [px]"""
MIN_LOAD_PX = 12
"""smallest load blob [px]"""
BORDER_PX = 2
"""blob pixels this close to the image border are cut by it [px]"""
_PHI_BIN = 0.002  # histogram bin of the cable-plane angle [rad]
_HOUGH_THETA_BINS = 360  # directions of the free line search (0.5 deg apart)
_BLACKHAT_KERNEL = cv2.getStructuringElement(cv2.MORPH_RECT, (7, 7))  # wider than the cable
_BLACKHAT_REACH_PX = 2 * (7 // 2)  # a closing's pixel depends on the pixels this close to it
TRACK_WINDOW_PX = 100
"""half-size of the window around the last frame's load pixel that a frame is searched in
first, when the detector follows the load (``track``) [px]"""

Corners = tuple[int, int, int, int]
"""(x0, y0, x1, y1): the pixels x0 <= u < x1, y0 <= v < y1"""


def _check_maps(seg: CableSegmentation, width_px: int, height_px: int) -> None:
    """ValueError unless both maps of ``seg`` cover a ``width_px`` x ``height_px`` image."""
    b = seg.block_px
    for name, score in (("cable", seg.cable), ("load", seg.load)):
        if (b * score.shape[0], b * score.shape[1]) != (height_px, width_px):
            raise ValueError(
                f"the segmenter's {name} map is {score.shape[1]}x{score.shape[0]} in blocks "
                f"of {b} px, but the image is {width_px}x{height_px}: the map must be "
                f"{width_px / b:g}x{height_px / b:g} (image size / block_px)"
            )


def _cable_pixels(seg: CableSegmentation, width_px: int) -> NDArray[np.intp]:
    """Flat indices into the image (``width_px`` wide), ascending, of the pixels ``seg`` scores
    as cable: a map in blocks gives each block's pixels (sorting a few thousand indices costs
    less than enlarging the map and scanning it)."""
    b = seg.block_px
    idx = np.flatnonzero(seg.cable.ravel() >= SCORE_THRESHOLD)
    if b == 1:
        return idx
    rows, cols = np.divmod(idx, seg.cable.shape[1])
    corners = b * (rows * width_px + cols)
    offsets = (np.arange(b)[:, None] * width_px + np.arange(b)).ravel()
    return np.sort((corners[:, None] + offsets).ravel())


def _image_window(score: ScoreMap, block_px: int, corners: tuple[int, int, int, int]) -> ScoreMap:
    """Image pixels x0 <= x < x1, y0 <= y < y1 (``corners``) of a map in blocks of
    ``block_px``."""
    x0, y0, x1, y1 = corners
    if block_px == 1:
        return score[y0:y1, x0:x1]
    b = block_px
    q0, r0, q1, r1 = covering_blocks(corners, b)
    cells = score[r0:r1, q0:q1]
    enlarged = cv2.resize(
        cells, (b * cells.shape[1], b * cells.shape[0]), interpolation=cv2.INTER_NEAREST
    )
    return cast(ScoreMap, enlarged[y0 - b * r0 : y1 - b * r0, x0 - b * q0 : x1 - b * q0])


class ClassicalCableSegmenter:
    """Colour and contrast rules: a dark thin cable, a load of a known colour.

    Cable: the black-hat (closing minus image) of the brightness V = max(B, G, R) is at least
    ``cable_contrast_dn`` (darker than its 7x7 neighbourhood: thin and dark) and V itself is at
    most ``cable_max_value_dn``. Load: HSV within ``load_hsv_min`` .. ``load_hsv_max``.
    Scores are 0 or 255.
    """

    def __init__(
        self, cfg: PerceptionConfig, hsv_frame: Callable[[Image], Image] | None = None
    ) -> None:
        """``hsv_frame`` gives the frame's HSV (an
        :class:`~uavdrop.perception.detection.HsvFrame` shared with the box-top fit converts
        each frame once); None: the segmenter converts the frame itself."""
        self.cfg = cfg
        self.hsv_frame = hsv_frame
        self._load_lo = np.array(cfg.load_hsv_min, dtype=np.uint8)
        self._load_hi = np.array(cfg.load_hsv_max, dtype=np.uint8)

    def segment(self, image: Image) -> CableSegmentation:
        """Cable and load masks (0/255) of a BGR image."""
        hsv = to_hsv(image) if self.hsv_frame is None else self.hsv_frame(image)
        return self._segment(hsv)

    def segment_window(self, image: Image, window: Corners) -> CableSegmentation:
        """:meth:`segment`'s masks of ``image`` inside ``window`` (x0, y0, x1, y1), bit for bit,
        and 0 outside it: only the window, and the black-hat's reach around it, is worked on
        (its own HSV: the frame's is not made)."""
        h_img, w_img = image.shape[:2]
        x0, y0, x1, y1 = window
        m = _BLACKHAT_REACH_PX
        cx0, cy0 = max(0, x0 - m), max(0, y0 - m)
        cx1, cy1 = min(w_img, x1 + m), min(h_img, y1 + m)
        part = self._segment(to_hsv(image[cy0:cy1, cx0:cx1]))
        inner = (slice(y0 - cy0, y1 - cy0), slice(x0 - cx0, x1 - cx0))
        cable: ScoreMap = np.zeros((h_img, w_img), dtype=np.uint8)
        load: ScoreMap = np.zeros((h_img, w_img), dtype=np.uint8)
        cable[y0:y1, x0:x1] = part.cable[inner]
        load[y0:y1, x0:x1] = part.load[inner]
        return CableSegmentation(cable=cable, load=load)

    def _segment(self, hsv: Image) -> CableSegmentation:
        value = hsv[:, :, 2]
        dark = cv2.threshold(value, self.cfg.cable_max_value_dn, 255, cv2.THRESH_BINARY_INV)[1]
        cable: ScoreMap = np.zeros(value.shape, dtype=np.uint8)
        # The cable needs dark pixels, which are few: the black-hat is computed only around
        # them. It is a closing (a 7x7 dilation, then erosion): a pixel's depends on the pixels
        # within 2 * 3 of it, which the window keeps, or on none beyond the image's edge, which
        # the window's edge then is too, so the cable is bit for bit the whole frame's.
        x, y, w, h = cv2.boundingRect(dark)
        if w > 0 and h > 0:
            m = _BLACKHAT_REACH_PX
            h_img, w_img = value.shape
            x0, y0, x1, y1 = (
                max(0, x - m),
                max(0, y - m),
                min(w_img, x + w + m),
                min(h_img, y + h + m),
            )
            blackhat = cv2.morphologyEx(value[y0:y1, x0:x1], cv2.MORPH_BLACKHAT, _BLACKHAT_KERNEL)
            contrast = cv2.threshold(
                blackhat, self.cfg.cable_contrast_dn - 1, 255, cv2.THRESH_BINARY
            )[1]
            cv2.bitwise_and(contrast, dark[y0:y1, x0:x1], dst=cable[y0:y1, x0:x1])
        load = cast(ScoreMap, cv2.inRange(hsv, self._load_lo, self._load_hi))
        return CableSegmentation(cable=cable, load=load)


@dataclass(frozen=True)
class LoadDetection:
    """The load found in one frame."""

    load_px: Pixel
    """load centre (u_L, v_L) in the distorted image [px]"""
    n_I: Vec
    """cable unit vector in I from the anchor towards the load (Eq. 1) [-]"""
    confidence: float
    """in [0, 1]: how many pixels support the cable (1 from ``4 * MIN_CABLE_PX`` on)"""
    cable_end_px: Pixel
    """the cable's visible far end (where it enters the load) [px]"""
    cable_pixels: int
    """segmented pixels on the cable's run [px]"""
    cable_mask: NDArray[np.bool_]
    """(H, W) the pixels taken as the cable (the run on the fitted line)"""


class LoadDetector:
    """Finds the load at the lower end of the cable in camera images; see the module doc."""

    def __init__(
        self,
        camera: CameraModel,
        cable_length_m: float,
        cfg: PerceptionConfig,
        segmenter: CableSegmenter | None = None,
        *,
        mount_known: bool = True,
        track: bool = False,
    ) -> None:
        """``segmenter`` defaults to :class:`ClassicalCableSegmenter` with ``cfg``'s thresholds;
        ``mount_known=False`` searches the cable's line over the whole frame (see the module doc):
        for calibrating the mount, not for flight, where the line through B rejects clutter."""
        if not math.isfinite(cable_length_m) or cable_length_m <= 0.0:
            raise ValueError(f"cable_length_m must be a length > 0 m, got {cable_length_m!r}")
        self.camera = camera
        self.cable_length_m = float(cable_length_m)
        self.cfg = cfg
        self.segmenter: CableSegmenter = segmenter or ClassicalCableSegmenter(cfg)
        self.mount_known = mount_known
        self.track = track
        """search a frame first in a window around the last frame's load (see :meth:`detect`)"""
        self._last_load_px: Pixel | None = None
        self._min_n_z = -math.cos(math.radians(cfg.max_load_angle_deg))
        self._setup_rays()

    def _setup_rays(self) -> None:
        """Per-pixel undistorted rays, their angle phi about the camera->anchor axis and their
        cosine to that axis."""
        cam = self.camera
        w, h = cam.width_px, cam.height_px
        anchor_C = -cam.R_B_C.T @ cam.p_C_B
        dist = float(np.linalg.norm(anchor_C))
        if dist < 0.01:
            raise ValueError(
                "[camera] p_C_B_m: the camera sits on the cable's upper end (|p_C_B| < 1 cm), "
                "so the cable is seen end-on and cannot be followed; mount it off the anchor"
            )
        a = anchor_C / dist
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(a, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        us, vs = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        xy = cam.normalized_from_pixels(np.stack([us.ravel(), vs.ravel()], axis=1))
        rays = np.column_stack([xy, np.ones(len(xy))])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        self._rays = rays  # (H*W, 3) unit rays in C
        self._phi = np.arctan2(rays @ e2, rays @ e1)
        self._cos_anchor = rays @ a
        self._axes = (a, e1, e2)
        # the cable plane's normal is fitted within span(e1, e2) (through B) or freely
        self._fit_basis = np.column_stack([e1, e2]) if self.mount_known else np.eye(3)
        self._focal_px = 0.5 * float(cam.K[0, 0] + cam.K[1, 1])
        self._n_bins = math.ceil(2.0 * math.pi / _PHI_BIN)

    def detect(self, image: Image, R_I_B: ArrayLike) -> LoadDetection | NotFound:
        """The load in ``image`` taken with attitude ``R_I_B`` (body to I), or why not."""
        cam = self.camera
        if image.shape[:2] != (cam.height_px, cam.width_px):
            raise ValueError(
                f"image is {image.shape[1]}x{image.shape[0]} px but [camera] says "
                f"{cam.width_px}x{cam.height_px}; set width_px/height_px to the camera's"
            )
        last, segmenter = self._last_load_px, self.segmenter
        if self.track and last is not None and isinstance(segmenter, ClassicalCableSegmenter):
            window = _window_around(last, TRACK_WINDOW_PX, cam.width_px, cam.height_px)
            if window is not None:
                found = self._detect(segmenter.segment_window(image, window), R_I_B, window)
                if not isinstance(found, NotFound):
                    self._last_load_px = found.load_px
                    return found
        found = self._detect(segmenter.segment(image), R_I_B, None)
        self._last_load_px = None if isinstance(found, NotFound) else found.load_px
        return found

    def _detect(
        self, seg: CableSegmentation, R_I_B: ArrayLike, window: Corners | None
    ) -> LoadDetection | NotFound:
        """The load in ``seg``, segmented in ``window`` only (None: the whole frame)."""
        cam = self.camera
        _check_maps(seg, cam.width_px, cam.height_px)
        runs = self._cable_runs(seg)
        if isinstance(runs, NotFound):
            return runs
        w, h = cam.width_px, cam.height_px
        ends = [_far_end(run, w) for run in runs]
        found = ((i, self._load_blob(seg, end, window)) for i, end in enumerate(ends))
        best, load_px = next(((i, px) for i, px in found if px is not None), (-1, None))
        if load_px is None:
            where = (
                "it leaves the image: the load is out of view"
                if _at_border(ends[0], w, h)
                else f"it ends at {_fmt(ends[0])}"
            )
            return NotFound(f"no load blob at the far end of the cable ({where})")
        run, end_px = runs[best], ends[best]
        n_I = cam.cable_vector_from_pixel(load_px, np.zeros(3), R_I_B, self.cable_length_m)
        if isinstance(n_I, NoIntersection):
            return NotFound(f"load pixel {_fmt(load_px)} gives no cable vector: {n_I.reason}")
        if n_I[2] > self._min_n_z:
            angle = math.degrees(math.acos(max(-1.0, min(1.0, -float(n_I[2])))))
            return NotFound(
                f"load pixel {_fmt(load_px)} means a cable {angle:.0f} deg from the vertical, "
                f"beyond [perception] max_load_angle_deg = {self.cfg.max_load_angle_deg}"
            )
        mask = np.zeros(w * h, dtype=np.bool_)
        mask[run] = True
        return LoadDetection(
            load_px=load_px,
            n_I=n_I,
            confidence=min(1.0, len(run) / (4.0 * MIN_CABLE_PX)),
            cable_end_px=end_px,
            cable_pixels=len(run),
            cable_mask=mask.reshape(h, w),
        )

    # --- the cable -------------------------------------------------------------------------

    def _cable_runs(self, seg: CableSegmentation) -> list[NDArray[np.intp]] | NotFound:
        """Unbroken runs of pixels on the cable's line (flat indices, anchor side first), the
        longest first."""
        idx = _cable_pixels(seg, self.camera.width_px)
        if len(idx) < MIN_CABLE_PX:
            return NotFound(f"no cable in view ({len(idx)} cable pixels, need {MIN_CABLE_PX})")
        rays = self._rays[idx]
        normal = self._anchored_line(idx) if self.mount_known else self._free_line(rays)
        for _ in range(2):
            on_line = self._line_distance_px(rays, normal) <= 2.0 * CABLE_BAND_PX
            if np.count_nonzero(on_line) < MIN_CABLE_PX:
                break
            normal = _plane_normal_fit(rays[on_line], self._fit_basis)
        on_line = self._line_distance_px(rays, normal) <= CABLE_BAND_PX
        line_idx = idx[on_line]
        if len(line_idx) < MIN_CABLE_PX:
            through = " through the cable's anchor" if self.mount_known else ""
            return NotFound(
                f"no cable in view (the longest straight dark line{through} "
                f"has {len(line_idx)} pixels, need {MIN_CABLE_PX})"
            )
        order = np.argsort(-self._cos_anchor[line_idx], kind="stable")
        line_idx = line_idx[order]
        w = self.camera.width_px
        u = (line_idx % w).astype(np.float64)
        v = (line_idx // w).astype(np.float64)
        gaps = np.flatnonzero(np.hypot(np.diff(u), np.diff(v)) > MAX_GAP_PX)
        starts = np.concatenate([[0], gaps + 1])
        stops = np.concatenate([gaps + 1, [len(line_idx)]])
        runs = [line_idx[i:j] for i, j in zip(starts, stops, strict=True) if j - i >= MIN_CABLE_PX]
        if not runs:
            return NotFound(
                f"no cable in view (no unbroken piece of the line has {MIN_CABLE_PX} pixels)"
            )
        runs.sort(key=len, reverse=True)
        return runs

    def _anchored_line(self, idx: NDArray[np.intp]) -> Vec:
        """Normal of the plane through B's axis that most cable pixels ``idx`` share (the peak
        of their phi histogram)."""
        bins = ((self._phi[idx] + math.pi) / _PHI_BIN).astype(np.intp) % self._n_bins
        hist = np.bincount(bins, minlength=self._n_bins).astype(np.float64)
        hist = hist + 0.5 * (np.roll(hist, 1) + np.roll(hist, -1))
        phi0 = (int(np.argmax(hist)) + 0.5) * _PHI_BIN - math.pi
        _, e1, e2 = self._axes
        out: Vec = math.sin(phi0) * e1 - math.cos(phi0) * e2
        return out

    def _free_line(self, rays: Vec) -> Vec:
        """Normal of the plane through the camera centre of the straight line that most of
        ``rays`` lie on: a Hough vote x cos(theta) + y sin(theta) = rho over their undistorted
        normalised image points, in bins of 0.5 deg and ``CABLE_BAND_PX``."""
        xy = rays[:, :2] / rays[:, 2:3]
        theta = np.arange(_HOUGH_THETA_BINS) * (math.pi / _HOUGH_THETA_BINS)
        rho = xy @ np.stack([np.cos(theta), np.sin(theta)])  # (N, n_theta)
        rho_bin = CABLE_BAND_PX / self._focal_px
        r_idx = np.round(rho / rho_bin).astype(np.intp)
        r_idx -= int(r_idx.min())
        votes = np.bincount((r_idx * _HOUGH_THETA_BINS + np.arange(_HOUGH_THETA_BINS)).ravel())
        rho_i, theta_i = divmod(int(np.argmax(votes)), _HOUGH_THETA_BINS)
        t = float(theta[theta_i])
        r = float(rho[:, theta_i][r_idx[:, theta_i] == rho_i].mean())
        out: Vec = np.array([math.cos(t), math.sin(t), -r])
        return out / float(np.linalg.norm(out))

    def _line_distance_px(self, rays: Vec, normal: Vec) -> Vec:
        """Image distance [px] (undistorted) of rays from the line of the plane with ``normal``."""
        # On the plane z = 1 the line is m . (x, y, 1) = 0 and a ray r is (x, y, 1) r_z.
        scale = self._focal_px / max(math.hypot(normal[0], normal[1]), 1e-9)
        out: Vec = scale * np.abs(rays @ normal) / rays[:, 2]
        return out

    # --- the load --------------------------------------------------------------------------

    def _load_blob(
        self, seg: CableSegmentation, end_px: Pixel, segmented: Corners | None = None
    ) -> Pixel | None:
        """Centre [px] of the load blob that touches the cable's far end, or None; None also
        when ``seg`` covers only ``segmented`` and the blob reaches its edge inside the image (it
        may go on beyond)."""
        w, h = self.camera.width_px, self.camera.height_px
        x0 = max(0, round(end_px[0]) - LOAD_SEARCH_PX)
        y0 = max(0, round(end_px[1]) - LOAD_SEARCH_PX)
        x1 = min(w, round(end_px[0]) + LOAD_SEARCH_PX + 1)
        y1 = min(h, round(end_px[1]) + LOAD_SEARCH_PX + 1)
        load = _image_window(seg.load, seg.block_px, (x0, y0, x1, y1))
        window = cast(ScoreMap, cv2.threshold(load, SCORE_THRESHOLD - 1, 255, 0)[1])
        # the blob with a pixel nearest to the end, within TOUCH_PX of it
        eu, ev = end_px[0] - x0, end_px[1] - y0
        t = math.ceil(TOUCH_PX)
        px0, py0 = max(0, round(eu) - t), max(0, round(ev) - t)
        near = window[py0 : round(ev) + t + 1, px0 : round(eu) + t + 1]
        ys, xs = np.nonzero(near)
        if len(ys) == 0:
            return None
        d = np.hypot(xs + px0 - eu, ys + py0 - ev)
        nearest = int(np.argmin(d))
        if d[nearest] > TOUCH_PX:
            return None
        # that pixel's 8-connected blob, filled from it (labelling the whole window cost more)
        filled = np.zeros((window.shape[0] + 2, window.shape[1] + 2), dtype=np.uint8)
        seed = (int(xs[nearest]) + px0, int(ys[nearest]) + py0)
        flags = 8 | cv2.FLOODFILL_MASK_ONLY | (1 << 8)
        area, _, _, (bx, by, bw, bh) = cv2.floodFill(window, filled, seed, 255, 0, 0, flags)
        if area < MIN_LOAD_PX:
            return None
        if segmented is not None and _reaches_edge((bx + x0, by + y0, bw, bh), segmented, (w, h)):
            return None
        blob = filled[1:-1, 1:-1]
        cut = (
            bx + x0 <= BORDER_PX
            or by + y0 <= BORDER_PX
            or bx + x0 + bw >= w - BORDER_PX
            or by + y0 + bh >= h - BORDER_PX
        )
        if not cut:
            m = cv2.moments(blob[by : by + bh, bx : bx + bw], binaryImage=True)
            return (m["m10"] / m["m00"] + bx + x0, m["m01"] / m["m00"] + by + y0)
        return _circle_centre_from_free_rim(blob > 0, (x0, y0), (w, h))


def _plane_normal_fit(rays: Vec, basis: Vec) -> Vec:
    """Unit normal, in the span of ``basis``' columns, of the plane through the camera centre
    nearest to ``rays`` (span(e1, e2): the plane also holds the anchor axis)."""
    proj = rays @ basis
    _, vecs = np.linalg.eigh(proj.T @ proj)
    out: Vec = basis @ vecs[:, 0]
    return out


def _circle_centre_from_free_rim(
    blob: NDArray[np.bool_], offset: tuple[int, int], size: tuple[int, int]
) -> Pixel | None:
    """Centre of a disc cut by the image border: a least-squares circle through its rim pixels
    that are not on the border (Kasa fit)."""
    contours, _ = cv2.findContours(blob.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.vstack([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    pts += np.array(offset, dtype=np.float64)
    w, h = size
    free = (
        (pts[:, 0] > BORDER_PX)
        & (pts[:, 0] < w - 1 - BORDER_PX)
        & (pts[:, 1] > BORDER_PX)
        & (pts[:, 1] < h - 1 - BORDER_PX)
    )
    pts = pts[free]
    if len(pts) < 8:
        return None
    A = np.column_stack([2.0 * pts, np.ones(len(pts))])
    b = np.sum(pts * pts, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    return (float(sol[0]), float(sol[1]))


def _far_end(run: NDArray[np.intp], w: int) -> Pixel:
    """The far end of a run: the mean of its last pixels, across the line's width [px]."""
    tail = run[-4:]
    return (float(np.mean(tail % w)), float(np.mean(tail // w)))


def _at_border(px: Pixel, w: int, h: int) -> bool:
    return not (BORDER_PX <= px[0] < w - 1 - BORDER_PX and BORDER_PX <= px[1] < h - 1 - BORDER_PX)


def _fmt(px: Pixel) -> str:
    return f"({px[0]:.1f}, {px[1]:.1f})"


def _window_around(px: Pixel, half_px: int, w: int, h: int) -> Corners | None:
    """The pixels within ``half_px`` of ``px``, clipped to a ``w`` x ``h`` image; None when
    none of them is in the image (a load centred beyond the image's edge, by more than that)."""
    u, v = round(px[0]), round(px[1])
    x0, y0 = max(0, u - half_px), max(0, v - half_px)
    x1, y1 = min(w, u + half_px + 1), min(h, v + half_px + 1)
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


def _reaches_edge(box: tuple[int, int, int, int], window: Corners, size: tuple[int, int]) -> bool:
    """Whether the (x, y, w, h) ``box`` touches an edge of ``window`` that is not the image's."""
    x, y, bw, bh = box
    x0, y0, x1, y1 = window
    w, h = size
    return (
        (x <= x0 and x0 > 0)
        or (y <= y0 and y0 > 0)
        or (x + bw >= x1 and x1 < w)
        or (y + bh >= y1 and y1 < h)
    )
