"""A hold controller: level attitude, fixed yaw, climb rate that holds a height.

Used by the spine mission's hold phase and by the failsafe's hold before landing. Horizontal
position is not held (the autopilot's attitude loop drifts with the wind, as ArduPilot GUIDED
does without setpoints); the tracking controllers do that.
"""

from __future__ import annotations

from dataclasses import dataclass

from uavdrop.state import Setpoint, SharedState


@dataclass
class HoldController:
    """Level, keep ``yaw`` [rad, ENU], and hold height ``z_ref_m`` [m, ENU up] with a P loop."""

    z_ref_m: float
    yaw: float
    kp_z: float = 0.8
    """height error to climb rate [1/s]"""
    max_climb_mps: float = 1.0
    max_descent_mps: float = 1.0

    def update(self, t: float, state: SharedState) -> Setpoint:
        """Level setpoint with a climb rate toward ``z_ref_m``."""
        climb = self.kp_z * (self.z_ref_m - float(state.vehicle.p_I[2]))
        climb = max(-self.max_descent_mps, min(self.max_climb_mps, climb))
        return Setpoint(t=t, roll=0.0, pitch=0.0, yaw=self.yaw, climb_mps=climb)
