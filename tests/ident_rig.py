"""The simulated identification flight shared by the step and chirp identification tests: the
true loops of its simulator, their closed forms, and flying a plan."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.linalg import expm

from uavdrop import clock
from uavdrop.app.flight import build_app
from uavdrop.app.ident_mission import IdentifyMission, PlanSegment
from uavdrop.app.recording import attach_recorder
from uavdrop.config import Config, load_config
from uavdrop.links.px4 import make_autopilot_link
from uavdrop.sim.session import SimSession
from uavdrop.state import SharedState
from uavdrop.tools.identify import AxisData, AxisFit, fit_axis

Array = NDArray[np.float64]

TRUE_TILT = {"tau_tilt_s": 0.2, "delay_tilt_s": 0.08}
TRUE_YAW = {"yaw_wn_rps": 10.0, "yaw_zeta": 1.0}
"""the yaw's second-order lag behind its (unshaped) target: critically damped"""
TRUE_CLIMB = {"delay_climb_s": 0.2, "pos_z_p": 1.0, "vel_z_p": 3.0, "thrust_tau_s": 0.1}
"""the climb's loop (:class:`~uavdrop.sim.attitude_loops.ArduClimb`), its reference unshaped"""
FIRST_ORDER = {"rate_ff_enab": False, "accel_z_mps2": 0.0}
"""ATC_RATE_FF_ENAB off: the attitude target jumps to the setpoint, roll and pitch are a pure
first-order lag; WPNAV_ACCEL_Z 0: the climb-rate reference jumps, so the climb loop is linear"""
CONTROL_CHARGE_S = 0.002
"""fast mode charges fast_control_ms before each setpoint goes out: part of the dead time"""
PHYSICS_STEP_S = 0.005
"""the simulated autopilot steps at [sim] physics_hz = 200 Hz and acts on a setpoint at the first
step delay_tilt_s after it arrived"""


def _dead_time(delay_s: float) -> float:
    """A setpoint's dead time: ``delay_s`` + the control charge rounded up to the physics grid."""
    return PHYSICS_STEP_S * math.ceil((delay_s + CONTROL_CHARGE_S) / PHYSICS_STEP_S - 1e-9)


DEAD_TIME_TILT = _dead_time(TRUE_TILT["delay_tilt_s"])
"""the simulated tilt (and yaw) loop's dead time: 80 + 2 ms rounded up to the 5 ms grid [s]"""
DEAD_TIME_CLIMB = _dead_time(TRUE_CLIMB["delay_climb_s"])
"""the simulated climb loop's dead time: 200 + 2 ms rounded up to the 5 ms grid [s]"""


def yaw_step(s: Array) -> Array:
    """Unit step response of the critically damped yaw lag, ``s`` [s] after its dead time."""
    wn = TRUE_YAW["yaw_wn_rps"]
    s = np.clip(s, 0.0, None)
    return 1.0 - (1.0 + wn * s) * np.exp(-wn * s)


def _climb_matrices(cfg: Config) -> tuple[Array, Array]:
    """The climb loop of ArduClimb with the reference unshaped, linear, for a unit step of the
    climb-rate setpoint, flying the vehicle with its load on a taut cable.

    With z the reference height minus the height, v the climb rate, b the hover integrator's
    excess over the learnt hover thrust and a the lagged acceleration command (both per vehicle
    mass m), e = 1 + Kp z - v drives z' = 1 - v, b' = (Kv^2 / 4) e, a' = (Kv e - a) / tau; the
    thrust m (b + a) accelerates vehicle and load, against their linear drag c:
    v' = (m (b + a) - c v) / (m + m_L). The reference's acceleration fed forward (an impulse of
    area 1 at the step) starts a at 1 / tau. State (z, v, b, a, 1), the constant making the
    affine system linear: (A, x0).
    """
    kp, kv, tau = TRUE_CLIMB["pos_z_p"], TRUE_CLIMB["vel_z_p"], TRUE_CLIMB["thrust_tau_s"]
    m, total = cfg.vehicle.mass_kg, cfg.vehicle.mass_kg + cfg.load.mass_kg
    r, drag = m / total, (cfg.sim.drag_vehicle_nspm + cfg.sim.drag_load_nspm) / total
    c = kv * kv / 4.0
    A = np.array(
        [
            [0.0, -1.0, 0.0, 0.0, 1.0],
            [0.0, -drag, r, r, 0.0],
            [c * kp, -c, 0.0, 0.0, c],
            [kv * kp / tau, -kv / tau, 0.0, -1.0 / tau, kv / tau],
            [0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    return A, np.array([0.0, 0.0, 0.0, 1.0 / tau, 1.0])


CLIMB_GRID_S = 0.001
"""step of the table the climb's closed form is evaluated on [s]"""
CLIMB_TABLE_S = 20.0
"""length of the climb's step-response table: far beyond the loop's settling [s]"""


@functools.cache
def _climb_table() -> Array:
    """The climb rate's unit step response at 0, 1, 2, ... ms (exact: powers of expm(A h))."""
    a, x = _climb_matrices(quick_config())
    step = expm(a * CLIMB_GRID_S)
    rows = [x]
    for _ in range(round(CLIMB_TABLE_S / CLIMB_GRID_S)):
        rows.append(step @ rows[-1])
    return np.array([row[1] for row in rows])


def climb_step(s: Array) -> Array:
    """Unit step response of the climb rate [m/s per m/s], ``s`` [s] after its dead time
    (:func:`_climb_matrices`), settled at 1 beyond the table."""
    table = _climb_table()
    grid = CLIMB_GRID_S * np.arange(len(table))
    return np.interp(np.clip(s, 0.0, None), grid, table, right=1.0)


def held_response(d: AxisData, unit_step: Callable[[Array], Array], dead_time_s: float) -> Array:
    """A unit-gain linear loop's response at ``d.t_y`` to ``d.u`` held between setpoints,
    from rest at ``d.y[0]``: the sum of the step responses to each change of the input."""
    changes = np.diff(np.concatenate([[d.y[0]], d.u]))
    y = np.full_like(d.t_y, float(d.y[0]))
    for t, du in zip(d.t_u, changes, strict=True):
        if du != 0.0:
            y += du * unit_step(d.t_y - t - dead_time_s)
    return y


def expected_fit(axis: str, segments: list[AxisData]) -> AxisFit:
    """The first-order fit the true (second-order) yaw or climb loop itself earns on these
    inputs: :func:`fit_axis` on its closed-form response, the truth a flight's fit must match
    (a first-order model of them has no exact parameters; the fit's bias is the loop's)."""
    unit_step, dead = (yaw_step, DEAD_TIME_TILT) if axis == "yaw" else (climb_step, DEAD_TIME_CLIMB)
    exact = [AxisData(d.t_u, d.u, d.t_y, held_response(d, unit_step, dead)) for d in segments]
    return fit_axis(axis, exact)


def check_second_order(f: AxisFit, expected: AxisFit, *, lumped_only: bool = False) -> None:
    """``f`` within 5 % of ``expected`` (:func:`expected_fit`): K and the lumped lag, and unless
    ``lumped_only`` (noise blurs the split of a short lag from its dead time) tau and L too."""
    assert f.k == pytest.approx(expected.k, rel=0.05), f.axis
    assert f.tau_lumped_s == pytest.approx(expected.tau_lumped_s, rel=0.05), f.axis
    if not lumped_only:
        assert f.tau_s == pytest.approx(expected.tau_s, rel=0.05), f.axis
        assert f.delay_s == pytest.approx(expected.delay_s, rel=0.05), f.axis


def step_response(t: Array, k: float, tau: float, delay: float, t_step: float) -> Array:
    """Closed form of tau y' = K u(t - L) - y for a unit step at t_step, y(0) = 0."""
    s = np.clip(t - t_step - delay, 0.0, None)
    return k * (1.0 - np.exp(-s / tau))


def quick_config() -> Config:
    """The simulator with the test's true loops, calm air, no camera, truth estimates."""
    return load_config(
        overrides={
            "sim": {
                "autopilot": {
                    "boot_s": 0.0,
                    "ekf_ready_s": 0.5,
                    "land_speed_mps": 1.5,
                    **FIRST_ORDER,
                    **TRUE_TILT,
                    **TRUE_YAW,
                    **TRUE_CLIMB,
                },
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
