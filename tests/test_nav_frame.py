"""The velocity-consistent position the application works in (links/nav_frame.py), against
closed forms."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from uavdrop.links.nav_frame import NavFrame
from uavdrop.state import Vec

Of_t = Callable[[float], tuple[float, float, float]]


def _run(frame: NavFrame, seconds: float, p_of_t: Of_t, v_of_t: Of_t) -> Vec:
    out = np.zeros(3)
    for k in range(round(seconds * 50) + 1):
        t = k / 50
        out = frame.update(t, np.array(p_of_t(t), dtype=float), np.array(v_of_t(t), dtype=float))
    return out


def test_a_consistent_estimate_passes_unchanged() -> None:
    """Position and velocity agree (accelerating at 1 m/s^2 east, climbing at 0.5 m/s): the
    trapezoids integrate the linear velocity exactly, the pull has nothing to do."""
    p = _run(
        NavFrame(3.0, 1.5), 4.0, lambda t: (0.5 * t * t, 2.0, 5.0 + 0.5 * t), lambda t: (t, 0, 0.5)
    )
    assert p == pytest.approx([8.0, 2.0, 7.0], abs=1e-9)


def test_a_position_step_is_followed_with_the_pull_time_constant() -> None:
    """The estimate jumps 0.3 m north at rest: the frame follows as 1 - (1 - dt/tau)^n, after
    one time constant (3 s, 150 steps of 20 ms) 0.3 (1 - (1 - 0.02/3)^150) = 0.1898 m."""
    frame = NavFrame(3.0, 1.5)
    frame.update(0.0, np.zeros(3), np.zeros(3))
    p = np.zeros(3)
    for k in range(1, 151):
        p = frame.update(k / 50, np.array([0.0, 0.3, 0.0]), np.zeros(3))
    assert p[1] == pytest.approx(0.3 * (1 - (1 - 0.02 / 3) ** 150), rel=1e-12)
    assert frame.resets == 0


def test_a_jump_beyond_the_reset_distance_is_taken_at_once() -> None:
    frame = NavFrame(3.0, 1.5)
    frame.update(0.0, np.zeros(3), np.zeros(3))
    p = frame.update(0.02, np.array([30.0, 0.0, 0.0]), np.zeros(3))  # a GPS glitch of 30 m
    assert p == pytest.approx([30.0, 0.0, 0.0]) and frame.resets == 1


def test_no_pull_passes_the_estimate_through() -> None:
    frame = NavFrame(0.0, 1.5)
    frame.update(0.0, np.zeros(3), np.zeros(3))
    p = frame.update(0.02, np.array([0.0, 0.3, 0.0]), np.zeros(3))
    assert p == pytest.approx([0.0, 0.3, 0.0])


def test_a_restart_takes_the_estimate_and_integrates_from_there() -> None:
    """Disarmed, the estimate is taken as it is (0.3 m off the frame's integral); armed, the
    frame moves on from it with the velocity: 1 m/s east for 0.5 s."""
    frame = NavFrame(3.0, 1.5)
    frame.update(0.0, np.zeros(3), np.zeros(3))
    p = frame.restart(0.02, np.array([0.0, 0.3, 0.0]), np.array([1.0, 0.0, 0.0]))
    assert p == pytest.approx([0.0, 0.3, 0.0])
    for k in range(1, 26):
        p = frame.update(0.02 + k / 50, np.array([k / 50, 0.3, 0.0]), np.array([1.0, 0.0, 0.0]))
    assert p == pytest.approx([0.5, 0.3, 0.0], abs=1e-12)
