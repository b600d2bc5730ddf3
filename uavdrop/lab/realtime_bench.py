"""``uavdrop bench realtime``: one real-time ``--sim`` flight, timed as the vehicle would live it.

The world, the links (MAVLink over UDP on loopback, the Arduino on a pty) and the application run
as ``uavdrop fly mission --sim`` flies them, optionally beside ``--hog N`` busy processes (the
``cpu_hog`` fault for the whole flight). Reported, on the loop's monotonic clock:

- ``control_period_jitter_ms`` {p50, p99, max}: how late each control step started after its
  tick while setpoints streamed; ``missed_periods``: ticks skipped for a step a period late;
- ``frame_to_setpoint_ms`` {p50, p99}: from a frame's arrival at the application (capture +
  ``[camera] latency_s``, the camera's own delay, which no code of ours can shorten) to the
  write on the socket of the first setpoint computed after that frame's estimates were
  published; ``capture_to_setpoint_ms`` adds the camera's latency back;
  ``frame_to_estimate_ms``: the part until the estimates were published (perception);
- ``frames`` {processed, dropped}: frames perception finished, and frames replaced by a newer
  one before perception took them (never queued) or refused for lack of a pose;
- ``telemetry_gap_max_ms``: the longest time between two reads of telemetry by the app;
- ``nmpc_ms`` {p50, p99}: wall time of the controller's update (``nmpc_cpu_ms``: its CPU time);
  ``stage_ms``: wall time of each perception and estimation stage per call {median, p99};
- ``released``, ``miss_m``, ``outcome``, ``failsafe``; and ``load_avg`` (1 min, at the start)
  since the machine is shared.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from uavdrop import clock
from uavdrop.app.flight import build_app, make_mission, mission_figures
from uavdrop.links.px4 import make_autopilot_link
from uavdrop.links.transport import ByteStream
from uavdrop.log.console import configure_logging
from uavdrop.sim.scenario import Fault, Scenario, load_scenario
from uavdrop.sim.session import SimSession
from uavdrop.state import SharedState

HOG_MARGIN_S = 30.0
"""the hog outlasts the scenario's flight time by this (take-off and landing) [s]"""


class _TimedStream:
    """A byte stream that notes when each read of the autopilot's telemetry returned."""

    def __init__(self, inner: ByteStream) -> None:
        self.inner = inner
        self.read_times: list[float] = []

    def write(self, data: bytes) -> None:
        """Send ``data`` on the inner stream."""
        self.inner.write(data)

    async def read(self) -> bytes:
        """The inner stream's next bytes, their reading time noted [s, loop clock]."""
        data = await self.inner.read()
        self.read_times.append(asyncio.get_running_loop().time())
        return data

    def close(self) -> None:
        """Close the inner stream."""
        self.inner.close()


def _pct(values: list[float], *qs: float) -> dict[str, float | None]:
    """Percentiles ``qs`` of ``values`` rounded to µs (None each when there are none)."""
    names = {50.0: "p50", 99.0: "p99", 100.0: "max"}
    if not values:
        return {names[q]: None for q in qs}
    return {names[q]: round(float(np.percentile(values, q)), 3) for q in qs}


async def _fly(scenario: Scenario) -> dict[str, Any]:
    cfg = scenario.config
    state = SharedState()
    session = SimSession(cfg, fast=False, seed=scenario.seed, faults=scenario.faults)
    stream, arduino = await session.start(state)
    timed = _TimedStream(stream)
    try:
        mav = make_autopilot_link(timed, cfg, state)
        app, pipeline = build_app(cfg, state, mav, arduino, session.camera, fast=False)
        session.attach(app)
        mission = make_mission(cfg, app, scenario.duration_s, dry_run=False)
        summary = await app.run(mission)
    finally:
        await session.stop()
    summary.extra.update(session.summary())
    mission_figures(summary, app, mission, pipeline)
    timing = app.timing
    gaps = np.diff(timed.read_times) * 1e3 if len(timed.read_times) > 1 else np.zeros(0)
    arrival = [(t_wire - f.t_arrival) * 1e3 for f, t_wire in timing.frame_to_setpoint]
    capture = [(t_wire - f.t_capture) * 1e3 for f, t_wire in timing.frame_to_setpoint]
    perceive = [(f.t_published - f.t_arrival) * 1e3 for f, _ in timing.frame_to_setpoint]
    processed = pipeline.frames - pipeline.no_pose if pipeline is not None else 0
    no_pose = pipeline.no_pose if pipeline is not None else 0
    data = summary.as_dict()
    return {
        "seed": scenario.seed,
        "scheduling": timing.scheduling,
        "control_period_jitter_ms": _pct([s * 1e3 for s in timing.lateness_s], 50, 99, 100),
        "missed_periods": timing.missed_periods,
        "control_overruns": timing.overruns,
        "frame_to_setpoint_ms": _pct(arrival, 50, 99),
        "capture_to_setpoint_ms": _pct(capture, 50, 99),
        "frame_to_estimate_ms": _pct(perceive, 50, 99),
        "frames": {
            "received": app.frames_received,
            "processed": processed,
            "dropped": timing.frames_dropped + no_pose,
            "dropped_stale": timing.frames_dropped,
            "dropped_no_pose": no_pose,
        },
        "telemetry_gap_max_ms": round(float(gaps.max()), 3) if gaps.size else None,
        "nmpc_ms": _pct(list(timing.update_wall_ms), 50, 99),
        "nmpc_cpu_ms": _pct(list(timing.update_cpu_ms), 50, 99),
        "stage_ms": pipeline.stats()["timing_ms"] if pipeline is not None else {},
        "released": data.get("released"),
        "miss_m": data.get("miss_distance_m"),
        "outcome": summary.outcome,
        "failsafe": summary.failsafe_reason,
        "wall_time_s": round(summary.wall_time_s, 1),
    }


def bench_realtime(config_path: Path | None, seed: int, hog: int) -> dict[str, Any]:
    """Fly the real-time flight of ``seed`` beside ``hog`` busy processes; its figures."""
    scenario = load_scenario(None, config_path, seed=seed)
    if hog:
        fault = Fault(0.0, "cpu_hog", scenario.duration_s + HOG_MARGIN_S, {"processes": hog})
        scenario = dataclasses.replace(scenario, faults=(fault,))
    load_avg = os.getloadavg()[0]
    result = clock.run(_fly(scenario))
    return {"hog": hog, "load_avg_1min": round(load_avg, 2), **result}


def main(*, seed: int, hog: int, config_path: Path | None, as_json: bool) -> int:
    """``uavdrop bench realtime``: exit 0 on a landed flight, 1 otherwise, 2 on bad input."""
    if hog < 0 or hog > 64:
        print(f"uavdrop: --hog {hog}: give 0 to 64 busy processes", file=sys.stderr)
        return 2
    if seed < 0:
        print(f"uavdrop: --seed {seed}: must be a non-negative integer", file=sys.stderr)
        return 2
    if as_json:
        configure_logging("error")
    print(f"real-time flight, seed {seed}, {hog} hog(s): about a minute…", file=sys.stderr)
    result = bench_realtime(config_path, seed, hog)
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    return 0 if result["outcome"] == "landed" else 1
