"""Boot, mode and message behaviour of the autopilots, one check run against both the emulator
(in virtual time) and the real SITL (in real time; skipped, saying why, where the SITLs are
absent): what ``../shared/sitl/README.md`` and ``tests/data/sitl/*/meta.json`` recorded.

- ArduCopter: STABILIZE and system_status BOOT at first; GUIDED set during the boot is
  acknowledged and reported, then replaced by STABILIZE when the boot ends (SITL: set at
  0.05 s, replaced at 2.19 s with "ArduPilot Ready"); GUIDED set a second after that holds,
  the EKF not ready yet; it arms in STABILIZE (once its EKF is ready: ~42 s on SITL).
- PX4: AUTO.LOITER; SET_MESSAGE_INTERVAL for HEARTBEAT FAILED; STATUSTEXT only on a link that
  sends MAV_TYPE_GCS heartbeats (arming without one says nothing, with one "Armed by ...");
  messages of ids outside ``ardupilotmega``, well framed.

The peer is a bare pymavlink encoder on a byte stream, not the application's link (that sends a
GCS heartbeat to PX4 and re-requests modes, which would hide what is checked here).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Awaitable, Callable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop import clock
from uavdrop.config import Config, load_config
from uavdrop.links.mavlink import AUTOPILOT_COMPONENT, COPTER_MODES
from uavdrop.links.net import open_stream
from uavdrop.links.px4 import PX4_MODES
from uavdrop.links.transport import ByteStream, memory_pipe
from uavdrop.sim.airframe import PointMassAirframe
from uavdrop.sim.px4 import FOREIGN_PERIODS_S, make_sim_autopilot
from uavdrop.sim.sitl_process import ENV_VAR, SitlKind, SitlProcess, sitl_dir

needs_sitl = pytest.mark.skipif(
    sitl_dir() is None, reason=f"no SITL folder (set ${ENV_VAR} or provide ../shared/sitl)"
)
ARMABLE_WITHIN_S = 90.0
"""ArduCopter SITL arms ~42 s after its first client, PX4 after ~5 s [s]"""
PEER_TYPES = {"onboard": mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, "gcs": mavlink2.MAV_TYPE_GCS}


class Peer:
    """A bare MAVLink peer (system 245, component 191) on ``stream``: sends heartbeats of its
    ``kind`` at 1 Hz, keeps every message from the autopilot with its loop time [s]."""

    def __init__(self, stream: ByteStream) -> None:
        self.stream = stream
        self.mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
        self.mav.robust_parsing = True
        self.kind = "onboard"
        self.heard: list[tuple[float, mavlink2.MAVLink_message]] = []
        self._tasks = [asyncio.create_task(self._receive()), asyncio.create_task(self._beat())]

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self.stream.close()

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self.stream.write(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    async def _beat(self) -> None:
        while True:
            self.send(self.mav.heartbeat_encode(PEER_TYPES[self.kind], 8, 0, 0, 0))
            await asyncio.sleep(1.0)

    async def _receive(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            data = await self.stream.read()
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_srcComponent() == AUTOPILOT_COMPONENT or isinstance(
                    msg, mavlink2.MAVLink_unknown
                ):
                    self.heard.append((loop.time(), msg))

    def since(self, t0: float, kind: str) -> list[mavlink2.MAVLink_message]:
        """Messages of type ``kind`` heard from loop time ``t0`` on."""
        return [m for t, m in self.heard if t >= t0 and m.get_type() == kind]

    async def until(
        self,
        kind: str,
        ok: Callable[[mavlink2.MAVLink_message], bool],
        timeout_s: float,
        since: float | None = None,
    ) -> mavlink2.MAVLink_message:
        """The first ``kind`` message from now (or loop time ``since``) on for which ``ok``
        holds; fails after ``timeout_s`` [s]."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        t0 = loop.time() if since is None else since
        while loop.time() < deadline:
            for msg in self.since(t0, kind):
                if ok(msg):
                    return msg
            await asyncio.sleep(0.05)
        raise AssertionError(f"no {kind} as wanted within {timeout_s} s")

    async def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG to the autopilot, resent each second; its COMMAND_ACK's result."""
        p = [*params, *[0.0] * (7 - len(params))]
        for _ in range(math.ceil(timeout_s)):
            self.send(self.mav.command_long_encode(1, AUTOPILOT_COMPONENT, command, 0, *p))
            with contextlib.suppress(AssertionError):
                ack = await self.until("COMMAND_ACK", lambda m: m.command == command, 1.0)
                return int(ack.result)
        raise AssertionError(f"no COMMAND_ACK for {command} within {timeout_s} s")

    async def arm(self, timeout_s: float = ARMABLE_WITHIN_S) -> None:
        """Arm, retrying while refused (pre-arm checks), for up to ``timeout_s``."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        arm = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
        while await self.command(arm, 1.0) != mavlink2.MAV_RESULT_ACCEPTED:
            assert loop.time() < deadline, f"not armable within {timeout_s} s"
            await asyncio.sleep(1.0)

    async def disarm(self) -> None:
        result = await self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        assert result == mavlink2.MAV_RESULT_ACCEPTED


def _mode_is(custom_mode: int) -> Callable[[mavlink2.MAVLink_message], bool]:
    return lambda m: int(m.custom_mode) == custom_mode


async def ardupilot_boot_and_modes(peer: Peer) -> None:
    """The ArduCopter check (module doc)."""
    stabilize, guided = COPTER_MODES["STABILIZE"], COPTER_MODES["GUIDED"]
    first = await peer.until("HEARTBEAT", lambda m: True, 5.0)
    assert int(first.custom_mode) == stabilize
    assert first.system_status == mavlink2.MAV_STATE_BOOT, "connected after the boot ended"
    set_mode = mavlink2.MAV_CMD_DO_SET_MODE
    flags = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    assert await peer.command(set_mode, flags, guided) == mavlink2.MAV_RESULT_ACCEPTED
    during = await peer.until("HEARTBEAT", _mode_is(guided), 3.0, since=t0)
    assert during.system_status == mavlink2.MAV_STATE_BOOT
    after = await peer.until("HEARTBEAT", _mode_is(stabilize), 5.0)  # the boot's end
    assert after.system_status == mavlink2.MAV_STATE_STANDBY
    await asyncio.sleep(1.0)  # SITL: GUIDED set right at the boot's end was replaced too
    t0 = loop.time()
    assert await peer.command(set_mode, flags, guided) == mavlink2.MAV_RESULT_ACCEPTED
    await peer.until("HEARTBEAT", _mode_is(guided), 3.0, since=t0)
    t0 = loop.time()
    await asyncio.sleep(3.0)
    assert {int(m.custom_mode) for m in peer.since(t0, "HEARTBEAT")} == {guided}, "GUIDED held"
    t0 = loop.time()
    assert await peer.command(set_mode, flags, stabilize) == mavlink2.MAV_RESULT_ACCEPTED
    await peer.until("HEARTBEAT", _mode_is(stabilize), 3.0, since=t0)
    t0 = loop.time()
    await peer.arm()
    armed = await peer.until(
        "HEARTBEAT", lambda m: bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED), 3.0, t0
    )
    assert int(armed.custom_mode) == stabilize
    await peer.disarm()


async def px4_boot_and_messages(peer: Peer) -> None:
    """The PX4 check (module doc)."""
    first = await peer.until("HEARTBEAT", lambda m: True, 5.0)
    assert int(first.custom_mode) == PX4_MODES["LOITER"].custom_mode
    heartbeat = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
    result = await peer.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, heartbeat, 200_000)
    assert result == mavlink2.MAV_RESULT_FAILED
    loop = asyncio.get_running_loop()
    await peer.arm()  # no GCS heartbeat: not a word
    await asyncio.sleep(1.5)
    await peer.disarm()
    assert peer.since(0.0, "STATUSTEXT") == []
    peer.kind = "gcs"
    await asyncio.sleep(2.5)  # a GCS heartbeat or two heard
    t0 = loop.time()
    await peer.arm()
    await peer.until("STATUSTEXT", lambda m: "rm" in m.text, 3.0, since=t0)  # "Armed by ..."
    await peer.disarm()
    foreign = {
        int.from_bytes(m.get_msgbuf()[7:10], "little")
        for _, m in peer.heard
        if isinstance(m, mavlink2.MAVLink_unknown)
    }
    assert 8 in foreign and foreign <= set(FOREIGN_PERIODS_S), foreign


CHECKS: dict[SitlKind, Callable[[Peer], Awaitable[None]]] = {
    "ardupilot": ardupilot_boot_and_modes,
    "px4": px4_boot_and_messages,
}


def emulator_config(kind: SitlKind) -> Config:
    return load_config(overrides={"links": {"autopilot": kind}})


@pytest.mark.parametrize("kind", ["ardupilot", "px4"], ids=["arducopter", "px4"])
def test_the_emulator_boots_as_the_sitl_does(kind: SitlKind) -> None:
    cfg = emulator_config(kind)

    async def go() -> None:
        server, client = memory_pipe()
        airframe = PointMassAirframe(cfg.vehicle.mass_kg, cfg.sim.drag_vehicle_nspm)
        sim = make_sim_autopilot(server, cfg, airframe)
        task = asyncio.create_task(sim.run())
        peer = Peer(client)
        try:
            await CHECKS[kind](peer)
        finally:
            await peer.close()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    clock.run(go(), virtual=True)


def test_px4_emulator_ground_is_not_at_zero() -> None:
    """LOCAL_POSITION_NED z on the ground is ``[sim.px4] ground_z_m`` (SITL: -0.255)."""
    cfg = emulator_config("px4")

    async def go() -> float:
        server, client = memory_pipe()
        airframe = PointMassAirframe(cfg.vehicle.mass_kg, cfg.sim.drag_vehicle_nspm)
        task = asyncio.create_task(make_sim_autopilot(server, cfg, airframe).run())
        peer = Peer(client)
        try:
            msg = await peer.until("LOCAL_POSITION_NED", lambda m: True, 5.0)
            return float(msg.z)
        finally:
            await peer.close()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    assert clock.run(go(), virtual=True) == pytest.approx(cfg.sim.px4.ground_z_m, abs=1e-6)


@needs_sitl
@pytest.mark.timeout(300)
@pytest.mark.parametrize("kind", ["ardupilot", "px4"], ids=["arducopter", "px4"])
def test_the_real_sitl_boots_so(kind: SitlKind) -> None:
    async def go() -> None:
        sitl = SitlProcess(kind, ready_timeout_s=None)
        sitl.start()
        try:
            peer = Peer(await open_stream(sitl.url))
            try:
                await CHECKS[kind](peer)
            finally:
                await peer.close()
        finally:
            sitl.stop()

    asyncio.run(go())
