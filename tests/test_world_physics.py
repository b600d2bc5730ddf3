"""The simulated world against closed forms: pendulums, hover, fall, slack, landing, wind."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.special import ellipk

from uavdrop.config import load_config
from uavdrop.model.frames import euler_to_matrix, rot_y
from uavdrop.sim.target import DriveSegment, GroundTarget, TargetMotion
from uavdrop.sim.wind import Wind, WindParams
from uavdrop.sim.world import LoadMode, PhysicsParams, World

G = 9.80665
M, ML, L = 4.0, 0.5, 1.5
DT = 1.0 / 400.0
LEVEL = np.eye(3)
BOX = (0.6, 0.45)
H_BOX = 0.4


def still_target(east: float = 50.0, north: float = 50.0) -> GroundTarget:
    """A target parked at (east, north), heading north: its box is 0.45 m east-west, 0.6 north."""
    motion = TargetMotion(segments=(DriveSegment(1e6, 0.0, 0.0),), start_I=(east, north))
    return GroundTarget(motion, BOX, H_BOX)


def make_world(
    *,
    p0: tuple[float, float, float] = (0.0, 0.0, 20.0),
    length: float = L,
    drag_v: float = 0.0,
    drag_l: float = 0.0,
    pinned: bool = False,
    target: GroundTarget | None = None,
    wind: WindParams | None = None,
) -> World:
    params = PhysicsParams(M, ML, length, drag_v, drag_l, 400.0, G)
    return World(params, target or still_target(), Wind(wind or WindParams()), p0, pinned=pinned)


def run(world: World, seconds: float, F: float, R: np.ndarray = LEVEL) -> None:
    for _ in range(round(seconds / DT)):
        world.step(DT, R, F)


def hover_thrust() -> float:
    return G * (M + ML) / M


def swing_energy(world: World) -> float:
    """Load kinetic plus potential energy above the lowest point of a pinned pendulum [J]."""
    v = world.v_L_I
    low = world.p_I[2] - world.params.cable_length_m
    return 0.5 * ML * float(v @ v) + ML * G * (float(world.p_L_I[2]) - low)


def displaced(world: World, angle: float) -> None:
    """Put the load at ``angle`` [rad] from the vertical in the east-up plane, at rest."""
    p = world.p_I
    r = world.params.cable_length_m
    world.set_state(p, p_L_I=(p[0] + r * math.sin(angle), p[1], p[2] - r * math.cos(angle)))


# --- pendulum with a fixed pivot -------------------------------------------------------------


@pytest.mark.parametrize("amplitude_deg", [5.0, 45.0, 89.0], ids=["5deg", "45deg", "89deg"])
def test_free_pendulum_keeps_its_energy_over_20_s(amplitude_deg: float) -> None:
    world = make_world(pinned=True)
    displaced(world, math.radians(amplitude_deg))
    e0 = swing_energy(world)
    energies = []
    for _ in range(40):
        run(world, 0.5, 0.0)
        energies.append(swing_energy(world))
    assert world.t == pytest.approx(20.0)
    assert max(abs(e - e0) for e in energies) <= 0.005 * e0
    assert world.slack_events == 0


def measured_period(world: World, seconds: float) -> float:
    """Mean period from the upward zero crossings of the load's east offset [s]."""
    crossings = []
    prev = float(world.p_L_I[0])
    for _ in range(round(seconds / DT)):
        world.step(DT, LEVEL, 0.0)
        x = float(world.p_L_I[0])
        if prev < 0.0 <= x:
            crossings.append(world.t - DT * x / (x - prev))
        prev = x
    return float(np.mean(np.diff(crossings)))


@pytest.mark.parametrize("length", [0.5, 1.5, 4.0], ids=["l=0.5", "l=1.5", "l=4"])
def test_small_swing_has_the_small_angle_period(length: float) -> None:
    world = make_world(pinned=True, length=length)
    displaced(world, math.radians(2.0))
    period = measured_period(world, 12.0 * math.sqrt(length / G) * 2 * math.pi)
    assert period == pytest.approx(2 * math.pi * math.sqrt(length / G), rel=2e-4)


def test_large_swing_has_the_elliptic_period() -> None:
    amplitude = math.radians(60.0)
    world = make_world(pinned=True)
    displaced(world, amplitude)
    exact = 4 * math.sqrt(L / G) * float(ellipk(math.sin(amplitude / 2) ** 2))
    period = measured_period(world, 10.0)
    assert period == pytest.approx(exact, rel=1e-4)
    assert period > 1.07 * 2 * math.pi * math.sqrt(L / G)  # 60 deg: 7.3 % longer than small


@pytest.mark.parametrize("alpha_deg", [20.0, 45.0, 70.0], ids=["20deg", "45deg", "70deg"])
def test_conical_pendulum_tension_and_rotation_rate(alpha_deg: float) -> None:
    alpha = math.radians(alpha_deg)
    world = make_world(pinned=True)
    p = world.p_I
    speed = math.sqrt(G * L * math.sin(alpha) * math.tan(alpha))
    world.set_state(
        p,
        p_L_I=(p[0] + L * math.sin(alpha), p[1], p[2] - L * math.cos(alpha)),
        v_L_I=(0.0, speed, 0.0),
    )
    omega = math.sqrt(G / (L * math.cos(alpha)))
    assert world.tension_n == pytest.approx(ML * G / math.cos(alpha), rel=1e-9)
    run(world, 3.0, 0.0)
    r = world.p_L_I - world.p_I
    assert math.acos(-r[2] / L) == pytest.approx(alpha, abs=1e-6)
    assert math.atan2(r[1], r[0]) == pytest.approx(
        math.remainder(omega * 3.0, 2 * math.pi), abs=1e-6
    )
    assert world.tension_n == pytest.approx(ML * G / math.cos(alpha), rel=1e-6)
    # n rotates about the vertical at omega: |n_dot| = omega sin(alpha)
    truth = world.load_truth(7.0)
    assert float(np.linalg.norm(truth.ndot_I)) == pytest.approx(omega * math.sin(alpha), rel=1e-6)
    assert truth.eta_L == pytest.approx(world.load_angles)
    assert truth.t == 7.0 and truth.tension_n == world.tension_n


def test_pendulum_released_above_the_pivot_plane_falls_free() -> None:
    # from rest at 120 deg the taut cable would need a tension m_L g cos(120 deg) < 0
    world = make_world(pinned=True)
    displaced(world, math.radians(120.0))
    z0 = float(world.p_L_I[2])
    run(world, 0.1, 0.0)
    assert world.slack_events == 1 and world.mode is LoadMode.SLACK
    assert world.p_L_I[2] == pytest.approx(z0 - 0.5 * G * 0.01, abs=1e-9)
    assert world.tension_n == 0.0
    run(world, 1.0, 0.0)  # it falls until the cable catches it again
    assert world.mode is LoadMode.TAUT
    assert float(np.linalg.norm(world.p_L_I - world.p_I)) == pytest.approx(L, abs=1e-12)


# --- the vehicle flying with its load ---------------------------------------------------------


def test_tension_at_rest_is_the_load_weight() -> None:
    world = make_world(pinned=True)
    assert world.tension_n == pytest.approx(ML * G, rel=1e-12)
    run(world, 2.0, 0.0)
    assert world.tension_n == pytest.approx(ML * G, rel=1e-12)
    assert world.load_angles == pytest.approx((0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize("load_kg", [0.1, 0.5, 2.0], ids=["0.1kg", "0.5kg", "2kg"])
def test_hovering_vehicle_with_a_hanging_load_stays_put(load_kg: float) -> None:
    params = PhysicsParams(M, load_kg, L, 0.3, 0.05, 400.0, G)
    world = World(params, still_target(), Wind(WindParams()), (3.0, -2.0, 10.0))
    for _ in range(round(10.0 / DT)):
        world.step(DT, LEVEL, G * (M + load_kg) / M)
    assert world.p_I == pytest.approx([3.0, -2.0, 10.0], abs=1e-9)
    assert world.p_L_I == pytest.approx([3.0, -2.0, 10.0 - L], abs=1e-9)
    assert world.v_I == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert world.a_I == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert world.tension_n == pytest.approx(load_kg * G, rel=1e-9)


def test_too_little_thrust_sinks_at_the_closed_form_rate() -> None:
    world = make_world()
    run(world, 2.0, G)  # thrust carries the vehicle only: (m + m_L) z'' = -m_L g
    sink = -ML * G / (M + ML)
    assert world.v_I[2] == pytest.approx(sink * 2.0, rel=1e-9)
    assert world.p_I[2] == pytest.approx(20.0 + 0.5 * sink * 4.0, rel=1e-9)
    assert world.tension_n == pytest.approx(ML * (G + sink), rel=1e-9)


@pytest.mark.parametrize("accel", [0.5, 2.0, 4.0], ids=["0.5", "2", "4"])
def test_accelerating_vehicle_trails_the_load_at_atan_a_over_g(accel: float) -> None:
    beta = math.atan2(accel, G)
    world = make_world()
    p = world.p_I
    world.set_state(p, p_L_I=(p[0] - L * math.sin(beta), p[1], p[2] - L * math.cos(beta)))
    F = (M + ML) * math.hypot(accel, G) / M
    run(world, 4.0, F, rot_y(beta))  # pitch forward by beta: thrust along (a, 0, g)
    phi_L, theta_L = world.load_angles
    assert theta_L == pytest.approx(beta, abs=1e-9)
    assert phi_L == pytest.approx(0.0, abs=1e-12)
    assert world.a_I == pytest.approx([accel, 0.0, 0.0], abs=1e-9)
    assert world.p_I[0] == pytest.approx(0.5 * accel * 16.0, rel=1e-9)
    assert world.tension_n == pytest.approx(ML * math.hypot(accel, G), rel=1e-9)


def test_accelerating_from_a_hanging_load_swings_about_atan_a_over_g() -> None:
    accel = 2.0
    beta = math.atan2(accel, G)
    world = make_world()
    F = (M + ML) * math.hypot(accel, G) / M
    angles = []
    for _ in range(round(8.0 / DT)):
        world.step(DT, rot_y(beta), F)
        angles.append(world.load_angles[1])
    # the relative motion is a pendulum in the uniform field F R e3, released beta off it
    assert max(angles) == pytest.approx(2 * beta, rel=1e-3)
    assert min(angles) == pytest.approx(0.0, abs=1e-3)


def test_drag_carries_the_centre_of_mass_to_the_wind_speed() -> None:
    # equal drag per mass k on both bodies: the tension is internal, so the centre of mass obeys
    # v_cm' = -k (v_cm - w) exactly, and the relative motion is not excited: no swing
    k, wind = 0.5, np.array([3.0, -2.0, 0.0])
    world = make_world(drag_v=k * M, drag_l=k * ML, wind=WindParams(tuple(wind)))
    for t in (1.0, 2.0, 4.0):
        run(world, 1.0 if t < 2.5 else 2.0, hover_thrust())
        v_cm = (M * world.v_I + ML * world.v_L_I) / (M + ML)
        assert v_cm == pytest.approx(wind * (1 - math.exp(-k * t)), abs=1e-9)
    assert world.load_angles == pytest.approx((0.0, 0.0), abs=1e-9)


def test_free_vehicle_swinging_its_load_balances_energy_with_the_thrust_work() -> None:
    # the tension does no net work on the pair: E(t) - E(0) = integral of m F R e3 . v dt
    world = make_world()
    displaced(world, math.radians(40.0))
    R = euler_to_matrix(0.1, -0.2, 0.0)
    F = hover_thrust()

    def energy() -> float:
        v, vL = world.v_I, world.v_L_I
        kinetic = 0.5 * M * float(v @ v) + 0.5 * ML * float(vL @ vL)
        return kinetic + G * (M * float(world.p_I[2]) + ML * float(world.p_L_I[2]))

    def power() -> float:
        return M * F * float(R[:, 2] @ world.v_I)

    e0, work, p_prev = energy(), 0.0, power()
    for _ in range(round(10.0 / DT)):
        world.step(DT, R, F)
        p_now = power()
        work += 0.5 * DT * (p_prev + p_now)
        p_prev = p_now
    assert abs(work) > 10.0  # the thrust did real work
    assert energy() - e0 == pytest.approx(work, abs=1e-3 * ML * G * L)


def test_constraint_holds_through_gusty_manoeuvres() -> None:
    world = make_world(drag_v=0.3, drag_l=0.05, wind=WindParams((3.0, -1.0, 0.0), 1.5, 1.0, 4))
    for k in range(round(10.0 / DT)):
        R = euler_to_matrix(0.3 * math.cos(1.3 * k * DT), 0.4 * math.sin(2.0 * k * DT), 0.0)
        world.step(DT, R, hover_thrust() * 1.1)
        if world.mode is LoadMode.TAUT:
            assert float(np.linalg.norm(world.p_L_I - world.p_I)) == pytest.approx(L, abs=1e-12)
    assert float(np.linalg.norm(world.p_L_I - world.p_I)) <= L * (1 + 1e-12)


# --- slack cable ----------------------------------------------------------------------------


def test_free_fall_without_drag_keeps_zero_tension_and_no_slack() -> None:
    world = make_world()
    for _ in range(200):
        world.step(DT, LEVEL, 0.0)
        assert world.tension_n == pytest.approx(0.0, abs=1e-9)
        assert world.a_I == pytest.approx([0.0, 0.0, -G], abs=1e-9)
    assert world.slack_events == 0
    assert world.mode is LoadMode.TAUT


def test_free_fall_with_drag_goes_slack_then_retensions() -> None:
    # the load's drag per mass (0.2 /s) exceeds the vehicle's (0.075 /s): the vehicle falls
    # onto its load, which would need a negative tension
    world = make_world(drag_v=0.3, drag_l=0.1)
    run(world, 1.0, hover_thrust())
    for _ in range(round(1.0 / DT)):
        world.step(DT, LEVEL, 0.0)
        assert world.tension_n >= 0.0
        assert float(np.linalg.norm(world.p_L_I - world.p_I)) <= L * (1 + 1e-12)
    assert world.slack_events == 1
    assert world.mode is LoadMode.SLACK
    assert world.tension_n == 0.0
    assert float(np.linalg.norm(world.p_L_I - world.p_I)) < L
    run(world, 2.0, 1.5 * hover_thrust())
    assert world.mode is LoadMode.TAUT
    assert float(np.linalg.norm(world.p_L_I - world.p_I)) == pytest.approx(L, abs=1e-12)
    assert world.tension_n > 0.0
    assert world.slack_events == 1


def test_vehicle_on_the_ground_stays_put_then_lifts_its_load() -> None:
    world = make_world(p0=(1.0, 2.0, 0.0))
    assert world.mode is LoadMode.SLACK
    assert world.p_L_I == pytest.approx([1.0, 2.0, 0.0])
    run(world, 1.0, 0.9 * G)
    assert world.p_I == pytest.approx([1.0, 2.0, 0.0]) and world.on_ground
    lifted = False
    for _ in range(round(4.0 / DT)):
        world.step(DT, LEVEL, 1.3 * hover_thrust())
        if world.p_I[2] < L:
            assert world.p_L_I[2] == 0.0 and world.tension_n == 0.0
        lifted = lifted or world.p_L_I[2] > 0.1
    assert lifted and world.mode is LoadMode.TAUT
    assert world.slack_events == 0


# --- release, ballistic fall and landing -------------------------------------------------------


def released_moving_load(world: World, alpha: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Load at angle alpha east of the pinned vehicle moving at ``speed`` along the swing."""
    p = world.p_I
    pL = (p[0] + L * math.sin(alpha), p[1], p[2] - L * math.cos(alpha))
    vL = (speed * math.cos(alpha), 0.0, speed * math.sin(alpha))
    world.set_state(p, p_L_I=pL, v_L_I=vL)
    world.release()
    return np.array(pL), np.array(vL)


def test_ballistic_fall_without_drag_matches_the_parabola() -> None:
    world = make_world(pinned=True)
    p0, v0 = released_moving_load(world, math.radians(30.0), 3.0)
    for k in range(1, 401):
        world.step(DT, LEVEL, 0.0)
        t = k * DT
        assert world.p_L_I[0] == pytest.approx(p0[0] + v0[0] * t, abs=1e-9)
        assert world.p_L_I[1] == pytest.approx(p0[1], abs=1e-12)
        assert world.p_L_I[2] == pytest.approx(p0[2] + v0[2] * t - 0.5 * G * t * t, abs=1e-9)
    assert world.tension_n == 0.0
    run(world, 3.0, 0.0)
    t_land = (v0[2] + math.sqrt(v0[2] ** 2 + 2 * G * p0[2])) / G
    landing = world.landing
    assert landing is not None and not landing.in_box
    assert landing.t == pytest.approx(t_land, abs=1e-5)
    assert landing.p_I == pytest.approx([p0[0] + v0[0] * t_land, 0.0, 0.0], abs=1e-4)
    assert world.mode is LoadMode.LANDED
    t_top = (v0[2] + math.sqrt(v0[2] ** 2 + 2 * G * (p0[2] - H_BOX))) / G
    crossing = world.top_crossing  # beside the box: the plane z = h, crossed before the ground
    assert crossing is not None and not crossing.in_box
    assert crossing.t == pytest.approx(t_top, abs=1e-5)
    assert crossing.p_I == pytest.approx([p0[0] + v0[0] * t_top, 0.0, H_BOX], abs=1e-4)
    assert world.p_L_I == pytest.approx(landing.p_I)


def test_fall_with_drag_in_wind_matches_the_linear_drag_solution() -> None:
    wind = (2.0, -1.0, 0.0)
    world = make_world(pinned=True, drag_l=0.05, wind=WindParams(wind))
    p0, v0 = released_moving_load(world, math.radians(20.0), 2.0)
    k = 0.05 / ML
    run(world, 1.5, 0.0)
    t = 1.5
    decay = (1 - math.exp(-k * t)) / k
    v_terminal = np.array([wind[0], wind[1], -G / k])
    expected = p0 + v_terminal * t + (v0 - v_terminal) * decay
    assert world.p_L_I == pytest.approx(expected, abs=1e-8)
    assert world.v_L_I == pytest.approx(v_terminal + (v0 - v_terminal) * math.exp(-k * t), abs=1e-8)


@pytest.mark.parametrize(
    ("target_east", "in_box"),
    [(0.2, True), (-0.2, True), (0.25, False), (0.0, True)],
    ids=["inside-east", "inside-west", "beside-the-narrow-side", "centre"],
)
def test_landing_in_the_box_or_on_the_ground(target_east: float, in_box: bool) -> None:
    world = make_world(pinned=True, p0=(0.0, 0.0, 10.0), target=still_target(target_east, 0.0))
    world.release()
    run(world, 2.0, 0.0)
    landing = world.landing
    assert landing is not None
    assert landing.in_box is in_box
    drop = 10.0 - L - (H_BOX if in_box else 0.0)
    assert landing.t == pytest.approx(math.sqrt(2 * drop / G), abs=1e-5)
    assert landing.p_I == pytest.approx([0.0, 0.0, H_BOX if in_box else 0.0], abs=1e-9)
    assert landing.box_centre_I == pytest.approx([target_east, 0.0, H_BOX])
    assert landing.miss_distance_m == pytest.approx(abs(target_east))
    crossing = world.top_crossing  # the box top's plane, in the box or beside it
    assert crossing is not None and crossing.in_box is in_box
    assert crossing.t == pytest.approx(math.sqrt(2 * (10.0 - L - H_BOX) / G), abs=1e-5)
    assert crossing.p_I == pytest.approx([0.0, 0.0, H_BOX], abs=1e-9)


def test_landing_on_a_moving_box_uses_its_position_at_that_instant() -> None:
    # north at 2 m/s after a 0.4 s ramp at 5 m/s^2: y(t) = y0 + 2 (t - 0.2) for t >= 0.4
    motion = TargetMotion(
        max_accel_mps2=5.0, segments=(DriveSegment(100.0, 2.0, 0.0),), start_I=(0.0, -10.0)
    )
    world = make_world(pinned=True, p0=(0.0, 0.0, 6.0), target=GroundTarget(motion, BOX, H_BOX))
    t_fall = math.sqrt(2 * (6.0 - L - H_BOX) / G)
    t_release = 0.2 + 10.1 / 2.0 - t_fall  # box centre at y = 0.1 when the load arrives
    run(world, round(t_release / DT) * DT, 0.0)
    world.release()
    run(world, 1.5, 0.0)
    landing = world.landing
    assert landing is not None and landing.in_box
    y_box = -10.0 + 2.0 * (landing.t - 0.2)
    assert landing.box_centre_I == pytest.approx([0.0, y_box, H_BOX], abs=1e-6)
    assert landing.miss_distance_m == pytest.approx(0.1, abs=0.01)
    offset = world.p_L_I - world.target.p_I
    assert offset == pytest.approx([0.0, -y_box, 0.0], abs=1e-6)  # rides with the box


def test_release_twice_is_harmless_and_frees_the_vehicle() -> None:
    world = make_world()
    world.release()
    world.release()
    run(world, 0.5, hover_thrust())
    assert world.released and world.tension_n == 0.0
    # the vehicle alone now climbs at F - g
    assert world.a_I == pytest.approx([0.0, 0.0, hover_thrust() - G], abs=1e-9)


# --- stepping and inputs --------------------------------------------------------------------


def test_a_long_step_is_split_into_the_fixed_sub_steps() -> None:
    a, b = make_world(pinned=True), make_world(pinned=True)
    displaced(a, 0.5)
    displaced(b, 0.5)
    a.step(0.01, LEVEL, 0.0)
    for _ in range(4):
        b.step(0.0025, LEVEL, 0.0)
    assert a.t == pytest.approx(0.01) and b.t == pytest.approx(0.01)
    assert a.p_L_I == pytest.approx(b.p_L_I, abs=1e-12)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda w: w.step(0.0, LEVEL, 1.0), "dt"),
        (lambda w: w.step(DT, LEVEL, math.nan), "thrust_accel_mps2"),
        (lambda w: w.set_state((0, 0, 5), p_L_I=(0, 0, 2)), "cable length"),
        (lambda w: w.set_state((0, 0, -1)), "p_I z"),
        (lambda w: w.set_state((0, 0, 5, 1)), "p_I"),
    ],
    ids=["zero-dt", "nan-thrust", "load-too-far", "vehicle-underground", "four-numbers"],
)
def test_bad_input_is_refused_with_a_clear_message(
    call: Callable[[World], object], match: str
) -> None:
    world = make_world()
    with pytest.raises(ValueError, match=match):
        call(world)


def test_physics_below_200_hz_is_refused() -> None:
    with pytest.raises(ValueError, match="physics_hz"):
        PhysicsParams(M, ML, L, physics_hz=100.0)


def test_world_from_the_shipped_config() -> None:
    cfg = load_config()
    world = World.from_config(cfg, p_I0=(0.0, 0.0, 5.0))
    assert world.params.load_mass_kg == cfg.load.mass_kg
    assert world.wind.value == pytest.approx(cfg.sim.wind.mean_mps, abs=3.0)
    assert world.target.p_I == pytest.approx([*cfg.sim.target.start_m, cfg.target.height_m])


# --- wind -------------------------------------------------------------------------------------


def test_wind_without_gusts_is_its_mean() -> None:
    wind = Wind(WindParams((1.0, -2.0, 0.5), 0.0))
    for _ in range(100):
        wind.step(0.01)
        assert wind.value == (1.0, -2.0, 0.5)


@pytest.mark.parametrize("dt", [0.02, 0.5], ids=["dt=0.02", "dt=0.5"])
def test_gusts_have_the_configured_intensity_and_correlation(dt: float) -> None:
    sigma, tau = 0.8, 2.0
    wind = Wind(WindParams((0.0, 0.0, 0.0), sigma, tau, seed=3))
    samples = []
    for _ in range(round(2000.0 * tau / dt)):
        wind.step(dt)
        samples.append(wind.value)
    w = np.array(samples)
    assert w[:, 0].std() == pytest.approx(sigma, rel=0.1)
    assert w[:, 1].std() == pytest.approx(sigma, rel=0.1)
    assert w[:, 2].std() == pytest.approx(0.5 * sigma, rel=0.1)
    lag = round(tau / dt)
    x = w[:, 0] - w[:, 0].mean()
    rho = float(np.mean(x[:-lag] * x[lag:]) / np.var(x))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)


def test_same_wind_seed_same_gusts() -> None:
    a, b, c = (Wind(WindParams((0, 0, 0), 1.0, 1.0, seed=s)) for s in (5, 5, 6))
    for _ in range(5000):
        for wind in (a, b, c):
            wind.step(0.0025)
    assert a.value == b.value
    assert a.value != c.value
