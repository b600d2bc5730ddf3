"""A simulated flight: the world behind the same links the real vehicle uses (MAVLink, the
Arduino line, the camera), the application assembled as for the real vehicle
(``uavdrop.app.flight``). ``fly_sim`` is what ``uavdrop fly mission --sim`` runs."""

from __future__ import annotations

from pathlib import Path

import cv2

from uavdrop import clock
from uavdrop.app.application import FlightSummary
from uavdrop.app.flight import build_app, mission_figures, pick_mission
from uavdrop.app.recording import attach_recorder
from uavdrop.links.px4 import make_autopilot_link
from uavdrop.sim.scenario import Scenario
from uavdrop.sim.session import SimSession
from uavdrop.state import SharedState


async def _fly_sim(
    scenario: Scenario,
    fast: bool,
    dry_run: bool,
    log_path: Path | None,
    identify: bool,
    *,
    sitl_url: str | None = None,
) -> FlightSummary:
    cfg = scenario.config
    if fast:  # one OpenCV thread: on a 2-core companion two cost more than they give
        cv2.setNumThreads(1)
    state = SharedState()
    session = SimSession(
        cfg, fast=fast, seed=scenario.seed, faults=scenario.faults, sitl_url=sitl_url
    )
    mav_stream, arduino = await session.start(state)
    recorder = None
    try:
        mav = make_autopilot_link(mav_stream, cfg, state)
        app, pipeline = build_app(cfg, state, mav, arduino, session.camera, fast=fast)
        session.attach(app)
        if dry_run:  # a pilot flies the vehicle; the application only watches and computes
            app.one_shot_tasks.append(
                ("sim_pilot", lambda: session.pilot_takes_off(cfg.mission.takeoff_alt_m))
            )
        mission = pick_mission(cfg, app, scenario.duration_s, dry_run, identify)
        if log_path is not None:
            recorder = attach_recorder(
                app,
                log_path,
                truth=session.truth_log(),
                mission=mission,
                info={"scenario": scenario.name, "seed": str(scenario.seed)},
            )
        summary = await app.run(mission)
        await session.settle()
    finally:
        if recorder is not None:
            recorder.close()
        await session.stop()
    summary.extra.update(session.summary())
    summary.extra.update({"seed": scenario.seed, "scenario": scenario.name, "fast": fast})
    mission_figures(summary, app, mission, pipeline)
    return summary


def fly_sim(
    scenario: Scenario,
    *,
    fast: bool = False,
    dry_run: bool = False,
    log_path: Path | None = None,
    identify: bool = False,
    sitl_url: str | None = None,
) -> FlightSummary:
    """Fly ``scenario`` in the simulated world; ``fast`` runs it on a virtual clock;
    ``identify`` flies the identification plan instead of the drop mission; ``sitl_url``
    flies an external SITL's vehicle with the simulated load, target, camera and Arduino."""
    if sitl_url is not None and fast:
        raise ValueError("a SITL runs in real time: --sitl cannot be combined with --fast")
    return clock.run(
        _fly_sim(scenario, fast, dry_run, log_path, identify, sitl_url=sitl_url), virtual=fast
    )
