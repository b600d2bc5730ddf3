"""Putting a flight together: links (real or simulated), the application and its mission.

``fly_mission`` is what ``uavdrop fly mission`` runs: with ``sim`` the simulated world sits
behind the same links the real vehicle uses; without it the links of ``config.toml`` are opened.
"""

from __future__ import annotations

from uavdrop import clock
from uavdrop.app import Application, FlightSummary
from uavdrop.config import Config
from uavdrop.control.hold import HoldController
from uavdrop.control.release import make_release_rule
from uavdrop.links.arduino import ArduinoLink
from uavdrop.links.mavlink import MavlinkLink
from uavdrop.links.net import open_stream
from uavdrop.mission import DropMission
from uavdrop.sim.scenario import Scenario
from uavdrop.sim.session import SimSession
from uavdrop.state import SharedState


def _idle_controller(cfg: Config) -> HoldController:
    """The controller before the mission picks one (never streamed: streaming starts off)."""
    return HoldController(z_ref_m=cfg.mission.takeoff_alt_m, yaw=0.0)


def _mission(cfg: Config, arduino: ArduinoLink, duration_s: float, dry_run: bool) -> DropMission:
    return DropMission(make_release_rule(cfg), arduino, duration_s, dry_run=dry_run)


async def _fly_sim(scenario: Scenario, fast: bool, dry_run: bool) -> FlightSummary:
    cfg = scenario.config
    state = SharedState()
    session = SimSession(cfg, fast=fast, seed=scenario.seed, faults=scenario.faults)
    mav_stream, arduino = await session.start(state)
    try:
        mav = MavlinkLink(mav_stream, cfg.links, cfg.vehicle, state)
        app = Application(
            cfg, state, mav, _idle_controller(cfg), arduino, camera=session.camera, fast=fast
        )
        session.attach(app)
        mission = _mission(cfg, arduino, scenario.duration_s, dry_run)
        summary = await app.run(mission)
    finally:
        await session.stop()
    summary.extra.update(session.summary())
    summary.extra["release_time_s"] = (
        None if mission.release_time is None else round(mission.release_time - app.t0, 3)
    )
    summary.extra.update({"seed": scenario.seed, "scenario": scenario.name, "fast": fast})
    _mission_figures(summary, mission)
    return summary


def _mission_figures(summary: FlightSummary, mission: DropMission) -> None:
    summary.extra["release_refused"] = mission.interlock.refused
    summary.extra["end_reason"] = mission.end_reason
    if mission.dry_run:
        summary.extra["dry_run"] = mission.dry_run_report


async def _fly_real(cfg: Config, dry_run: bool) -> FlightSummary:
    state = SharedState()
    stream = await open_stream(cfg.links.mavlink_url, cfg.links.mavlink_baud)
    try:
        mav = MavlinkLink(stream, cfg.links, cfg.vehicle, state)
        arduino = ArduinoLink(cfg.links, state)
        app = Application(cfg, state, mav, _idle_controller(cfg), arduino=arduino)
        mission = _mission(cfg, arduino, cfg.mission.track_timeout_s, dry_run)
        summary = await app.run(mission)
        _mission_figures(summary, mission)
        return summary
    finally:
        stream.close()


def fly_sim(scenario: Scenario, *, fast: bool = False, dry_run: bool = False) -> FlightSummary:
    """Fly ``scenario`` in the simulated world; ``fast`` runs it on a virtual clock."""
    return clock.run(_fly_sim(scenario, fast, dry_run), virtual=fast)


def fly_real(cfg: Config, *, dry_run: bool = False) -> FlightSummary:
    """Fly the real vehicle over the links of ``cfg``; ``dry_run`` sends nothing."""
    return clock.run(_fly_real(cfg, dry_run))
