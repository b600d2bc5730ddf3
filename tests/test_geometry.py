"""Camera geometry against pixels and points worked out by hand (perception/geometry.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uavdrop.config import CameraConfig, load_config
from uavdrop.model.frames import cable_unit_vector, euler_to_matrix, rot_y, rot_z
from uavdrop.perception.geometry import CameraModel, NoIntersection

FX, FY, CX, CY = 420.0, 410.0, 320.0, 240.0
NO_DIST = (0.0, 0.0, 0.0, 0.0, 0.0)


def camera_config(
    distortion: tuple[float, float, float, float, float] = NO_DIST,
    p_C_B: tuple[float, float, float] = (0.0, 0.0, 0.0),
    mount_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> CameraConfig:
    return dataclasses.replace(
        load_config().camera,
        width_px=640,
        height_px=480,
        fx_px=FX,
        fy_px=FY,
        cx_px=CX,
        cy_px=CY,
        distortion=distortion,
        p_C_B_m=p_C_B,
        mount_rpy_deg=mount_deg,
    )


LEVEL = np.eye(3)
ABOVE_5M = np.array([0.0, 0.0, 5.0])


@pytest.mark.parametrize(
    ("yaw_deg", "point", "expected_uv"),
    [
        (0.0, (0.0, 0.0, 0.0), (CX, CY)),
        # yaw 0: body forward = east = image up; body left = north = image left.
        (0.0, (1.0, 0.0, 0.0), (CX, CY - FY * 1 / 5)),
        (0.0, (0.0, 1.0, 0.0), (CX - FX * 1 / 5, CY)),
        (0.0, (0.5, -2.0, 0.0), (CX + FX * 2 / 5, CY - FY * 0.5 / 5)),
        # yaw 90 deg: body forward = north = image up; east is to the body's right.
        (90.0, (0.0, 1.0, 0.0), (CX, CY - FY * 1 / 5)),
        (90.0, (1.0, 0.0, 0.0), (CX + FX * 1 / 5, CY)),
        # a point 1 m up is 4 m from the camera.
        (0.0, (1.0, 0.0, 1.0), (CX, CY - FY * 1 / 4)),
    ],
    ids=["nadir", "east-fwd", "north-left", "south-east", "yaw90-north", "yaw90-east", "raised"],
)
def test_project_matches_hand_pinhole(
    yaw_deg: float, point: tuple[float, float, float], expected_uv: tuple[float, float]
) -> None:
    cam = CameraModel.from_config(camera_config())
    proj = cam.project(np.array([point]), ABOVE_5M, rot_z(math.radians(yaw_deg)))
    np.testing.assert_allclose(proj.pixels[0], expected_uv, atol=1e-9)
    assert proj.in_front[0]
    assert proj.in_image[0]


def test_project_uses_the_camera_offset_in_the_body() -> None:
    # camera 0.2 m ahead (east at yaw 0) of the centre of mass and 0.1 m below it.
    cam = CameraModel.from_config(camera_config(p_C_B=(0.2, 0.0, -0.1)))
    proj = cam.project(np.array([[0.0, 0.0, 0.0]]), ABOVE_5M, LEVEL)
    # the origin is 0.2 m behind the camera (image down) and 4.9 m below it.
    np.testing.assert_allclose(proj.pixels[0], (CX, CY + FY * 0.2 / 4.9), atol=1e-9)


def test_mount_pitch_rotates_the_view_about_body_y() -> None:
    # +30 deg about body y (FLU) turns the optical axis -z_B into (-sin 30, 0, -cos 30): aft.
    cam = CameraModel.from_config(camera_config(mount_deg=(0.0, 30.0, 0.0)))
    axis_B = cam.R_B_C[:, 2]
    np.testing.assert_allclose(axis_B, rot_y(math.radians(30.0)) @ np.array([0.0, 0.0, -1.0]))
    # so the image centre looks at the ground 5 tan(30) m behind (x < 0 at yaw 0).
    ground = cam.ground_point_from_pixel((CX, CY), ABOVE_5M, LEVEL, 0.0)
    assert not isinstance(ground, NoIntersection)
    np.testing.assert_allclose(ground, (-5 * math.tan(math.radians(30.0)), 0.0, 0.0), atol=1e-9)


def opencv_distort(
    x: float, y: float, d: tuple[float, float, float, float, float]
) -> tuple[float, float]:
    """OpenCV's distortion model written out (k1, k2, p1, p2, k3) on normalised coordinates."""
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


DIST = (-0.12, 0.03, 0.002, -0.0015, -0.004)


@pytest.mark.parametrize(
    "point",
    [(1.0, 0.0, 0.0), (1.5, 2.0, 0.0), (-2.0, -1.0, 0.0), (0.3, 0.2, 1.0)],
    ids=["fwd", "fwd-left", "back-right", "raised"],
)
def test_project_matches_opencv_distortion_formula(point: tuple[float, float, float]) -> None:
    cam = CameraModel.from_config(camera_config(distortion=DIST))
    east, north, up = point
    # camera frame for yaw 0, level: x_C = -y_B = -north, y_C = -x_B = -east, z_C = 5 - up.
    z = 5.0 - up
    xd, yd = opencv_distort(-north / z, -east / z, DIST)
    proj = cam.project(np.array([point]), ABOVE_5M, LEVEL)
    np.testing.assert_allclose(proj.pixels[0], (CX + FX * xd, CY + FY * yd), atol=1e-9)


def test_points_behind_the_camera_are_flagged() -> None:
    cam = CameraModel.from_config(camera_config())
    proj = cam.project(
        np.array([[0.0, 0.0, 6.0], [0.0, 0.0, 0.0], [30.0, 0.0, 0.0]]), ABOVE_5M, LEVEL
    )
    assert proj.in_front.tolist() == [False, True, True]
    assert proj.in_image.tolist() == [False, True, False]
    assert np.all(np.isnan(proj.pixels[0]))


POSES = {
    "level-hover": ((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    "rolled-yawed": ((3.0, -2.0, 6.0), (12.0, -5.0, 70.0), (0.0, 0.0, 0.0)),
    "pitched-high": ((-10.0, 4.0, 12.0), (-3.0, 20.0, -135.0), (0.0, 0.0, 0.0)),
    "mount-tilted": ((1.0, 1.0, 4.0), (5.0, 5.0, 200.0), (4.0, -8.0, 3.0)),
}


@pytest.mark.parametrize("pose", list(POSES.values()), ids=list(POSES))
@pytest.mark.parametrize("h", [0.0, 0.4], ids=["ground", "box-top"])
def test_pixel_to_plane_recovers_the_point(
    pose: tuple[tuple[float, ...], tuple[float, ...], tuple[float, float, float]], h: float
) -> None:
    p, rpy_deg, mount = pose
    cam = CameraModel.from_config(
        camera_config(distortion=DIST, p_C_B=(0.15, 0.02, -0.05), mount_deg=mount)
    )
    R = euler_to_matrix(*np.radians(rpy_deg))
    p_I = np.array(p)
    # points on the plane around the spot under the camera
    centre = cam.ground_point_from_pixel((CX, CY), p_I, R, h)
    assert not isinstance(centre, NoIntersection)
    offsets = [(0.0, 0.0), (0.8, -0.3), (-0.5, 1.1), (1.2, 0.9)]
    for dx, dy in offsets:
        point = centre + np.array([dx, dy, 0.0])
        uv = cam.project(point, p_I, R).pixels[0]
        back = cam.ground_point_from_pixel(uv, p_I, R, h)
        assert not isinstance(back, NoIntersection)
        np.testing.assert_allclose(back, point, atol=1e-6)


def test_load_straight_below_maps_to_its_pixel_and_back() -> None:
    cfg = load_config().camera  # the shipped camera: offset mount and barrel distortion
    cam = CameraModel.from_config(cfg)
    length = 1.5
    p_I = np.array([2.0, 3.0, 5.0])
    p_L = p_I + length * np.array([0.0, 0.0, -1.0])
    # the load relative to the camera, in C (yaw 0, level): x_C = -(y_L - y_C),
    # y_C = -(x_L - x_C), z_C = -(z_L - z_C).
    cx_B, cy_B, cz_B = cfg.p_C_B_m
    x_c, y_c, z_c = -(0.0 - cy_B), -(0.0 - cx_B), -(-length - cz_B)
    xd, yd = opencv_distort(x_c / z_c, y_c / z_c, cfg.distortion)
    expected = (cfg.cx_px + cfg.fx_px * xd, cfg.cy_px + cfg.fy_px * yd)
    uv = cam.project(p_L, p_I, LEVEL).pixels[0]
    np.testing.assert_allclose(uv, expected, atol=1e-9)
    n_I = cam.cable_vector_from_pixel(uv, p_I, LEVEL, length)
    assert not isinstance(n_I, NoIntersection)
    np.testing.assert_allclose(n_I, (0.0, 0.0, -1.0), atol=1e-7)


@pytest.mark.parametrize(
    ("phi_deg", "theta_deg", "rpy_deg"),
    [
        (10.0, 0.0, (0.0, 0.0, 0.0)),
        (0.0, -15.0, (0.0, 0.0, 45.0)),
        (20.0, 25.0, (8.0, -6.0, 120.0)),
        (-30.0, 10.0, (-12.0, 5.0, -80.0)),
    ],
    ids=["phi10", "theta-15-yaw45", "both-tilted", "large-swing"],
)
def test_tilted_cable_vectors_round_trip(
    phi_deg: float, theta_deg: float, rpy_deg: tuple[float, float, float]
) -> None:
    cam = CameraModel.from_config(load_config().camera)
    length = 1.5
    p_I = np.array([-4.0, 1.0, 6.0])
    R = euler_to_matrix(*np.radians(rpy_deg))
    n_true = cable_unit_vector(math.radians(phi_deg), math.radians(theta_deg))
    proj = cam.project(p_I + length * n_true, p_I, R)
    assert proj.in_image[0]
    n_I = cam.cable_vector_from_pixel(proj.pixels[0], p_I, R, length)
    assert not isinstance(n_I, NoIntersection)
    np.testing.assert_allclose(n_I, n_true, atol=1e-7)


def test_ray_missing_the_cable_sphere_is_reported() -> None:
    # a camera 3 m ahead of the anchor looking straight down passes beside a 1.5 m sphere.
    cam = CameraModel.from_config(camera_config(p_C_B=(3.0, 0.0, 0.0)))
    result = cam.cable_vector_from_pixel((CX, CY), ABOVE_5M, LEVEL, 1.5)
    assert isinstance(result, NoIntersection)
    assert "misses the cable sphere" in result.reason


def test_cable_sphere_behind_the_camera_is_reported() -> None:
    # a camera 3 m below the anchor looking down: the whole 1.5 m sphere is above (behind) it.
    cam = CameraModel.from_config(camera_config(p_C_B=(0.0, 0.0, -3.0)))
    result = cam.cable_vector_from_pixel((CX, CY), ABOVE_5M, LEVEL, 1.5)
    assert isinstance(result, NoIntersection)
    assert "behind the camera" in result.reason


def test_ray_parallel_to_the_plane_is_reported() -> None:
    cam = CameraModel.from_config(camera_config())
    # pitched 90 deg: the optical axis is horizontal.
    result = cam.ground_point_from_pixel((CX, CY), ABOVE_5M, rot_y(math.pi / 2), 0.0)
    assert isinstance(result, NoIntersection)
    assert "parallel" in result.reason


def test_ray_pointing_away_from_the_plane_is_reported() -> None:
    cam = CameraModel.from_config(camera_config())
    result = cam.ground_point_from_pixel((CX, CY), ABOVE_5M, LEVEL, 10.0)
    assert isinstance(result, NoIntersection)
    assert "points away" in result.reason


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda cam: cam.cable_vector_from_pixel((CX, CY), ABOVE_5M, LEVEL, 0.0), "cable length"),
        (lambda cam: cam.cable_vector_from_pixel((CX,), ABOVE_5M, LEVEL, 1.5), "uv must have"),
        (lambda cam: cam.ground_point_from_pixel((CX, np.nan), ABOVE_5M, LEVEL, 0.0), "finite"),
        (lambda cam: cam.project([[0.0, 0.0]], ABOVE_5M, LEVEL), r"points_I must have shape"),
        (lambda cam: cam.project([[0.0, 0.0, 0.0]], ABOVE_5M, np.eye(2)), "R_I_B must have"),
    ],
    ids=["zero-length", "short-uv", "nan-uv", "2d-points", "bad-rotation"],
)
def test_bad_input_is_refused(call, match: str) -> None:  # type: ignore[no-untyped-def]
    cam = CameraModel.from_config(camera_config())
    with pytest.raises(ValueError, match=match):
        call(cam)


def test_a_non_rotation_mount_is_refused() -> None:
    with pytest.raises(ValueError, match="R_B_C must be a rotation"):
        CameraModel(
            np.eye(3),
            np.zeros(5),
            np.diag([1.0, 1.0, -1.0]),
            np.zeros(3),
            width_px=640,
            height_px=480,
        )
