"""Real time on a busy CPU: fast mode's measured charges, the control task's grid and overrun
rule, newest-frame-only perception, the scheduling setup and the cpu_hog fault."""

import asyncio
import itertools
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from uavdrop import clock
from uavdrop.app.application import Application
from uavdrop.app.realtime import apply_scheduling
from uavdrop.config import ConfigError, load_config
from uavdrop.control.tracking import NmpcTracker, make_tracker
from uavdrop.perception.camera import Frame
from uavdrop.sim.faults import CpuHog
from uavdrop.sim.scenario import load_scenario
from uavdrop.state import FrameStamp, Setpoint, SharedState


def _spin_cpu(seconds: float) -> float:
    """Burn ``seconds`` of this thread's CPU time; the CPU time really burnt [s]."""
    start = time.thread_time()
    while time.thread_time() - start < seconds:
        pass
    return time.thread_time() - start


@pytest.mark.parametrize("scale", [1.0, 3.0], ids=["this-cpu", "pi4-like"])
def test_charged_task_costs_its_cpu_time_times_the_scale(scale: float) -> None:
    burnt: list[float] = []

    async def work() -> str:
        burnt.append(_spin_cpu(0.02))
        await asyncio.sleep(1.0)  # a timer started after the work counts from after it
        burnt.append(_spin_cpu(0.01))
        return "done"

    async def main() -> tuple[str, float]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        out = await clock.charged(work(), scale)
        return out, loop.time() - t0

    out, elapsed = clock.run(main(), virtual=True)
    assert out == "done"
    # the charge also counts the few microseconds of the steps around the spins
    assert elapsed == pytest.approx(1.0 + scale * sum(burnt), abs=2e-3 * scale)


def test_charged_passes_cancellation_and_charges_nothing_on_a_real_loop() -> None:
    async def main() -> float:
        task = asyncio.ensure_future(clock.charged(asyncio.sleep(60.0), 1.0))
        await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        clock.charge(5.0)  # a real loop has paid for its work already
        return loop.time() - t0

    assert clock.run(main()) < 1.0


class _Autopilot:
    def __init__(self) -> None:
        self.sent: list[Setpoint] = []

    def send_setpoint(self, sp: Setpoint) -> None:
        self.sent.append(sp)


class _Hold:
    def update(self, t: float, state: SharedState) -> Setpoint:
        return Setpoint(t=t, roll=0.0, pitch=0.0, yaw=0.0, climb_mps=0.0)


def _app(fast: bool = True) -> tuple[Application, _Autopilot]:
    autopilot = _Autopilot()
    app = Application(load_config(), SharedState(), autopilot, _Hold(), fast=fast)  # type: ignore[arg-type]
    return app, autopilot


@pytest.mark.parametrize(
    ("delay_ms", "overruns"),
    [(5.0, False), (12.0, True), (45.0, True)],
    ids=["in-budget", "over-the-limit", "past-the-period"],
)
def test_control_keeps_its_grid_and_counts_overruns(delay_ms: float, overruns: bool) -> None:
    """Fixed charges: 2 ms per step plus an injected delay. Over the 10 ms limit, every step is
    an overrun; a step longer than the 20 ms period skips ticks instead of bursting."""
    app, autopilot = _app()
    app.fault_delay_s = lambda t: delay_ms / 1e3
    run_s = 1.0

    async def main() -> None:
        app.streaming = True
        app.supervisor.spawn("control", app._control_task(), watched=True)
        await asyncio.sleep(run_s)
        app.streaming = False
        await app.supervisor.stop()

    clock.run(main(), virtual=True)
    steps = len(autopilot.sent)
    ticks = run_s * app.cfg.control.rate_hz
    assert app.timing.overruns == (steps if overruns else 0)
    assert (app.failsafe_reason != "") == overruns
    if delay_ms + 2.0 < 20.0:
        assert app.timing.missed_periods == 0 and abs(steps - ticks) <= 1
    else:  # each 47 ms step: the next starts on the grid, the ticks it overlapped are missed
        assert app.timing.missed_periods > 0
        assert abs(steps + app.timing.missed_periods - ticks) <= 2
    assert max(app.timing.lateness_s) < 1.0 / app.cfg.control.rate_hz


class _FastCamera:
    """A frame every 10 ms of loop time, numbered."""

    def __init__(self) -> None:
        self.seq = 0

    async def next_frame(self) -> Frame:
        await asyncio.sleep(0.01)
        self.seq += 1
        now = asyncio.get_running_loop().time()
        return Frame(t_capture=now, image=np.zeros((2, 2, 3), np.uint8), seq=self.seq)

    def close(self) -> None:
        pass


def test_perception_takes_the_newest_frame_and_drops_the_stale() -> None:
    """Frames every 10 ms, 25 ms of work each: never a queue, always the newest frame."""
    app, _ = _app()
    camera = _FastCamera()
    ages: list[float] = []
    seqs: list[int] = []

    async def on_frame(frame: Frame) -> None:
        ages.append(asyncio.get_running_loop().time() - frame.t_capture)
        seqs.append(frame.seq)
        await asyncio.sleep(0.025)

    async def main() -> None:
        tasks = [
            asyncio.ensure_future(app._camera_task(camera)),
            asyncio.ensure_future(app._perception_task(on_frame)),
        ]
        await asyncio.sleep(1.0)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    clock.run(main(), virtual=True)
    pending = int(app._newest_frame is not None)
    assert app.frames_received == len(seqs) + app.timing.frames_dropped + pending
    assert app.timing.frames_dropped > len(seqs)  # 2-3 frames arrive per 25 ms of work
    assert all(b > a for a, b in itertools.pairwise(seqs))
    assert max(ages) < 0.01 + 1e-9  # none waited behind another frame's work


def test_measured_charges_are_chosen_in_config() -> None:
    cfg = load_config(overrides={"sim": {"fast_charge": "measured", "cpu_scale": 3.0}})
    app = Application(cfg, SharedState(), _Autopilot(), _Hold(), fast=True)  # type: ignore[arg-type]
    assert app.cpu_scale == 3.0 and app.control_charge_s == 0.0
    fixed, _ = _app()
    assert fixed.cpu_scale is None and fixed.control_charge_s == pytest.approx(2e-3)
    with pytest.raises(ConfigError, match="fast_charge"):
        load_config(overrides={"sim": {"fast_charge": "wall"}})
    with pytest.raises(ConfigError, match="cpu_scale"):
        load_config(overrides={"sim": {"cpu_scale": 0.0}})


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no POSIX scheduling")
def test_scheduling_puts_image_threads_below_the_loop_thread() -> None:
    cfg = load_config().control
    policies: dict[str, tuple[int, int]] = {}

    def policy() -> tuple[int, int]:
        tid = threading.get_native_id()
        return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority

    async def main() -> str:
        loop = asyncio.get_running_loop()
        held = apply_scheduling(cfg, loop)
        policies["loop"] = policy()
        policies["image"] = await asyncio.to_thread(policy)
        return held

    def run_in_thread() -> None:  # a thread of its own: the test runner keeps its policy
        policies["held"] = (0, 0) if clock.run(main()) == "SCHED_OTHER" else (1, 0)

    switch = sys.getswitchinterval()
    thread = threading.Thread(target=run_in_thread)
    thread.start()
    thread.join()
    sys.setswitchinterval(switch)
    if policies["held"] == (0, 0):  # not permitted here: both stay at normal priority
        assert policies["loop"][0] == policies["image"][0] == os.SCHED_OTHER
    else:
        assert policies["loop"] == (os.SCHED_FIFO, cfg.sched_priority)
        assert policies["image"] == (os.SCHED_FIFO, cfg.image_priority)


def test_cpu_hog_runs_busy_processes_at_normal_priority() -> None:
    hog = CpuHog(2, duration_s=30.0)
    try:
        time.sleep(0.5)
        assert all(p.poll() is None for p in hog.procs)
        for proc in hog.procs:
            assert os.sched_getscheduler(proc.pid) == os.SCHED_OTHER
            ticks = int(Path(f"/proc/{proc.pid}/stat").read_text().split(")")[1].split()[11])
            assert ticks > 0  # it has been busy in user mode
    finally:
        hog.stop()
    assert all(p.returncode is not None for p in hog.procs)


@pytest.mark.parametrize(
    ("processes", "ok"), [(2, True), (0, False), (1.5, False)], ids=["two", "none", "fraction"]
)
def test_cpu_hog_fault_is_validated(tmp_path: Path, processes: object, ok: bool) -> None:
    path = tmp_path / "hog.toml"
    path.write_text(
        f'[[faults]]\nt_s = 0\nkind = "cpu_hog"\nduration_s = 5\nprocesses = {processes}\n'
    )
    if ok:
        fault = load_scenario(path).faults[0]
        assert fault.kind == "cpu_hog" and math.isclose(fault.duration_s, 5.0)
        assert fault.params["processes"] == 2
    else:
        with pytest.raises(ConfigError, match="processes"):
            load_scenario(path)


def test_fast_mode_nmpc_limit_holds_on_charged_cpu_time_only_when_measured() -> None:
    fixed = make_tracker(load_config(), wall_clock_limits=False)
    assert isinstance(fixed, NmpcTracker) and fixed.nmpc.time_limit_ms == math.inf
    cfg = load_config(overrides={"sim": {"fast_charge": "measured", "cpu_scale": 3.0}})
    measured = make_tracker(cfg, wall_clock_limits=False)
    assert isinstance(measured, NmpcTracker)
    assert measured.nmpc.time_limit_ms == cfg.nmpc.time_limit_ms
    start = measured.nmpc.compute_clock()
    burnt = _spin_cpu(0.01)
    assert measured.nmpc.compute_clock() - start == pytest.approx(3.0 * burnt, abs=1e-3)


def test_each_frame_is_stamped_on_the_first_setpoint_after_its_estimates() -> None:
    app, autopilot = _app()
    published = (0.105, 0.333)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        app.streaming = True
        app.supervisor.spawn("control", app._control_task(), watched=True)
        for i, t in enumerate(published):
            await asyncio.sleep(t0 + t - loop.time())
            now = loop.time()
            app.state.perceived_frame = FrameStamp(i, now - 0.04, now - 0.01, now)
        await asyncio.sleep(0.2)
        await app.supervisor.stop()

    clock.run(main(), virtual=True)
    assert [f.seq for f, _ in app.timing.frame_to_setpoint] == [0, 1]
    period = 1.0 / app.cfg.control.rate_hz
    for frame, t_wire in app.timing.frame_to_setpoint:
        # the next tick, plus the fixed 2 ms charge of the step
        assert 0.0 < t_wire - frame.t_published <= period + app.control_charge_s + 1e-9
    assert len(autopilot.sent) > 10
