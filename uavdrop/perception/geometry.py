"""The downward camera's geometry: pinhole + OpenCV distortion, and the camera -> body -> I chain.

Frames: inertial I (ENU), body B (FLU, origin at the vehicle's centre of mass, which is also the
cable's upper end), camera C (OpenCV: x right, y down, z along the optical axis). A pixel is
``(u, v)`` in the distorted image as the camera delivers it, OpenCV convention (the centre of the
top-left pixel is ``(0, 0)``).

The nominal nadir mount looks straight down with the top of the image towards the nose:
``z_C = -z_B``, ``x_C = -y_B`` (image right = body right), ``y_C = -x_B`` (image down = body
backwards). ``mount_rpy_deg`` of the config rotates the camera away from it about the *body*
axes (Z-Y-X, like a gimbal): ``R_B_C = euler_to_matrix(mount) @ R_B_C_NADIR``.

Back-projections that have no answer (a ray that misses the cable sphere or never reaches the
plane) return a :class:`NoIntersection` instead of a point, with a human-readable reason; callers
test ``isinstance(result, NoIntersection)``. Bad *input* (wrong shapes, non-finite numbers,
a non-positive cable length) raises :class:`ValueError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from uavdrop.config import CameraConfig
from uavdrop.model.frames import euler_to_matrix

Vec = NDArray[np.float64]

R_B_C_NADIR: Vec = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Columns x_C, y_C, z_C of the nominal nadir mount, expressed in B."""

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)
_PARALLEL_EPS = 1e-9


@dataclass(frozen=True)
class NoIntersection:
    """A back-projected ray that has no point on the requested surface; ``reason`` says why."""

    reason: str


@dataclass(frozen=True)
class Projection:
    """Pixels of projected points and which of them can be seen."""

    pixels: Vec
    """(N, 2) distorted pixel coordinates (u, v) [px]; NaN for points not in front of the camera"""
    in_front: NDArray[np.bool_]
    """(N,) whether each point lies in front of the camera (z_C > 0)"""
    in_image: NDArray[np.bool_]
    """(N,) in front and inside the image (0 <= u < width, 0 <= v < height)"""


@dataclass(frozen=True)
class Ray:
    """A viewing ray in I: the points ``origin_I + s * direction_I`` for s > 0."""

    origin_I: Vec
    """camera centre in I [m]"""
    direction_I: Vec
    """unit direction in I [-]"""


class CameraModel:
    """Pinhole camera with OpenCV distortion, mounted on the body at ``p_C_B`` with ``R_B_C``."""

    def __init__(
        self,
        K: ArrayLike,
        distortion: ArrayLike,
        R_B_C: ArrayLike,
        p_C_B: ArrayLike,
        *,
        width_px: int,
        height_px: int,
    ) -> None:
        """Intrinsics ``K`` (3x3 [px]), OpenCV ``distortion`` (k1, k2, p1, p2, k3), camera
        orientation ``R_B_C`` (columns: camera axes in B) and centre ``p_C_B`` in B [m]."""
        self.K: Vec = _checked(K, (3, 3), "K")
        self.distortion: Vec = _checked(distortion, (5,), "distortion")
        self.R_B_C: Vec = _checked(R_B_C, (3, 3), "R_B_C")
        self.p_C_B: Vec = _checked(p_C_B, (3,), "p_C_B")
        if not np.allclose(self.R_B_C.T @ self.R_B_C, np.eye(3), atol=1e-9) or not np.isclose(
            np.linalg.det(self.R_B_C), 1.0
        ):
            raise ValueError("R_B_C must be a rotation matrix (orthonormal, det +1)")
        self.width_px = int(width_px)
        self.height_px = int(height_px)

    @classmethod
    def from_config(cls, camera: CameraConfig) -> CameraModel:
        """The camera of ``[camera]`` in config.toml."""
        K = np.array(
            [
                [camera.fx_px, 0.0, camera.cx_px],
                [0.0, camera.fy_px, camera.cy_px],
                [0.0, 0.0, 1.0],
            ]
        )
        R_B_C = euler_to_matrix(*camera.mount_rpy_rad) @ R_B_C_NADIR
        return cls(
            K,
            camera.distortion,
            R_B_C,
            camera.p_C_B_m,
            width_px=camera.width_px,
            height_px=camera.height_px,
        )

    # --- poses -----------------------------------------------------------------------------

    def camera_pose_I(self, p_I: ArrayLike, R_I_B: ArrayLike) -> tuple[Vec, Vec]:
        """Camera centre c_I [m] and orientation R_I_C of a vehicle at ``p_I`` with ``R_I_B``."""
        p = _checked(p_I, (3,), "p_I")
        R = _checked(R_I_B, (3, 3), "R_I_B")
        c_I: Vec = p + R @ self.p_C_B
        R_I_C: Vec = R @ self.R_B_C
        return c_I, R_I_C

    def points_in_camera(self, points_I: ArrayLike, p_I: ArrayLike, R_I_B: ArrayLike) -> Vec:
        """Points (N, 3) given in I, expressed in C [m]."""
        pts = _checked_points(points_I, "points_I")
        c_I, R_I_C = self.camera_pose_I(p_I, R_I_B)
        out: Vec = (pts - c_I) @ R_I_C
        return out

    # --- forward ---------------------------------------------------------------------------

    def project(self, points_I: ArrayLike, p_I: ArrayLike, R_I_B: ArrayLike) -> Projection:
        """Distorted pixels of points (N, 3) in I [m] seen from a vehicle at ``p_I``, ``R_I_B``.

        Points behind the camera (z_C <= 0) get NaN pixels and ``in_front = False``: OpenCV's
        projection would fold them onto the image.
        """
        pts_C = self.points_in_camera(points_I, p_I, R_I_B)
        in_front = pts_C[:, 2] > 0.0
        pixels = np.full((len(pts_C), 2), np.nan)
        if np.any(in_front):
            uv, _ = cv2.projectPoints(
                pts_C[in_front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.distortion
            )
            pixels[in_front] = uv.reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            in_image = (
                in_front
                & (pixels[:, 0] >= 0.0)
                & (pixels[:, 0] < self.width_px)
                & (pixels[:, 1] >= 0.0)
                & (pixels[:, 1] < self.height_px)
            )
        return Projection(pixels=pixels, in_front=in_front, in_image=in_image)

    # --- backward --------------------------------------------------------------------------

    def normalized_from_pixels(self, uv: ArrayLike) -> Vec:
        """Undistorted normalised image coordinates (x/z, y/z) in C of pixels (N, 2) [px]."""
        pts = np.asarray(uv, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise ValueError(f"uv must be finite pixels of shape (N, 2), got shape {pts.shape}")
        out = cv2.undistortPoints(
            pts.reshape(-1, 1, 2),
            self.K,
            self.distortion,
            None,
            np.eye(3),
            np.eye(3),
            _UNDISTORT_CRITERIA,
        )
        result: Vec = out.reshape(-1, 2).astype(np.float64)
        return result

    def pixel_ray_I(self, uv: ArrayLike, p_I: ArrayLike, R_I_B: ArrayLike) -> Ray:
        """The viewing ray in I of pixel ``uv`` = (u, v) [px] (undistorted through OpenCV)."""
        xy = self.normalized_from_pixels(_checked(uv, (2,), "uv").reshape(1, 2))[0]
        c_I, R_I_C = self.camera_pose_I(p_I, R_I_B)
        d_C = np.array([xy[0], xy[1], 1.0])
        d_I: Vec = R_I_C @ (d_C / np.linalg.norm(d_C))
        return Ray(origin_I=c_I, direction_I=d_I)

    def cable_vector_from_pixel(
        self, uv: ArrayLike, p_I: ArrayLike, R_I_B: ArrayLike, cable_length_m: float
    ) -> Vec | NoIntersection:
        """Cable unit vector n_I (Eq. 1) of a load seen at pixel ``uv`` (Section IV-A).

        The load lies on the pixel's ray and on the sphere of radius l = ``cable_length_m`` [m]
        around the cable's upper end, the body origin ``p_I``. A ray meets a sphere at two
        parameters s1 <= s2; the load is the far root s2. The camera sits next to the anchor,
        inside the sphere (|p_C_B| < l), so s1 < 0 lies behind the camera: the mirror point on
        the other side of the anchor, which the camera cannot see. Were the camera outside the
        sphere, s1 would be where the ray enters the sphere's upper, near side, and the hanging
        load is where a downward ray leaves it: again the far, lower root. Returns
        :class:`NoIntersection` when the ray misses the sphere or the sphere lies wholly behind
        the camera.
        """
        length = float(cable_length_m)
        if not np.isfinite(length) or length <= 0.0:
            raise ValueError(
                f"cable length l must be a finite length > 0 m, got {cable_length_m!r}"
            )
        ray = self.pixel_ray_I(uv, p_I, R_I_B)
        p = _checked(p_I, (3,), "p_I")
        m = ray.origin_I - p
        b = float(ray.direction_I @ m)
        disc = b * b - (float(m @ m) - length * length)
        if disc < 0.0:
            return NoIntersection(
                f"the ray of pixel {tuple(np.round(np.asarray(uv, dtype=float), 2))} misses the "
                f"cable sphere of radius {length} m around the vehicle"
            )
        s_far = -b + np.sqrt(disc)
        if s_far <= 0.0:
            return NoIntersection("the cable sphere lies behind the camera")
        n_I: Vec = (m + s_far * ray.direction_I) / length
        return n_I / float(np.linalg.norm(n_I))

    def ground_point_from_pixel(
        self, uv: ArrayLike, p_I: ArrayLike, R_I_B: ArrayLike, h: float
    ) -> Vec | NoIntersection:
        """The point in I [m] where the ray of pixel ``uv`` meets the plane z = ``h`` (Section V-A).

        Returns :class:`NoIntersection` when the ray is parallel to the plane or points away
        from it (the plane is behind the camera).
        """
        if not np.isfinite(h):
            raise ValueError(f"plane height h must be finite, got {h!r}")
        ray = self.pixel_ray_I(uv, p_I, R_I_B)
        dz = float(ray.direction_I[2])
        if abs(dz) < _PARALLEL_EPS:
            return NoIntersection(f"the ray is parallel to the plane z = {h} m")
        s = (h - float(ray.origin_I[2])) / dz
        if s <= 0.0:
            return NoIntersection(
                f"the ray points away from the plane z = {h} m (camera at z = "
                f"{float(ray.origin_I[2]):.3f} m)"
            )
        point: Vec = ray.origin_I + s * ray.direction_I
        point[2] = h
        return point


def _checked(value: ArrayLike, shape: tuple[int, ...], name: str) -> Vec:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _checked_points(value: ArrayLike, name: str) -> Vec:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr.reshape(1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) or (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr
