"""``uavdrop bench estimation``: fly a simulated flight on the camera pipeline, compare with truth.

The flight runs in fast mode with ``[estimation] source = "camera"`` and the release disabled
(the load stays on to be estimated the whole time). While the load hangs and a target is
tracked, each control step compares:

- the load angles and rates of the UKF with the world's (``load_angle_rms_deg``,
  ``load_rate_rms_dps``);
- each target measurement with the target's true position at the frame's capture time
  (``target_pos_rms_m``);
- each Bézier prediction, 0.5 s and 1 s after its newest sample, with where the target really
  was then, and the constant-velocity predictor on the same measurements (``bezier_rms_*``,
  ``const_vel_rms_1s_m``).

Timings per stage (``load_detect``, ``target_track``, ``ukf_step``, ``bezier_solve``) are wall
times of the calls on this machine, median and p99.
"""

from __future__ import annotations

import asyncio
import bisect
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavdrop import clock
from uavdrop.app.application import Application
from uavdrop.app.flight import build_app, make_mission
from uavdrop.links.px4 import make_autopilot_link
from uavdrop.model.frames import wrap_pi
from uavdrop.prediction.window import TargetWindow, predict_const_velocity
from uavdrop.sim.scenario import Scenario, load_scenario
from uavdrop.sim.session import SimSession
from uavdrop.state import Phase, SharedState, TargetPrediction, Vec

NEVER_RELEASE_D_M = 1e-6
"""a release radius no check meets: the load stays on for the whole benchmark [m]"""
HORIZONS_S = (0.5, 1.0)
"""how far ahead predictions are scored [s]"""
SAMPLE_HZ = 50.0


@dataclass
class _Scores:
    load_angle_err: list[float] = field(default_factory=list)
    load_rate_err: list[float] = field(default_factory=list)
    target_err: list[float] = field(default_factory=list)
    pending: list[tuple[float, TargetPrediction, TargetPrediction]] = field(default_factory=list)
    bezier_err: dict[float, list[float]] = field(
        default_factory=lambda: {h: [] for h in HORIZONS_S}
    )
    const_vel_err: dict[float, list[float]] = field(
        default_factory=lambda: {h: [] for h in HORIZONS_S}
    )
    truth_t: list[float] = field(default_factory=list)
    truth_xy: list[Vec] = field(default_factory=list)

    def truth_at(self, t: float) -> Vec | None:
        i = bisect.bisect_left(self.truth_t, t)
        if i <= 0 or i >= len(self.truth_t):
            return None
        t0, t1 = self.truth_t[i - 1], self.truth_t[i]
        w = (t - t0) / (t1 - t0)
        out: Vec = (1 - w) * self.truth_xy[i - 1] + w * self.truth_xy[i]
        return out


def _rms(values: list[float]) -> float | None:
    return None if not values else round(math.sqrt(float(np.mean(np.square(values)))), 4)


async def _compare(app: Application, session: SimSession, scores: _Scores) -> None:
    """Sample truth and estimates at SAMPLE_HZ while the load hangs and a target is tracked."""
    cfg, state = app.cfg, app.state
    world = session.world
    assert world is not None
    window = TargetWindow(cfg.bezier.window)
    last_target_t = -math.inf
    last_prediction: TargetPrediction | None = None
    loop = asyncio.get_running_loop()
    while True:
        await asyncio.sleep(1.0 / SAMPLE_HZ)
        now = loop.time()
        scores.truth_t.append(now)
        scores.truth_xy.append(world.target.p_I[:2].copy())
        tracking = state.phase in (Phase.APPROACH, Phase.TRACK)
        hanging = world.tension_n > 0.5 * cfg.load.mass_kg * 9.81 and not world.released
        if tracking and hanging and state.load is not None:
            phi, theta = world.load_angles
            dphi, dtheta = world.load_angle_rates
            est = state.load
            scores.load_angle_err.append(
                math.degrees(math.hypot(wrap_pi(est.eta_L[0] - phi), wrap_pi(est.eta_L[1] - theta)))
            )
            scores.load_rate_err.append(
                math.degrees(math.hypot(est.etadot_L[0] - dphi, est.etadot_L[1] - dtheta))
            )
        target = state.target
        if target is not None and target.t > last_target_t:
            last_target_t = target.t
            truth = scores.truth_at(target.t)
            if truth is not None and tracking:
                scores.target_err.append(float(np.hypot(*(target.p_T_I[:2] - truth))))
            window.add(target.t, target.p_T_I)
        prediction = state.prediction
        if prediction is not None and prediction is not last_prediction and len(window) >= 2:
            last_prediction = prediction
            grid = prediction.t + np.array([0.0, *HORIZONS_S])
            const = predict_const_velocity(
                window,
                grid,
                height_m=cfg.target.height_m,
                samples=cfg.bezier.const_vel_samples,
                v_max_mps=cfg.bezier.v_max_mps,
            )
            if tracking:
                scores.pending.append((prediction.t, prediction, const))
        _score_due(scores, now)


def _score_due(scores: _Scores, now: float) -> None:
    keep = []
    for t_N, bezier, const in scores.pending:
        if t_N + max(HORIZONS_S) > now:
            keep.append((t_N, bezier, const))
            continue
        for h in HORIZONS_S:
            truth = scores.truth_at(t_N + h)
            if truth is None:
                continue
            p_b, _ = bezier.at(t_N + h)
            p_c, _ = const.at(t_N + h)
            scores.bezier_err[h].append(float(np.hypot(*(p_b[:2] - truth))))
            scores.const_vel_err[h].append(float(np.hypot(*(p_c[:2] - truth))))
    scores.pending = keep


async def _fly(scenario: Scenario) -> dict[str, Any]:
    cfg = scenario.config
    state = SharedState()
    session = SimSession(cfg, fast=True, seed=scenario.seed, faults=scenario.faults)
    stream, arduino = await session.start(state)
    scores = _Scores()
    try:
        app, pipeline = build_app(
            cfg, state, make_autopilot_link(stream, cfg, state), arduino, session.camera, fast=True
        )
        session.attach(app)
        app.extra_tasks.append(("bench_compare", lambda: _compare(app, session, scores)))
        summary = await app.run(make_mission(cfg, app, scenario.duration_s, dry_run=False))
    finally:
        await session.stop()
    assert pipeline is not None
    stats = pipeline.stats()
    frames = int(stats["frames"])  # type: ignore[call-overload]
    return {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "outcome": summary.outcome,
        "load_angle_rms_deg": _rms(scores.load_angle_err),
        "load_rate_rms_dps": _rms(scores.load_rate_err),
        "target_pos_rms_m": _rms(scores.target_err),
        "bezier_rms_0p5s_m": _rms(scores.bezier_err[0.5]),
        "bezier_rms_1s_m": _rms(scores.bezier_err[1.0]),
        "const_vel_rms_0p5s_m": _rms(scores.const_vel_err[0.5]),
        "const_vel_rms_1s_m": _rms(scores.const_vel_err[1.0]),
        "detection_rate": round(int(stats["target_found"]) / frames, 4) if frames else None,  # type: ignore[call-overload]
        "redetections": stats["redetections"],
        "samples": {
            "load": len(scores.load_angle_err),
            "target": len(scores.target_err),
            "predictions": len(scores.bezier_err[1.0]),
        },
        "timing_ms": stats["timing_ms"],
        "sim_time_s": round(summary.sim_time_s, 2),
        "wall_time_s": round(summary.wall_time_s, 2),
    }


def bench_estimation(
    scenario_path: Path | None = None, seed: int | None = None, duration_s: float = 40.0
) -> dict[str, Any]:
    """Fly the benchmark flight and return its figures (see the module docstring)."""
    base = load_scenario(scenario_path, seed=seed)
    cfg = dataclasses.replace(
        base.config,
        estimation=dataclasses.replace(base.config.estimation, source="camera"),
        release=dataclasses.replace(base.config.release, d_m=NEVER_RELEASE_D_M),
    )
    scenario = dataclasses.replace(base, config=cfg, duration_s=duration_s)
    return clock.run(_fly(scenario), virtual=True)


def print_report(result: dict[str, Any], as_json: bool) -> None:
    """The figures as JSON, or one per line."""
    if as_json:
        print(json.dumps(result, indent=2))
        return
    for key, value in result.items():
        print(f"{key:24s} {value}")
