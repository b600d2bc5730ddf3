"""Frame conversions against hand-computed values (ENU/FLU inside, NED/FRD at the MAVLink edge)."""

import math

import numpy as np
import pytest

from uavdrop.model import frames


@pytest.mark.parametrize(
    ("enu", "ned"),
    [
        ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),  # east
        ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0)),  # north
        ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0)),  # up
    ],
    ids=["east", "north", "up"],
)
def test_enu_ned_vectors(enu: tuple[float, ...], ned: tuple[float, ...]) -> None:
    assert frames.enu_to_ned(np.array(enu)) == pytest.approx(ned)
    assert frames.ned_to_enu(np.array(ned)) == pytest.approx(enu)


@pytest.mark.parametrize(
    ("rpy_enu", "rpy_ned"),
    [
        ((0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0)),  # facing north
        ((0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2)),  # facing east
        ((0.1, 0.0, math.pi / 2), (0.1, 0.0, 0.0)),  # right side down in both
        ((0.0, 0.2, math.pi / 2), (0.0, -0.2, 0.0)),  # FLU pitch + is nose down, FRD pitch + is up
    ],
    ids=["north", "east", "roll", "pitch"],
)
def test_euler_enu_ned(
    rpy_enu: tuple[float, float, float], rpy_ned: tuple[float, float, float]
) -> None:
    got = frames.euler_enu_to_ned(*rpy_enu)
    assert got == pytest.approx(rpy_ned, abs=1e-12)
    assert frames.euler_ned_to_enu(*got) == pytest.approx(rpy_enu, abs=1e-12)


def test_positive_flu_pitch_tilts_thrust_forward() -> None:
    thrust_dir = frames.euler_to_matrix(0.0, 0.3, 0.0) @ np.array([0.0, 0.0, 1.0])
    assert thrust_dir[0] == pytest.approx(math.sin(0.3))


def test_quaternion_round_trip_is_unit() -> None:
    q = frames.quaternion_from_euler(0.3, -0.2, 2.5)
    assert math.fsum(c * c for c in q) == pytest.approx(1.0, abs=1e-12)
    assert frames.euler_from_quaternion(q) == pytest.approx((0.3, -0.2, 2.5))


@pytest.mark.parametrize(
    ("phi", "theta", "n"),
    [
        (0.0, 0.0, (0.0, 0.0, -1.0)),
        (math.pi / 2, 0.0, (0.0, 1.0, 0.0)),
        (0.0, math.pi / 2, (-1.0, 0.0, 0.0)),
    ],
    ids=["hanging", "phi90", "theta90"],
)
def test_cable_unit_vector_eq2(phi: float, theta: float, n: tuple[float, float, float]) -> None:
    assert frames.cable_unit_vector(phi, theta) == pytest.approx(n, abs=1e-12)


def test_load_angles_and_rates_invert_eq2_eq3() -> None:
    phi, theta, dphi, dtheta = 0.2, -0.3, 0.5, -0.7
    assert frames.load_angles(frames.cable_unit_vector(phi, theta)) == pytest.approx((phi, theta))
    h = 1e-6
    ndot = (
        frames.cable_unit_vector(phi + dphi * h, theta + dtheta * h)
        - frames.cable_unit_vector(phi - dphi * h, theta - dtheta * h)
    ) / (2 * h)
    assert frames.load_angle_jacobian(phi, theta) @ np.array([dphi, dtheta]) == pytest.approx(ndot)
    assert frames.load_angle_rates(phi, theta, ndot) == pytest.approx((dphi, dtheta), rel=1e-6)


@pytest.mark.parametrize(
    "rpy", [(0.1, 0.2, 0.3), (-1.0, 1.2, -3.0), (0.5, -0.4, 2.9)], ids=["small", "large", "mixed"]
)
def test_euler_matrix_is_yaw_pitch_roll_composition(rpy: tuple[float, float, float]) -> None:
    roll, pitch, yaw = rpy
    expected = frames.rot_z(yaw) @ frames.rot_y(pitch) @ frames.rot_x(roll)
    assert frames.euler_to_matrix(*rpy) == pytest.approx(expected, abs=1e-15)
    assert frames.matrix_to_euler(expected) == pytest.approx(rpy)
