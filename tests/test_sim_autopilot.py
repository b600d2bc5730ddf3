"""The simulated ArduCopter and its airframe, driven in lockstep (sim time, no sockets).

Checked against closed forms: free fall, tilted hover, drag terminal speed; and against the
ArduCopter SITL measurements of shared/notes/ardupilot-and-px4.md (first-order roll lag with
dead time, climb-rate lag, yaw 0 NED = north, GUID_TIMEOUT, pre-arm refusals, LAND).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config, load_config
from uavdrop.model.frames import euler_enu_to_ned, euler_to_matrix, quaternion_from_euler
from uavdrop.sim.airframe import G, PointMassAirframe
from uavdrop.sim.autopilot import Guidance, SimAutopilot

DT = 1.0 / 400.0
SITL_T63_CLIMB_S = 0.80
"""ArduCopter SITL: 63 % of a +1 m/s climb-rate step after 0.80 s (tests/data/sitl/ardupilot/
climb_steps.csv, step at 0.52 s, 0.632 m/s crossed at 1.32 s), not the config's values"""


class Recorder:
    """A ByteStream end that keeps what the simulated autopilot sends, decoded."""

    def __init__(self) -> None:
        self.parser = mavlink2.MAVLink(None)
        self.messages: list[mavlink2.MAVLink_message] = []

    def write(self, data: bytes) -> None:
        self.messages.extend(self.parser.parse_buffer(data) or [])

    async def read(self) -> bytes:  # pragma: no cover - lockstep tests never read
        raise NotImplementedError

    def close(self) -> None:
        pass

    def of(self, kind: str) -> list[mavlink2.MAVLink_message]:
        return [m for m in self.messages if m.get_type() == kind]


class Gcs:
    """The companion side in lockstep: encodes messages straight into the simulated autopilot."""

    def __init__(self, sim: SimAutopilot) -> None:
        self.sim = sim
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self.sim.handle_bytes(msg.pack(self.mav))

    def command(self, command: int, *params: float) -> int:
        """Send COMMAND_LONG; the result of the COMMAND_ACK it got back."""
        p = [*params, *[0.0] * (7 - len(params))]
        rec = self.sim.stream
        assert isinstance(rec, Recorder)
        n = len(rec.of("COMMAND_ACK"))
        self.send(self.mav.command_long_encode(1, 1, command, 0, *p))
        acks = rec.of("COMMAND_ACK")[n:]
        assert len(acks) == 1 and acks[0].command == command
        return int(acks[0].result)

    def attitude(
        self,
        roll: float,
        pitch: float,
        yaw: float,
        thrust: float,
        mask: int = 7,
        q_scale: float = 1.0,
    ) -> None:
        """SET_ATTITUDE_TARGET from ENU/FLU angles [rad], built by hand in NED/FRD."""
        q = [x * q_scale for x in quaternion_from_euler(*euler_enu_to_ned(roll, pitch, yaw))]
        self.send(self.mav.set_attitude_target_encode(0, 1, 1, mask, q, 0, 0, 0, thrust))


def make_sim(
    cfg: Config, p0: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw0: float = math.pi / 2
) -> tuple[SimAutopilot, Gcs, Recorder]:
    rec = Recorder()
    airframe = PointMassAirframe(cfg.vehicle.mass_kg, cfg.sim.drag_vehicle_nspm, np.array(p0))
    sim = SimAutopilot(rec, cfg, airframe, yaw0_rad=yaw0)
    return sim, Gcs(sim), rec


def run_for(sim: SimAutopilot, seconds: float, each_step: Callable[[], None] | None = None) -> None:
    """Step ``seconds`` of sim time, calling ``each_step`` every 1/50 s (a setpoint stream)."""
    n = round(seconds / DT)
    for i in range(n):
        if each_step is not None and i % 8 == 0:
            each_step()
        sim.step(DT)


@pytest.fixture
def cfg() -> Config:
    ap = {"boot_s": 0.0, "ekf_ready_s": 0.5}
    return load_config(overrides={"sim": {"autopilot": ap, "physics_hz": 400.0}})


def airborne(
    cfg: Config, height: float = 5.0, yaw0: float = math.pi / 2
) -> tuple[SimAutopilot, Gcs, Recorder]:
    """A simulated autopilot armed in GUIDED, taken off to ``height`` and settled there."""
    sim, gcs, rec = make_sim(cfg, yaw0=yaw0)
    run_for(sim, 0.6)
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink2.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink2.MAV_RESULT_ACCEPTED
    assert (
        gcs.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)
        == mavlink2.MAV_RESULT_ACCEPTED
    )
    run_for(sim, 8.0)
    return sim, gcs, rec


# ----------------------------------------------------------------- airframe


def test_free_fall_matches_closed_form() -> None:
    af = PointMassAirframe(4.0, 0.0, np.array([0.0, 0.0, 20.0]))
    for _ in range(400):
        af.step(DT, np.eye(3), 0.0)
    assert af.p_I[2] == pytest.approx(20.0 - 0.5 * G * 1.0**2, abs=0.02)
    assert af.v_I[2] == pytest.approx(-G, abs=1e-9)


def test_tilted_thrust_accelerates_at_g_tan_roll() -> None:
    roll = math.radians(15.0)
    af = PointMassAirframe(4.0, 0.0, np.array([0.0, 0.0, 10.0]))
    R = euler_to_matrix(roll, 0.0, 0.0)  # yaw 0: facing east, rolled right: pushed south
    af.step(DT, R, G / math.cos(roll))
    assert af.a_I == pytest.approx([0.0, -G * math.tan(roll), 0.0], abs=1e-9)


def test_drag_limits_speed_to_force_over_drag() -> None:
    m, c, a = 4.0, 0.8, 2.0
    af = PointMassAirframe(m, c, np.array([0.0, 0.0, 10.0]))
    af.f_ext_I = np.array([m * a, 0.0, 0.0])
    for _ in range(400 * 60):
        af.step(DT, np.eye(3), G)
    assert af.v_I[0] == pytest.approx(m * a / c, rel=1e-3)


def test_ground_stops_the_fall() -> None:
    af = PointMassAirframe(4.0, 0.0, np.array([0.0, 0.0, 1.0]))
    for _ in range(400):
        af.step(DT, np.eye(3), 0.0)
    assert af.p_I[2] == 0.0 and np.all(af.v_I == 0.0) and np.all(af.a_I == 0.0)


@pytest.mark.parametrize(
    ("mass", "drag", "field"),
    [(0.0, 0.1, "mass_kg"), (1.0, -0.1, "drag_nspm")],
    ids=["mass", "drag"],
)
def test_airframe_rejects_bad_parameters(mass: float, drag: float, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        PointMassAirframe(mass, drag)


# ------------------------------------------------------- arming and modes


def test_arming_needs_an_armable_mode_and_a_position_estimate(cfg: Config) -> None:
    sim, gcs, rec = make_sim(cfg)
    arm = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 9) == mavlink2.MAV_RESULT_ACCEPTED
    assert gcs.command(arm, 1) == mavlink2.MAV_RESULT_DENIED  # LAND
    assert rec.of("STATUSTEXT")[-1].text == "Arm: Mode not armable"
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 0) == mavlink2.MAV_RESULT_ACCEPTED
    assert gcs.command(arm, 1) == mavlink2.MAV_RESULT_DENIED  # STABILIZE, as SITL arms it
    assert rec.of("STATUSTEXT")[-1].text == "PreArm: Need Position Estimate"
    assert not rec.of("LOCAL_POSITION_NED")
    run_for(sim, 0.6)
    assert rec.of("LOCAL_POSITION_NED")
    assert gcs.command(arm, 1) == mavlink2.MAV_RESULT_ACCEPTED
    assert sim.armed and sim.mode == "STABILIZE"
    assert gcs.command(arm, 0) == mavlink2.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink2.MAV_RESULT_ACCEPTED
    assert gcs.command(arm, 1) == mavlink2.MAV_RESULT_ACCEPTED
    assert sim.armed and sim.mode == "GUIDED"
    hb = rec.of("HEARTBEAT")[-1]
    assert hb.type == mavlink2.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA


def test_unsimulated_mode_is_refused(cfg: Config) -> None:
    sim, gcs, _ = make_sim(cfg)
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 2) == mavlink2.MAV_RESULT_DENIED  # ALT_HOLD
    assert sim.mode == "STABILIZE"


def test_message_interval_is_honoured(cfg: Config) -> None:
    sim, gcs, rec = make_sim(cfg)
    interval = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    assert gcs.command(interval, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 20_000) == 0
    assert gcs.command(interval, mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, 10_000) == 0
    assert gcs.command(interval, mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, 10_000) == (
        mavlink2.MAV_RESULT_FAILED
    )
    rec.messages.clear()
    run_for(sim, 2.0)
    assert len(rec.of("ATTITUDE")) == pytest.approx(100, abs=1)
    assert len(rec.of("HIGHRES_IMU")) == pytest.approx(200, abs=1)
    assert len(rec.of("HEARTBEAT")) == pytest.approx(2, abs=1)
    stamps = [m.time_boot_ms for m in rec.of("ATTITUDE")]
    assert np.diff(stamps[1:]) == pytest.approx(20, abs=0)


def test_imu_reads_gravity_at_rest(cfg: Config) -> None:
    sim, gcs, rec = make_sim(cfg)
    gcs.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_SCALED_IMU, 20_000)
    run_for(sim, 0.2)
    imu = rec.of("SCALED_IMU")[-1]
    assert (imu.xacc, imu.yacc, imu.zacc) == (0, 0, -1000)  # FRD: the ground pushes up, -z


# --------------------------------------------------------- flight behaviour


def test_takeoff_climbs_to_the_height_at_most_wpnav_speed_up(cfg: Config) -> None:
    sim, gcs, _ = make_sim(cfg)
    run_for(sim, 0.6)
    gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 4)
    gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert gcs.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0) == 0
    climbs, t95 = [], math.nan
    for i in range(round(12.0 / DT)):
        sim.step(DT)
        climbs.append(sim.airframe.v_I[2])
        if math.isnan(t95) and sim.airframe.p_I[2] >= 9.5:
            t95 = i * DT
    assert sim.airframe.p_I[2] == pytest.approx(10.0, abs=0.05)
    assert max(climbs) <= cfg.vehicle.wpnav_speed_up_mps * 1.1  # 7 % overshoot at most
    # At most WPNAV_SPEED_UP the whole way; SITL took about 7.5 s, spool-up included.
    assert 9.5 / cfg.vehicle.wpnav_speed_up_mps < t95 < 9.0
    assert np.hypot(*sim.airframe.p_I[:2]) < 0.01


def test_unshaped_roll_step_is_a_lag_after_dead_time() -> None:
    """ATC_RATE_FF_ENAB off: the target jumps, so the roll is the vehicle's first-order lag."""
    ap = {
        "boot_s": 0.0,
        "ekf_ready_s": 0.5,
        "rate_ff_enab": False,
        "tau_tilt_s": 0.145,
        "delay_tilt_s": 0.045,
    }
    cfg = load_config(overrides={"sim": {"autopilot": ap, "physics_hz": 400.0}})
    sim, gcs, _ = airborne(cfg)
    yaw = sim.rpy[2]
    run_for(sim, 0.5, lambda: gcs.attitude(0.0, 0.0, yaw, 0.5))
    t, roll = [], []
    step = math.radians(10.0)
    t_step = sim.time_s
    for i in range(round(1.0 / DT)):
        if i % 8 == 0:
            gcs.attitude(step, 0.0, yaw, 0.5)
        sim.step(DT)
        t.append(sim.time_s - t_step)
        roll.append(sim.rpy[0])
    tau, delay = cfg.sim.autopilot.tau_tilt_s, cfg.sim.autopilot.delay_tilt_s
    expected = step * (1.0 - np.exp(-np.clip(np.array(t) - delay, 0.0, None) / tau))
    assert np.max(np.abs(np.array(roll) - expected)) < math.radians(0.2)
    assert roll[-1] == pytest.approx(step, abs=math.radians(0.1))


def test_yaw_zero_ned_turns_north_at_a_bounded_rate(cfg: Config) -> None:
    sim, gcs, _ = airborne(cfg, yaw0=0.0)  # facing east
    q_north = quaternion_from_euler(0.0, 0.0, 0.0)  # NED yaw 0
    yaws = []

    def send() -> None:
        gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 7, q_north, 0, 0, 0, 0.5))

    for i in range(round(2.0 / DT)):
        if i % 8 == 0:
            send()
        sim.step(DT)
        yaws.append(sim.rpy[2])
    assert yaws[-1] == pytest.approx(math.pi / 2, abs=1e-3)
    # The target turns at most ATC_RATE_Y_MAX; the yaw follows it through a second-order lag,
    # whose rate overshoots the target's by at most its step overshoot exp(-zeta pi/sqrt(1-z^2)).
    ap = cfg.sim.autopilot
    overshoot = math.exp(-ap.yaw_zeta * math.pi / math.sqrt(1.0 - ap.yaw_zeta**2))
    rate_max = math.radians(ap.yaw_rate_max_dps)
    assert np.max(np.abs(np.diff(yaws))) / DT <= rate_max * (1 + overshoot)


@pytest.mark.parametrize("load_kg", [0.0, 0.5], ids=["alone", "with-load-weight"])
def test_climb_rate_step_follows_with_lag(cfg: Config, load_kg: float) -> None:
    sim, gcs, _ = airborne(cfg)
    assert isinstance(sim.airframe, PointMassAirframe)
    sim.airframe.f_ext_I = np.array([0.0, 0.0, -load_kg * G])
    yaw = sim.rpy[2]
    run_for(sim, 3.0, lambda: gcs.attitude(0.0, 0.0, yaw, 0.5))
    up = cfg.vehicle.wpnav_speed_up_mps
    thrust = 0.5 + 1.0 / (2 * up)  # asks 1 m/s
    vz = []
    for i in range(round(3.0 / DT)):
        if i % 8 == 0:
            gcs.attitude(0.0, 0.0, yaw, thrust)
        sim.step(DT)
        vz.append(sim.airframe.v_I[2])
    t63 = np.argmax(np.array(vz) >= 0.632) * DT
    assert t63 == pytest.approx(SITL_T63_CLIMB_S, abs=0.1)
    assert vz[-1] == pytest.approx(1.0, abs=0.03)
    assert 1.02 < max(vz) < 1.12  # a little overshoot: SITL showed 7 %


@pytest.mark.parametrize(
    "thrust", [0.5, 0.6, 0.9, 0.4, 0.1], ids=["hold", "up", "up-fast", "down", "down-fast"]
)
def test_thrust_is_read_as_a_climb_rate(cfg: Config, thrust: float) -> None:
    sim, gcs, _ = airborne(cfg, height=5.0)
    # 2 m/s at WPNAV_ACCEL_Z = 1 m/s^2 takes over 2 s, plus the jerk-limited ends
    run_for(sim, 4.0, lambda: gcs.attitude(0.0, 0.0, sim.rpy[2], thrust))
    v = cfg.vehicle
    speed = v.wpnav_speed_up_mps if thrust > 0.5 else v.wpnav_speed_dn_mps
    assert sim.airframe.v_I[2] == pytest.approx((thrust - 0.5) * 2 * speed, abs=0.01)


def test_guid_timeout_levels_keeps_yaw_and_drifts(cfg: Config) -> None:
    sim, gcs, _ = airborne(cfg)
    yaw = math.radians(60.0)
    run_for(sim, 2.0, lambda: gcs.attitude(math.radians(8.0), 0.0, yaw, 0.6))
    timeout = cfg.sim.autopilot.guid_timeout_s
    run_for(sim, timeout - 0.05)
    assert sim.rpy[0] == pytest.approx(math.radians(8.0), abs=1e-3)  # last setpoint still held
    assert sim.airframe.v_I[2] == pytest.approx(0.5, abs=0.02)  # (0.6 - 0.5) 2 WPNAV_SPEED_UP
    run_for(sim, 1.2)
    assert sim.guidance is Guidance.LEVEL
    assert abs(sim.rpy[0]) < math.radians(0.2)
    assert sim.rpy[2] == pytest.approx(yaw, abs=1e-3)
    assert abs(sim.airframe.v_I[2]) < 0.05
    assert sim.mode == "GUIDED" and sim.armed
    assert np.hypot(*sim.airframe.v_I[:2]) > 1.0  # drifting: no position hold


@pytest.mark.parametrize(
    ("mask", "q_scale"),
    [
        (0b001, 1.0),
        (0b111 | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE, 1.0),
        (0b111 | mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, 1.0),
        (0b111, 1.002),
    ],
    ids=["partial-rate-mask", "thrust-ignored", "attitude-ignored", "non-unit-quaternion"],
)
def test_bad_setpoint_is_dropped_and_vehicle_holds(cfg: Config, mask: int, q_scale: float) -> None:
    sim, gcs, _ = airborne(cfg)
    yaw = sim.rpy[2]
    run_for(sim, 1.0, lambda: gcs.attitude(math.radians(10.0), 0.0, yaw, 0.7))
    run_for(sim, 1.5, lambda: gcs.attitude(math.radians(-10.0), 0.0, yaw, 0.7, mask, q_scale))
    assert sim.rejected_setpoints == 75
    assert abs(sim.rpy[0]) < math.radians(0.1)
    # The climb stops at WPNAV_ACCEL_Z with PSC_JERK_Z and undershoots, as SITL's did (-0.1 m/s
    # 1.5 s after a 1 m/s climb stopped, -0.04 m/s after 2.5 s: climb_steps.csv).
    run_for(sim, 1.0)
    assert abs(sim.airframe.v_I[2]) < 0.05
    assert sim.rpy[2] == pytest.approx(yaw, abs=1e-3)


def test_unit_quaternion_within_tolerance_is_accepted(cfg: Config) -> None:
    sim, gcs, _ = airborne(cfg)
    run_for(sim, 1.0, lambda: gcs.attitude(math.radians(5.0), 0.0, sim.rpy[2], 0.5, 7, 1.0009))
    assert sim.rejected_setpoints == 0
    assert sim.rpy[0] == pytest.approx(math.radians(5.0), abs=1e-3)


def test_land_descends_at_land_speed_and_disarms(cfg: Config) -> None:
    sim, gcs, rec = airborne(cfg, height=3.0)
    assert gcs.command(mavlink2.MAV_CMD_NAV_LAND) == 0
    run_for(sim, 2.0)
    assert sim.airframe.v_I[2] == pytest.approx(-cfg.sim.autopilot.land_speed_mps, abs=0.02)
    run_for(sim, 6.0)
    assert not sim.armed and sim.mode == "LAND"
    assert sim.airframe.p_I[2] == 0.0
    hb = rec.of("HEARTBEAT")[-1]
    assert not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == 9


def test_disarm_in_flight_is_refused(cfg: Config) -> None:
    sim, gcs, _ = airborne(cfg, height=3.0)
    arm = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
    assert gcs.command(arm, 0) == mavlink2.MAV_RESULT_DENIED
    assert sim.armed


def test_setpoints_outside_guided_are_ignored(cfg: Config) -> None:
    sim, gcs, _ = airborne(cfg, height=3.0)
    gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 5)  # LOITER
    p0 = sim.airframe.p_I.copy()
    run_for(sim, 1.0, lambda: gcs.attitude(math.radians(10.0), 0.0, sim.rpy[2], 0.5))
    assert abs(sim.rpy[0]) < math.radians(0.5)
    assert np.linalg.norm(sim.airframe.p_I - p0) < 0.05
