"""Benchmark of the real-time NMPC in a closed loop, and its cost against the converged solve.

The plant is the controller's own model (NumPy twin, RK4), flown for ``n_steps`` control steps of
dt after one untimed solve at the start state (the cold start, which iterates towards
convergence; the timed steps are the real-time iterations that follow); the target drives a
circle at 2 m/s starting 2 m off the load, so the bounds are hit in the transient and idle in
the steady state. Only
:meth:`NmpcController.solve` is timed. Run it with ``OMP_NUM_THREADS=1`` and on an idle machine;
the numbers are wall time.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config, load_config
from uavdrop.control.nmpc import NmpcController
from uavdrop.control.nmpc_reference import PlanScorer, ReferenceSolver
from uavdrop.model import dynamics

Vec = NDArray[np.float64]

TARGET_SPEED_MPS = 2.0
TARGET_RADIUS_M = 5.0
GAP_SAMPLES = 20
SETTLE_SOLVES = 1
"""untimed solves at the start state before the flight: the one cold start"""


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
    for k in range(n_steps):
        p_t, v_t = _circle(ctl.stage_times(k * dt), height)
        res = ctl.solve(x, p_t, v_t)
        times_ms.append(res.solve_ms)
        limit_hits += res.limit_hit
        fallbacks += res.fallback
        bounded += res.qp_iterations > 0
        if k % every == 0 and not res.fallback:
            samples.append((x.copy(), p_t, v_t, res.x_plan, res.u_plan))
        x = dynamics.predict_state(x, res.u, dt, spec.model)
    ref, scorer = ReferenceSolver(spec), PlanScorer(spec)
    rti_total = ref_total = 0.0
    worst = 0.0
    for x0, p_t, v_t, x_plan, u_plan in samples:
        best = ref.solve(x0, p_t, v_t, x_plan, u_plan)
        if not best.success:
            continue
        rti = scorer.rollout_cost(x0, u_plan, p_t, v_t)
        rti_total += rti
        ref_total += best.cost
        worst = max(worst, 100.0 * (rti - best.cost) / max(best.cost, 1e-12))
    arr = np.asarray(times_ms)
    gap = 100.0 * (rti_total - ref_total) / ref_total if ref_total > 0 else math.nan
    return {
        "median_ms": float(np.median(arr)),
        "p99_ms": float(np.percentile(arr, 99)),
        "max_ms": float(arr.max()),
        "limit_hits": int(limit_hits),
        "fallbacks": int(fallbacks),
        "cost_gap_pct": float(gap),
        "max_state_gap_pct": float(worst),
        "bounded_share": bounded / n_steps,
        "stages": stages,
        "steps": n_steps,
        "backend": ctl.backend_name,
    }
