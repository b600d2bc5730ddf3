"""The application: one asyncio loop, one task per job, a supervisor, the setpoint stream.

:class:`Application` owns the shared state and the links, starts the link, control, supervisor
and watchdog tasks, and runs a mission (``mission.py``) that moves through the phases. A task
that fails becomes a failsafe (hold, then land); SIGINT/SIGTERM stop the setpoint stream and
leave the vehicle holding position in the autopilot's own LOITER mode.
"""

from __future__ import annotations

import asyncio
import math
import signal
import time
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, Protocol

import structlog

from uavdrop import clock
from uavdrop.app.realtime import ControlTiming, apply_scheduling
from uavdrop.app.service import sd_notify, watchdog_interval_s
from uavdrop.app.supervisor import Supervisor
from uavdrop.config import Config
from uavdrop.control.failure import ControllerError
from uavdrop.links.autopilot import AutopilotLink, CommandError
from uavdrop.perception.camera import Frame, FrameSource
from uavdrop.state import FrameStamp, Phase, Setpoint, SharedState, Vec

log = structlog.get_logger("uavdrop.app")

AUTOPILOT_WARNINGS_KEPT = 20
"""the autopilot's newest warnings kept in the summary (why it took over, if it did)"""


class Controller(Protocol):
    """Turns the shared state into the next setpoint."""

    def update(self, t: float, state: SharedState) -> Setpoint:
        """The setpoint to send now [ENU/FLU rad, m/s]."""


class Mission(Protocol):
    """A sequence of phases flown by the application."""

    async def fly(self, app: Application) -> str:
        """Fly until done; returns the outcome ("landed", "failsafe_landed", ...)."""


class ArduinoLinkLike(Protocol):
    """The part of the Arduino link the application drives."""

    async def run(self) -> None:
        """Receive tension and acks forever."""


class GripperLike(Protocol):
    """The gripper, whichever backend drives it (Arduino servo or autopilot)."""

    async def open_gripper(self) -> bool:
        """Open; True once acknowledged."""

    async def close_gripper(self) -> bool:
        """Close; True once acknowledged."""


class Reporter(Protocol):
    """Tells a ground station what the companion is doing (``links/gcs.py``)."""

    def phase(self, name: str, why: str) -> None:
        """A phase change."""

    def release(self, miss_m: float | None = None, height_m: float | None = None) -> None:
        """The gripper was commanded open."""

    def failsafe(self, reason: str) -> None:
        """A failsafe took over."""


def summary_xy(p_I: Vec | None) -> list[float] | None:
    """The horizontal part of a position in I [m], rounded to 0.1 mm, for ``summary.json``."""
    return None if p_I is None else [round(float(p_I[0]), 4), round(float(p_I[1]), 4)]


@dataclass
class FlightSummary:
    """What a flight did, written to ``summary.json``."""

    outcome: str
    phases: list[tuple[str, float]]
    sim_time_s: float
    wall_time_s: float
    setpoints_sent: int
    link_errors: dict[str, int]
    failsafe_reason: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The JSON object of ``summary.json``."""
        out: dict[str, Any] = {
            "outcome": self.outcome,
            "phases": [[name, round(t, 3)] for name, t in self.phases],
            "sim_time_s": round(self.sim_time_s, 3),
            "wall_time_s": round(self.wall_time_s, 3),
            "setpoints_sent": self.setpoints_sent,
            "link_errors": self.link_errors,
            "failsafe_reason": self.failsafe_reason,
        }
        out.update(self.extra)
        return out


class Application:
    """The flight application: links, tasks, supervisor, setpoint stream and a mission."""

    def __init__(
        self,
        cfg: Config,
        state: SharedState,
        autopilot: AutopilotLink,
        controller: Controller,
        arduino: ArduinoLinkLike | None = None,
        *,
        camera: FrameSource | None = None,
        gripper: GripperLike | None = None,
        fast: bool = False,
    ) -> None:
        self.cfg = cfg
        self.state = state
        self.autopilot = autopilot
        self.arduino = arduino
        self.controller_filter: Callable[[Controller], Controller] | None = None
        """wraps each controller the mission installs (fault injection in simulation)"""
        self.fault_delay_s: Callable[[float], float] | None = None
        """extra compute time of the control step at a time (fault injection) [s]"""
        self.overruns = 0
        """control steps in a row over the time limit (writer: the control task)"""
        self._controller = controller
        self.camera = camera
        self.gripper = gripper
        """the gripper backend (None: no gripper, nothing can be released)"""
        self.reporter: Reporter | None = None
        """the ground-station reporter, if any"""
        self.on_frame: Callable[[Frame], Awaitable[None]] | None = None
        """the perception stage, called with each camera frame (None: frames are only counted)"""
        self.frames_received = 0
        """camera frames that reached the application (writer: the camera task)"""
        self.fast = fast
        """whether a virtual clock drives the loop (simulation only)"""
        measured = fast and cfg.sim.fast_charge == "measured"
        self.cpu_scale: float | None = cfg.sim.cpu_scale if measured else None
        """fast mode with measured charges: CPU time of the application's tasks × this is
        virtual time (None: real time, or fixed charges)"""
        self.control_charge_s = cfg.sim.fast_control_ms / 1e3 if fast and not measured else 0.0
        """virtual time a control step costs in fast mode with fixed charges [s]"""
        self.timing = ControlTiming()
        """deadlines, compute times and frame latencies of the control task"""
        self._newest_frame: Frame | None = None
        self._frame_arrived = asyncio.Event()
        self._frame_used: FrameStamp | None = None
        self.streaming = False
        """whether the control task sends setpoints (set by the mission)"""
        self.failsafe_reason = ""
        """why the application took over, empty while all is well"""
        self.failsafe_event = asyncio.Event()
        self.stop_event = asyncio.Event()
        self.supervisor = Supervisor(cfg.safety.stall_timeout_s, self._on_task_failure)
        self.t0 = 0.0
        self.extra_tasks: list[tuple[str, Callable[[], Any]]] = []
        """(name, coroutine factory) of further tasks to run beside the core ones, forever"""
        self.one_shot_tasks: list[tuple[str, Callable[[], Any]]] = []
        """(name, coroutine factory) of further tasks that end when their work is done"""

    # -- time and phases ---------------------------------------------------------------------
    def now(self) -> float:
        """The loop's clock [s]."""
        return asyncio.get_running_loop().time()

    def set_phase(self, phase: Phase, why: str) -> None:
        """Enter ``phase`` (the mission task is the only caller), logging the condition met."""
        if phase == self.state.phase and self.state.phase_log:
            return
        self.state.phase = phase
        self.state.phase_log.append((phase.value, self.now() - self.t0, why))
        log.info("phase", phase=phase.value, why=why, t=round(self.now() - self.t0, 3))
        if self.reporter is not None:
            self.reporter.phase(phase.value, why)

    # -- failsafe ----------------------------------------------------------------------------
    def trigger_failsafe(self, reason: str) -> None:
        """Ask the mission to hold then land; the first reason is kept."""
        if not self.failsafe_reason:
            self.failsafe_reason = reason
            self.state.health.failsafe_reason = reason
            log.error("failsafe", reason=reason)
            if self.reporter is not None:
                self.reporter.failsafe(reason)
        self.failsafe_event.set()

    async def _on_task_failure(self, name: str, reason: str) -> None:
        self.trigger_failsafe(f"task {name} {reason}")

    # -- tasks -------------------------------------------------------------------------------
    async def _control_task(self) -> None:
        """Steps on the loop's monotonic clock, on a fixed grid of ticks: a step that starts a
        whole period late skips the ticks it missed instead of catching up in a burst (what is
        late or missed while setpoints stream is counted in :attr:`timing`)."""
        period = 1.0 / self.cfg.control.rate_hz
        loop = asyncio.get_running_loop()
        timing = self.timing
        next_t = loop.time()
        while True:
            self.supervisor.beat("control")
            now = loop.time()
            late = now - next_t
            if late >= period:
                missed = int(late // period)
                timing.missed_periods += missed if self.streaming else 0
                next_t += missed * period
                late -= missed * period
            if self.streaming:
                timing.lateness_s.append(late)
                vehicle = self.state.vehicle
                if vehicle.mode != "GUIDED" and now - vehicle.t < self.cfg.safety.link_timeout_s:
                    # A pilot (or the autopilot's own failsafe) took over: never fight it.
                    self.streaming = False
                    self.trigger_failsafe(f"mode changed to {vehicle.mode}: pilot took over")
                else:
                    await self._control_step(now, deadline=next_t + period)
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    async def _control_step(self, now: float, deadline: float) -> None:
        """One setpoint: compute, pay its time (virtual in fast mode), send, check overruns.

        An overrun is a step whose compute is over ``[nmpc] time_limit_ms`` (the controller's
        own CPU time, so a preempted step on a busy CPU is not one; in fast mode the charged
        time) or whose setpoint went out after ``deadline``, the next tick.
        """
        stamp = self.state.perceived_frame
        start, start_cpu = time.perf_counter(), time.thread_time()
        try:
            sp = self.controller.update(now, self.state)
        except ControllerError as exc:
            self.trigger_failsafe(f"controller failed: {exc}")
            return
        cpu_s = time.thread_time() - start_cpu
        self.timing.update_wall_ms.append((time.perf_counter() - start) * 1e3)
        self.timing.update_cpu_ms.append(cpu_s * 1e3)
        if not all(math.isfinite(x) for x in (sp.roll, sp.pitch, sp.yaw, sp.climb_mps)):
            # never send it (the link would refuse it anyway): a controller failure, not a crash
            self.trigger_failsafe(
                f"controller failed: non-finite setpoint roll {sp.roll}, pitch {sp.pitch}, "
                f"yaw {sp.yaw}, climb {sp.climb_mps} m/s"
            )
            return
        extra = self.fault_delay_s(now) if self.fault_delay_s is not None else 0.0
        if self.control_charge_s or extra:
            await asyncio.sleep(self.control_charge_s + extra)
        self.state.setpoint = sp
        self.autopilot.send_setpoint(sp)
        t_wire = self.now()
        if stamp is not None and stamp is not self._frame_used:
            self._frame_used = stamp
            self.timing.frame_to_setpoint.append((stamp, t_wire))
        # fixed charges judge the charged time only, so results do not depend on the machine
        fixed = self.fast and self.cpu_scale is None
        compute_s = 0.0 if fixed else cpu_s * (self.cpu_scale or 1.0)
        step_ms = (compute_s + self.control_charge_s + extra) * 1e3
        late_ms = (t_wire - deadline) * 1e3
        if step_ms > self.cfg.nmpc.time_limit_ms or late_ms > 0.0:
            self.overruns += 1
            self.timing.overruns += 1
            if self.overruns >= self.cfg.safety.max_consecutive_overruns:
                why = f"last {step_ms:.1f} ms" if late_ms <= 0 else f"last {late_ms:.1f} ms late"
                self.trigger_failsafe(
                    f"controller overran its {self.cfg.nmpc.time_limit_ms} ms budget or its "
                    f"period {self.overruns} steps in a row ({why})"
                )
        else:
            self.overruns = 0

    @property
    def controller(self) -> Controller:
        """The controller the control task runs (the mission picks it per phase)."""
        return self._controller

    @controller.setter
    def controller(self, controller: Controller) -> None:
        self._controller = (
            self.controller_filter(controller) if self.controller_filter else controller
        )

    async def _camera_task(self, camera: FrameSource) -> None:
        """Take every frame as it arrives; keep only the newest for perception (never a queue:
        a frame that waited behind a slow one is stale, and is dropped, counted)."""
        while True:
            frame = await camera.next_frame()
            self.frames_received += 1
            if self._newest_frame is not None:
                self.timing.frames_dropped += 1
            self._newest_frame = frame
            self._frame_arrived.set()

    async def _perception_task(self, on_frame: Callable[[Frame], Awaitable[None]]) -> None:
        """Process the newest frame, then wait for the next one to arrive."""
        while True:
            await self._frame_arrived.wait()
            self._frame_arrived.clear()
            frame, self._newest_frame = self._newest_frame, None
            if frame is not None:
                await on_frame(frame)

    async def _link_watch_task(self) -> None:
        """MAVLink link loss while flying becomes a failsafe."""
        while True:
            self.supervisor.beat("link_watch")
            await asyncio.sleep(0.1)
            v = self.state.vehicle
            age = self.now() - v.t
            if v.armed and age > self.cfg.safety.link_timeout_s:
                self.trigger_failsafe(f"MAVLink link lost ({age:.1f} s without telemetry)")
            # the autopilot's position (p_I) drifts without a fix, jumps with a glitching one
            for since, what in (
                (v.t_gps_fix_lost, f"GPS fix type {v.gps_fix}"),
                (v.t_ekf_doubt, "the autopilot's EKF reports a GPS glitch or no position"),
            ):
                if (
                    v.armed
                    and since is not None
                    and self.now() - since > self.cfg.safety.gps_loss_s
                ):
                    self.trigger_failsafe(
                        f"position estimate lost: {what} for {self.now() - since:.1f} s"
                    )

    async def _systemd_watchdog_task(self, interval: float) -> None:
        while True:
            sd_notify("WATCHDOG=1")
            await asyncio.sleep(interval)

    def _install_signal_handlers(self) -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self._on_signal, sig)
            except (NotImplementedError, RuntimeError):  # not the main thread
                return

    def _on_signal(self, sig: int) -> None:
        log.warning("stop requested", signal=signal.Signals(sig).name)
        self.streaming = False
        self.stop_event.set()

    # -- the flight --------------------------------------------------------------------------
    async def run(self, mission: Mission) -> FlightSummary:
        """Start the tasks, fly ``mission``, stop the tasks and summarise."""
        loop = asyncio.get_running_loop()
        if not self.fast:
            self.timing.scheduling = apply_scheduling(self.cfg.control, loop)
        self.t0 = loop.time()
        wall0 = time.perf_counter()
        sup = self.supervisor
        charged = self._charged
        sup.spawn("autopilot_link", charged(self.autopilot.run()))
        if self.arduino is not None:
            sup.spawn("arduino_link", charged(self.arduino.run()))
        sup.spawn("control", charged(self._control_task()), watched=True)
        sup.spawn("link_watch", charged(self._link_watch_task()), watched=True)
        sup.spawn("supervisor", sup.watch())
        if self.camera is not None:
            sup.spawn("camera", charged(self._camera_task(self.camera)))
            if self.on_frame is not None:  # it charges its own work (image work is off-loop)
                sup.spawn("perception", self._perception_task(self.on_frame))
        for name, factory in self.extra_tasks:
            sup.spawn(name, charged(factory()))
        for name, factory in self.one_shot_tasks:
            sup.spawn(name, factory(), forever=False)
        interval = watchdog_interval_s()
        if interval is not None:
            sup.spawn("systemd_watchdog", self._systemd_watchdog_task(interval))
        self._install_signal_handlers()
        sd_notify("READY=1")
        fly = loop.create_task(charged(mission.fly(self)), name="mission")
        stop = loop.create_task(self.stop_event.wait(), name="stop")
        try:
            done, _ = await asyncio.wait({fly, stop}, return_when=asyncio.FIRST_COMPLETED)
            if fly in done:
                outcome = fly.result()
            else:
                fly.cancel()
                await asyncio.gather(fly, return_exceptions=True)
                outcome = "stopped_holding"
                try:
                    await self.autopilot.set_mode("LOITER")
                except CommandError as exc:
                    log.error(
                        "LOITER refused after stop; the vehicle levels and drifts", error=str(exc)
                    )
                    outcome = "stopped_drifting"
        finally:
            stop.cancel()
            self.streaming = False
            sd_notify("STOPPING=1")
            await sup.stop()
        health = self.state.health
        return FlightSummary(
            outcome=outcome,
            phases=[(name, since) for name, since, _ in self.state.phase_log],
            sim_time_s=loop.time() - self.t0,
            wall_time_s=time.perf_counter() - wall0,
            setpoints_sent=health.setpoints_sent,
            link_errors={
                "mavlink": health.mavlink_errors,
                "mavlink_foreign": health.mavlink_foreign,
                "arduino": health.arduino_errors,
                "arduino_reconnects": health.arduino_reconnects,
            },
            failsafe_reason=self.failsafe_reason,
            extra={
                "phase_reasons": [why for _, _, why in self.state.phase_log],
                "frames_received": self.frames_received,
                "frames_dropped_stale": self.timing.frames_dropped,
                "control_missed_periods": self.timing.missed_periods,
                "control_overruns": self.timing.overruns,
                **({"scheduling": self.timing.scheduling} if self.timing.scheduling else {}),
                **self._charged_summary(loop),
                "nmpc_fallbacks": health.nmpc_fallbacks,
                "nmpc_limit_hits": health.nmpc_limit_hits,
                "setpoints_withheld": health.setpoints_withheld,
                "autopilot_warnings": [
                    [round(t - self.t0, 3), text]
                    for t, text in health.autopilot_warnings[-AUTOPILOT_WARNINGS_KEPT:]
                ],
            },
        )

    def _charged_summary(self, loop: asyncio.AbstractEventLoop) -> dict[str, Any]:
        """Measured fast mode: the virtual time each task was charged [s], for summary.json."""
        if self.cpu_scale is None or not isinstance(loop, clock.VirtualTimeLoop):
            return {}
        return {"charged_s": {k: round(v, 4) for k, v in sorted(loop.charged_s.items())}}

    def _charged(self, coro: Coroutine[Any, Any, Any]) -> Coroutine[Any, Any, Any]:
        """``coro`` with its CPU time × ``cpu_scale`` charged (measured fast mode), else as is."""
        return coro if self.cpu_scale is None else clock.charged(coro, self.cpu_scale)

    async def wait_until(
        self, condition: Callable[[], bool], timeout: float, poll_s: float = 0.05
    ) -> bool:
        """Wait until ``condition()`` holds (True) or ``timeout`` passes or a failsafe (False)."""
        deadline = self.now() + timeout
        while not condition():
            if self.failsafe_event.is_set() or self.now() > deadline:
                return False
            await asyncio.sleep(poll_s)
        return True
