"""The companion-autopilot wire tap of the SITL fault campaign, over real loopback sockets: it
forwards every byte both ways, notes the autopilot's modes and the application's setpoints and
commands, and a cut drops everything both ways for its duration."""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.links.px4 import PX4_MODES
from uavdrop.sim.sitl_wire import WireTap

AP = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
APP = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def heartbeat(custom_mode: int, armed: bool = True) -> bytes:
    base = ARMED if armed else mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return bytes(AP.heartbeat_encode(2, 3, base, custom_mode, 4).pack(AP))


def setpoint() -> bytes:
    return bytes(APP.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(APP))


def land_command() -> bytes:
    msg = APP.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0)
    return bytes(msg.pack(APP))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_tcp_tap_forwards_both_ways_and_a_cut_drops_both_ways() -> None:
    to_ap: list[bytes] = []
    ap_side: list[asyncio.StreamWriter] = []

    async def autopilot(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        ap_side.append(w)
        while data := await r.read(4096):
            to_ap.append(data)

    server = await asyncio.start_server(autopilot, "127.0.0.1", 0)
    port = int(server.sockets[0].getsockname()[1])
    async with WireTap("ardupilot", port) as tap:
        assert tap.url.startswith("tcp:127.0.0.1:")
        r, w = await asyncio.open_connection("127.0.0.1", int(tap.url.rsplit(":", 1)[1]))
        while not ap_side:
            await asyncio.sleep(0.01)
        ap_side[0].write(heartbeat(4))  # GUIDED, armed
        got = await asyncio.wait_for(r.read(4096), 2.0)
        assert got == heartbeat(4)  # unchanged
        w.write(setpoint())
        await w.drain()
        await asyncio.sleep(0.1)
        assert b"".join(to_ap) == setpoint()
        tap.cut(0.3)
        ap_side[0].write(heartbeat(6))  # RTL, while cut: never reaches the application
        w.write(land_command())  # nor the autopilot
        await w.drain()
        await asyncio.sleep(0.1)
        assert b"".join(to_ap) == setpoint()
        assert tap.bytes_dropped == len(heartbeat(6)) + len(land_command())
        await asyncio.sleep(0.3)
        ap_side[0].write(heartbeat(9))  # LAND, after the cut
        assert await asyncio.wait_for(r.read(4096), 2.0) == heartbeat(9)
        w.write(land_command())
        await w.drain()
        await asyncio.sleep(0.1)
        assert [(m.mode, m.armed) for m in tap.modes] == [("GUIDED", True), ("LAND", True)]
        assert [c.what for c in tap.commands] == ["SET_ATTITUDE_TARGET", "COMMAND_LONG:176"]
        w.close()
    server.close()


async def test_udp_tap_relays_px4_to_the_application_and_back_from_px4s_port() -> None:
    loop = asyncio.get_running_loop()
    upstream = free_udp_port()  # where PX4 sends (14540+N)
    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # PX4's onboard port (14580+N)
    px4.bind(("127.0.0.1", 0))
    px4.setblocking(False)
    offboard = PX4_MODES["GUIDED"].custom_mode
    async with WireTap("px4", upstream) as tap:
        app_port = int(tap.url.rsplit(":", 1)[1])
        assert tap.url == f"udpin:127.0.0.1:{app_port}"
        app = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        app.bind(("127.0.0.1", app_port))
        app.setblocking(False)
        px4.sendto(heartbeat(offboard), ("127.0.0.1", upstream))
        data, sender = await asyncio.wait_for(loop.sock_recvfrom(app, 4096), 2.0)
        assert data == heartbeat(offboard)
        assert sender == ("127.0.0.1", upstream)  # replies go back through the tap
        app.sendto(setpoint(), sender)
        data, _ = await asyncio.wait_for(loop.sock_recvfrom(px4, 4096), 2.0)
        assert data == setpoint()
        tap.cut(0.2)
        px4.sendto(heartbeat(PX4_MODES["POSHOLD"].custom_mode), ("127.0.0.1", upstream))
        await asyncio.sleep(0.1)
        with pytest.raises(BlockingIOError):
            app.recvfrom(4096)
        assert [m.mode for m in tap.modes] == ["GUIDED"]
        app.close()
    px4.close()
