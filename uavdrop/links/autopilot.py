"""What the application needs from an autopilot link, whichever firmware is behind it.

ArduPilot (``links/mavlink.py``) and, later, PX4 implement this protocol; the mission and
control tasks only see SI/ENU values through it. Commands return once acknowledged and raise
:class:`CommandError` when refused or unanswered (``TimeoutError`` for the heartbeat wait).
"""

from __future__ import annotations

from typing import Protocol

from uavdrop.state import Setpoint


class CommandError(RuntimeError):
    """An autopilot command was refused or never acknowledged; the message says which and why."""

    def __init__(self, message: str, command: int, result: int | None) -> None:
        super().__init__(message)
        self.command = command
        """the MAV_CMD number"""
        self.result = result
        """the MAV_RESULT the autopilot answered, None when it never answered"""


class AutopilotLink(Protocol):
    """Commands and the setpoint stream to the autopilot; telemetry goes to the shared state."""

    async def run(self) -> None:
        """Receive telemetry forever, writing ``state.vehicle``; never raises on bad input."""

    async def wait_heartbeat(self, timeout_s: float) -> None:
        """Wait for the autopilot's next heartbeat; TimeoutError after ``timeout_s``."""

    async def request_intervals(self) -> None:
        """Ask for the telemetry the application needs at the configured rates."""

    async def set_mode(self, name: str) -> None:
        """Switch flight mode (e.g. "GUIDED", "LAND", "LOITER"); returns once a HEARTBEAT
        reports it, re-requesting while the autopilot replaces it (e.g. at the end of its boot)."""

    async def arm(self, timeout_s: float = 60.0) -> None:
        """Arm the motors, retrying while pre-arm checks refuse, for up to ``timeout_s``."""

    async def disarm(self) -> None:
        """Stop the motors (on the ground: an aborted take-off)."""

    async def takeoff(self, alt_m: float) -> None:
        """Take off to ``alt_m`` above the ground where the vehicle armed [m]."""

    async def land(self) -> None:
        """Land where we are; the autopilot disarms on touchdown."""

    def send_setpoint(self, sp: Setpoint) -> None:
        """Send one attitude + climb-rate setpoint (ENU/FLU radians, m/s)."""
