"""Jumps of the autopilot's position estimate (an EKF reset, a GPS glitch being corrected).

The camera measures the target relative to the vehicle, so after a jump every new target
position carries the same offset as the vehicle's while the Bézier window still holds samples
from before it: the fit would see the target leap. The estimation stage therefore shifts what
it holds (the window, the pose history, the published prediction) by the jump, which keeps the
target's track continuous in the frame the vehicle now reports (:mod:`.pipeline`).
"""

from __future__ import annotations

import numpy as np

from uavdrop.state import Vec, VehicleState

MAX_SAMPLE_GAP_S = 0.5
"""samples further apart are not compared: carried forward at constant velocity over a longer
telemetry gap, a vehicle that changed its acceleration could look like a jump [s]"""


def position_jump(previous: VehicleState, new: VehicleState, limit_m: float) -> Vec | None:
    """The jump [m] in I between two position samples, or None when there is none.

    The jump is the new position's departure from the previous one carried forward at the mean
    of the two velocities; it counts when longer than ``limit_m``. Samples without a fix,
    non-finite ones, ones not newer than ``previous`` or more than ``MAX_SAMPLE_GAP_S`` after it
    give None.
    """
    if not (previous.has_position and new.has_position):
        return None
    dt = new.t_position - previous.t_position
    if not 0.0 < dt <= MAX_SAMPLE_GAP_S:
        return None
    expected = previous.p_I + 0.5 * (previous.v_I + new.v_I) * dt
    jump: Vec = new.p_I - expected
    if not bool(np.all(np.isfinite(jump))) or float(np.linalg.norm(jump)) <= limit_m:
        return None
    return jump
