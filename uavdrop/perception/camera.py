"""Camera frames and where they come from: the :class:`FrameSource` protocol and a real camera.

A source delivers :class:`Frame` objects stamped with their capture time on the event loop's
clock, so perception can place each measurement in time however late it arrives. The simulated
source (``uavdrop.sim.camera_source``) and :class:`VideoCaptureSource` (OpenCV VideoCapture on a
device index, a file or a GStreamer pipeline) are interchangeable behind the protocol.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Literal, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.uint8]


@dataclass(frozen=True)
class Frame:
    """One camera image."""

    t_capture: float
    """time the image was exposed [s, the event loop's monotonic clock]"""
    image: Image
    """the image, uint8 BGR, shape (height, width, 3)"""
    seq: int
    """capture counter of the source; gaps mean frames were lost"""


class FrameSource(Protocol):
    """Anything that delivers camera frames in capture order."""

    async def next_frame(self) -> Frame:
        """Wait for and return the next frame; raises :class:`CameraError` when none can come."""
        ...

    def close(self) -> None:
        """Stop producing frames and release the device."""
        ...


class CameraError(RuntimeError):
    """A camera that cannot be opened or that stopped delivering frames."""


_BACKENDS = {"any": cv2.CAP_ANY, "gstreamer": cv2.CAP_GSTREAMER, "v4l2": cv2.CAP_V4L2}


class VideoCaptureSource:
    """A real camera read with OpenCV ``VideoCapture``; grabbing runs in a worker thread.

    ``source`` is a device index (``0`` for /dev/video0), a video file, or a GStreamer pipeline
    string ending in ``appsink`` (with ``backend="gstreamer"``). The time a frame reaches us is
    read on the loop's clock right after the grab returns; ``latency_s`` (the camera's
    exposure-to-application delay, ``[camera] latency_s``) is subtracted from it to stamp the
    capture instant. Decoding (``retrieve``) happens after the stamp, so it does not bias it.
    """

    def __init__(
        self,
        source: int | str,
        *,
        latency_s: float,
        backend: Literal["any", "gstreamer", "v4l2"] = "any",
    ) -> None:
        if latency_s < 0:
            raise ValueError(f"latency_s must be >= 0 s, got {latency_s!r}")
        self._name = repr(source)
        self._latency_s = latency_s
        self._capture = cv2.VideoCapture(source, _BACKENDS[backend])
        if not self._capture.isOpened():
            raise CameraError(
                f"camera {self._name}: cannot open it with backend {backend!r}; check the device "
                "index or path, permissions, or the GStreamer pipeline (it must end in appsink)"
            )
        self._seq = 0

    async def next_frame(self) -> Frame:
        """Grab the next image in a worker thread, stamped on the loop's clock."""
        loop = asyncio.get_running_loop()
        t_arrival, image = await asyncio.to_thread(self._grab, loop)
        frame = Frame(t_capture=t_arrival - self._latency_s, image=image, seq=self._seq)
        self._seq += 1
        return frame

    def close(self) -> None:
        """Release the device."""
        self._capture.release()

    def _grab(self, loop: asyncio.AbstractEventLoop) -> tuple[float, Image]:
        # Runs in the worker thread. loop.time() only reads the loop's monotonic clock, which is
        # safe from any thread.
        if not self._capture.grab():
            raise CameraError(f"camera {self._name}: no frame (unplugged, or end of the stream)")
        t_arrival = loop.time()
        ok, image = self._capture.retrieve()
        if not ok or image is None:
            raise CameraError(f"camera {self._name}: a grabbed frame could not be decoded")
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        return t_arrival, np.ascontiguousarray(image, dtype=np.uint8)
