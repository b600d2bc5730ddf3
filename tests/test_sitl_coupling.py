"""The SITL coupling's pieces against known numbers: the clock mapping under a slow autopilot
clock, heights from where the vehicle armed, the world laid around the vehicle at arming, the
pose at a frame's capture time, the combined-tilt limit, foreign message ids."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.generator.mavcrc import x25crc

from uavdrop.app.mission import DropMission, MissionAborted
from uavdrop.cli import EXIT_BAD_INPUT, main
from uavdrop.config import load_config
from uavdrop.control.limits import limit_tilt, tilt_of
from uavdrop.control.release import make_release_rule
from uavdrop.links.mavlink import ClockOffset, GroundReference, MavlinkLink
from uavdrop.links.transport import memory_pipe
from uavdrop.sim.sitl import SitlCoupler
from uavdrop.sim.world import World
from uavdrop.state import Phase, SharedState, Vec


@pytest.mark.parametrize("rate", [1.0, 0.985, 1.01], ids=["same-rate", "1.5%-slow", "1%-fast"])
def test_clock_offset_follows_a_clock_that_runs_at_another_rate(rate: float) -> None:
    # The autopilot's clock reads rate * t; messages at 50 Hz arrive 2 ms + exponential(3 ms)
    # late, and every 7th second the sender stalls (all its messages 80 ms late).
    rng = np.random.default_rng(4)
    clock = ClockOffset()
    errors = []
    for k in range(50 * 30):
        t_true = 100.0 + k / 50.0
        late = 0.002 + float(rng.exponential(0.003))
        if int(t_true) % 7 == 0:
            late += 0.08
        mapped = clock.to_local(rate * (t_true - 100.0), t_true + late)
        if t_true > 112.0:
            errors.append(mapped - t_true)
    # the least-delayed samples are 2 ms late: the mapping is within a few ms of the truth
    assert max(abs(e) for e in errors) < 0.004
    assert clock.drift == pytest.approx(1.0 / rate - 1.0, abs=2e-4)


def test_heights_are_measured_from_where_the_vehicle_armed() -> None:
    ground = GroundReference()
    assert ground.height(-0.56, 0.0) == pytest.approx(-0.56)  # no HEARTBEAT: the local origin
    ground.armed = False
    assert ground.height(-0.56, 0.05) == 0.0  # standing, disarmed: the ground is where it stands
    # standing, the local height wanders (PX4: 0.1 m in seconds): the ground follows it
    assert ground.height(-0.46, 0.06) == 0.0
    # armed, the take-off starts before the next HEARTBEAT says so: it climbs, the ground stays
    assert ground.height(-0.44, 0.2) == pytest.approx(0.02)
    assert ground.height(-0.26, 0.6) == pytest.approx(0.2)
    ground.armed = True
    assert ground.height(6.0 - 0.46, 0.0) == pytest.approx(6.0)  # armed: from where it armed
    ground.armed = False  # landed elsewhere, 0.3 m lower, disarmed: the ground follows it
    assert ground.height(-0.76, 0.0) == pytest.approx(0.0)


@pytest.mark.parametrize(
    ("roll_deg", "pitch_deg", "max_deg"),
    [(25.0, 25.0, 30.0), (35.0, 0.0, 30.0), (10.0, -20.0, 30.0), (-40.0, 40.0, 20.0)],
    ids=["diagonal", "roll-only", "inside", "steep"],
)
def test_limit_tilt_keeps_the_combined_tilt_and_its_direction(
    roll_deg: float, pitch_deg: float, max_deg: float
) -> None:
    roll, pitch = math.radians(roll_deg), math.radians(pitch_deg)
    r, p = limit_tilt(roll, pitch, math.radians(max_deg))
    combined = math.degrees(math.acos(math.cos(roll) * math.cos(pitch)))
    if combined <= max_deg:
        assert (r, p) == (roll, pitch)
        return
    assert math.degrees(tilt_of(r, p)) == pytest.approx(max_deg, abs=1e-6)
    assert r / roll == pytest.approx(p / pitch if pitch else r / roll)  # one common scale
    if roll_deg == pitch_deg:  # closed form: cos(max) = cos^2(phi)
        assert r == pytest.approx(math.acos(math.sqrt(math.cos(math.radians(max_deg)))))


def _coupler() -> tuple[SitlCoupler, World]:
    cfg = load_config()
    world = World.from_config(cfg)
    return SitlCoupler(world, cfg.sim.physics_hz, lag_s=0.05), world


AP = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def _bytes(msg: mavlink2.MAVLink_message) -> bytes:
    return bytes(msg.pack(AP))


def _heartbeat(armed: bool) -> bytes:
    flags = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return _bytes(
        AP.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, flags, 6 << 16, 4
        )
    )


def test_the_world_is_laid_around_the_vehicle_where_it_armed() -> None:
    coupler, world = _coupler()
    target_start = world.target.p_I[:2].copy()
    coupler.feed(_heartbeat(False), 10.0)
    # NED: 7.1 m north, 0.1 m east, z +0.56 (the local origin is 0.56 m above the ground)
    coupler.feed(_bytes(AP.local_position_ned_encode(1000, 7.1, 0.1, 0.56, 0, 0, 0)), 10.01)
    assert coupler.ready_t is None  # not armed: the world does not run
    coupler.feed(_heartbeat(True), 10.2)
    assert coupler.ready_t == pytest.approx(10.2)
    assert coupler.offset_I == pytest.approx((0.1, 7.1))
    assert world.p_I[:2] == pytest.approx([0.1, 7.1])
    assert world.p_L_I[:2] == pytest.approx([0.1, 7.1])  # the load lies under the vehicle
    assert world.target.p_I[:2] == pytest.approx(target_start + np.array([0.1, 7.1]))
    coupler.feed(_bytes(AP.local_position_ned_encode(1300, 7.1, 0.1, -1.44, 0, 0, 0)), 10.31)
    coupler.feed(_bytes(AP.attitude_encode(1300, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), 10.31)
    pose = coupler.pose_at(10.31)
    assert pose is not None and float(pose.p_I[2]) == pytest.approx(2.0)  # above where it armed


def test_the_pose_at_a_capture_time_is_interpolated_between_received_states() -> None:
    coupler, _ = _coupler()
    # two states 20 ms apart on the autopilot's clock, both received with the same delay: they
    # map to their receive times (the least-delayed sample defines the offset)
    coupler.feed(_bytes(AP.local_position_ned_encode(1000, 0.0, 0.0, -5.0, 2.0, 0, 0)), 50.005)
    coupler.feed(_bytes(AP.attitude_encode(1000, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)), 50.005)
    coupler.feed(_bytes(AP.local_position_ned_encode(1020, 0.04, 0.0, -5.0, 2.0, 0, 0)), 50.025)
    coupler.feed(_bytes(AP.attitude_encode(1020, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0)), 50.025)
    pose = coupler.pose_at(50.015)  # halfway
    assert pose is not None
    assert pose.p_I == pytest.approx([0.0, 0.02, 5.0])  # NED north 0.02 m is ENU y
    assert pose.rpy[0] == pytest.approx(0.2)
    assert coupler.extrapolated == 0
    ahead = coupler.pose_at(50.040)  # 15 ms past the newest state: extrapolated at 2 m/s
    assert ahead is not None and ahead.p_I[1] == pytest.approx(0.04 + 2.0 * 0.015)
    assert coupler.extrapolated == 1


def test_messages_of_a_newer_dialect_from_the_autopilot_are_counted_apart() -> None:
    cfg = load_config()
    link = MavlinkLink(memory_pipe()[0], cfg.links, cfg.vehicle, state := SharedState())

    def frame(system: int, component: int) -> bytes:
        """A MAVLink 2 frame of id 411 (CURRENT_EVENT_SEQUENCE, newer common.xml), as PX4
        sends it: STX, length, flags, seq, system, component, 24-bit id, payload, CRC."""
        payload = b"\x01\x00\x00"
        head = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, 0, system, component)
        head += struct.pack("<I", 411)[:3]
        crc = x25crc(head[1:] + payload)
        crc.accumulate(struct.pack("B", 106))  # its CRC_EXTRA
        return head + payload + struct.pack("<H", crc.crc)

    link.feed(frame(1, 1), 1.0)
    link.feed(frame(42, 7), 1.1)
    assert state.health.mavlink_foreign == 1 and link.foreign_ids == {411: 1}
    assert state.health.mavlink_errors == 1  # an unknown id from elsewhere stays an error


@pytest.mark.parametrize(
    "url", ["tcp:127.0.0.1:5760", "udpout:127.0.0.1:14550"], ids=["tcp-client", "udp-out"]
)
def test_sim_autopilot_refuses_a_url_that_connects_out(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", "autopilot", "--listen", url]) == EXIT_BAD_INPUT
    assert "connects out" in capsys.readouterr().err


class _Autopilot:
    """Records the commands an aborted take-off sends."""

    def __init__(self) -> None:
        self.disarmed = 0

    async def disarm(self) -> None:
        self.disarmed += 1


class _App:
    """What DropMission._aborted_take_off reads of the application."""

    def __init__(self, armed: bool, height_m: float) -> None:
        self.state = SharedState()
        self.state.vehicle = dataclasses.replace(
            self.state.vehicle, armed=armed, p_I=np.array([0.0, 0.0, height_m])
        )
        self.autopilot = _Autopilot()
        self.failsafe_event = asyncio.Event()
        self.phases: list[tuple[Phase, str]] = []

    def set_phase(self, phase: Phase, why: str) -> None:
        self.phases.append((phase, why))


@pytest.mark.parametrize(
    ("armed", "disarms"), [(True, 1), (False, 0)], ids=["armed-on-the-ground", "never-armed"]
)
async def test_an_aborted_take_off_leaves_the_vehicle_disarmed(armed: bool, disarms: int) -> None:
    mission = DropMission(make_release_rule(load_config()), gripper=None, duration_s=60.0)  # type: ignore[arg-type]
    app = _App(armed=armed, height_m=0.02)
    why = "take off to 6.5 m: refused with MAV_RESULT_FAILED"
    abort = MissionAborted("takeoff_refused", why)
    outcome = await mission._aborted_take_off(app, abort)  # type: ignore[arg-type]
    assert outcome == "takeoff_refused"
    assert app.autopilot.disarmed == disarms
    assert app.phases == [(Phase.ABORTED, why)]


# --- the SITL's truth (sitl_truth.py) ---------------------------------------------------------

LAT0, LON0, ALT0 = -35.3632610, 149.1652299, 584.09  # ArduPilot SITL's home


def _sim_state(lat: float, lon: float, alt: float, v_ned: tuple[float, float, float]) -> bytes:
    return _bytes(
        AP.sim_state_encode(
            1,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            -9.8,
            0,
            0,
            0,
            lat * 1e7,
            lon * 1e7,
            alt,
            0,
            0,
            *v_ned,
            round(lat * 1e7),
            round(lon * 1e7),
        )
    )


def _hil_state(lat: float, lon: float, alt: float) -> bytes:
    return _bytes(
        AP.hil_state_quaternion_encode(
            0,
            [1, 0, 0, 0],
            0,
            0,
            0,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1e3),
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )


def _heartbeat_of(autopilot: int, armed: bool) -> bytes:
    flags = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return _bytes(AP.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, autopilot, flags, 4, 4))


@pytest.mark.parametrize(
    ("autopilot", "msg_id"),
    [
        (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAVLINK_MSG_ID_SIM_STATE),
        (mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
        (mavlink2.MAV_AUTOPILOT_GENERIC, None),
    ],
    ids=["ardupilot-SIM_STATE", "px4-HIL_STATE_QUATERNION", "generic-none"],
)
def test_the_coupler_asks_the_autopilot_for_its_truth_until_it_comes(
    autopilot: int, msg_id: int | None
) -> None:
    coupler, _ = _coupler()
    sent: list[bytes] = []
    coupler.send = sent.append
    coupler.feed(_heartbeat_of(autopilot, False), 1.0)
    coupler.feed(_heartbeat_of(autopilot, False), 1.5)  # asked 0.5 s ago: not again yet
    if msg_id is None:
        assert sent == []
        return
    (request,) = mavlink2.MAVLink(None).parse_buffer(sent[0]) or []
    assert request.get_type() == "COMMAND_LONG"
    assert request.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (request.param1, request.param2) == (msg_id, 20000)  # 50 Hz
    assert request.get_srcSystem() != 1  # not as the application (system 1): its ACK is not ours
    assert len(sent) == 1
    coupler.feed(_heartbeat_of(autopilot, False), 2.1)  # still nothing: asked again
    assert len(sent) == 2
    coupler.feed(_bytes(AP.attitude_encode(2100, 0, 0, 0, 0, 0, 0)), 2.15)
    coupler.feed(_sim_state(LAT0, LON0, ALT0, (0, 0, 0)), 2.16)
    coupler.feed(_heartbeat_of(autopilot, False), 2.9)  # the truth came: no more requests
    assert len(sent) == 2 and coupler.truth.received == 1


def test_truth_positions_are_metres_from_where_the_vehicle_armed() -> None:
    """1e-5 deg of latitude is 1.11319 m (R = 6378137 m); of longitude at 35.363 deg south,
    1.11319 * cos(35.363 deg) = 0.90768 m; heights from the altitude at arming."""
    coupler, _ = _coupler()
    coupler.feed(_heartbeat_of(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, False), 10.0)
    # the estimate: 7.1 m north, 0.1 m east of its origin; the truth where it stands
    coupler.feed(_bytes(AP.local_position_ned_encode(1000, 7.1, 0.1, 0.0, 0, 0, 0)), 10.01)
    coupler.feed(_sim_state(LAT0, LON0, ALT0, (0, 0, 0)), 10.011)
    coupler.feed(_heartbeat_of(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, True), 10.2)
    assert coupler.source == "truth"
    coupler.feed(_bytes(AP.attitude_encode(1300, 0, 0, 0, 0, 0, 0)), 10.31)
    coupler.feed(_sim_state(LAT0 + 1e-5, LON0 + 1e-5, ALT0 + 2.0, (0.5, 0, -1.0)), 10.312)
    pose = coupler.pose_at(10.312)
    assert pose is not None
    assert pose.p_I == pytest.approx([0.1 + 0.90768, 7.1 + 1.11319, 2.0], abs=2e-4)
    assert pose.v_I == pytest.approx([0.0, 0.5, 1.0])  # NED north 0.5, down -1 -> ENU


def _hover(truth: bool, correction_m: float) -> list[Vec]:
    """The world's cable directions over 5 s of a hover at 5 m whose position estimate is
    corrected ``correction_m`` east at 1 s (its velocity stays 0)."""
    coupler, world = _coupler()
    ap = mavlink2.MAV_AUTOPILOT_PX4
    coupler.feed(_heartbeat_of(ap, False), 0.0)
    coupler.feed(_bytes(AP.local_position_ned_encode(0, 0.0, 0.0, 0.0, 0, 0, 0)), 0.005)
    if truth:
        coupler.feed(_hil_state(LAT0, LON0, ALT0), 0.006)
    coupler.feed(_heartbeat_of(ap, True), 0.01)
    directions = []
    for k in range(1, 251):  # 5 s at 50 Hz
        t = 0.01 + k * 0.02
        east = correction_m if t > 1.0 else 0.0
        coupler.feed(_bytes(AP.local_position_ned_encode(k * 20, 0.0, east, -5.0, 0, 0, 0)), t)
        coupler.feed(_bytes(AP.attitude_encode(k * 20, 0, 0, 0, 0, 0, 0)), t)
        if truth:
            coupler.feed(_hil_state(LAT0, LON0, ALT0 + 5.0), t)
        coupler.step_to(t)
        if t > 0.9:  # the load lifted off the ground and hangs
            directions.append(world.n_I.copy())
    return directions


@pytest.mark.parametrize(
    ("truth", "least_deg", "most_deg"),
    [(True, 0.0, 0.01), (False, 7.0, 7.7)],
    ids=["with-truth-nothing-changes", "on-the-estimate-the-load-swings"],
)
def test_an_estimate_correction_swings_the_load_only_without_the_truth(
    truth: bool, least_deg: float, most_deg: float
) -> None:
    """The airframe hovers; its position estimate is corrected 0.2 m east at 1 s. The load must
    move as if nothing happened (the airframe did not move), as a real one would. Pinned to the
    estimate, the world moves the suspension point 0.2 m at once: against the same flight
    without the correction, the cable turns by asin(0.2 / 1.5) = 7.7 deg at once (then swings
    through the vertical to as far on the other side, a little less with the load's drag)."""
    moved = _hover(truth, 0.2)
    still = _hover(truth, 0.0)
    turned = [
        math.degrees(math.acos(min(1.0, float(a @ b)))) for a, b in zip(moved, still, strict=True)
    ]
    assert least_deg <= max(turned) <= most_deg
