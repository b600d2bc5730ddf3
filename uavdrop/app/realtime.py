"""Real time on a shared CPU: who runs at which priority, and what the control task's timing was.

The loop thread runs control, MAVLink and the Arduino line; it asks for ``[control]
sched_policy`` (SCHED_FIFO by default) at ``sched_priority``, so a busy CPU (other processes,
our own image work) never makes a setpoint or a telemetry read wait. Image work runs in the
loop's default executor, whose threads take SCHED_FIFO at ``image_priority``, below the loop
thread, before they take any work (0: SCHED_OTHER): frames are what is dropped first when the
CPU is short, and a GIL-holding image thread is never preempted by other processes while the
loop thread waits for the GIL (docs/realtime.md).
Where the real-time class is not permitted (no CAP_SYS_NICE, no LimitRTPRIO) the process stays
at normal priority and says so once. The GIL is shared still: ``gil_switch_ms`` bounds how long
a NumPy-bound image thread keeps it while the loop thread waits.
"""

from __future__ import annotations

import asyncio
import os
import sys
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import structlog

from uavdrop.config import ControlConfig
from uavdrop.state import FrameStamp

log = structlog.get_logger("uavdrop.app")

IMAGE_WORKERS = 2
"""threads of the default executor (frame processing, a real camera's grabbing)"""

TIMING_SAMPLES = 30_000
"""control steps whose timing is kept (10 min at 50 Hz), the newest"""

_POLICIES = {"fifo": "SCHED_FIFO", "rr": "SCHED_RR", "other": "SCHED_OTHER"}


def _lower_image_thread(policy: int, priority: int) -> None:
    """Executor initializer: this worker takes ``policy`` at ``priority``, below the loop's."""
    if hasattr(os, "sched_setscheduler"):
        try:  # Linux schedules threads one by one: this is the calling thread's class
            os.sched_setscheduler(threading.get_native_id(), policy, os.sched_param(priority))
        except OSError as exc:  # a seccomp filter may forbid it; the work still runs
            log.warning("image thread keeps its scheduling", error=str(exc))


def apply_scheduling(cfg: ControlConfig, loop: asyncio.AbstractEventLoop) -> str:
    """Give the calling (loop) thread its policy, the image workers theirs; return what held.

    Returns the policy the loop thread runs with (e.g. ``"SCHED_FIFO 20"``, or ``"SCHED_OTHER"``
    when the real-time class was refused).
    """
    sys.setswitchinterval(cfg.gil_switch_ms / 1e3)
    realtime = cfg.sched_policy != "other" and hasattr(os, "sched_setscheduler")
    if realtime:
        name = _POLICIES[cfg.sched_policy]
        try:
            os.sched_setscheduler(0, getattr(os, name), os.sched_param(cfg.sched_priority))
        except OSError as exc:
            realtime = False
            log.warning(
                "real-time scheduling refused: control runs at normal priority and may be late "
                "on a busy CPU (run as the systemd service, or grant CAP_SYS_NICE / LimitRTPRIO)",
                policy=name,
                priority=cfg.sched_priority,
                error=str(exc),
            )
    # Image threads at a real-time priority below the loop's, not at normal priority: one that
    # holds the GIL must never wait behind other processes while the loop thread waits for it.
    image = min(cfg.image_priority, cfg.sched_priority - 1) if realtime else 0
    loop.set_default_executor(
        ThreadPoolExecutor(
            IMAGE_WORKERS,
            thread_name_prefix="uavdrop-image",
            initializer=_lower_image_thread,
            initargs=(os.SCHED_FIFO if image else os.SCHED_OTHER, image),
        )
    )
    if not realtime:
        return "SCHED_OTHER"
    log.info("real-time scheduling", policy=name, priority=cfg.sched_priority)
    return f"{name} {cfg.sched_priority}"


def _recent() -> deque[Any]:
    return deque(maxlen=TIMING_SAMPLES)


@dataclass
class ControlTiming:
    """What the control task's deadlines looked like (writer: the control task), for the
    real-time bench and ``summary.json``; times on the loop clock."""

    lateness_s: deque[float] = field(default_factory=_recent)
    """how late each step started after its tick, while setpoints stream [s]"""
    missed_periods: int = 0
    """ticks skipped because a step started a whole period or more late, while streaming"""
    overruns: int = 0
    """steps that counted towards the overrun failsafe (compute over the limit, or late)"""
    update_wall_ms: deque[float] = field(default_factory=_recent)
    """wall time of each controller update [ms]"""
    update_cpu_ms: deque[float] = field(default_factory=_recent)
    """CPU time of each controller update on its thread [ms]"""
    frame_to_setpoint: deque[tuple[FrameStamp, float]] = field(default_factory=_recent)
    """(frame, when the first setpoint computed after its estimates was written) [s]"""
    frames_dropped: int = 0
    """frames replaced by a newer one before perception took them (writer: the camera task)"""
    scheduling: str = ""
    """the loop thread's scheduling policy in real time"""
