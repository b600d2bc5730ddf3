"""Frames and rotations: ENU inertial I, body B (FLU), and the NED/FRD frames of the autopilot.

Only the MAVLink edge (``links/``) and the simulated autopilot, which speaks for ArduPilot, call
the ``*_ned`` converters; everything else works in ENU/FLU. Angles in radians.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]

# x_NED = T_NED_ENU @ x_ENU (and back: the matrix is its own inverse).
T_NED_ENU: Vec = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# x_FLU = T_FLU_FRD @ x_FRD (its own inverse too).
T_FLU_FRD: Vec = np.diag([1.0, -1.0, -1.0])


def rot_x(a: float) -> Vec:
    """Rotation by ``a`` [rad] about x."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> Vec:
    """Rotation by ``a`` [rad] about y."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> Vec:
    """Rotation by ``a`` [rad] about z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_matrix(roll: float, pitch: float, yaw: float) -> Vec:
    """Z-Y-X Euler angles [rad] to the rotation matrix R (the paper's ^I R_B for ENU/FLU).

    Written out as Rz(yaw) Ry(pitch) Rx(roll): called on every physics step and message.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_euler(R: Vec) -> tuple[float, float, float]:
    """Rotation matrix to Z-Y-X Euler angles (roll, pitch, yaw) [rad]."""
    pitch = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi) [rad]."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def enu_to_ned(v: Vec) -> Vec:
    """A vector in ENU to NED."""
    out: Vec = T_NED_ENU @ np.asarray(v, dtype=float)
    return out


def ned_to_enu(v: Vec) -> Vec:
    """A vector in NED to ENU."""
    out: Vec = T_NED_ENU @ np.asarray(v, dtype=float)
    return out


def euler_enu_to_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """ENU/FLU Euler angles of the body to NED/FRD Euler angles (as ArduPilot reports them)."""
    R_ned_frd = T_NED_ENU @ euler_to_matrix(roll, pitch, yaw) @ T_FLU_FRD
    return matrix_to_euler(R_ned_frd)


def euler_ned_to_enu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """NED/FRD Euler angles (ArduPilot's ATTITUDE) to ENU/FLU Euler angles."""
    R_enu_flu = T_NED_ENU @ euler_to_matrix(roll, pitch, yaw) @ T_FLU_FRD
    return matrix_to_euler(R_enu_flu)


def euler_rates(rpy: tuple[float, float, float], omega_B: Vec) -> tuple[float, float, float]:
    """Z-Y-X Euler angle rates [rad/s] of attitude ``rpy`` [rad] turning at body rates
    ``omega_B`` (3,) [rad/s], in the same frames (ENU/FLU or NED/FRD alike)."""
    roll, pitch = rpy[0], rpy[1]
    p, q, r = (float(w) for w in omega_B)
    sr, cr = math.sin(roll), math.cos(roll)
    turn = q * sr + r * cr
    return p + turn * math.tan(pitch), q * cr - r * sr, turn / math.cos(pitch)


def quaternion_from_euler(
    roll: float, pitch: float, yaw: float
) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of Z-Y-X Euler angles [rad], in the same frames."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """Z-Y-X Euler angles [rad] of quaternion (w, x, y, z), which is normalised first."""
    w, x, y, z = q
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def cable_unit_vector(phi_L: float, theta_L: float) -> Vec:
    """Eq. 2: the cable unit vector n_I of load angles (phi_L about x, then theta_L about y)."""
    return np.array(
        [
            -math.sin(theta_L) * math.cos(phi_L),
            math.sin(phi_L),
            -math.cos(theta_L) * math.cos(phi_L),
        ]
    )


def load_angles(n_I: Vec) -> tuple[float, float]:
    """Inverse of Eq. 2: (phi_L, theta_L) [rad] of a cable unit vector n_I (normalised first)."""
    n = np.asarray(n_I, dtype=float) / float(np.linalg.norm(n_I))
    phi_L = math.asin(max(-1.0, min(1.0, float(n[1]))))
    theta_L = math.atan2(-float(n[0]), -float(n[2]))
    return phi_L, theta_L


def load_angle_jacobian(phi_L: float, theta_L: float) -> Vec:
    """Eq. 3: J with n_dot_I = J @ eta_dot_L, shape (3, 2)."""
    sp, cp = math.sin(phi_L), math.cos(phi_L)
    st, ct = math.sin(theta_L), math.cos(theta_L)
    return np.array([[st * sp, -ct * cp], [cp, 0.0], [ct * sp, st * cp]])


def load_angle_rates(phi_L: float, theta_L: float, ndot_I: Vec) -> tuple[float, float]:
    """Eta_dot_L [rad/s] from n_dot_I by least squares through Eq. 3."""
    J = load_angle_jacobian(phi_L, theta_L)
    sol = np.linalg.lstsq(J, np.asarray(ndot_I, dtype=float), rcond=None)[0]
    return float(sol[0]), float(sol[1])
