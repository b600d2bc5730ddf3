"""Saturations shared by the controllers: a vector's norm, a setpoint's combined tilt."""

from __future__ import annotations

import math

import numpy as np

from uavdrop.state import Vec


def limit_norm(v: Vec, limit: float) -> Vec:
    """``v`` scaled down to norm ``limit`` if longer (direction kept)."""
    norm = float(np.linalg.norm(v))
    return v * (limit / norm) if norm > limit else v


def tilt_of(roll: float, pitch: float) -> float:
    """The angle between body z and the vertical for Euler roll and pitch [rad]:
    cos(tilt) = cos(roll) cos(pitch)."""
    return math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))


def limit_tilt(roll: float, pitch: float, max_tilt_rad: float) -> tuple[float, float]:
    """(roll, pitch) [rad] scaled down together so that their combined tilt is at most
    ``max_tilt_rad`` (the direction of the tilt kept); unchanged when within it."""
    if tilt_of(roll, pitch) <= max_tilt_rad:
        return roll, pitch
    lo, hi = 0.0, 1.0  # the combined tilt grows with the scale: bisect it
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if tilt_of(mid * roll, mid * pitch) <= max_tilt_rad else (lo, mid)
    return lo * roll, lo * pitch
