"""Gripper backends: the MAVLink commands they send and the simulated ArduPilot dropping the load.

The command numbers and the action values are MAVLink's (MAV_CMD_DO_GRIPPER = 211 with
GRIPPER_ACTIONS RELEASE = 0 / GRAB = 1, MAV_CMD_DO_SET_SERVO = 183), written out here.
"""

from __future__ import annotations

from typing import Any

import pytest
from link_rig import start, virtual
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config, load_config
from uavdrop.links.gripper import AutopilotGripper, make_gripper
from uavdrop.sim.world import World
from uavdrop.state import GripperState


def config(**links: Any) -> Config:
    return load_config(
        overrides={
            "sim": {"autopilot": {"ekf_ready_s": 0.2}},
            "links": {"gripper": "autopilot", **links},
        }
    )


@pytest.mark.parametrize(
    ("method", "open_", "expected"),
    [
        ("do_gripper", True, (211, 1.0, 0.0)),
        ("do_gripper", False, (211, 1.0, 1.0)),
        ("do_set_servo", True, (183, 9.0, 1100.0)),
        ("do_set_servo", False, (183, 9.0, 1900.0)),
    ],
    ids=["gripper-release", "gripper-grab", "servo-release-pwm", "servo-grab-pwm"],
)
def test_command_for_each_method(
    method: str, open_: bool, expected: tuple[int, float, float]
) -> None:
    cfg = config(
        gripper_method=method, gripper_instance=1, gripper_servo=9,
        gripper_release_pwm=1100, gripper_grab_pwm=1900,
    )  # fmt: skip
    assert AutopilotGripper(_NoLink(), cfg.links).command_for(open_) == expected


class _NoLink:
    async def command(self, command: int, *params: float) -> int:  # pragma: no cover
        raise AssertionError("not used")


class _Board:
    async def open_gripper(self) -> bool:  # pragma: no cover - identity only
        return True

    async def close_gripper(self) -> bool:  # pragma: no cover
        return True


def test_make_gripper_picks_the_configured_backend() -> None:
    board = _Board()
    arduino_cfg = load_config(overrides={"links": {"gripper": "arduino"}})
    assert make_gripper(arduino_cfg, board, _NoLink()) is board
    assert isinstance(make_gripper(config(), board, _NoLink()), AutopilotGripper)
    with pytest.raises(ValueError, match='gripper = "arduino" but no Arduino link'):
        make_gripper(arduino_cfg, None, _NoLink())


def commands_sent(written: list[mavlink2.MAVLink_message]) -> list[tuple[int, float, float]]:
    return [
        (int(m.command), float(m.param1), float(m.param2))
        for m in written
        if m.get_type() == "COMMAND_LONG"
    ]


@pytest.mark.parametrize("method", ["do_gripper", "do_set_servo"])
def test_autopilot_gripper_releases_the_load_in_the_world(method: str) -> None:
    cfg = config(gripper_method=method)

    async def main() -> None:
        world = World.from_config(cfg)
        releases: list[bool] = []

        def on_release() -> None:
            releases.append(True)
            world.release()

        rig = await start(cfg, airframe=world, on_release=on_release)
        try:
            await rig.link.wait_heartbeat(3.0)
            gripper = make_gripper(cfg, None, rig.link, rig.state)
            assert await gripper.close_gripper()
            assert not world.released and not rig.sim.gripper_open
            assert rig.state.gripper.state == GripperState.CLOSED
            assert await gripper.open_gripper()
            assert world.released and rig.sim.gripper_open and releases == [True]
            assert rig.state.gripper.state == GripperState.OPEN
            assert rig.state.gripper.commanded_open
            assert await gripper.open_gripper()  # idempotent: the load falls once
            assert releases == [True]
            expected = AutopilotGripper(rig.link, cfg.links).command_for(True)
            assert commands_sent(rig.link_tap.decoded())[-1] == expected
        finally:
            await rig.close()

    virtual(main())


@pytest.mark.parametrize(
    ("link_method", "sim_method", "sim_gripper"),
    [
        ("do_set_servo", "do_gripper", "autopilot"),
        ("do_gripper", "do_set_servo", "autopilot"),
        ("do_gripper", "do_gripper", "arduino"),
    ],
    ids=["servo-on-a-gripper-output", "gripper-not-enabled", "no-autopilot-gripper"],
)
def test_refused_command_reports_false_and_keeps_the_load(
    link_method: str, sim_method: str, sim_gripper: str
) -> None:
    link_cfg = config(gripper_method=link_method)
    sim_cfg = config(gripper_method=sim_method, gripper=sim_gripper)

    async def main() -> None:
        released: list[bool] = []
        rig = await start(link_cfg, sim_cfg=sim_cfg, on_release=lambda: released.append(True))
        try:
            await rig.link.wait_heartbeat(3.0)
            assert not await make_gripper(link_cfg, None, rig.link, rig.state).open_gripper()
            assert released == [] and not rig.sim.gripper_open
            assert rig.state.gripper.state == GripperState.UNKNOWN
            acks = [m for m in rig.sim_tap.decoded() if m.get_type() == "COMMAND_ACK"]
            assert acks[-1].result == mavlink2.MAV_RESULT_FAILED
        finally:
            await rig.close()

    virtual(main())
