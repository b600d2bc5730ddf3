"""The exception a controller raises when it can no longer fly the vehicle safely."""

from __future__ import annotations


class ControllerError(RuntimeError):
    """Raised by a controller's ``update`` to ask the application for its failsafe.

    The control task catches it and calls ``Application.trigger_failsafe`` with the message
    (hold level, then land); no setpoint is sent for that step.
    """
