"""The position estimate's residual against its own velocity (links/nav_consistency.py), against
numbers worked by hand, and the release it stops."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from release_rig import hanging_load

from uavdrop.config import load_config
from uavdrop.control.release import make_release_rule
from uavdrop.links.nav_consistency import WINDOW_S, NavConsistency
from uavdrop.state import TargetPrediction, VehicleState

Path2 = Callable[[float], tuple[float, float]]


def _feed(nav: NavConsistency, seconds: float, p_of_t: Path2, v_of_t: Path2) -> float:
    """Feed 50 Hz samples for ``seconds``; the last residual."""
    residual = 0.0
    for k in range(round(seconds * 50.0) + 1):
        t = k / 50.0
        residual = nav.add(t, np.array([*p_of_t(t), 5.0]), np.array([*v_of_t(t), 0.0]))
    return residual


@pytest.mark.parametrize(
    ("p_of_t", "v_of_t", "expected_m"),
    [
        (lambda t: (2.0 * t, 0.0), lambda t: (2.0, 0.0), 0.0),  # consistent, straight
        # accelerating at 1 m/s^2: the trapezoids integrate a linear velocity exactly
        (lambda t: (0.5 * t * t, 0.0), lambda t: (t, 0.0), 0.0),
        # the position stands still while the velocity says 0.3 m/s north: 0.3 m in 1 s
        (lambda t: (0.0, 0.0), lambda t: (0.0, 0.3), 0.3),
        # a correction of 0.2 m east half a second ago, velocity zero: 0.2 m
        (lambda t: (0.2 if t > 2.5 else 0.0, 0.0), lambda t: (0.0, 0.0), 0.2),
    ],
    ids=["consistent", "accelerating", "velocity-without-motion", "position-step"],
)
def test_residual_over_the_last_second(p_of_t: Path2, v_of_t: Path2, expected_m: float) -> None:
    assert _feed(NavConsistency(), 3.0, p_of_t, v_of_t) == pytest.approx(expected_m, abs=1e-9)


def test_a_step_leaves_the_window_after_a_second() -> None:
    nav = NavConsistency()
    residual = _feed(
        nav, 3.0 + WINDOW_S + 0.05, lambda t: (0.2 if t > 2.5 else 0.0, 0.0), lambda t: (0.0, 0.0)
    )
    assert residual == pytest.approx(0.0, abs=1e-12)


def test_no_residual_before_a_whole_window_or_across_a_silence() -> None:
    nav = NavConsistency()
    assert _feed(nav, 0.9, lambda t: (0.0, 0.0), lambda t: (1.0, 0.0)) == 0.0
    nav.add(10.0, np.array([0.0, 0.0, 5.0]), np.array([1.0, 0.0, 0.0]))  # after a 9 s silence
    assert nav.residual() == 0.0


@pytest.mark.parametrize(
    ("residual_m", "fresh"), [(0.05, True), (0.3, False)], ids=["consistent", "straying"]
)
def test_a_straying_estimate_is_no_fresh_estimate_for_the_release(
    residual_m: float, fresh: bool
) -> None:
    cfg = load_config()
    rule = make_release_rule(cfg)
    t = 10.0
    vehicle = VehicleState(
        t=t,
        p_I=np.array([0.0, 0.0, cfg.target.height_m + 0.6 + cfg.load.cable_length_m]),
        t_position=t,
        t_attitude=t,
        nav_residual_m=residual_m,
    )
    load = hanging_load(t, d_std_mps2=0.1)  # a drag estimated as calm
    times = t + 0.05 * np.arange(21)
    p = np.column_stack([np.zeros(21), np.zeros(21), np.full(21, cfg.target.height_m)])
    prediction = TargetPrediction(t=t, times=times, p_T_I=p, v_T_I=np.zeros((21, 3)))
    check = rule.check(t, vehicle, load, prediction)
    assert check.fresh is fresh
    assert check.miss_m is not None and check.miss_m < 1e-9  # the geometry alone would release
    assert (check.count > 0) is fresh
