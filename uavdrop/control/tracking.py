"""The tracking controller the mission flies with, chosen by ``[control] kind``.

Adapts a controller's inputs to the shared state: the vehicle, the load estimate and the
target prediction (or, before one exists, the newest target measurement).
"""

from __future__ import annotations

from uavdrop.config import Config
from uavdrop.control.pid import CascadedPid
from uavdrop.state import Setpoint, SharedState


class PidTracker:
    """The cascaded PID baseline (``kind = "pid"``) reading the shared state."""

    def __init__(self, cfg: Config) -> None:
        self.pid = CascadedPid(cfg)

    def update(self, t: float, state: SharedState) -> Setpoint:
        """Setpoint holding the load over the predicted (else measured) target."""
        target = state.prediction if state.prediction is not None else state.target
        if target is None:
            raise RuntimeError("tracking without any target estimate; the mission must wait")
        return self.pid.update(t, state.vehicle, state.load, target)


def make_tracker(cfg: Config) -> PidTracker:
    """The tracking controller of ``cfg.control.kind``."""
    if cfg.control.kind != "pid":
        raise NotImplementedError(
            f'[control] kind = {cfg.control.kind!r} is not flyable yet; use kind = "pid"'
        )
    return PidTracker(cfg)
