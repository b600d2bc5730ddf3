"""The simulated identification flight shared by the step and chirp identification tests: the
true loops of its simulator, their closed forms, and flying a plan."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from uavdrop import clock
from uavdrop.app.flight import build_app
from uavdrop.app.ident_mission import IdentifyMission, PlanSegment
from uavdrop.app.recording import attach_recorder
from uavdrop.config import Config, load_config
from uavdrop.links.px4 import make_autopilot_link
from uavdrop.sim.session import SimSession
from uavdrop.state import SharedState
from uavdrop.tools.identify import AxisData

TRUE_TILT = {"tau_tilt_s": 0.2, "delay_tilt_s": 0.08}
TRUE_CLIMB = {"tau_climb_s": 0.4, "delay_climb_s": 0.2}
CONTROL_CHARGE_S = 0.002
"""fast mode charges fast_control_ms before each setpoint goes out: part of the dead time"""
PHYSICS_STEP_S = 0.005
"""the simulated autopilot steps at [sim] physics_hz = 200 Hz and acts on a setpoint at the first
step delay_tilt_s after it arrived"""
DEAD_TIME_TILT = PHYSICS_STEP_S * math.ceil(
    (TRUE_TILT["delay_tilt_s"] + CONTROL_CHARGE_S) / PHYSICS_STEP_S
)
"""the simulated tilt loop's dead time: 80 + 2 ms rounded up to the 5 ms physics grid [s]"""
TAU_YAW = -PHYSICS_STEP_S / math.log(1.0 - PHYSICS_STEP_S / TRUE_TILT["tau_tilt_s"])
"""the simulated yaw's lag: its rate (error / tau_tilt_s) is integrated by Euler steps, whose
pole 1 - h / tau is that of a lag of -h / ln(1 - h / tau) [s]"""
T63_CLIMB = TRUE_CLIMB["tau_climb_s"] + TRUE_CLIMB["delay_climb_s"] + CONTROL_CHARGE_S
"""63 % time of the simulated climb-rate step response [s]"""
CLIMB_TOLERANCE = 0.08
"""a first-order fit of the second-order climb loop is biased by a few per cent"""


def step_response(t: np.ndarray, k: float, tau: float, delay: float, t_step: float) -> np.ndarray:
    """Closed form of tau y' = K u(t - L) - y for a unit step at t_step, y(0) = 0."""
    s = np.clip(t - t_step - delay, 0.0, None)
    return k * (1.0 - np.exp(-s / tau))


def quick_config() -> Config:
    """The simulator with the test's true loops, calm air, no camera, truth estimates."""
    return load_config(
        overrides={
            "sim": {
                "autopilot": {"ekf_ready_s": 0.5, "land_speed_mps": 1.5, **TRUE_TILT, **TRUE_CLIMB},
                "render_camera": False,
                "wind": {"gust_intensity_mps": 0.0},
            },
            "estimation": {"source": "truth"},
        }
    )


def fly_plan(cfg: Config, path: Path, plan: list[PlanSegment]) -> tuple[str, IdentifyMission]:
    """Fly ``plan`` in the fast simulator, logging to ``path``; (outcome, mission)."""

    async def go() -> tuple[str, IdentifyMission]:
        state = SharedState()
        session = SimSession(cfg, fast=True, seed=3)
        stream, arduino = await session.start(state)
        recorder = None
        try:
            mav = make_autopilot_link(stream, cfg, state)
            app, _ = build_app(cfg, state, mav, arduino, session.camera, fast=True)
            session.attach(app)
            mission = IdentifyMission(plan)
            recorder = attach_recorder(app, path, truth=session.truth_log(), mission=mission)
            summary = await app.run(mission)
            return summary.outcome, mission
        finally:
            if recorder is not None:
                recorder.close()
            await session.stop()

    return clock.run(go(), virtual=True)


def noisy(d: AxisData, sigma: float, rng: np.random.Generator) -> AxisData:
    return AxisData(d.t_u, d.u, d.t_y, d.y + rng.normal(0.0, sigma, d.y.shape))
