"""The MAVLink link flying the simulated ArduCopter over real sockets on 127.0.0.1.

Responses are checked against ArduCopter SITL's measured closed forms (shared/notes), with fixed
tolerances: roll 63 % at 0.19 s (45 ms dead time + 0.145 s lag), climb 63 % at 0.7 s. The
flying tests share one vehicle (module scope) and run in file order; the last one lands it.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import random
import socket
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import numpy as np
import pytest
import pytest_asyncio
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config, load_config
from uavdrop.links.mavlink import (
    SILENCE_S,
    ClockOffset,
    CommandError,
    MavlinkLink,
    climb_to_thrust,
)
from uavdrop.links.net import TcpStream, UdpStream, open_stream, parse_url
from uavdrop.links.transport import ByteStream, memory_pipe
from uavdrop.model.frames import euler_from_quaternion
from uavdrop.sim.airframe import PointMassAirframe
from uavdrop.sim.autopilot import SimAutopilot, serve_autopilot
from uavdrop.state import Setpoint, SharedState, VehicleState

in_module_loop = pytest.mark.asyncio(loop_scope="module")
"""the flying tests share the module-scoped vehicle, so they share its event loop"""

TAKEOFF_M = 2.0
SETPOINT_HZ = 50.0
# ArduCopter SITL (shared/notes/ardupilot-and-px4.md): 45 ms dead time + 0.145 s lag, 0.35 + 0.35 s.
ROLL_T63_S = 0.045 + 0.145
CLIMB_T63_S = 0.35 + 0.35


def config() -> Config:
    return load_config(
        overrides={
            "sim": {
                "autopilot": {
                    "boot_s": 0.0,
                    "ekf_ready_s": 0.2,
                    "guid_timeout_s": 0.5,
                    "land_speed_mps": 1.5,
                }
            },
            "links": {"telemetry_hz": 100.0},
        }
    )


@dataclass
class Session:
    cfg: Config
    sim: SimAutopilot
    link: MavlinkLink
    state: SharedState
    tasks: list[asyncio.Task[None]]

    @property
    def vehicle(self) -> VehicleState:
        return self.state.vehicle

    async def close(self) -> None:
        for t in self.tasks:
            t.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)
        self.link.stream.close()
        self.sim.stream.close()


async def connect(cfg: Config, server: ByteStream, client: ByteStream) -> Session:
    airframe = PointMassAirframe(cfg.vehicle.mass_kg, cfg.sim.drag_vehicle_nspm)
    sim = SimAutopilot(server, cfg, airframe)
    state = SharedState()
    link = MavlinkLink(client, cfg.links, cfg.vehicle, state)
    tasks = [asyncio.create_task(sim.run()), asyncio.create_task(link.run())]
    session = Session(cfg, sim, link, state, tasks)
    try:
        await link.wait_heartbeat(3.0)
    except BaseException:
        await session.close()
        raise
    return session


async def connect_udp(cfg: Config) -> Session:
    server = await open_stream("udpin:127.0.0.1:0")
    assert isinstance(server, UdpStream)
    client = await open_stream(f"udpout:127.0.0.1:{server.local_address[1]}")
    return await connect(cfg, server, client)


async def until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not cond():
        assert loop.time() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        await asyncio.sleep(0.01)


async def fly(
    s: Session, make: Callable[[float], Setpoint | bytes | None], seconds: float
) -> list[VehicleState]:
    """Send ``make(t)`` at SETPOINT_HZ for ``seconds`` (raw bytes go straight onto the wire);
    return every distinct vehicle snapshot seen meanwhile."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    seen: list[VehicleState] = []
    next_send = t0
    while (now := loop.time()) - t0 < seconds:
        if now >= next_send:
            sp = make(now)
            if isinstance(sp, Setpoint):
                s.link.send_setpoint(sp)
            elif sp is not None:
                s.link.stream.write(sp)
            next_send += 1.0 / SETPOINT_HZ
        if not seen or seen[-1] is not s.vehicle:
            seen.append(s.vehicle)
        await asyncio.sleep(0.004)
    return seen


def hold(
    s: Session, roll: float = 0.0, pitch: float = 0.0, climb: float = 0.0
) -> Callable[[float], Setpoint]:
    yaw = s.vehicle.rpy[2]
    return lambda t: Setpoint(t, roll, pitch, yaw, climb)


def crossing(times: list[float], values: list[float], level: float) -> float:
    """First time the samples reach ``level`` (linear interpolation between samples)."""
    for i in range(1, len(values)):
        if values[i] >= level > values[i - 1]:
            f = (level - values[i - 1]) / (values[i] - values[i - 1])
            return times[i - 1] + f * (times[i] - times[i - 1])
    return math.inf


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def flying() -> AsyncIterator[Session]:
    s = await connect_udp(config())
    try:
        await s.link.request_intervals()
        await s.link.set_mode("GUIDED")
        await s.link.arm(timeout_s=5.0)
        await s.link.takeoff(TAKEOFF_M)
        await until(lambda: s.vehicle.p_I[2] > TAKEOFF_M - 0.05, 8.0, "the take-off height")
        yield s
    finally:
        await s.close()


# -------------------------------------------------------------- pure parts


@pytest.mark.parametrize(
    ("climb", "thrust"),
    [(0.0, 0.5), (1.0, 0.7), (2.5, 1.0), (9.0, 1.0), (-0.6, 0.3), (-1.5, 0.0), (-9.0, 0.0)],
    ids=["hold", "climb-1", "climb-max", "climb-clamped", "descend", "descend-max", "clamped"],
)
def test_climb_rate_to_thrust_is_ardupilots_mapping(climb: float, thrust: float) -> None:
    # WPNAV_SPEED_UP 2.5 m/s, WPNAV_SPEED_DN 1.5 m/s: t = 0.5 + climb / (2 speed).
    assert climb_to_thrust(climb, 2.5, 1.5) == pytest.approx(thrust)


async def test_setpoint_message_is_type_mask_7_with_a_ned_quaternion() -> None:
    cfg = config()
    ours, theirs = memory_pipe()
    link = MavlinkLink(ours, cfg.links, cfg.vehicle, state := SharedState())
    link.send_setpoint(Setpoint(0.0, 0.0, math.radians(10.0), math.pi / 2, 1.0))
    (msg,) = mavlink2.MAVLink(None).parse_buffer(await theirs.read()) or []
    assert msg.get_type() == "SET_ATTITUDE_TARGET"
    assert (msg.type_mask, msg.target_system, msg.target_component) == (7, 1, 1)
    assert math.fsum(x * x for x in msg.q) == pytest.approx(1.0, abs=1e-6)
    roll, pitch, yaw = euler_from_quaternion(tuple(msg.q))
    # ENU yaw 90 deg (north) is NED yaw 0; FLU pitch +10 deg (nose down) is FRD pitch -10 deg.
    assert (roll, pitch, yaw) == pytest.approx((0.0, math.radians(-10.0), 0.0), abs=1e-6)
    assert msg.thrust == pytest.approx(0.5 + 1.0 / (2 * cfg.vehicle.wpnav_speed_up_mps))
    assert state.health.setpoints_sent == 1


async def test_after_a_silence_nothing_steers_until_a_heartbeat_says_the_mode() -> None:
    """A silence longer than SILENCE_S may have ended GUIDED/OFFBOARD (PX4's offboard loss, a
    failsafe meanwhile): setpoints are withheld and LAND refused until the next HEARTBEAT."""
    cfg = config()
    ours, theirs = memory_pipe()
    link = MavlinkLink(ours, cfg.links, cfg.vehicle, state := SharedState())
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    now = asyncio.get_running_loop().time()
    guided = ap.heartbeat_encode(2, 3, 128 | 1, 4, 4)
    link.feed(guided.pack(ap), now)
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, 0.0)
    link.send_setpoint(sp)
    assert link.mode_known() and state.health.setpoints_withheld == 0
    assert len(mavlink2.MAVLink(None).parse_buffer(await theirs.read()) or []) == 1
    attitude = ap.attitude_encode(5000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    link.feed(attitude.pack(ap), now + SILENCE_S + 0.1)  # telemetry back after a silence
    link.send_setpoint(sp)
    assert not link.mode_known() and state.health.setpoints_withheld == 1
    with pytest.raises(CommandError, match="mode is unknown since the link went silent"):
        await link.land()
    link.feed(guided.pack(ap), now + SILENCE_S + 0.2)
    link.send_setpoint(sp)
    assert link.mode_known() and state.health.setpoints_withheld == 1
    (msg,) = mavlink2.MAVLink(None).parse_buffer(await theirs.read()) or []
    assert msg.get_type() == "SET_ATTITUDE_TARGET"


@pytest.mark.parametrize(
    ("target", "answers"),
    [((255, 190), False), ((1, 1), False), ((1, 191), True), ((0, 0), True)],
    ids=["a-ground-station's", "another-component's", "ours", "unaddressed"],
)
async def test_a_command_ack_answers_only_the_command_it_was_addressed_to(
    target: tuple[int, int], answers: bool
) -> None:
    """On a link shared with a ground station (or the SITL world's truth request), the
    autopilot's ACK of the other's SET_MESSAGE_INTERVAL must not answer ours."""
    cfg = config()
    ours, theirs = memory_pipe()
    link = MavlinkLink(ours, cfg.links, cfg.vehicle, SharedState())
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    pending = asyncio.ensure_future(
        link.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 20000.0)
    )
    await theirs.read()  # our COMMAND_LONG went out
    ack = ap.command_ack_encode(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 4, 0, 0, *target)
    link.feed(ack.pack(ap), asyncio.get_running_loop().time())
    await asyncio.sleep(0.01)
    assert pending.done() is answers
    if answers:
        assert pending.result() == 4
    pending.cancel()


def test_a_lost_gps_fix_is_timed_from_its_first_report() -> None:
    cfg = config()
    link = MavlinkLink(memory_pipe()[0], cfg.links, cfg.vehicle, state := SharedState())
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)

    def gps(fix: int, t: float) -> None:
        link.feed(ap.gps_raw_int_encode(0, fix, 0, 0, 0, 0, 0, 0, 0, 10).pack(ap), t)

    gps(3, 1.0)
    assert (state.vehicle.gps_fix, state.vehicle.t_gps_fix_lost) == (3, None)
    gps(1, 1.2)
    gps(0, 1.4)
    assert (state.vehicle.gps_fix, state.vehicle.t_gps_fix_lost) == (0, 1.2)
    gps(6, 1.6)  # RTK fixed is better than 3-D
    assert state.vehicle.t_gps_fix_lost is None


def test_an_ekf_doubting_its_position_in_flight_is_timed_from_its_first_report() -> None:
    cfg = config()
    link = MavlinkLink(memory_pipe()[0], cfg.links, cfg.vehicle, state := SharedState())
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    good = 0x1 | 0x2 | 0x4 | 0x8 | mavlink2.EKF_POS_HORIZ_ABS | 0x20

    def ekf(flags: int, t: float) -> None:
        link.feed(ap.ekf_status_report_encode(flags, 0, 0, 0, 0, 0).pack(ap), t)

    ekf(0, 0.5)  # on the ground, no position yet: the preflight's business, not a doubt
    assert state.vehicle.t_ekf_doubt is None
    link.feed(ap.heartbeat_encode(2, 3, 128 | 1, 4, 4).pack(ap), 0.9)  # armed, GUIDED
    ekf(good, 1.0)
    assert state.vehicle.t_ekf_doubt is None
    ekf(good | mavlink2.EKF_GPS_GLITCHING, 1.2)
    ekf(good | mavlink2.EKF_GPS_GLITCHING, 1.4)
    assert state.vehicle.t_ekf_doubt == 1.2
    ekf(good, 1.6)
    assert state.vehicle.t_ekf_doubt is None
    ekf(good & ~mavlink2.EKF_POS_HORIZ_ABS, 1.8)  # lost its absolute position
    assert state.vehicle.t_ekf_doubt == 1.8


def test_a_warning_in_flight_is_timed_and_kept() -> None:
    cfg = config()
    link = MavlinkLink(memory_pipe()[0], cfg.links, cfg.vehicle, state := SharedState())
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)

    def say(severity: int, text: bytes, t: float) -> None:
        link.feed(ap.statustext_encode(severity, text).pack(ap), t)

    say(mavlink2.MAV_SEVERITY_CRITICAL, b"PreArm: GPS 1: Bad fix", 0.5)  # on the ground
    assert state.vehicle.t_autopilot_warning is None
    link.feed(ap.heartbeat_encode(2, 3, 128 | 1, 4, 4).pack(ap), 0.9)  # armed, GUIDED
    say(mavlink2.MAV_SEVERITY_INFO, b"EKF3 IMU0 is using GPS", 1.0)
    assert state.vehicle.t_autopilot_warning is None
    say(mavlink2.MAV_SEVERITY_CRITICAL, b"EKF3 lane switch 1", 1.2)
    say(mavlink2.MAV_SEVERITY_INFO, b"EKF3 IMU1 is using GPS", 1.3)
    assert state.vehicle.t_autopilot_warning == 1.2
    say(mavlink2.MAV_SEVERITY_WARNING, b"GPS Glitch or Compass error", 1.6)
    assert state.vehicle.t_autopilot_warning == 1.6
    assert [text for _, text in state.health.autopilot_warnings] == [
        "PreArm: GPS 1: Bad fix",
        "EKF3 lane switch 1",
        "GPS Glitch or Compass error",
    ]


def test_decodes_ned_frd_telemetry_into_enu_flu() -> None:
    cfg = config()
    link = MavlinkLink(memory_pipe()[0], cfg.links, cfg.vehicle, state := SharedState())
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gimbal = mavlink2.MAVLink(None, srcSystem=1, srcComponent=154)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)

    def feed(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message, t: float) -> None:
        link.feed(msg.pack(mav), t)

    roll = math.radians(30.0)
    # NED roll 30 deg (right wing down), yaw 0 (north); booted 10 s before our clock's zero.
    feed(ap, ap.attitude_encode(1000, roll, 0.0, 0.0, 0.0, 0.0, 0.0), 11.002)
    assert state.vehicle.rpy == pytest.approx((roll, 0.0, math.pi / 2))
    assert state.vehicle.t_attitude == pytest.approx(11.002)
    feed(gimbal, gimbal.attitude_encode(1005, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0), 11.006)
    assert state.vehicle.rpy[0] == pytest.approx(roll)  # other components are not the vehicle
    # 3 m north, 1 m east, 2 m up; moving 1 m/s north and 0.5 m/s down.
    feed(ap, ap.local_position_ned_encode(1010, 3.0, 1.0, -2.0, 1.0, 0.0, 0.5), 11.013)
    v = state.vehicle
    assert v.p_I == pytest.approx([1.0, 3.0, 2.0]) and v.v_I == pytest.approx([0.0, 1.0, -0.5])
    assert v.t_position == pytest.approx(1.010 + 10.002) and v.has_position  # least delay
    # Level turn rolled 30 deg: the accelerometer reads g / cos(30 deg) along body -z (FRD);
    # the vehicle accelerates g tan(30 deg) to its right, east.
    f_z = -9.80665 / math.cos(roll)
    feed(ap, ap.highres_imu_encode(1_020_000, 0, 0, f_z, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), 11.021)
    assert state.vehicle.a_I == pytest.approx([9.80665 * math.tan(roll), 0.0, 0.0], abs=1e-6)
    feed(ap, ap.scaled_imu_encode(1030, 0, 0, 0, 0, 0, 0, 0, 0, 0), 11.031)
    assert state.vehicle.a_I[0] == pytest.approx(9.80665 * math.tan(roll))  # HIGHRES preferred
    feed(ap, ap.scaled_imu_encode(3000, 0, 0, round(1000 * f_z / 9.80665), 0, 0, 0, 0, 0, 0), 13.0)
    assert state.vehicle.a_I == pytest.approx([9.80665 * math.tan(roll), 0.0, 0.0], abs=0.02)
    assert not state.vehicle.has_position  # no LOCAL_POSITION_NED for 2 s
    feed(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4), 13.1)
    feed(ap, ap.heartbeat_encode(18, 8, 0, 0, 4), 13.1)  # a companion on the autopilot's id
    assert state.vehicle.mode == "UNKNOWN"
    feed(ap, ap.heartbeat_encode(2, 3, 128 | 1, 4, 4), 13.2)
    assert (state.vehicle.mode, state.vehicle.armed) == ("GUIDED", True)
    feed(ap, ap.sys_status_encode(0, 0, 0, 0, 15800, -1, -1, 0, 0, 0, 0, 0, 0), 13.3)
    assert state.vehicle.battery_v == pytest.approx(15.8)
    feed(ap, ap.statustext_encode(4, b"EKF variance"), 13.4)
    assert link.last_statustext == "EKF variance"
    assert state.health.mavlink_errors == 0
    link.feed(b"\x00\x01 not mavlink", 13.5)
    assert state.health.mavlink_errors == 1


def test_non_finite_setpoint_is_refused() -> None:
    cfg = config()
    link = MavlinkLink(memory_pipe()[0], cfg.links, cfg.vehicle, SharedState())
    with pytest.raises(ValueError, match="setpoint pitch = nan: must be finite"):
        link.send_setpoint(Setpoint(0.0, 0.0, math.nan, 0.0, 0.0))


def test_clock_offset_takes_the_least_delayed_sample() -> None:
    clock = ClockOffset(window_s=10.0)
    # Autopilot booted 100 s before the companion's clock zero; latencies 5, 1 and 3 ms.
    assert clock.to_local(1.000, 101.005) == pytest.approx(101.005)
    assert clock.to_local(1.010, 101.011) == pytest.approx(101.011)
    assert clock.to_local(1.020, 101.023) == pytest.approx(101.021)
    # A reboot (boot clock back to 0.5 s) restarts the estimate.
    assert clock.to_local(0.5, 200.002) == pytest.approx(200.002)


@pytest.mark.parametrize(
    "url",
    [
        "udpin:127.0.0.1",
        "udp:localhost:99999",
        "http://x:80",
        "tcp::5760",
        "serial:/dev/ttyS0:fast",
        "COM3",
    ],
    ids=["no-port", "port-range", "scheme", "no-host", "baud", "bare-name"],
)
def test_bad_url_is_refused_with_the_accepted_forms(url: str) -> None:
    with pytest.raises(ValueError, match=r"accepted forms: udpin:HOST:PORT"):
        parse_url(url)


@pytest.mark.parametrize(
    ("url", "kind", "where"),
    [
        ("udpin:0.0.0.0:14550", "udpin", ("0.0.0.0", 14550)),
        ("udp::14550", "udpin", ("0.0.0.0", 14550)),
        ("udpout:10.0.0.2:14550", "udpout", ("10.0.0.2", 14550)),
        ("tcp:127.0.0.1:5760", "tcp", ("127.0.0.1", 5760)),
        ("tcpin:0.0.0.0:5760", "tcpin", ("0.0.0.0", 5760)),
        ("/dev/ttyACM0", "serial", ("/dev/ttyACM0", 57600)),
        ("serial:/dev/ttyAMA0:921600", "serial", ("/dev/ttyAMA0", 921600)),
    ],
    ids=["udpin", "udp-is-udpin", "udpout", "tcp", "tcpin", "device", "serial"],
)
def test_url_forms_parse(url: str, kind: str, where: tuple[str, int]) -> None:
    parsed = parse_url(url, baud=57600)
    assert parsed.kind == kind
    got = (parsed.device, parsed.baud) if kind == "serial" else (parsed.host, parsed.port)
    assert got == where


# ----------------------------------------------------- connecting, arming


async def test_connects_over_tcp() -> None:
    server = await open_stream("tcpin:127.0.0.1:0")
    assert isinstance(server, TcpStream)
    client = await open_stream(f"tcp:127.0.0.1:{server.local_address[1]}")
    s = await connect(config(), server, client)
    try:
        assert s.vehicle.mode == "STABILIZE" and not s.vehicle.armed
    finally:
        await s.close()


async def test_serve_autopilot_answers_on_its_url() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    cfg = config()
    server = asyncio.create_task(serve_autopilot(f"udpin:127.0.0.1:{port}", cfg))
    await asyncio.sleep(0.05)
    client = await open_stream(f"udpout:127.0.0.1:{port}")
    link = MavlinkLink(client, cfg.links, cfg.vehicle, state := SharedState())
    task = asyncio.create_task(link.run())
    try:
        await link.wait_heartbeat(2.0)
        assert state.vehicle.mode == "STABILIZE"
    finally:
        for t in (task, server):
            t.cancel()
        await asyncio.gather(task, server, return_exceptions=True)
        client.close()


async def test_connects_over_a_serial_port() -> None:
    master, slave = os.openpty()
    cfg = config()
    stream = await open_stream(f"serial:{os.ttyname(slave)}:115200")
    link = MavlinkLink(stream, cfg.links, cfg.vehicle, SharedState())
    task = asyncio.create_task(link.run())
    autopilot = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = autopilot.heartbeat_encode(2, 3, 0, 4, 3)
    try:
        os.write(master, hb.pack(autopilot))
        await link.wait_heartbeat(2.0)
        assert link.state.vehicle.mode == "GUIDED"
        os.set_blocking(master, False)
        parser = mavlink2.MAVLink(None)
        received: list[mavlink2.MAVLink_message] = []

        def heard() -> bool:
            with contextlib.suppress(BlockingIOError):
                received.extend(parser.parse_buffer(os.read(master, 4096)) or [])
            return any(m.get_type() == "HEARTBEAT" for m in received)

        await until(heard, 2.0, "the companion's heartbeat on the port")
        assert received[0].type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        stream.close()
        os.close(master)
        os.close(slave)


async def test_mode_change_and_arming_refused_before_the_position_estimate() -> None:
    # set_mode waits for a HEARTBEAT (1 Hz here) that reports GUIDED: the EKF is ready later.
    # Booted at start: the boot's mode reversion is tests/test_autopilot_boot.py's.
    cfg = load_config(overrides={"sim": {"autopilot": {"boot_s": 0.0, "ekf_ready_s": 2.5}}})
    s = await connect_udp(cfg)
    try:
        with pytest.raises(CommandError, match="Need Position Estimate"):  # STABILIZE arms
            await s.link.arm(timeout_s=0.1)
        await s.link.set_mode("LAND")
        with pytest.raises(CommandError, match="Mode not armable"):
            await s.link.arm(timeout_s=0.1)
        with pytest.raises(ValueError, match="unknown; known modes"):
            await s.link.set_mode("HOVER")
        with pytest.raises(CommandError, match="DENIED") as refused:
            await s.link.set_mode("ALT_HOLD")
        assert refused.value.result == mavlink2.MAV_RESULT_DENIED
        await s.link.set_mode("GUIDED")
        with pytest.raises(CommandError, match="Need Position Estimate") as denied:
            await s.link.arm(timeout_s=0.1)
        assert denied.value.result == mavlink2.MAV_RESULT_DENIED
        assert not s.vehicle.has_position
        await s.link.wait_heartbeat(2.0)
        assert s.vehicle.mode == "GUIDED" and not s.vehicle.armed
        await s.link.arm(timeout_s=3.0)
        await s.link.wait_heartbeat(2.0)
        assert s.vehicle.armed and s.vehicle.has_position
    finally:
        await s.close()


# ---------------------------------------------------------------- flying


@in_module_loop
async def test_takeoff_reaches_the_height(flying: Session) -> None:
    await fly(flying, hold(flying), 0.5)
    v = flying.vehicle
    assert v.p_I[2] == pytest.approx(TAKEOFF_M, abs=0.1)
    assert v.mode == "GUIDED" and v.armed and v.has_position
    assert flying.link.imu_message == "HIGHRES_IMU"


@in_module_loop
async def test_roll_step_answers_like_ardupilot(flying: Session) -> None:
    s = flying
    await fly(s, hold(s), 0.4)
    step = math.radians(10.0)
    loop = asyncio.get_running_loop()
    t_step = loop.time()
    seen = await fly(s, hold(s, roll=step), 0.8)
    samples = sorted(
        {(v.t_attitude - t_step, v.rpy[0]) for v in seen if v.t_attitude > t_step - 0.1}
    )
    times, rolls = [t for t, _ in samples], [r for _, r in samples]
    assert crossing(times, rolls, 0.632 * step) == pytest.approx(ROLL_T63_S, abs=0.04)
    assert float(np.mean([r for t, r in samples if t > 0.65])) == pytest.approx(
        step, abs=math.radians(0.3)
    )
    await fly(s, hold(s, roll=-step), 0.8)  # brake the sideways speed it picked up


@in_module_loop
async def test_climb_rate_step_answers_like_ardupilot(flying: Session) -> None:
    s = flying
    await fly(s, hold(s), 0.4)
    loop = asyncio.get_running_loop()
    t_step = loop.time()
    seen = await fly(s, hold(s, climb=1.0), 1.6)
    samples = sorted(
        {(v.t_position - t_step, float(v.v_I[2])) for v in seen if v.t_position > t_step - 0.1}
    )
    times, climbs = [t for t, _ in samples], [c for _, c in samples]
    assert crossing(times, climbs, 0.632) == pytest.approx(CLIMB_T63_S, abs=0.1)
    assert climbs[-1] == pytest.approx(1.0, abs=0.1)
    await fly(s, hold(s, climb=-1.0), 1.3)


@in_module_loop
async def test_telemetry_is_enu_flying_north_is_plus_y(flying: Session) -> None:
    s = flying
    north = math.pi / 2
    await fly(s, lambda t: Setpoint(t, 0.0, 0.0, north, 0.0), 0.6)  # face north
    assert s.vehicle.rpy[2] == pytest.approx(north, abs=0.01)
    p0, v0 = s.vehicle.p_I.copy(), s.vehicle.v_I.copy()
    pitch = math.radians(10.0)  # FLU: nose down, accelerates forward
    seen = await fly(s, lambda t: Setpoint(t, 0.0, pitch, north, 0.0), 1.0)
    v = s.vehicle
    assert v.v_I[1] - v0[1] > 0.8 and abs(v.v_I[0] - v0[0]) < 0.1
    assert v.p_I[1] - p0[1] > 0.3 and abs(v.p_I[2] - p0[2]) < 0.2
    mid = [x for x in seen if x.t_attitude > seen[0].t + 0.5]
    a_I = np.mean([x.a_I for x in mid], axis=0)
    # Level flight tilted 10 deg: a = g tan(10 deg) north, less drag; no vertical acceleration.
    assert a_I[1] == pytest.approx(9.80665 * math.tan(pitch), abs=0.3)
    assert abs(a_I[0]) < 0.1 and abs(a_I[2]) < 0.3
    assert v.p_I == pytest.approx(s.sim.airframe.p_I, abs=0.05)
    await fly(s, lambda t: Setpoint(t, 0.0, -pitch, north, 0.0), 1.0)


@in_module_loop
async def test_guid_timeout_levels_keeps_yaw_stays_guided_and_drifts(flying: Session) -> None:
    s = flying
    yaw = math.radians(60.0)
    await fly(s, lambda t: Setpoint(t, math.radians(8.0), 0.0, yaw, 0.0), 1.0)
    assert s.vehicle.rpy[0] == pytest.approx(math.radians(8.0), abs=math.radians(0.5))
    timeout = s.cfg.sim.autopilot.guid_timeout_s
    await fly(s, lambda t: None, timeout - 0.15)
    assert s.vehicle.rpy[0] == pytest.approx(math.radians(8.0), abs=math.radians(0.5))
    await fly(s, lambda t: None, 0.8)
    v = s.vehicle
    assert abs(v.rpy[0]) < math.radians(0.5)
    assert v.rpy[2] == pytest.approx(yaw, abs=math.radians(0.5))
    assert abs(v.v_I[2]) < 0.1
    assert np.hypot(*v.v_I[:2]) > 0.5  # drifting: no position hold
    await s.link.wait_heartbeat(2.0)
    assert s.vehicle.mode == "GUIDED" and s.vehicle.armed


@pytest.mark.parametrize(
    ("mask", "q_scale"), [(0b011, 1.0), (7, 1.01)], ids=["partial-rate-mask", "non-unit-quaternion"]
)
@in_module_loop
async def test_bad_setpoint_is_dropped_and_vehicle_holds(
    flying: Session, mask: int, q_scale: float
) -> None:
    s = flying
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    await fly(s, hold(s, roll=math.radians(10.0), climb=0.5), 0.6)
    rejected = s.sim.rejected_setpoints
    yaw_ned = math.pi / 2 - s.vehicle.rpy[2]
    q = [q_scale * math.cos(yaw_ned / 2), 0.0, 0.0, q_scale * math.sin(yaw_ned / 2)]
    bad = mav.set_attitude_target_encode(0, 1, 1, mask, q, 0, 0, 0, 0.9)
    await fly(s, lambda t: bad.pack(mav), 0.9)
    assert s.sim.rejected_setpoints > rejected
    assert abs(s.vehicle.rpy[0]) < math.radians(1.0)
    assert abs(s.vehicle.v_I[2]) < 0.15
    assert s.vehicle.mode == "GUIDED" and s.vehicle.armed


@in_module_loop
async def test_garbage_bytes_are_counted_not_raised(flying: Session) -> None:
    s = flying
    errors = s.state.health.mavlink_errors
    rng = random.Random(7)
    frame = (
        mavlink2.MAVLink(None, 1, 1)
        .heartbeat_encode(2, 3, 0, 4, 3)
        .pack(mavlink2.MAVLink(None, 1, 1))
    )
    s.sim.stream.write(frame[:-1] + bytes([frame[-1] ^ 0xFF]))  # bad CRC
    for _ in range(20):
        s.sim.stream.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
    await fly(s, hold(s), 0.5)
    assert s.state.health.mavlink_errors > errors
    assert not any(t.done() for t in s.tasks)
    t_before = s.vehicle.t_attitude
    await fly(s, hold(s), 0.2)
    assert s.vehicle.t_attitude > t_before  # still decoding


@in_module_loop
async def test_land_descends_and_disarms(flying: Session) -> None:
    s = flying
    await s.link.land()
    await until(lambda: not s.vehicle.armed, 8.0, "disarm after touchdown")
    assert s.vehicle.mode == "LAND"
    assert s.vehicle.p_I[2] == pytest.approx(0.0, abs=0.02)
