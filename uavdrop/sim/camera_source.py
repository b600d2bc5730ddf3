"""The simulated camera: a :class:`~uavdrop.perception.camera.FrameSource` that renders the truth.

At every capture instant ``t0 + k / rate_hz`` (loop clock) it asks ``scene()`` for a snapshot
of the world, renders it, and hands the frame over ``latency_s`` later, so frames arrive late
and in order like a real camera's, however the latency compares with the frame period. Frames
are lost at random with ``drop_probability``; their ``seq`` numbers are skipped, as a camera
driver's would be. Only ``asyncio.sleep`` and ``loop.time()`` are used, so the source runs the
same under the virtual-time loop of fast mode, where it is deterministic for a given seed.

Rendering happens on the event loop (about 2 ms a frame): in fast mode work in another thread
would not be waited for, and the world's state must be sampled at the capture instant.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from uavdrop.config import CameraConfig, Config
from uavdrop.perception.camera import CameraError, Frame
from uavdrop.perception.geometry import CameraModel
from uavdrop.sim.renderer import Renderer, RenderLabels, SceneSnapshot

BUFFER_FRAMES = 4
"""frames held for a consumer that falls behind; the oldest is dropped beyond that"""


@dataclass(frozen=True)
class LabelledFrame(Frame):
    """A simulated frame with the renderer's ground truth."""

    labels: RenderLabels | None = None
    """truth labels (only when the source was made with ``labels=True``)"""


class SimCameraSource:
    """Renders ``scene()`` at ``camera.rate_hz`` and delivers each frame ``camera.latency_s`` late.

    ``scene`` returns the snapshot of the world's truth at the moment it is called, true
    ``scene_lag_s`` before it; the frame is stamped with that snapshot's time ``t`` and delivered
    ``latency_s`` after it. The capture schedule starts at the first call of
    :meth:`next_frame`.
    """

    def __init__(
        self,
        camera: CameraConfig,
        renderer: Renderer,
        scene: Callable[[], SceneSnapshot],
        *,
        drop_probability: float,
        seed: int,
        labels: bool = False,
        scene_lag_s: float = 0.0,
    ) -> None:
        if not 0.0 <= drop_probability < 1.0:
            raise ValueError(f"drop_probability must be in [0, 1), got {drop_probability!r}")
        self._period = 1.0 / camera.rate_hz
        # a scene true scene_lag_s ago was captured then: it arrives latency_s after that
        self._latency = max(0.0, camera.latency_s - scene_lag_s)
        self._renderer = renderer
        self._scene = scene
        self._drop_probability = drop_probability
        self._rng = np.random.default_rng([seed, 1])  # a stream apart from the renderer's
        self._labels = labels
        self._ready: collections.deque[LabelledFrame] = collections.deque(maxlen=BUFFER_FRAMES)
        self._arrived: asyncio.Event | None = None
        self._producer: asyncio.Task[None] | None = None
        self.dropped = 0
        """frames lost so far (random drops and frames pushed out of a full buffer)"""

    @classmethod
    def from_config(
        cls,
        config: Config,
        scene: Callable[[], SceneSnapshot],
        *,
        labels: bool = False,
        scene_lag_s: float = 0.0,
    ) -> SimCameraSource:
        """The camera of ``[camera]`` with the image formation of ``[sim.camera]`` (its seed);
        ``scene_lag_s``: the scenes show the world that long ago [s] (SITL flights)."""
        sim = config.sim.camera
        renderer = Renderer(CameraModel.from_config(config.camera), sim, seed=sim.seed)
        return cls(
            config.camera,
            renderer,
            scene,
            drop_probability=sim.drop_probability,
            seed=sim.seed,
            labels=labels,
            scene_lag_s=scene_lag_s,
        )

    async def next_frame(self) -> Frame:
        """The oldest frame that has arrived, waiting for one if none has."""
        if self._producer is None:
            self._arrived = asyncio.Event()
            self._producer = asyncio.get_running_loop().create_task(
                self._produce(), name="sim-camera"
            )
        assert self._arrived is not None
        while not self._ready:
            if self._producer.done():
                raise CameraError("simulated camera stopped") from _failure(self._producer)
            self._arrived.clear()
            waiter = asyncio.ensure_future(self._arrived.wait())
            await asyncio.wait({waiter, self._producer}, return_when=asyncio.FIRST_COMPLETED)
            waiter.cancel()
        return self._ready.popleft()

    def close(self) -> None:
        """Stop capturing."""
        if self._producer is not None:
            self._producer.cancel()

    async def _produce(self) -> None:
        loop = asyncio.get_running_loop()
        t_next = loop.time()
        seq = 0
        while True:
            await asyncio.sleep(max(0.0, t_next - loop.time()))
            scene = self._scene()
            if self._rng.random() < self._drop_probability:
                self.dropped += 1
            else:
                rendered = self._renderer.render(scene, labels=self._labels)
                frame = LabelledFrame(
                    t_capture=scene.t, image=rendered.image, seq=seq, labels=rendered.labels
                )
                loop.call_later(self._latency, self._deliver, frame)
            seq += 1
            t_next += self._period
            # a capture that came too late (a blocked loop) does not cause a burst to catch up
            while t_next < loop.time():
                t_next += self._period
                seq += 1
                self.dropped += 1

    def _deliver(self, frame: LabelledFrame) -> None:
        if len(self._ready) == self._ready.maxlen:
            self.dropped += 1
        self._ready.append(frame)
        if self._arrived is not None:
            self._arrived.set()


def _failure(task: asyncio.Task[None]) -> BaseException | None:
    with contextlib.suppress(asyncio.CancelledError):
        return task.exception()
    return None
