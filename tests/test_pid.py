"""The cascaded PID baseline: tilt inversion, limits, signs, anti-windup and a closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uavdrop.config import Config, load_config
from uavdrop.control.pid import CascadedPid, tilt_from_acceleration
from uavdrop.model.frames import euler_to_matrix, load_angle_rates, load_angles
from uavdrop.state import LoadEstimate, Setpoint, TargetPrediction, TargetTrack, VehicleState

G = 9.80665
NORTH = math.pi / 2


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


def with_pid(cfg: Config, **gains: float) -> Config:
    pid = dataclasses.replace(cfg.control.pid, **gains)
    return dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, pid=pid))


def vehicle(p=(0.0, 0.0, 5.0), v=(0.0, 0.0, 0.0), yaw=NORTH, t=0.0) -> VehicleState:
    return VehicleState(
        t=t, p_I=np.array(p, float), v_I=np.array(v, float), rpy=(0.0, 0.0, yaw), t_position=t
    )


def hanging(ndot=(0.0, 0.0, 0.0), t=0.0) -> LoadEstimate:
    return LoadEstimate(
        t=t,
        n_I=np.array([0.0, 0.0, -1.0]),
        ndot_I=np.array(ndot, float),
        eta_L=(0, 0),
        etadot_L=(0, 0),
    )


def target_at(x: float, y: float, cfg: Config, t: float = 0.0) -> TargetTrack:
    return TargetTrack(t=t, p_T_I=np.array([x, y, cfg.target.height_m]))


def on_station(cfg: Config) -> float:
    """Vehicle height that puts the hanging load z_des above the box top."""
    return cfg.target.height_m + cfg.nmpc.z_des_m + cfg.load.cable_length_m


# --- tilt inversion against hand-worked closed forms -------------------------------------
# Thrust axis of R = Rz(yaw) Ry(pitch) Rx(roll) in the heading frame:
# (sin p cos r, -sin r, cos p cos r), so a_fwd = g tan p and a_left = -g tan r / cos p.
A1 = math.atan(1.0 / G)
P45 = math.atan(math.sqrt(2.0) / G)


@pytest.mark.parametrize(
    ("a_xy", "yaw", "roll", "pitch"),
    [
        ((1.0, 0.0), 0.0, 0.0, A1),  # east is forward at yaw 0: nose down
        ((1.0, 0.0), NORTH, A1, 0.0),  # facing north, east is to the right: roll right (+)
        ((0.0, 1.0), NORTH, 0.0, A1),  # north is forward
        ((0.0, 1.0), 0.0, -A1, 0.0),  # facing east, north is to the left: roll left (-)
        ((-1.0, 0.0), NORTH, -A1, 0.0),  # facing north, west is to the left
        ((0.0, -1.0), NORTH, 0.0, -A1),  # south while facing north: nose up
        # yaw 45 deg, 2 m/s^2 east: a_fwd = sqrt2, a_left = -sqrt2
        ((2.0, 0.0), math.pi / 4, math.atan(math.sqrt(2.0) * math.cos(P45) / G), P45),
    ],
    ids=[
        "east-yaw0",
        "east-yaw90",
        "north-yaw90",
        "north-yaw0",
        "west-yaw90",
        "south-yaw90",
        "east-yaw45",
    ],
)
def test_tilt_inversion_closed_forms(a_xy, yaw, roll, pitch) -> None:
    r, p = tilt_from_acceleration(np.array(a_xy), yaw)
    assert r == pytest.approx(roll, abs=1e-12)
    assert p == pytest.approx(pitch, abs=1e-12)


@pytest.mark.parametrize(
    ("a_xy", "yaw"),
    [((3.0, -2.0), 0.3), ((-4.0, 1.0), -2.0), ((0.5, 4.0), 3.0)],
    ids=["a", "b", "c"],
)
def test_tilt_inversion_thrust_gives_the_acceleration(a_xy, yaw) -> None:
    roll, pitch = tilt_from_acceleration(np.array(a_xy), yaw)
    axis = euler_to_matrix(roll, pitch, yaw)[:, 2]
    thrust = axis * G / axis[2]  # vertical part balances gravity
    np.testing.assert_allclose(thrust[:2], a_xy, atol=1e-12)


# --- signs, limits ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("dx", "dy", "yaw", "roll_sign", "pitch_sign"),
    [
        (3.0, 0.0, NORTH, 1, 0),
        (-3.0, 0.0, NORTH, -1, 0),
        (0.0, 3.0, NORTH, 0, 1),
        (0.0, -3.0, NORTH, 0, -1),
        (3.0, 0.0, 0.0, 0, 1),
        (0.0, 3.0, 0.0, -1, 0),
    ],
    ids=["east-yaw90", "west-yaw90", "north-yaw90", "south-yaw90", "east-yaw0", "north-yaw0"],
)
def test_response_points_towards_the_target(cfg, dx, dy, yaw, roll_sign, pitch_sign) -> None:
    pid = CascadedPid(cfg)
    z = on_station(cfg)
    sp = pid.update(0.0, vehicle(p=(0, 0, z), yaw=yaw), hanging(), target_at(dx, dy, cfg))
    assert np.sign(round(sp.roll, 9)) == roll_sign
    assert np.sign(round(sp.pitch, 9)) == pitch_sign
    assert sp.yaw == pytest.approx(math.radians(cfg.nmpc.psi_des_deg))
    assert sp.climb_mps == pytest.approx(0.0, abs=1e-9)


def test_small_error_gives_the_linear_command(cfg) -> None:
    # 0.4 m east, facing north: v_des = kp_pos * 0.4, a = kp_vel * v_des, roll = atan(a / g).
    pid = CascadedPid(cfg)
    gains = cfg.control.pid
    sp = pid.update(0.0, vehicle(p=(0, 0, on_station(cfg))), hanging(), target_at(0.4, 0, cfg))
    assert sp.roll == pytest.approx(math.atan(gains.kp_vel * gains.kp_pos * 0.4 / G), rel=1e-9)
    assert sp.pitch == pytest.approx(0.0, abs=1e-12)


def test_tilt_is_limited_and_keeps_direction(cfg) -> None:
    pid = CascadedPid(cfg)
    sp = pid.update(0.0, vehicle(yaw=0.3), hanging(), target_at(300.0, 400.0, cfg))
    axis = euler_to_matrix(sp.roll, sp.pitch, 0.3)[:, 2]
    assert math.acos(axis[2]) == pytest.approx(cfg.vehicle.max_tilt_rad, rel=1e-9)
    np.testing.assert_allclose(axis[:2] / np.linalg.norm(axis[:2]), [0.6, 0.8], atol=1e-12)


def test_speed_command_is_limited(cfg) -> None:
    # Already flying at the speed limit towards a far target: no more acceleration asked.
    pid = CascadedPid(with_pid(cfg, ki_vel=0.0))
    v_max = cfg.control.pid.max_speed_mps
    sp = pid.update(0.0, vehicle(v=(v_max, 0, 0)), hanging(), target_at(500.0, 0.0, cfg))
    assert sp.roll == pytest.approx(0.0, abs=1e-12)
    assert sp.pitch == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    ("dz", "expected"),
    [(-10.0, "climb"), (10.0, "descent"), (0.5, "linear"), (0.0, "zero")],
    ids=["far-below", "far-above", "a-bit-above", "on-height"],
)
def test_climb_rate_limits(cfg, dz, expected) -> None:
    pid = CascadedPid(cfg)
    sp = pid.update(0.0, vehicle(p=(0, 0, on_station(cfg) + dz)), hanging(), target_at(0, 0, cfg))
    want = {
        "climb": cfg.vehicle.max_climb_mps,
        "descent": -cfg.vehicle.max_descent_mps,
        "linear": -cfg.control.pid.kp_z * 0.5,
        "zero": 0.0,
    }[expected]
    assert sp.climb_mps == pytest.approx(want, abs=1e-9)


def test_swing_damping_moves_the_vehicle_with_the_load(cfg) -> None:
    # Load straight below, over the target, but swinging east at 0.4 m/s relative to the vehicle:
    # the vehicle accelerates east by kd_swing * 0.4 (facing north: roll right).
    pid = CascadedPid(with_pid(cfg, kp_pos=0.0, kp_vel=0.0))
    ndot = 0.4 / cfg.load.cable_length_m
    sp = pid.update(
        0.0, vehicle(p=(0, 0, on_station(cfg))), hanging(ndot=(ndot, 0, 0)), target_at(0, 0, cfg)
    )
    assert sp.roll == pytest.approx(math.atan(cfg.control.pid.kd_swing * 0.4 / G), rel=1e-9)


def test_target_velocity_is_fed_forward(cfg) -> None:
    # Load over a target that moves east at 1.5 m/s, vehicle flying with it: nothing to correct.
    pid = CascadedPid(cfg)
    h = cfg.target.height_m
    pred = TargetPrediction(
        t=0.0,
        times=np.array([0.0, 2.0]),
        p_T_I=np.array([[0.0, 0.0, h], [3.0, 0.0, h]]),
        v_T_I=np.array([[1.5, 0.0, 0.0], [1.5, 0.0, 0.0]]),
    )
    veh = vehicle(p=(1.5, 0, on_station(cfg)), v=(1.5, 0, 0), t=1.0)
    sp = pid.update(1.0, veh, hanging(t=1.0), pred)
    assert (sp.roll, sp.pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    # ...and the same vehicle hovering still asks for east acceleration (roll right).
    sp = CascadedPid(cfg).update(1.0, vehicle(p=(1.5, 0, 5.0), t=1.0), hanging(t=1.0), pred)
    assert sp.roll > 0.0


# --- integrator and time steps -----------------------------------------------------------------
def test_integrator_accumulates_the_velocity_error(cfg) -> None:
    # 0.2 m east of the target: v_des = kp_pos * 0.2 east, v = 0, unsaturated.
    pid = CascadedPid(cfg)
    z = on_station(cfg)
    dt = 1.0 / cfg.control.rate_hz
    for k in range(51):
        pid.update(k * dt, vehicle(p=(-0.2, 0, z)), hanging(), target_at(0, 0, cfg))
    e_v = cfg.control.pid.kp_pos * 0.2
    np.testing.assert_allclose(pid.integral, [e_v * 50 * dt, 0.0], rtol=1e-9)


def test_anti_windup_stops_integrating_while_saturated(cfg) -> None:
    pid = CascadedPid(cfg)
    dt = 1.0 / cfg.control.rate_hz
    for k in range(500):  # 10 s pinned at the tilt limit chasing a far target
        pid.update(k * dt, vehicle(), hanging(), target_at(100.0, 0.0, cfg))
    np.testing.assert_allclose(pid.integral, [0.0, 0.0], atol=1e-12)
    # The moment the target is behind, the command reverses: nothing wound up to unwind.
    sp = pid.update(500 * dt, vehicle(yaw=0.0), hanging(), target_at(-1.0, 0.0, cfg))
    assert sp.pitch < 0.0


def test_integrator_unwinds_when_the_error_opposes_saturation(cfg) -> None:
    pid = CascadedPid(cfg)
    dt = 1.0 / cfg.control.rate_hz
    z = on_station(cfg)
    for k in range(200):  # build up an eastward integral in the linear range
        pid.update(k * dt, vehicle(p=(-0.2, 0, z)), hanging(), target_at(0, 0, cfg))
    built = pid.integral[0]
    # Saturated by the load's relative speed east, while the velocity error points west:
    # integrating reduces the saturation, so the integrator keeps working (it unwinds).
    swing = hanging(ndot=(10.0, 0, 0))
    sp = pid.update(200 * dt, vehicle(p=(0, 0, z), v=(1.0, 0, 0)), swing, target_at(0, 0, cfg))
    assert sp.roll == pytest.approx(cfg.vehicle.max_tilt_rad)  # saturated, facing north
    assert pid.integral[0] == pytest.approx(built - 1.0 * dt, rel=1e-9)


@pytest.mark.parametrize(
    ("t1", "cleared"),
    [(0.0, False), (-1.0, False), (10.0, True)],
    ids=["same-time", "clock-backwards", "long-gap"],
)
def test_time_steps_that_do_not_integrate(cfg, t1, cleared) -> None:
    pid = CascadedPid(cfg)
    z = on_station(cfg)
    args = (vehicle(p=(-0.2, 0, z)), hanging(), target_at(0, 0, cfg))
    pid.update(-0.02, *args)
    pid.update(0.0, *args)  # one normal step
    before = pid.integral
    assert before[0] > 0.0
    pid.update(t1, *args)
    np.testing.assert_allclose(pid.integral, np.zeros(2) if cleared else before)


def test_first_call_and_reset_do_not_integrate(cfg) -> None:
    pid = CascadedPid(cfg)
    args = (vehicle(p=(-0.2, 0, on_station(cfg))), hanging(), target_at(0, 0, cfg))
    pid.update(100.0, *args)
    np.testing.assert_allclose(pid.integral, [0.0, 0.0])
    pid.update(100.02, *args)
    assert pid.integral[0] > 0.0
    pid.reset()
    np.testing.assert_allclose(pid.integral, [0.0, 0.0])
    pid.update(100.04, *args)  # a first call again after reset
    np.testing.assert_allclose(pid.integral, [0.0, 0.0])


def test_missing_load_estimate_assumes_a_hanging_load(cfg) -> None:
    args = (vehicle(p=(0, 0, 6.0)), target_at(1.0, 2.0, cfg))
    a = CascadedPid(cfg).update(0.0, args[0], None, args[1])
    b = CascadedPid(cfg).update(0.0, args[0], hanging(), args[1])
    assert a == b


# --- closed loop on a simple model written here (not the project's physics) -------------------
class PointMassPendulum:
    """Vehicle point mass, first-order attitude and climb loops (Eq. 7-8 shape), taut pendulum.

    The tension follows from the cable constraint |p_L - p| = l: with f the thrust acceleration,
    r = p_L - p and u its rate, T = (|u|^2 - r.f) / (l (1/m_L + 1/m)); it is fed back on both.
    Semi-implicit Euler with the cable length re-imposed every step.
    """

    def __init__(self, cfg: Config, p0: tuple[float, float, float], yaw: float) -> None:
        self.l = cfg.load.cable_length_m
        self.m, self.m_L = cfg.vehicle.mass_kg, cfg.load.mass_kg
        # the attitude as a lag of the ArduCopter loop's small-signal time constant 1/p
        self.tau_att = 1.0 / cfg.vehicle.ardupilot.tilt_gain_ps
        self.tau_z = cfg.vehicle.tau_climb_s
        self.p, self.v = np.array(p0, float), np.zeros(3)
        self.att = np.array([0.0, 0.0, yaw])
        self.r, self.u = np.array([0.0, 0.0, -self.l]), np.zeros(3)
        self.t = 0.0

    def step(self, sp: Setpoint, dt: float) -> None:
        self.att += (np.array([sp.roll, sp.pitch, sp.yaw]) - self.att) / self.tau_att * dt
        tilt = math.cos(self.att[0]) * math.cos(self.att[1])
        hover = 1.0 + self.m_L / self.m  # the autopilot's hover thrust carries the load
        F = (G + (sp.climb_mps - self.v[2]) / self.tau_z) * hover / tilt
        f = F * euler_to_matrix(*self.att)[:, 2]
        T = (self.u @ self.u - self.r @ f) / (self.l * (1.0 / self.m_L + 1.0 / self.m))
        n = self.r / self.l
        a = f - np.array([0.0, 0.0, G]) + T / self.m * n
        a_L = -np.array([0.0, 0.0, G]) - T / self.m_L * n
        self.v += a * dt
        self.p += self.v * dt
        self.u += (a_L - a) * dt
        self.r += self.u * dt
        self.r *= self.l / np.linalg.norm(self.r)
        self.u -= (self.u @ self.r) / self.l**2 * self.r
        self.t += dt

    def vehicle(self) -> VehicleState:
        return VehicleState(
            t=self.t, p_I=self.p.copy(), v_I=self.v.copy(), rpy=(*self.att,), t_position=self.t
        )

    def load(self) -> LoadEstimate:
        n, ndot = self.r / self.l, self.u / self.l
        eta = load_angles(n)
        return LoadEstimate(
            t=self.t, n_I=n, ndot_I=ndot, eta_L=eta, etadot_L=load_angle_rates(*eta, ndot)
        )


def fly(cfg: Config, target, seconds: float) -> tuple[PointMassPendulum, float]:
    """Fly the PID on the model; returns the model and the largest cable angle [rad]."""
    world = PointMassPendulum(cfg, (0.0, 0.0, 5.0), NORTH)
    pid = CascadedPid(cfg)
    dt, every = 0.002, round(1.0 / (cfg.control.rate_hz * 0.002))
    sp = None
    max_angle = 0.0
    for k in range(round(seconds / dt)):
        if k % every == 0:
            sp = pid.update(world.t, world.vehicle(), world.load(), target(world.t))
        assert sp is not None
        world.step(sp, dt)
        max_angle = max(max_angle, math.acos(-world.r[2] / world.l))
    return world, max_angle


def test_closed_loop_load_settles_over_a_static_target(cfg) -> None:
    goal = np.array([4.0, -3.0, cfg.target.height_m])
    world, max_angle = fly(cfg, lambda t: TargetTrack(t=t, p_T_I=goal), 25.0)
    p_L = world.p + world.r
    assert np.linalg.norm(p_L[:2] - goal[:2]) < 0.05
    assert p_L[2] == pytest.approx(goal[2] + cfg.nmpc.z_des_m, abs=0.05)
    assert math.acos(-world.r[2] / world.l) < math.radians(1.0)
    assert np.linalg.norm(world.v) < 0.05
    assert max_angle < math.radians(30.0)


def test_closed_loop_load_follows_a_moving_target(cfg) -> None:
    h = cfg.target.height_m
    v_T = np.array([1.5, 0.0, 0.0])

    def target(t: float) -> TargetPrediction:
        p0 = np.array([2.0, 1.0, h]) + v_T * t
        return TargetPrediction(
            t=t,
            times=np.array([t, t + 2.0]),
            p_T_I=np.array([p0, p0 + 2.0 * v_T]),
            v_T_I=np.array([v_T, v_T]),
        )

    world, _ = fly(cfg, target, 25.0)
    p_L = world.p + world.r
    assert np.linalg.norm(p_L[:2] - target(world.t).p_T_I[0, :2]) < 0.1
    np.testing.assert_allclose(world.v[:2] + world.u[:2], v_T[:2], atol=0.05)


def test_closed_loop_swing_damping_settles_the_pendulum(cfg) -> None:
    # The Routh argument in pid.py's docstring: without kd_swing the pendulum mode stays undamped.
    goal = np.array([4.0, -3.0, cfg.target.height_m])

    def swing_after_10s(c: Config) -> float:
        world, _ = fly(c, lambda t: TargetTrack(t=t, p_T_I=goal), 10.0)
        return math.acos(-world.r[2] / world.l)

    assert swing_after_10s(cfg) < math.radians(1.0)
    assert swing_after_10s(with_pid(cfg, kd_swing=0.0)) > math.radians(3.0)
