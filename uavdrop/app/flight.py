"""Putting a flight together: links, estimation, the application, the mission.

``fly_real`` is what ``uavdrop fly mission`` runs on the vehicle: it opens the links of
``config.toml``. ``build_app``, ``pick_mission`` and ``mission_figures`` are shared with the
simulated flight (``uavdrop.sim.flight.fly_sim``), which puts the world behind the same links.
Both record an MCAP flight log when asked.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

from uavdrop import clock
from uavdrop.app.application import Application, FlightSummary, summary_xy
from uavdrop.app.ident_mission import IdentifyMission, identification_plan
from uavdrop.app.mission import DropMission
from uavdrop.app.recording import attach_recorder
from uavdrop.config import Config
from uavdrop.control.hold import HoldController
from uavdrop.control.release import make_release_rule
from uavdrop.estimation.pipeline import EstimationPipeline
from uavdrop.links.arduino import ArduinoLink
from uavdrop.links.gcs import GcsReporter
from uavdrop.links.gripper import make_gripper
from uavdrop.links.mavlink import MavlinkLink
from uavdrop.links.net import open_stream
from uavdrop.links.px4 import make_autopilot_link
from uavdrop.links.signing import key_for_links
from uavdrop.log.recorder import ClockMap
from uavdrop.perception.camera import FrameSource, VideoCaptureSource
from uavdrop.state import SharedState


def _idle_controller(cfg: Config) -> HoldController:
    """The controller before the mission picks one (never streamed: streaming starts off)."""
    return HoldController(z_ref_m=cfg.mission.takeoff_alt_m, yaw=0.0)


def build_app(
    cfg: Config,
    state: SharedState,
    mav: MavlinkLink,
    arduino: ArduinoLink,
    camera: FrameSource | None,
    *,
    fast: bool,
) -> tuple[Application, EstimationPipeline | None]:
    """The application with its gripper, ground-station reporter and estimation stage."""
    gripper = make_gripper(cfg, arduino, mav, state)
    app = Application(
        cfg, state, mav, _idle_controller(cfg), arduino, camera=camera, gripper=gripper, fast=fast
    )
    gcs = GcsReporter(mav, cfg)
    app.reporter = gcs
    app.extra_tasks.append(("gcs", lambda: gcs.run(state, lambda: state.health.nmpc_solve_ms)))
    pipeline: EstimationPipeline | None = None
    if cfg.estimation.source == "camera":
        pipeline = EstimationPipeline(cfg, state, fast=fast)
        app.on_frame = pipeline.on_frame
        app.extra_tasks.append(("estimation", pipeline.run))
    return app, pipeline


def make_mission(cfg: Config, app: Application, duration_s: float, dry_run: bool) -> DropMission:
    """The mission with the release rule of ``cfg`` and the app's gripper."""
    assert app.gripper is not None
    return DropMission(make_release_rule(cfg), app.gripper, duration_s, dry_run=dry_run)


def pick_mission(
    cfg: Config, app: Application, duration_s: float, dry_run: bool, identify: bool
) -> DropMission | IdentifyMission:
    """The drop mission, or with ``identify`` the identification plan (``uavdrop.tools``)."""
    if identify:
        return IdentifyMission(identification_plan(cfg))
    return make_mission(cfg, app, duration_s, dry_run)


def mission_figures(
    summary: FlightSummary,
    app: Application,
    mission: DropMission | IdentifyMission,
    pipeline: EstimationPipeline | None,
) -> None:
    """Add the mission's release (or identification) figures and the pipeline's to ``summary``."""
    if isinstance(mission, IdentifyMission):
        summary.extra.update(
            {"identification_flown_s": round(mission.flown_s, 3), "end_reason": mission.end_reason}
        )
        return
    check = mission.release_check
    extra: dict[str, Any] = {
        "release_time_s": (
            None if mission.release_time is None else round(mission.release_time - app.t0, 3)
        ),
        "release_predicted_miss_m": (
            None if check is None or check.miss_m is None else round(check.miss_m, 4)
        ),
        "release_predicted_landing_xy_I": summary_xy(None if check is None else check.p_land_I),
        "release_predicted_target_xy_I": summary_xy(None if check is None else check.p_T_I),
        "release_refused": mission.interlock.refused,
        "release_checks": mission.release_tally.as_dict(),
        "end_reason": mission.end_reason,
        "end_cause": mission.end_cause,
        "target_found": mission.target_found,
        "nmpc_fallbacks": app.state.health.nmpc_fallbacks,
    }
    if mission.dry_run:
        extra["dry_run"] = mission.dry_run_report
    if pipeline is not None:
        extra["estimation"] = pipeline.stats()
    summary.extra.update(extra)


async def _fly_real(
    cfg: Config, dry_run: bool, log_path: Path | None, identify: bool
) -> FlightSummary:
    state = SharedState()
    stream = await open_stream(cfg.links.mavlink_url, cfg.links.mavlink_baud)
    device = cfg.camera.device
    camera = VideoCaptureSource(
        int(device) if device.isdigit() else device, latency_s=cfg.camera.latency_s
    )
    recorder = None
    try:
        mav = make_autopilot_link(stream, cfg, state, signing_key=key_for_links(cfg.links))
        arduino = ArduinoLink(cfg.links, state)
        app, pipeline = build_app(cfg, state, mav, arduino, camera, fast=False)
        mission = pick_mission(cfg, app, cfg.mission.track_timeout_s, dry_run, identify)
        if log_path is not None:
            loop = asyncio.get_running_loop()
            recorder = attach_recorder(
                app,
                log_path,
                mission=mission,
                clock=ClockMap(t_origin_s=loop.time(), epoch_ns=time.time_ns()),
                info={"vehicle": "real"},
            )
        summary = await app.run(mission)
        mission_figures(summary, app, mission, pipeline)
        return summary
    finally:
        if recorder is not None:
            recorder.close()
        camera.close()
        stream.close()


def fly_real(
    cfg: Config, *, dry_run: bool = False, log_path: Path | None = None, identify: bool = False
) -> FlightSummary:
    """Fly the real vehicle over the links of ``cfg``; ``dry_run`` sends nothing;
    ``identify`` flies the identification plan instead of the drop mission."""
    return clock.run(_fly_real(cfg, dry_run, log_path, identify))
