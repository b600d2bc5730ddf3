"""Benchmarks of the real-time NMPC: step times and the cost gap to the converged solve.

Two closed loops:

* :func:`bench_nmpc_flight` (``uavdrop bench nmpc``): a whole simulated flight in fast mode (the
  default scenario, NMPC, camera rendering off, truth estimates) with every
  :meth:`NmpcController.solve` of the flight timed, cold starts included.
* :func:`bench_nmpc_steps`: the controller's own model (NumPy twin, RK4) as the plant, flown for
  ``n_steps`` control steps of dt after one untimed cold start; the target drives a circle at
  2 m/s starting 2 m off the load, so the bounds are hit in the transient and idle in the steady
  state.

Both judge the real-time iteration against ipopt's converged solve on states sampled along the
flight (:func:`cost_gap`). Run them with ``OMP_NUM_THREADS=1`` on an idle machine: the times are
wall time.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config, load_config
from uavdrop.control.nmpc import NmpcController, SolveRecord, recording_solves
from uavdrop.control.nmpc_problem import OcpSpec
from uavdrop.control.nmpc_reference import PlanScorer, ReferenceSolver
from uavdrop.model import dynamics

Vec = NDArray[np.float64]

TARGET_SPEED_MPS = 2.0
TARGET_RADIUS_M = 5.0
GAP_SAMPLES = 20
SETTLE_SOLVES = 1
"""untimed solves at the start state before the flight: the one cold start"""
FLIGHT_STAGES = (20, 40)
"""horizons the flight benchmark flies, one flight each"""

Sample = tuple[Vec, Vec, Vec, Vec | None, Vec, Vec]
"""(x0, p_T, v_T, u_prev, x_plan, u_plan) of one real-time step"""


def step_times(times_ms: Sequence[float]) -> dict[str, float]:
    """``median_ms``, ``p99_ms``, ``max_ms`` of step times [ms]."""
    arr = np.asarray(times_ms, dtype=float)
    if arr.size == 0:
        return {"median_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
    return {
        "median_ms": float(np.median(arr)),
        "p99_ms": float(np.percentile(arr, 99)),
        "max_ms": float(arr.max()),
    }


def cost_gap(spec: OcpSpec, samples: Sequence[Sample]) -> tuple[float, float]:
    """Cost gap of the real-time plans to ipopt's converged ones on the same states [%].

    Returns ``(100 (sum J_rti - sum J_ipopt) / sum J_ipopt, worst single-state gap)``, J_rti
    scoring each RTI input sequence simulated from its state (so both are judged on the same
    dynamics); states where ipopt does not converge are skipped (NaN when none is left).
    """
    ref, scorer = ReferenceSolver(spec), PlanScorer(spec)
    rti_total = ref_total = 0.0
    worst = 0.0
    for x0, p_t, v_t, u_prev, x_plan, u_plan in samples:
        best = ref.solve(x0, p_t, v_t, x_plan, u_plan, u_prev=u_prev)
        if not best.success:
            continue
        rti = scorer.rollout_cost(x0, u_plan, p_t, v_t, u_prev)
        rti_total += rti
        ref_total += best.cost
        worst = max(worst, 100.0 * (rti - best.cost) / max(best.cost, 1e-12))
    gap = 100.0 * (rti_total - ref_total) / ref_total if ref_total > 0 else math.nan
    return gap, worst


NEVER_RELEASE_M = 1e-9
"""release radius d of the benchmark flights: never met, so the whole duration is tracked [m]"""


def flight_config(cfg: Config, stages: int, *, release: bool = True) -> Config:
    """``cfg`` flying the NMPC with N = ``stages``, no camera rendering, truth estimates.

    Without ``release`` the release condition is never met (d = NEVER_RELEASE_M).
    """
    return replace(
        cfg,
        control=replace(cfg.control, kind="nmpc"),
        nmpc=replace(cfg.nmpc, stages=stages),
        sim=replace(cfg.sim, render_camera=False),
        estimation=replace(cfg.estimation, source="truth"),
        release=cfg.release if release else replace(cfg.release, d_m=NEVER_RELEASE_M),
    )


def _spread(records: Sequence[SolveRecord], count: int) -> list[SolveRecord]:
    """Up to ``count`` good (not fallback) records evenly spread over the flight."""
    good = [r for r in records if not r.result.fallback]
    if not good or count < 1:
        return []
    idx = np.unique(np.linspace(0, len(good) - 1, min(count, len(good))).round().astype(int))
    return [good[i] for i in idx]


def bench_nmpc_flight(
    stages: int,
    *,
    config_path: Path | None = None,
    seed: int | None = None,
    duration_s: float | None = None,
    gap_samples: int = GAP_SAMPLES,
) -> dict[str, Any]:
    """One fast simulated flight of the default scenario with the NMPC at N = ``stages``.

    The load is never released: the vehicle tracks the target for the scenario's whole duration
    (60 s, or ``duration_s``), which gives a few thousand solves. Returns the step times
    (:func:`step_times`) of every solve (the preflight check's and the cold starts included),
    ``limit_hits`` (solves over ``time_limit_ms``), ``fallbacks``, ``solves``, ``cost_gap_pct``
    and ``max_state_gap_pct`` (:func:`cost_gap` on ``gap_samples`` states), and the flight's
    ``outcome``, ``tracking_rms_m`` and ``max_load_angle_deg``.
    """
    from uavdrop.sim.flight import fly_sim  # the whole flight stack, for this benchmark only
    from uavdrop.sim.scenario import load_scenario

    scenario = load_scenario(None, config_path, seed=seed)
    scenario = replace(scenario, config=flight_config(scenario.config, stages, release=False))
    if duration_s is not None:
        scenario = replace(scenario, duration_s=duration_s)
    with recording_solves() as records:
        summary = fly_sim(scenario, fast=True).as_dict()
    mine = [r for r in records if r.stages == stages]
    picked = _spread(mine, gap_samples)
    gap, worst = cost_gap(
        OcpSpec.from_config(scenario.config),
        [(r.x0, r.p_T, r.v_T, r.u_prev, r.result.x_plan, r.result.u_plan) for r in picked],
    )
    return {
        **step_times([r.result.solve_ms for r in mine]),
        "cost_gap_pct": gap,
        "limit_hits": sum(r.result.limit_hit for r in mine),
        "max_state_gap_pct": worst,
        "gap_samples": len(picked),
        "solves": len(mine),
        "fallbacks": sum(r.result.fallback for r in mine),
        "stages": stages,
        "outcome": summary["outcome"],
        "tracking_rms_m": summary.get("tracking_rms_m"),
        "max_load_angle_deg": summary.get("max_load_angle_deg"),
    }


def bench_nmpc(
    *,
    config_path: Path | None = None,
    seed: int | None = None,
    duration_s: float | None = None,
    gap_samples: int = GAP_SAMPLES,
) -> dict[str, dict[str, Any]]:
    """:func:`bench_nmpc_flight` at each of FLIGHT_STAGES: ``{"n20": {...}, "n40": {...}}``."""
    return {
        f"n{n}": bench_nmpc_flight(
            n, config_path=config_path, seed=seed, duration_s=duration_s, gap_samples=gap_samples
        )
        for n in FLIGHT_STAGES
    }


def _circle(times: Vec, height: float) -> tuple[Vec, Vec]:
    """Target on a circle through the origin, heading east at t = 0 [m, m/s]."""
    w = TARGET_SPEED_MPS / TARGET_RADIUS_M
    p = np.column_stack(
        [
            TARGET_RADIUS_M * np.sin(w * times),
            TARGET_RADIUS_M * (1.0 - np.cos(w * times)),
            np.full_like(times, height),
        ]
    )
    v = np.column_stack(
        [
            TARGET_SPEED_MPS * np.cos(w * times),
            TARGET_SPEED_MPS * np.sin(w * times),
            np.zeros_like(times),
        ]
    )
    return p, v


def bench_nmpc_steps(
    n_steps: int = 500,
    stages: int = 20,
    *,
    cfg: Config | None = None,
    backend: Literal["auto", "compiled", "interpreted"] = "auto",
) -> dict[str, float | int | str]:
    """Closed-loop step times [ms] and the cost gap [%] of the real-time iteration.

    Returns ``median_ms``, ``p99_ms``, ``max_ms``, ``limit_hits`` (steps over
    ``time_limit_ms``), ``fallbacks``, ``cost_gap_pct`` (100 (sum J_rti - sum J_ipopt) /
    sum J_ipopt over ``GAP_SAMPLES`` states of the flight, J_rti scoring the RTI's inputs
    simulated from that state), ``max_state_gap_pct``, ``bounded_share`` (steps whose QP had an
    active bound), ``stages``, ``steps`` and ``backend``.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps = {n_steps}: need at least one step")
    cfg = cfg or load_config()
    ctl = NmpcController(cfg, stages=stages, backend=backend)
    spec, dt = ctl.spec, ctl.dt_s
    height = cfg.target.height_m
    start = np.array([-2.0, 0.0, height + spec.z_des_m + spec.model.cable_length_m])
    x = dynamics.hover_state(start, spec.psi_des_rad)
    for _ in range(SETTLE_SOLVES):
        ctl.solve(x, *_circle(ctl.stage_times(0.0), height), shift_s=0.0)
    times_ms, samples = [], []
    limit_hits = fallbacks = bounded = 0
    every = max(1, n_steps // GAP_SAMPLES)
    u_prev: Vec | None = None
    for k in range(n_steps):
        p_t, v_t = _circle(ctl.stage_times(k * dt), height)
        res = ctl.solve(x, p_t, v_t, u_prev=u_prev)
        times_ms.append(res.solve_ms)
        limit_hits += res.limit_hit
        fallbacks += res.fallback
        bounded += res.qp_iterations > 0
        if k % every == 0 and not res.fallback:
            samples.append((x.copy(), p_t, v_t, u_prev, res.x_plan, res.u_plan))
        x = dynamics.predict_state(x, res.u, dt, spec.model)
        u_prev = res.u
    gap, worst = cost_gap(spec, samples)
    return {
        **step_times(times_ms),
        "limit_hits": int(limit_hits),
        "fallbacks": int(fallbacks),
        "cost_gap_pct": float(gap),
        "max_state_gap_pct": float(worst),
        "bounded_share": bounded / n_steps,
        "stages": stages,
        "steps": n_steps,
        "backend": ctl.backend_name,
    }


def format_table(results: dict[str, dict[str, Any]]) -> str:
    """The flight benchmark as a readable table."""
    lines = [
        "NMPC in closed loop: default scenario, fast mode, rendering off (wall time per solve)",
        f"{'':6} {'median':>8} {'p99':>8} {'max':>8} {'cost gap':>9} {'limit hits':>11} "
        f"{'solves':>7} {'fallbacks':>10}  flight",
    ]
    for r in results.values():
        flight = (
            f"{r['outcome']}, tracking RMS {r['tracking_rms_m']} m, "
            f"swing {r['max_load_angle_deg']} deg"
        )
        lines.append(
            f"N = {r['stages']:<2} {r['median_ms']:6.3f}ms {r['p99_ms']:6.3f}ms "
            f"{r['max_ms']:6.2f}ms "
            f"{r['cost_gap_pct']:8.2f}% {r['limit_hits']:>11} {r['solves']:>7} "
            f"{r['fallbacks']:>10}  {flight}"
        )
    lines.append(
        "goals: N = 20 median <= 0.65 ms, p99 <= 1.5 ms; N = 40 median <= 1.5 ms; gap <= 2 %"
    )
    return "\n".join(lines)


def main(
    *,
    as_json: bool,
    config_path: Path | None = None,
    seed: int | None = None,
    duration_s: float | None = None,
    gap_samples: int = GAP_SAMPLES,
) -> int:
    """``uavdrop bench nmpc``: run :func:`bench_nmpc`, print JSON or the table; exit code 0."""
    results = bench_nmpc(
        config_path=config_path, seed=seed, duration_s=duration_s, gap_samples=gap_samples
    )
    print(json.dumps(results, indent=2) if as_json else format_table(results))
    return 0
