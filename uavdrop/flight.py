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
from uavdrop.mission import TrackAndReleaseMission
from uavdrop.sim.scenario import Scenario
from uavdrop.sim.session import SimSession
from uavdrop.state import SharedState


def _idle_controller(cfg: Config) -> HoldController:
    """The controller before the mission picks one (never streamed: streaming starts off)."""
    return HoldController(z_ref_m=cfg.mission.takeoff_alt_m, yaw=0.0)


def _mission(cfg: Config, arduino: ArduinoLink, duration_s: float) -> TrackAndReleaseMission:
    return TrackAndReleaseMission(make_release_rule(cfg), arduino, duration_s)


async def _fly_sim(scenario: Scenario, fast: bool) -> FlightSummary:
    cfg = scenario.config
    state = SharedState()
    session = SimSession(cfg, fast=fast, seed=scenario.seed)
    mav_stream, arduino = await session.start(state)
    try:
        mav = MavlinkLink(mav_stream, cfg.links, cfg.vehicle, state)
        app = Application(
            cfg, state, mav, _idle_controller(cfg), arduino, camera=session.camera, fast=fast
        )
        mission = _mission(cfg, arduino, scenario.duration_s)
        summary = await app.run(mission)
    finally:
        await session.stop()
    summary.extra.update(session.summary())
    summary.extra["release_time_s"] = (
        None if mission.release_time is None else round(mission.release_time - app.t0, 3)
    )
    summary.extra.update({"seed": scenario.seed, "scenario": scenario.name, "fast": fast})
    return summary


async def _fly_real(cfg: Config) -> FlightSummary:
    state = SharedState()
    stream = await open_stream(cfg.links.mavlink_url, cfg.links.mavlink_baud)
    try:
        mav = MavlinkLink(stream, cfg.links, cfg.vehicle, state)
        arduino = ArduinoLink(cfg.links, state)
        app = Application(cfg, state, mav, _idle_controller(cfg), arduino=arduino)
        return await app.run(_mission(cfg, arduino, cfg.mission.track_timeout_s))
    finally:
        stream.close()


def fly_sim(scenario: Scenario, *, fast: bool = False) -> FlightSummary:
    """Fly ``scenario`` in the simulated world; ``fast`` runs it on a virtual clock."""
    return clock.run(_fly_sim(scenario, fast), virtual=fast)


def fly_real(cfg: Config) -> FlightSummary:
    """Fly the real vehicle over the links of ``cfg``."""
    return clock.run(_fly_real(cfg))
