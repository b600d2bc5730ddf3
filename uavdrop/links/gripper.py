"""Gripper backends: the Arduino's servo, or the autopilot's gripper output over MAVLink.

``[links] gripper`` picks one; :func:`make_gripper` builds it. Both open with
``await gripper.open_gripper()`` (True once acknowledged) and close with ``close_gripper()``.

The autopilot backend sends one of (ArduPilot, ``shared/notes/ardupilot-and-px4.md``):

- MAV_CMD_DO_GRIPPER (211): param1 the gripper instance, param2 the action from MAVLink's
  GRIPPER_ACTIONS enum, RELEASE = 0 and GRAB = 1 (ArduPilot's wiki prose reads differently:
  check it on the bench). Needs GRIP_ENABLE = 1, GRIP_TYPE = 1 and the output's
  SERVOn_FUNCTION = 28; the pulses are GRIP_RELEASE / GRIP_GRAB on the autopilot.
- MAV_CMD_DO_SET_SERVO (183): param1 the output channel, param2 the pulse [us], here
  ``gripper_release_pwm`` / ``gripper_grab_pwm``. ArduPilot refuses it on an output that has a
  function assigned, so that output's SERVOn_FUNCTION must be 0.

PX4 answers MAV_CMD_DO_GRIPPER too (payload delivery, PD_GRIPPER_EN); it has no DO_SET_SERVO.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config, LinksConfig
from uavdrop.links.autopilot import CommandError
from uavdrop.state import Gripper as GripperSnapshot
from uavdrop.state import GripperState, SharedState

log = structlog.get_logger(__name__)


class Gripper(Protocol):
    """A gripper the mission can open and close."""

    async def open_gripper(self) -> bool:
        """Open (release the load); True once acknowledged."""

    async def close_gripper(self) -> bool:
        """Close (hold the load); True once acknowledged."""


class CommandSender(Protocol):
    """The part of a MAVLink autopilot link the gripper needs (MavlinkLink, Px4Link)."""

    async def command(self, command: int, *params: float) -> int:
        """Send COMMAND_LONG; the MAV_RESULT of its ACK (CommandError when unanswered)."""


class AutopilotGripper:
    """The autopilot's gripper output, driven by DO_GRIPPER or DO_SET_SERVO (module doc).

    With ``state`` it is the writer of ``state.gripper``: OPENING while an open command is in
    flight, then OPEN / CLOSED once the autopilot accepted it, UNKNOWN when it did not.
    """

    def __init__(
        self, autopilot: CommandSender, links: LinksConfig, state: SharedState | None = None
    ) -> None:
        self.autopilot = autopilot
        self.links = links
        self.state = state
        self._commanded_open = False

    def command_for(self, open_: bool) -> tuple[int, float, float]:
        """The MAV_CMD and its param1, param2 that open (``open_``) or close the gripper."""
        links = self.links
        if links.gripper_method == "do_gripper":
            action = mavlink2.GRIPPER_ACTION_RELEASE if open_ else mavlink2.GRIPPER_ACTION_GRAB
            return mavlink2.MAV_CMD_DO_GRIPPER, float(links.gripper_instance), float(action)
        pwm = links.gripper_release_pwm if open_ else links.gripper_grab_pwm
        return mavlink2.MAV_CMD_DO_SET_SERVO, float(links.gripper_servo), float(pwm)

    def _publish(self, gripper: GripperState) -> None:
        if self.state is not None:
            t = asyncio.get_running_loop().time()
            self.state.gripper = GripperSnapshot(t, gripper, commanded_open=self._commanded_open)

    async def _send(self, open_: bool) -> bool:
        command, param1, param2 = self.command_for(open_)
        what = "open" if open_ else "close"
        self._commanded_open = open_
        if open_:
            self._publish(GripperState.OPENING)
        ok = False
        try:
            result = await self.autopilot.command(command, param1, param2)
            ok = result == mavlink2.MAV_RESULT_ACCEPTED
            if not ok:
                log.error(
                    "gripper command refused",
                    action=what,
                    method=self.links.gripper_method,
                    result=int(result),
                )
        except CommandError as exc:
            log.error("gripper command unanswered", action=what, error=str(exc))
        done = GripperState.OPEN if open_ else GripperState.CLOSED
        self._publish(done if ok else GripperState.UNKNOWN)
        return ok

    async def open_gripper(self) -> bool:
        """Open (release the load); True once the autopilot ACCEPTED the command."""
        return await self._send(True)

    async def close_gripper(self) -> bool:
        """Close; True once the autopilot ACCEPTED the command."""
        return await self._send(False)


def make_gripper(
    cfg: Config,
    arduino: Gripper | None,
    autopilot: CommandSender,
    state: SharedState | None = None,
) -> Gripper:
    """The gripper ``[links] gripper`` names: ``arduino`` itself, or the autopilot's output
    (publishing ``state.gripper`` when ``state`` is given, as the Arduino link does).

    Raises ValueError when it names the Arduino and there is none.
    """
    if cfg.links.gripper == "autopilot":
        return AutopilotGripper(autopilot, cfg.links, state)
    if arduino is None:
        raise ValueError(
            '[links] gripper = "arduino" but no Arduino link is open; connect the board or set '
            'gripper = "autopilot"'
        )
    return arduino
