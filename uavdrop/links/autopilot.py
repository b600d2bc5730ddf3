"""What the application needs from an autopilot link, whichever firmware is behind it.

ArduPilot (``links/mavlink.py``) and, later, PX4 (``links/px4.py``) implement this protocol; the
mission and control tasks only see SI/ENU values through it.
"""

from __future__ import annotations

from typing import Protocol

from uavdrop.state import Setpoint


class AutopilotLink(Protocol):
    """Commands and the setpoint stream to the autopilot; telemetry goes to the shared state."""

    async def run(self) -> None:
        """Receive telemetry forever, writing ``state.vehicle``; never raises on bad input."""

    async def wait_heartbeat(self, timeout: float) -> bool:
        """Wait for the autopilot's first heartbeat; False on timeout."""

    async def request_intervals(self) -> None:
        """Ask for the telemetry the application needs at the configured rates."""

    async def set_mode(self, name: str) -> bool:
        """Switch flight mode (e.g. "GUIDED", "LAND"); True when acknowledged."""

    async def arm(self, timeout: float = 10.0) -> bool:
        """Arm the motors; True once the autopilot reports armed."""

    async def takeoff(self, alt_m: float) -> bool:
        """Take off to ``alt_m`` above home; True when the command is accepted."""

    async def land(self) -> bool:
        """Land where we are; True when the command is accepted."""

    def send_setpoint(self, sp: Setpoint) -> None:
        """Send one attitude + climb-rate setpoint (ENU/FLU radians, m/s)."""
