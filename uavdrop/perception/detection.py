"""What the detectors exchange: the model protocols that a learned model can implement, and results.

Two pluggable models sit behind the perception pipeline:

- a :class:`CableSegmenter` turns a camera image into per-pixel scores of *cable* and *load*
  (Fig. 3a); the load detector (``load_detector.py``) then finds the cable's far end in them;
- a :class:`TargetDetectorModel` finds the box on the target in a whole image and gives the ROI
  that seeds and re-checks the KCF tracker (``target_detector.py``, Section V-A).

The classical, colour-based implementations live next to their pipelines; a CNN (issue 8) only
has to implement the same protocol. Images are OpenCV's uint8 BGR, pixels ``(u, v)`` as in
``geometry.py`` (the centre of the top-left pixel is ``(0, 0)``).

A detector that finds nothing returns :class:`NotFound` with a human-readable reason rather than
raising: not seeing the load or the target is a normal state of flight, not an error.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, cast

import cv2
import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.uint8]
"""(H, W, 3) uint8 BGR camera image"""
ScoreMap = NDArray[np.uint8]
"""(H, W) uint8 per-pixel score: probability x 255; >= ``SCORE_THRESHOLD`` counts as the class"""
Pixel = tuple[float, float]
"""(u, v) [px]"""
Rect = tuple[int, int, int, int]
"""(x, y, w, h) [px] of an axis-aligned box, OpenCV style"""

SCORE_THRESHOLD = 128
"""a pixel whose score is at least this belongs to the class (probability >= 0.5)"""


@dataclass(frozen=True)
class NotFound:
    """A detector's clear "nothing here"; ``reason`` says what was missing."""

    reason: str


@dataclass(frozen=True)
class CableSegmentation:
    """Per-pixel scores of the cable and of the load, at the image's resolution or in square
    blocks of its pixels (each map pixel the score of b x b image pixels, b = ``block_px``)."""

    cable: ScoreMap
    """(H / b, W / b) cable score [0-255]"""
    load: ScoreMap
    """(H / b, W / b) load score [0-255]"""
    block_px: int = 1
    """b: the side of the blocks of image pixels the maps score (1: image pixels) [px]"""

    def __post_init__(self) -> None:
        if self.block_px < 1:
            raise ValueError(f"block_px must be at least 1 image pixel, got {self.block_px}")


def covering_blocks(corners: tuple[int, int, int, int], block_px: int) -> tuple[int, int, int, int]:
    """(q0, r0, q1, r1): the blocks q0 <= q < q1, r0 <= r < r1 of ``block_px`` pixels a side
    (block (q, r) holds pixels b q .. b q + b - 1, b r .. b r + b - 1) that cover the pixels
    x0 <= x < x1, y0 <= y < y1 of ``corners`` (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = corners
    b = block_px
    return x0 // b, y0 // b, -(-x1 // b), -(-y1 // b)


_SAMPLE = (slice(None, None, 53), slice(None, None, 61))
"""the pixels :class:`PerFrame` compares to tell a new frame in the same array"""


class PerFrame:
    """``make(frame)``, made once per frame: the stages of one frame that need the same image
    derived from it (its HSV, its half resolution) share one of these.

    Calling it again with the same frame (the same array with the same content) returns what
    it made for it."""

    def __init__(self, make: Callable[[Image], Image]) -> None:
        self.make = make
        self._last: tuple[Image, Image, Image] | None = None

    def __call__(self, image: Image) -> Image:
        made = self.cached(image)
        if made is not None:
            return made
        made = self.make(image)
        self._last = (image, image[_SAMPLE].copy(), made)
        return made

    def cached(self, image: Image) -> Image | None:
        """What was made for ``image`` if it was, else None (nothing is made)."""
        last = self._last
        if last is not None and last[0] is image and np.array_equal(last[1], image[_SAMPLE]):
            return last[2]
        return None


def half_resolution(image: Image) -> Image:
    """``image`` at half its resolution, each pixel the mean of a 2x2 block."""
    h, w = image.shape[:2]
    return cast(Image, cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_AREA))


def to_hsv(image: Image) -> Image:
    """OpenCV's HSV of a BGR image (H 0-179)."""
    return cast(Image, cv2.cvtColor(image, cv2.COLOR_BGR2HSV))


class HalfFrame(PerFrame):
    """The frame at half resolution (:func:`half_resolution`), once per frame: the classical
    target detector's whole-frame search and KCF share it."""

    def __init__(self) -> None:
        super().__init__(half_resolution)


class HsvFrame(PerFrame):
    """The frame's HSV (:func:`to_hsv`), once per frame: the classical cable segmenter and the
    box-top fit share it."""

    def __init__(self) -> None:
        super().__init__(to_hsv)


class CableSegmenter(Protocol):
    """Any model that segments the cable and the load in a camera image (classical or a CNN)."""

    def segment(self, image: Image) -> CableSegmentation:
        """Cable and load scores of ``image`` (:class:`CableSegmentation`'s resolutions)."""
        ...


@dataclass(frozen=True)
class TargetDetection:
    """One detection of the box top in an image."""

    centre_px: Pixel
    """centre (u_T, v_T) of the box top [px]"""
    box: Rect
    """axis-aligned box around the box top, clipped to the image: the tracker's ROI [px]"""
    confidence: float
    """model confidence in [0, 1]"""


class TargetDetectorModel(Protocol):
    """Any model that finds the target's box top in a whole image (classical or a CNN)."""

    def detect(
        self, image: Image, expected_size_px: tuple[float, float], roi: Rect | None = None
    ) -> TargetDetection | None:
        """The most likely box top in ``image`` (within ``roi`` if given), or None when none.

        ``expected_size_px`` is the box top's (length, width) in pixels at the current height,
        from the camera model and the vehicle pose; a model may use it to reject blobs of the
        wrong size, or ignore it. ``roi`` is the tracked box: a model that cannot search a
        region cheaply may search the whole image.
        """
        ...
