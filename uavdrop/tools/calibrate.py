"""Camera calibration: intrinsics and distortion from checkerboards, and the camera's mount.

:func:`calibrate_camera` finds a checkerboard's inner corners in each image
(``cv2.findChessboardCorners``, refined by ``cv2.cornerSubPix``) and fits the OpenCV pinhole
model with k1, k2, p1, p2, k3 (``cv2.calibrateCamera``); the RMS reprojection error [px] says how
well. :func:`calibrate_mount` finds the rotation R_B_C from camera to body from images of the
load hanging at rest: the cable then points straight down, n_I = [0, 0, -1], so the load sits at
p_L_B = l R_I_B^T n_I in the body frame (cable anchored at the body origin), seen from the
camera centre p_C_B along the measured pixel ray d_C; the rotation that best maps every d_C onto
its p_L_B - p_C_B is Wahba's problem, solved by SVD (Kabsch). The vehicle must be tilted
differently between images (a hand-held or bench-tilted vehicle), or the rotation about the
vertical is not observable. The load's pixel in each image comes from the project's load
detector searching the whole frame (``LoadDetector(..., mount_known=False)``): its flight-time
search follows the line through the cable's anchor that the nominal mount predicts, which a mount
error of a few degrees moves off the cable. Both write ``[camera]`` fragments of config.toml.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from uavdrop.model.frames import euler_to_matrix, matrix_to_euler
from uavdrop.perception.detection import NotFound
from uavdrop.perception.geometry import R_B_C_NADIR, CameraModel
from uavdrop.perception.load_detector import LoadDetector

Array = NDArray[np.float64]
Image = NDArray[np.uint8]

SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
MIN_VIEWS = 3
"""fewest checkerboard views a calibration accepts"""
MIN_MOUNT_VIEWS = 3
"""fewest views of the load at rest a mount calibration accepts"""
MIN_TILT_SPREAD_DEG = 3.0
"""the body-frame load directions must spread at least this much for the mount to be observable"""


class CalibrationError(ValueError):
    """Images that cannot calibrate; the message says which and what to change."""


@dataclass(frozen=True)
class CameraCalibration:
    """Fitted intrinsics and distortion with their reprojection errors."""

    width_px: int
    height_px: int
    K: Array
    """3x3 intrinsic matrix [px]"""
    distortion: Array
    """k1, k2, p1, p2, k3 [-]"""
    rms_px: float
    """RMS reprojection error over every corner [px]"""
    per_image_px: dict[str, float]
    """RMS reprojection error of each used image [px]"""
    rejected: list[str]
    """images in which no board was found"""

    def fragment(self) -> str:
        """The ``[camera]`` intrinsics as a config.toml fragment."""
        k1, k2, p1, p2, k3 = (float(x) for x in self.distortion)
        return (
            f"# calibrated from {len(self.per_image_px)} views, RMS reprojection error "
            f"{self.rms_px:.3f} px\n[camera]\n"
            f"width_px = {self.width_px}\nheight_px = {self.height_px}\n"
            f"fx_px = {self.K[0, 0]:.2f}\nfy_px = {self.K[1, 1]:.2f}\n"
            f"cx_px = {self.K[0, 2]:.2f}\ncy_px = {self.K[1, 2]:.2f}\n"
            f"distortion = [{k1:.5f}, {k2:.5f}, {p1:.5f}, {p2:.5f}, {k3:.5f}]   # k1 k2 p1 p2 k3\n"
        )


def board_points(cols: int, rows: int, square_m: float) -> Array:
    """The board's inner corners in its own plane, row by row (OpenCV's order) [m]."""
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return np.hstack([grid, np.zeros((len(grid), 1))]).astype(np.float64)


def find_corners(image: Image, cols: int, rows: int) -> Array | None:
    """The (cols*rows, 2) inner corners refined to sub-pixel [px], None without a board."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags=flags)
    if not found:
        return None
    refined = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), SUBPIX_CRITERIA)
    out: Array = refined.reshape(-1, 2).astype(np.float64)
    return out


def calibrate_camera(
    images: Sequence[tuple[str, Image]], cols: int, rows: int, square_m: float
) -> CameraCalibration:
    """Intrinsics and distortion from named checkerboard ``images`` of cols x rows inner corners
    with squares of ``square_m`` [m]; CalibrationError with too few usable views."""
    if cols < 3 or rows < 3 or not square_m > 0:
        raise CalibrationError(
            f"--board {cols}x{rows} --square {square_m}: need at least 3x3 inner corners and a "
            "square side > 0 m"
        )
    size: tuple[int, int] | None = None
    obj = board_points(cols, rows, square_m).astype(np.float32)
    names, object_points, image_points, rejected = [], [], [], []
    for name, image in images:
        h, w = image.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise CalibrationError(f"{name}: {w}x{h} px, the others are {size[0]}x{size[1]} px")
        corners = find_corners(image, cols, rows)
        if corners is None:
            rejected.append(name)
            continue
        names.append(name)
        object_points.append(obj)
        image_points.append(corners.astype(np.float32).reshape(-1, 1, 2))
    if size is None or len(names) < MIN_VIEWS:
        raise CalibrationError(
            f"a {cols}x{rows} board was found in {len(names)} of {len(images)} images; need "
            f"{MIN_VIEWS} or more (inner corners, not squares: a 10x7-square board is 9x6)"
        )
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(object_points, image_points, size, None, None)
    per_image = {}
    for name, o, i, r, t in zip(names, object_points, image_points, rvecs, tvecs, strict=True):
        projected, _ = cv2.projectPoints(o, r, t, K, dist)
        err = projected.reshape(-1, 2) - i.reshape(-1, 2)
        per_image[name] = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    return CameraCalibration(
        width_px=size[0],
        height_px=size[1],
        K=np.asarray(K, dtype=np.float64),
        distortion=np.asarray(dist, dtype=np.float64).ravel()[:5],
        rms_px=float(rms),
        per_image_px=per_image,
        rejected=rejected,
    )


@dataclass(frozen=True)
class MountCalibration:
    """The fitted camera mount."""

    R_B_C: Array
    """camera axes in the body frame (columns x_C, y_C, z_C in B)"""
    mount_rpy_deg: tuple[float, float, float]
    """rotation from the nominal nadir mount, roll-pitch-yaw [deg] (config's mount_rpy_deg)"""
    residual_deg: float
    """RMS angle between the rotated pixel rays and the predicted load directions [deg]"""
    views: int

    def fragment(self) -> str:
        """``mount_rpy_deg`` as a config.toml fragment."""
        r, p, y = self.mount_rpy_deg
        return (
            f"# calibrated from {self.views} views of the load at rest, RMS ray error "
            f"{self.residual_deg:.3f} deg\n[camera]\n"
            f"mount_rpy_deg = [{r:.3f}, {p:.3f}, {y:.3f}]\n"
        )


def calibrate_mount(
    camera: CameraModel,
    load_px: Sequence[tuple[float, float]],
    R_I_B: Sequence[Array],
    cable_length_m: float,
) -> MountCalibration:
    """R_B_C from the load's pixel in each image and the vehicle's attitude ^I R_B then, with
    the load at rest below the anchor; uses the camera's intrinsics and p_C_B, not its mount."""
    if len(load_px) != len(R_I_B) or len(load_px) < MIN_MOUNT_VIEWS:
        raise CalibrationError(
            f"{len(load_px)} load pixels and {len(R_I_B)} attitudes: need {MIN_MOUNT_VIEWS} or "
            "more pairs"
        )
    xy = camera.normalized_from_pixels(np.asarray(load_px, dtype=np.float64))
    d_C = np.hstack([xy, np.ones((len(xy), 1))])
    d_C /= np.linalg.norm(d_C, axis=1, keepdims=True)
    down_I = np.array([0.0, 0.0, -cable_length_m])
    d_B = np.array([np.asarray(R).T @ down_I - camera.p_C_B for R in R_I_B])
    d_B /= np.linalg.norm(d_B, axis=1, keepdims=True)
    spread = max(math.degrees(math.acos(min(1.0, float(a @ b)))) for a in d_B for b in d_B)
    if spread < MIN_TILT_SPREAD_DEG:
        raise CalibrationError(
            f"the load directions in the body frame spread {spread:.1f} deg only: tilt the "
            f"vehicle by {MIN_TILT_SPREAD_DEG} deg or more in roll and pitch between images"
        )
    # Kabsch: R minimising sum |R d_C - d_B|^2
    u, _, vt = np.linalg.svd(d_B.T @ d_C)
    fix = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(u @ vt)))])
    R_B_C: Array = u @ fix @ vt
    cosines = np.clip(np.sum((d_C @ R_B_C.T) * d_B, axis=1), -1.0, 1.0)
    residual = float(np.degrees(np.sqrt(np.mean(np.arccos(cosines) ** 2))))
    mount = matrix_to_euler(R_B_C @ R_B_C_NADIR.T)
    rpy = (math.degrees(mount[0]), math.degrees(mount[1]), math.degrees(mount[2]))
    return MountCalibration(R_B_C=R_B_C, mount_rpy_deg=rpy, residual_deg=residual, views=len(d_B))


@dataclass(frozen=True)
class LoadSightings:
    """The load found in views of it at rest, and the views it was not found in."""

    load_px: list[tuple[float, float]]
    """load centre in each used view, distorted image [px]"""
    R_I_B: list[Array]
    """the vehicle's attitude in each used view"""
    used: list[str]
    """names of the used views"""
    skipped: dict[str, str]
    """name of each view without a detection -> the detector's reason"""

    def require_views(self) -> None:
        """CalibrationError unless the load was found in MIN_MOUNT_VIEWS views or more."""
        if len(self.used) < MIN_MOUNT_VIEWS:
            raise CalibrationError(
                f"the load was found in {len(self.used)} of {len(self.used) + len(self.skipped)} "
                f"images; need {MIN_MOUNT_VIEWS} or more views of the load hanging at rest, cable "
                "and load in view, the vehicle tilted differently in each"
            )


def find_loads(
    detector: LoadDetector,
    images: Sequence[tuple[str, Image]],
    attitudes: dict[str, Array],
) -> LoadSightings:
    """The load pixel in each named image, by ``detector`` (built with ``mount_known=False``
    while the mount is what is sought), with ``attitudes`` keyed by the image's file name;
    CalibrationError for an image without an attitude (too few views: ``require_views``)."""
    sightings = LoadSightings([], [], [], {})
    for name, image in images:
        R_I_B = attitudes.get(Path(name).name)
        if R_I_B is None:
            raise CalibrationError(
                f"no attitude for {Path(name).name}: add a line "
                f"'{Path(name).name},roll_deg,pitch_deg,yaw_deg' to the --attitude CSV"
            )
        found = detector.detect(image, R_I_B)
        if isinstance(found, NotFound):
            sightings.skipped[name] = found.reason
            continue
        sightings.load_px.append(found.load_px)
        sightings.R_I_B.append(R_I_B)
        sightings.used.append(name)
    return sightings


def read_attitudes(path: Path) -> dict[str, Array]:
    """^I R_B per image file name from a CSV of ``image,roll_deg,pitch_deg,yaw_deg`` lines (the
    autopilot's ENU/FLU attitude when the image was taken; ``#`` lines and a header skipped)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"--attitude {path}: cannot read it ({exc.strerror})") from exc
    out: dict[str, Array] = {}
    for n, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or row[0].lstrip().startswith("#") or (n == 1 and row[0].strip() == "image"):
            continue
        try:
            roll, pitch, yaw = (float(x) for x in row[1:])
        except ValueError:
            raise CalibrationError(
                f"--attitude {path} line {n}: {','.join(row)!r} is not "
                "'image,roll_deg,pitch_deg,yaw_deg' with three numbers"
            ) from None
        out[Path(row[0].strip()).name] = attitude_matrix(roll, pitch, yaw)
    return out


def attitude_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> Array:
    """^I R_B of the autopilot's roll, pitch, yaw (ENU/FLU, degrees at this edge)."""
    return euler_to_matrix(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))


def read_images(paths: Sequence[Path]) -> list[tuple[str, Image]]:
    """The images at ``paths``; CalibrationError naming a file that cannot be read."""
    out = []
    for path in paths:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise CalibrationError(f"{path}: not a readable image (PNG, JPEG, ...)")
        out.append((str(path), np.asarray(image, dtype=np.uint8)))
    return out
