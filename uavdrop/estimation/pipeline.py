"""The estimation stage: camera frames, load cell and telemetry in; load, target, prediction out.

Per frame (Sections IV-A, V-A): the load detector gives the load pixel and n_I through the cable
sphere, which goes to the load UKF stamped with the frame's capture time; the target tracker
gives the box centre and p_T on the plane z = h, which goes to the Bézier window. The UKF's inputs
(tension, vehicle acceleration) are fed as they arrive. Single writer of ``state.load``,
``state.target`` and ``state.prediction`` when ``[estimation] source = "camera"``.

Image work runs in a worker thread in real time (the loop's default executor, below the loop
thread's priority: ``app/realtime.py``) and inline in fast mode (work in another thread would not
be waited for), where it is charged as virtual time: ``[sim] fast_perception_ms`` per frame
(``fast_charge = "fixed"``), or its measured CPU time × ``cpu_scale`` (``"measured"``) as time
the worker was busy while the loop ran on, then the loop's own part of the frame (UKF, Bézier)
as time the loop was busy. Timings per stage are kept for ``uavdrop bench estimation``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import structlog

from uavdrop import clock
from uavdrop.config import Config
from uavdrop.estimation.frame_log import FrameLog, perceived
from uavdrop.estimation.load_ukf import LoadUKF
from uavdrop.estimation.pose_history import PoseHistory
from uavdrop.estimation.position_jump import position_jump
from uavdrop.log.topics import FramePerception
from uavdrop.perception.camera import Frame
from uavdrop.perception.cnn import make_detectors
from uavdrop.perception.detection import NotFound
from uavdrop.perception.geometry import CameraModel
from uavdrop.prediction.bezier import BezierPredictor
from uavdrop.state import FrameStamp, SharedState, TargetTrack, Vec, VehicleState

_log = structlog.get_logger(__name__)

POSE_WAIT_S = 0.25
"""in real time, how long a frame newer than the newest pose waits for telemetry to cover it [s]"""
POSE_POLL_S = 0.005
"""how often such a frame looks again [s]"""

PREDICTION_SAMPLES = 31
"""samples of the published prediction over the horizon"""
INPUT_RATE_HZ = 100.0
"""how often new tension and acceleration samples are looked for [Hz] (inputs are held between)"""


@dataclass
class FrameResult:
    """What one frame gave (computed off the loop)."""

    t_capture: float
    seq: int
    n_I: Vec | None
    p_T_I: Vec | None
    confidence: float
    load_ms: float
    target_ms: float
    perceived: FramePerception
    """the frame's /perception record (pose and detections)"""
    jpeg: bytes | None
    """the frame as JPEG when it is to be recorded, else None"""


class EstimationPipeline:
    """Perception + load UKF + Bézier prediction, fed by the app's camera task and the links."""

    def __init__(self, cfg: Config, state: SharedState, *, fast: bool) -> None:
        self.cfg = cfg
        self.state = state
        self.fast = fast
        self.cpu_scale: float | None = (
            cfg.sim.cpu_scale if fast and cfg.sim.fast_charge == "measured" else None
        )
        """measured fast mode: CPU time × this is charged (None: real time or fixed charges)"""
        camera = CameraModel.from_config(cfg.camera)
        self.loads, self.tracker = make_detectors(cfg, camera)
        self.ukf = LoadUKF(cfg.load, cfg.estimation.ukf)
        self.predictor = BezierPredictor(cfg.bezier, cfg.target.height_m)
        self.poses = PoseHistory()
        self.frame_log = FrameLog(cfg.log)
        self.timings_ms: dict[str, list[float]] = defaultdict(list)
        """per-call wall times of load_detect, target_track, ukf_step, bezier_solve [ms]"""
        self.frames = 0
        self.load_found = 0
        self.target_found = 0
        self.no_pose = 0
        self.position_jumps = 0
        """jumps of the vehicle's position estimate the held target track was shifted by"""

    async def on_frame(self, frame: Frame) -> None:
        """Process one camera frame and publish what it gave (the app's camera task calls it)."""
        self.frames += 1
        pose = self.poses.at(frame.t_capture)
        if pose is None and not self.fast:
            pose = await self._pose_when_it_arrives(frame.t_capture)
        if pose is None:
            self.no_pose += 1
            return
        if not self.fast:
            self._publish(await asyncio.to_thread(self._process, frame, *pose))
            return
        start = time.thread_time()
        result = self._process(frame, *pose)
        if self.cpu_scale is None:
            await asyncio.sleep(self.cfg.sim.fast_perception_ms / 1e3)
            self._publish(result)
            return
        await asyncio.sleep((time.thread_time() - start) * self.cpu_scale)
        start = time.thread_time()
        self._publish(result)
        clock.charge((time.thread_time() - start) * self.cpu_scale)

    async def _pose_when_it_arrives(self, t_capture: float) -> tuple[Vec, Vec] | None:
        """The pose at ``t_capture`` once telemetry covers it, waiting up to POSE_WAIT_S (real
        time: telemetry can come later than the frame, e.g. from an autopilot SITL starved of
        CPU); None when none comes, or before the first telemetry."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + POSE_WAIT_S
        while loop.time() < deadline:
            newest = self.poses.newest_t
            if newest is None or newest >= t_capture:
                break
            await asyncio.sleep(POSE_POLL_S)
        return self.poses.at(t_capture)

    def _process(self, frame: Frame, p_I: Vec, R_I_B: Vec) -> FrameResult:
        t0 = time.perf_counter()
        load = self.loads.detect(frame.image, R_I_B)
        t1 = time.perf_counter()
        target = self.tracker.update(frame.image, p_I, R_I_B)
        t2 = time.perf_counter()
        return FrameResult(
            t_capture=frame.t_capture,
            seq=frame.seq,
            n_I=None if isinstance(load, NotFound) else load.n_I,
            p_T_I=None if isinstance(target, NotFound) else target.p_T_I,
            confidence=0.0 if isinstance(target, NotFound) else target.confidence,
            load_ms=(t1 - t0) * 1e3,
            target_ms=(t2 - t1) * 1e3,
            perceived=perceived(frame.t_capture, p_I, R_I_B, load, target),
            jpeg=self.frame_log.jpeg(frame),
        )

    def _publish(self, r: FrameResult) -> None:
        self.frame_log.record(r.perceived, r.jpeg)
        self.timings_ms["load_detect"].append(r.load_ms)
        self.timings_ms["target_track"].append(r.target_ms)
        if r.n_I is not None:
            self.load_found += 1
            t0 = time.perf_counter()
            self.ukf.add_measurement(r.t_capture, r.n_I)
            self.timings_ms["ukf_step"].append((time.perf_counter() - t0) * 1e3)
        if r.p_T_I is not None:
            self.target_found += 1
            self.state.target = TargetTrack(t=r.t_capture, p_T_I=r.p_T_I, confidence=r.confidence)
            t0 = time.perf_counter()
            newest = self.predictor.window.newest_t if len(self.predictor.window) else None
            if newest is not None and r.t_capture - newest > self.cfg.mission.target_lost_s:
                self.predictor.reset()  # the target was lost: its old track predicts nothing
            if self.predictor.add(r.t_capture, r.p_T_I):
                times = r.t_capture + np.linspace(
                    0.0, self.cfg.bezier.horizon_s, PREDICTION_SAMPLES
                )
                self.state.prediction = self.predictor.predict(times)
            self.timings_ms["bezier_solve"].append((time.perf_counter() - t0) * 1e3)
        loop = asyncio.get_running_loop()
        self.state.perceived_frame = FrameStamp(
            seq=r.seq,
            t_capture=r.t_capture,
            t_arrival=r.t_capture + self.cfg.camera.latency_s,
            t_published=loop.time(),
        )

    async def run(self) -> None:
        """Feed the UKF's inputs and the pose history as samples arrive; publish the load."""
        loop = asyncio.get_running_loop()
        last_tension_t = last_vehicle_t = -np.inf
        previous: VehicleState | None = None
        while True:
            s = self.state
            v = s.vehicle
            if v.t > last_vehicle_t:
                last_vehicle_t = v.t
                if previous is not None:  # position_jump skips samples that are not newer
                    self._follow_jump(previous, v)
                if v.has_position:
                    previous = v
                self.poses.add(v)
            tension = s.tension
            if tension is not None and tension.t > last_tension_t:
                last_tension_t = tension.t
                self.ukf.add_input(tension.t, tension.tension_n, v.a_I)
            estimate = self.ukf.estimate(loop.time())
            if estimate is not None:
                s.load = estimate
            await asyncio.sleep(1.0 / INPUT_RATE_HZ)

    def _follow_jump(self, previous: VehicleState, new: VehicleState) -> None:
        """Shift the held target track by a jump of the position estimate (position_jump.py)."""
        jump = position_jump(previous, new, self.cfg.estimation.position_jump_m)
        if jump is None:
            return
        self.position_jumps += 1
        _log.warning(
            "position estimate jumped: target track shifted with it",
            jump_m=[round(float(c), 3) for c in jump],
            t=new.t_position,
        )
        self.poses.shift(jump)
        self.predictor.shift(jump)
        self.state.position_shift_I = self.state.position_shift_I + jump
        offset = np.array([jump[0], jump[1], 0.0])
        if self.state.target is not None:
            target = self.state.target
            self.state.target = dataclasses.replace(target, p_T_I=target.p_T_I + offset)
        if self.state.prediction is not None:
            pred = self.state.prediction
            self.state.prediction = dataclasses.replace(pred, p_T_I=pred.p_T_I + offset)

    def stats(self) -> dict[str, object]:
        """Detection counts and median/p99 timings per stage [ms]."""
        timing = {
            name: {
                "median": round(float(np.median(v)), 4),
                "p99": round(float(np.percentile(v, 99)), 4),
            }
            for name, v in self.timings_ms.items()
            if v
        }
        return {
            "frames": self.frames,
            "load_found": self.load_found,
            "target_found": self.target_found,
            "frames_without_pose": self.no_pose,
            "position_jumps": self.position_jumps,
            "frames_recorded": self.frame_log.frames_recorded,
            "redetections": self.tracker.stats.redetections,
            "timing_ms": timing,
        }
