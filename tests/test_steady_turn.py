"""A fast-mode flight on a steady circle (scenarios/steady-turn.toml: 1.8 m/s, 15 deg/s, no
wind, the release radius shrunk so that it tracks to the end): the load's steady offset from the
target, in the target's path frame, stays within BOUND_M.

Measured before the integral action had a part that turns with the target (issue 24; main at
6ee3f2a with the circle of ``[sim.target] circle_turn_rate_dps``, the same window): the load
settled 0.251 m outside the curve and 0.034 m ahead (0.168 m outside at 1.2 m/s); after,
0.015 m outside and 0.030 m behind."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from uavdrop.log.reader import read_log
from uavdrop.sim.flight import fly_sim
from uavdrop.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
TURN = ROOT / "scenarios" / "steady-turn.toml"
SETTLE_S = 15.0
"""the offset is averaged from this long after the track phase starts [s]"""
BOUND_M = 0.08
"""largest mean offset allowed, along and across the path [m]"""


def path_frame_offset(log_path: Path) -> tuple[float, float]:
    """Mean (along, outward) offset [m] of the true load from the true target, over the track
    phase from SETTLE_S after it starts to its end (the release or the return): along is + ahead
    along the target's horizontal velocity, outward + to its right (outside a counter-clockwise
    curve)."""
    log = read_log(log_path)
    phases = log["/phase"].messages
    t_track = next(m["t"] for m in phases if m["phase"] == "track")
    t_end = next((m["t"] for m in phases if m["t"] > t_track), np.inf)
    load, target = log["/truth/load"], log["/truth/target"]
    t_T, p_T, v_T = target.field("t"), target.field("p_I"), target.field("v_I")
    p_L = np.column_stack(
        [np.interp(t_T, load.field("t"), load.field("p_L_I")[:, i]) for i in range(2)]
    )
    sel = (t_T > t_track + SETTLE_S) & (t_T < t_end)
    assert np.count_nonzero(sel) > 100, "too short a settled track to measure"
    d = p_L[sel] - p_T[sel, :2]
    ahead = v_T[sel, :2] / np.linalg.norm(v_T[sel, :2], axis=1)[:, None]
    right = np.column_stack([ahead[:, 1], -ahead[:, 0]])
    return float(np.mean(np.sum(d * ahead, axis=1))), float(np.mean(np.sum(d * right, axis=1)))


def test_the_load_follows_a_steady_turn_without_settling_outside_it(tmp_path: Path) -> None:
    scenario = load_scenario(TURN)
    cfg = scenario.config
    cfg = dataclasses.replace(cfg, release=dataclasses.replace(cfg.release, d_m=0.001))
    scenario = dataclasses.replace(scenario, config=cfg, duration_s=35.0)
    log_path = tmp_path / "flight.mcap"
    fly_sim(scenario, fast=True, log_path=log_path)
    along, outward = path_frame_offset(log_path)
    assert abs(outward) < BOUND_M, (along, outward)
    assert abs(along) < BOUND_M, (along, outward)
