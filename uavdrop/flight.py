"""Putting a flight together: links (real or simulated), the application and its mission.

``fly_mission`` is what ``uavdrop fly mission`` runs: with ``sim`` the simulated world sits
behind the same links the real vehicle uses; without it the links of ``config.toml`` are opened.
"""

from __future__ import annotations

from uavdrop import clock
from uavdrop.app import Application, FlightSummary
from uavdrop.config import Config
from uavdrop.control.hold import HoldController
from uavdrop.links.arduino import ArduinoLink
from uavdrop.links.mavlink import MavlinkLink
from uavdrop.links.net import open_stream
from uavdrop.mission import HoverMission
from uavdrop.sim.session import SimSession
from uavdrop.state import SharedState


def _idle_controller(cfg: Config) -> HoldController:
    """The controller before the mission picks one (never streamed: streaming starts off)."""
    return HoldController(z_ref_m=cfg.mission.takeoff_alt_m, yaw=0.0)


async def _fly_sim(cfg: Config, fast: bool, seed: int) -> FlightSummary:
    state = SharedState()
    session = SimSession(cfg, fast=fast, seed=seed)
    mav_stream, arduino = await session.start(state)
    try:
        mav = MavlinkLink(mav_stream, cfg.links, cfg.vehicle, state)
        app = Application(cfg, state, mav, _idle_controller(cfg), arduino=arduino)
        summary = await app.run(HoverMission())
    finally:
        await session.stop()
    summary.extra["seed"] = seed
    summary.extra["fast"] = fast
    return summary


async def _fly_real(cfg: Config) -> FlightSummary:
    state = SharedState()
    stream = await open_stream(cfg.links.mavlink_url, cfg.links.mavlink_baud)
    try:
        mav = MavlinkLink(stream, cfg.links, cfg.vehicle, state)
        arduino = ArduinoLink(cfg.links, state)
        app = Application(cfg, state, mav, _idle_controller(cfg), arduino=arduino)
        return await app.run(HoverMission())
    finally:
        stream.close()


def fly_mission(cfg: Config, *, sim: bool, fast: bool = False, seed: int = 0) -> FlightSummary:
    """Fly the mission; ``fast`` runs the simulated flight on a virtual clock."""
    if sim:
        return clock.run(_fly_sim(cfg, fast, seed), virtual=fast)
    return clock.run(_fly_real(cfg))
