"""The simulated world behind the application's real links, for one flight.

:class:`SimSession` starts the simulated autopilot and Arduino and hands out the ends the
application connects to: in real time a MAVLink UDP socket on loopback and a pty for the
Arduino, exactly as on the vehicle; in fast mode (a virtual-time loop) in-memory byte pipes that
carry the same MAVLink and serial frames.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import random
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.app.application import Application, summary_xy
from uavdrop.config import Config
from uavdrop.links.arduino import ArduinoLink
from uavdrop.links.net import open_stream
from uavdrop.links.transport import ByteStream, memory_pipe
from uavdrop.perception.camera import FrameSource
from uavdrop.sim.arduino import SimArduino
from uavdrop.sim.autopilot import SimAutopilot
from uavdrop.sim.camera_source import SimCameraSource
from uavdrop.sim.faults import (
    CpuHog,
    FaultClock,
    FaultyCamera,
    FaultyController,
    FaultyMavlinkStream,
    FaultySerialStream,
    garbage,
    pilot_command,
    pilot_mode_command,
)
from uavdrop.sim.firmware_board import FirmwareBoard
from uavdrop.sim.firmware_drive import board_problem, drive_firmware_board
from uavdrop.sim.px4 import make_sim_autopilot
from uavdrop.sim.renderer import SceneSnapshot
from uavdrop.sim.scenario import Fault
from uavdrop.sim.sitl import SitlCoupler, TeeStream, sitl_pilot_takes_off
from uavdrop.sim.truth import provide_truth
from uavdrop.sim.truth_log import WorldTruthLog
from uavdrop.sim.world import World
from uavdrop.state import Phase, SharedState

log = structlog.get_logger("uavdrop.sim")

STOP_TIMEOUT_S = 5.0
"""how long :meth:`SimSession.stop` waits for its cancelled tasks to end [s]"""

HIDDEN_OFFSET_M = 1e4
"""how far a hidden target is moved for the renderer [m]"""
MONITOR_HZ = 20.0
"""rate at which the session samples the truth for the summary's figures [Hz]"""
TOUCHDOWN_WAIT_S = 3.0
"""longest wait, after the application ended, for a released load to land [s] (a fall from
the release heights takes under 1.5 s)"""


@dataclass
class Metrics:
    """Figures of merit sampled from the truth during a flight."""

    max_load_angle_rad: float = 0.0
    """largest cable angle from the vertical while the load hung taut in the air [rad]"""
    track_max_load_angle_rad: float | None = None
    """the same, over the track phase before the release (the paper's swing while tracking;
    the release phase counts until the load is free) [rad]; None: never tracked"""
    tracking_sq_sum_m2: float = 0.0
    tracking_samples: int = 0
    target_speed_max_mps: float = 0.0


def scene_snapshot(
    world: World, cfg: Config, t: float, *, hide_target: bool = False
) -> SceneSnapshot:
    """What the camera photographs now: the world's truth, true at loop time ``t`` [s] (the loop's
    time, or ``[sim.sitl] lag_s`` before it in SITL flights).

    ``hide_target`` (the target_occluded fault) moves the target out of every view.
    """
    target = world.target
    # after the release the empty gripper hangs at the cable's end, taken as straight below
    cable_end_I = (
        world.p_I - np.array([0.0, 0.0, cfg.load.cable_length_m]) if world.released else world.p_L_I
    )
    return SceneSnapshot(
        t=t,
        p_I=world.p_I,
        R_I_B=world.R_I_B,
        target_xy_I=target.p_I[:2] + (HIDDEN_OFFSET_M if hide_target else 0.0),
        target_heading=target.heading_rad,
        box_size_m=cfg.target.box_size_m,
        box_height_m=cfg.target.height_m,
        target_colour_bgr=cfg.sim.camera.target_colour_bgr,
        p_L_I=world.p_L_I,
        cable_end_I=cable_end_I,
        v_I=world.v_I,
    )


@dataclass
class SimSession:
    """The simulated autopilot and Arduino of one flight; ``start()`` then ``stop()``."""

    cfg: Config
    fast: bool
    seed: int = 0
    faults: tuple[Fault, ...] = ()
    """the scenario's timed faults, counted from :meth:`start`"""
    sitl_url: str | None = None
    """fly an external SITL's vehicle (one-way coupling, ``sim/sitl.py``) instead of ours"""
    sitl: SitlCoupler | None = None
    """the coupling to the SITL, once started"""
    fault_clock: FaultClock = field(init=False)
    world: World | None = None
    autopilot: SimAutopilot | None = None
    arduino: SimArduino | None = None
    """the Python model of the board (``[sim] board = "model"``)"""
    firmware: FirmwareBoard | None = None
    """the real firmware in simavr (``[sim] board = "firmware"``)"""
    camera: FrameSource | None = None
    """the rendered downward camera (faults applied), once started (None: render_camera off)"""
    metrics: Metrics = field(default_factory=Metrics)
    gripper_opened_s: float | None = None
    """when the simulated gripper first opened, from :meth:`start` [s] (None: never)"""
    errors: list[str] = field(default_factory=list)
    """simulated components that raised or stopped (a bug in the simulator, never expected)"""
    _rng: random.Random = field(default_factory=random.Random)
    _tasks: list[asyncio.Task[Any]] = field(default_factory=list)
    _streams: list[ByteStream] = field(default_factory=list)
    _tmp: tempfile.TemporaryDirectory[str] | None = None
    _sitl_stream: ByteStream | None = None
    _hogs: list[CpuHog] = field(default_factory=list)

    async def start(self, state: SharedState) -> tuple[ByteStream, ArduinoLink]:
        """Start the world; returns the application's MAVLink stream and its Arduino link.

        With ``[sim] render_camera``, :attr:`camera` is then the camera the application reads.
        """
        cfg = self.cfg
        loop = asyncio.get_running_loop()
        self.fault_clock = FaultClock(self.faults, loop.time())
        ap_end: ByteStream
        app_end: ByteStream
        if self.sitl_url is not None:
            return await self._start_sitl(state, self.sitl_url)
        if self.fast:
            ap_end, app_end = memory_pipe()
        else:
            server = await open_stream("udpin:127.0.0.1:0")
            address = server.local_address
            if address is None:
                raise RuntimeError("the simulated autopilot's UDP socket has no address")
            ap_end = server
            app_end = await open_stream(f"udpout:127.0.0.1:{address[1]}")
        self._streams += [ap_end, app_end]
        world = World.from_config(cfg)
        self.world = world
        faulty_ap_end = FaultyMavlinkStream(ap_end, self.fault_clock, self.seed)
        self.autopilot = make_sim_autopilot(faulty_ap_end, cfg, world, on_release=self._release)
        self._tasks.append(loop.create_task(self.autopilot.run(), name="sim_autopilot"))
        link = await self._start_world(state, world)
        for task in self._tasks:
            task.add_done_callback(self._task_done)
        return app_end, link

    async def _start_world(self, state: SharedState, world: World) -> ArduinoLink:
        """The Arduino, camera, truth, monitor and fault tasks around ``world``; the link."""
        cfg = self.cfg
        loop = asyncio.get_running_loop()
        if cfg.sim.board == "firmware":
            link = await self._start_firmware(state, world)
        else:
            link = self._start_model_board(state, world)
        clock = self.fault_clock
        lag = self.world_lag_s
        if cfg.sim.render_camera:
            source = SimCameraSource.from_config(
                cfg,
                lambda: scene_snapshot(
                    world,
                    cfg,
                    loop.time() - lag,
                    hide_target=clock.active("target_occluded", loop.time()) is not None,
                ),
                scene_lag_s=lag,
            )
            self.camera = FaultyCamera(source, clock)
        self._tasks += [
            loop.create_task(self._monitor(state), name="sim_monitor"),
            loop.create_task(self._timed_faults(), name="sim_faults"),
        ]
        if cfg.estimation.source == "truth":
            self._tasks.append(
                loop.create_task(
                    provide_truth(world, state, cfg, self.target_visible, lag_s=lag),
                    name="truth",
                )
            )
        return link

    def _start_model_board(self, state: SharedState, world: World) -> ArduinoLink:
        """The board's Python model, over a pty in real time, a memory pipe in fast mode."""
        cfg = self.cfg
        arduino = SimArduino(
            cfg.sim, lambda: world.tension_n, seed=self.seed, on_release=self._release
        )
        self.arduino = arduino
        if self.fast:
            board_end, link_end = memory_pipe()
            self._streams += [board_end, link_end]
            arduino.attach(FaultySerialStream(board_end, self.fault_clock, self.seed))
            link = ArduinoLink.over_stream(cfg.links, state, link_end)
        else:
            self._tmp = tempfile.TemporaryDirectory(prefix="uavdrop-sim-")
            port_path = arduino.open_pty(Path(self._tmp.name), "ttyACM0")
            link = ArduinoLink(replace(cfg.links, arduino_port=port_path), state)
        self._tasks.append(
            asyncio.get_running_loop().create_task(arduino.run(), name="sim_arduino")
        )
        return link

    async def _start_firmware(self, state: SharedState, world: World) -> ArduinoLink:
        """The real firmware in simavr behind a pty (``[sim] board = "firmware"``)."""
        cfg = self.cfg
        problem = board_problem(cfg.sim, (f.kind for f in self.faults), fast=self.fast)
        if problem is not None:
            raise ValueError(problem)
        self._tmp = tempfile.TemporaryDirectory(prefix="uavdrop-sim-")
        board = FirmwareBoard(
            eeprom=Path(self._tmp.name) / "eeprom.bin",
            outlive_log=Path(cfg.sim.board_log) if cfg.sim.board_log else None,
        )
        port_path = await board.start()
        self.firmware = board
        self._tasks.append(
            asyncio.get_running_loop().create_task(
                drive_firmware_board(
                    board,
                    lambda: world.tension_n,
                    cfg.sim,
                    seed=self.seed,
                    on_release=self._release,
                ),
                name="sim_firmware",
            )
        )
        return ArduinoLink(replace(cfg.links, arduino_port=port_path), state)

    def _release(self) -> None:
        """The gripper was commanded open (either backend): note when; the jaws free the load
        ``[sim] gripper_open_s`` later."""
        assert self.world is not None
        loop = asyncio.get_running_loop()
        if self.gripper_opened_s is None:
            self.gripper_opened_s = loop.time() - self.fault_clock.t0
        loop.call_later(self.cfg.sim.gripper_open_s, self.world.release)

    async def _start_sitl(self, state: SharedState, url: str) -> tuple[ByteStream, ArduinoLink]:
        """The world around an external SITL: its telemetry moves our pinned vehicle."""
        cfg = self.cfg
        world = World.from_config(cfg)
        self.world = world
        coupler = SitlCoupler(world, cfg.sim.physics_hz, self.world_lag_s)
        self.sitl = coupler
        stream = TeeStream(await open_stream(url, cfg.links.mavlink_baud), coupler)
        self._streams.append(stream)
        self._sitl_stream = stream
        link = await self._start_world(state, world)
        self._tasks.append(asyncio.get_running_loop().create_task(coupler.run(), name="sitl"))
        for task in self._tasks:
            task.add_done_callback(self._task_done)
        return stream, link

    @property
    def world_lag_s(self) -> float:
        """How far the world runs behind the loop clock [s]: ``[sim.sitl] lag_s`` against a
        SITL (its states arrive late), else 0."""
        return self.cfg.sim.sitl.lag_s if self.sitl_url is not None else 0.0

    def target_visible(self, t: float) -> bool:
        """Whether the camera could see the target at loop time ``t`` (camera faults)."""
        return not any(
            self.fault_clock.active(kind, t) is not None
            for kind in ("camera_loss", "camera_freeze", "target_occluded")
        )

    def attach(self, app: Application) -> None:
        """Let the faults that act inside the application (controller failure, overrun) reach it."""
        clock = self.fault_clock
        app.controller_filter = lambda c: FaultyController(c, clock)
        app.fault_delay_s = lambda t: FaultyController.overrun_at(clock, t)

    async def _timed_faults(self) -> None:
        """Faults that happen at an instant: pilot takeover; on a pty, unplug and garbage."""
        loop = asyncio.get_running_loop()
        arduino = self.arduino  # None with the firmware board, which refuses the serial faults
        pending = sorted(self.faults, key=lambda f: f.t_s)
        unplugged_until: float | None = None
        gust_now: Fault | None = None
        while True:
            now = loop.time()
            gust = self.fault_clock.active("gust", now)
            if gust is not gust_now:
                self._set_gust(gust)
                gust_now = gust
            rel = now - self.fault_clock.t0
            while pending and pending[0].t_s <= rel:
                fault = pending.pop(0)
                if fault.kind == "pilot_takeover" and self.autopilot is not None:
                    mode = str(fault.params.get("mode", "LOITER"))
                    log.warning("fault: pilot takes over", mode=mode)
                    self.autopilot.handle_bytes(pilot_mode_command(mode), None)
                elif fault.kind == "cpu_hog" and not self.fast:
                    log.warning("fault: CPU hog", processes=fault.params.get("processes", 1))
                    self._hogs.append(CpuHog.of(fault))
                elif fault.kind == "loadcell_unplug" and not self.fast and arduino is not None:
                    arduino.unplug()
                    unplugged_until = now + fault.duration_s
            if unplugged_until is not None and now >= unplugged_until and arduino is not None:
                arduino.replug()
                unplugged_until = None
            garbling = self.fault_clock.active("serial_garbage", now) is not None
            if not self.fast and garbling and arduino is not None:
                arduino.inject(garbage(self._rng))
            await asyncio.sleep(0.05)

    def _set_gust(self, fault: Fault | None) -> None:
        """Blow the ``gust`` fault's wind (None: stop it) on top of the world's own wind."""
        assert self.world is not None
        if fault is None:
            self.world.wind.set_extra((0.0, 0.0, 0.0))
            return
        speed = float(fault.params.get("speed_mps", 10.0))
        heading = math.radians(float(fault.params.get("direction_deg", 0.0)))
        log.warning("fault: wind gust", speed_mps=speed, direction_deg=math.degrees(heading))
        self.world.wind.set_extra((speed * math.cos(heading), speed * math.sin(heading), 0.0))

    def _sitl_summary(self) -> dict[str, Any]:
        """What the SITL coupling saw, for ``summary.json``."""
        assert self.sitl is not None
        c = self.sitl
        return {
            "sitl_messages": c.messages,
            "sitl_world_steps_extrapolated": c.extrapolated,
            "sitl_world_source": c.source,
            "sitl_truth_messages": c.truth.received,
            "sitl_world_offset_xy_I": None if c.offset_I is None else list(c.offset_I),
            "sitl_clock_drift": round(c.clock.drift, 6),
            "sitl_ground_z_m": round(c.ground.z_ground_m, 3),
        }

    async def pilot_takes_off(self, alt_m: float) -> None:
        """A simulated pilot arms, takes off to ``alt_m`` and holds in LOITER (for dry runs)."""
        if self.sitl is not None:
            assert self._sitl_stream is not None
            await sitl_pilot_takes_off(
                self._sitl_stream, self.sitl, self.cfg.links.autopilot, alt_m
            )
            return
        assert self.autopilot is not None
        ap = self.autopilot
        while not ap.ekf_ready:
            await asyncio.sleep(0.1)
        ap.handle_bytes(pilot_mode_command("GUIDED"), None)
        while not ap.armed:
            ap.handle_bytes(pilot_command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), None)
            await asyncio.sleep(0.5)
        ap.handle_bytes(pilot_command(mavlink2.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, alt_m), None)
        while ap.airframe.p_I[2] < 0.95 * alt_m:
            await asyncio.sleep(0.1)
        ap.handle_bytes(pilot_mode_command("LOITER"), None)

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        if task.cancelled():
            return
        exc = task.exception()
        why = f"raised {exc!r}" if exc is not None else "stopped"
        self.errors.append(f"{task.get_name()} {why}")
        log.error("simulated component failed", task=task.get_name(), why=why, exc_info=exc)

    async def _monitor(self, state: SharedState) -> None:
        assert self.world is not None
        world, m = self.world, self.metrics
        cable_m = self.cfg.load.cable_length_m
        while True:
            tracking = state.phase in (Phase.TRACK, Phase.RELEASE) and not world.released
            if tracking and m.track_max_load_angle_rad is None:
                m.track_max_load_angle_rad = 0.0
            if not world.released and world.tension_n > 0 and world.p_I[2] > cable_m + 0.5:
                n_I = world.n_I
                angle = math.acos(min(1.0, -float(n_I[2])))
                m.max_load_angle_rad = max(m.max_load_angle_rad, angle)
                if tracking and m.track_max_load_angle_rad is not None:
                    m.track_max_load_angle_rad = max(m.track_max_load_angle_rad, angle)
            if state.phase == Phase.TRACK:
                d = world.p_L_I[:2] - world.target.p_I[:2]
                m.tracking_sq_sum_m2 += float(d @ d)
                m.tracking_samples += 1
            m.target_speed_max_mps = max(m.target_speed_max_mps, world.target.speed_mps)
            await asyncio.sleep(1.0 / MONITOR_HZ)

    def truth_log(self) -> WorldTruthLog:
        """The world's truth for the flight log, sampled at the control rate (after ``start``)."""
        assert self.world is not None
        return WorldTruthLog(self.world, self.cfg.control.rate_hz, self.world_lag_s)

    def summary(self) -> dict[str, Any]:
        """The world's figures for ``summary.json`` (issue 3's keys)."""
        assert self.world is not None
        world, m = self.world, self.metrics
        landing, crossing = world.landing, world.top_crossing
        return {
            "released": world.released,
            "miss_distance_m": None if landing is None else round(landing.miss_distance_m, 4),
            "landed_in_box": bool(landing is not None and landing.in_box),
            "landing_xy_I": None if landing is None else summary_xy(landing.p_I),
            "box_centre_at_landing_xy_I": None
            if landing is None
            else summary_xy(landing.box_centre_I),
            "top_crossing_xy_I": None if crossing is None else summary_xy(crossing.p_I),
            "box_centre_at_top_crossing_xy_I": None
            if crossing is None
            else summary_xy(crossing.box_centre_I),
            "max_load_angle_deg": round(math.degrees(m.max_load_angle_rad), 3),
            "track_max_load_angle_deg": None
            if m.track_max_load_angle_rad is None
            else round(math.degrees(m.track_max_load_angle_rad), 3),
            "tracking_rms_m": (
                round(math.sqrt(m.tracking_sq_sum_m2 / m.tracking_samples), 4)
                if m.tracking_samples
                else None
            ),
            "target_speed_max_mps": round(m.target_speed_max_mps, 3),
            "slack_events": world.slack_events,
            "gripper_opened_s": (
                None if self.gripper_opened_s is None else round(self.gripper_opened_s, 3)
            ),
            "sim_errors": list(self.errors),
            **(self._sitl_summary() if self.sitl is not None else {}),
        }

    async def settle(self, timeout_s: float = TOUCHDOWN_WAIT_S) -> None:
        """Once the application has ended, let a load already released reach the ground (the
        summary's touchdown), waiting at most ``timeout_s`` [s]: a mission that ends at the
        moment of a release (a takeover by the autopilot) still has its touchdown measured."""
        if self.world is None or self.gripper_opened_s is None:
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while self.world.landing is None and loop.time() < deadline:
            await asyncio.sleep(1.0 / MONITOR_HZ)

    async def stop(self) -> None:
        """Stop the simulated components and release sockets, pipes and the pty."""
        if self.camera is not None:
            self.camera.close()
        for hog in self._hogs:
            hog.stop()
        for task in self._tasks:
            task.cancel()
        if self._tasks:
            _, stuck = await asyncio.wait(self._tasks, timeout=STOP_TIMEOUT_S)
            for task in stuck:  # a bug: say so rather than hang the flight's end
                self.errors.append(f"{task.get_name()} did not stop when cancelled")
                log.error("simulated component did not stop", task=task.get_name())
        if self.arduino is not None:
            self.arduino.unplug()
        if self.firmware is not None:
            await self.firmware.stop()
        for stream in self._streams:
            with contextlib.suppress(Exception):
                stream.close()
        if self._tmp is not None:
            self._tmp.cleanup()
