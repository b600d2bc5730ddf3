"""Vector saturation shared by the controllers."""

from __future__ import annotations

import numpy as np

from uavdrop.state import Vec


def limit_norm(v: Vec, limit: float) -> Vec:
    """``v`` scaled down to norm ``limit`` if longer (direction kept)."""
    norm = float(np.linalg.norm(v))
    return v * (limit / norm) if norm > limit else v
