"""What the camera sees: [camera], [target], [perception]. Fields: one line of doc each, with the
unit and the allowed range."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from uavdrop.config.base import Vec3, spec


@dataclass(frozen=True)
class CameraConfig:
    """The downward camera: OpenCV pinhole intrinsics, distortion and its mounting on the body."""

    width_px: int = spec("image width [px]", ge=16, le=8192)
    height_px: int = spec("image height [px]", ge=16, le=8192)
    fx_px: float = spec("focal length along x [px]", gt=0)
    fy_px: float = spec("focal length along y [px]", gt=0)
    cx_px: float = spec("principal point x [px]", ge=0)
    cy_px: float = spec("principal point y [px]", ge=0)
    distortion: tuple[float, float, float, float, float] = spec(
        "OpenCV distortion k1, k2, p1, p2, k3 [-]", ge=-10, le=10
    )
    p_C_B_m: Vec3 = spec("camera centre in the body frame B (FLU) [m]", ge=-5, le=5)
    mount_rpy_deg: Vec3 = spec(
        "camera rotation from the nominal nadir mount (image top = forward), roll-pitch-yaw [deg]",
        ge=-180,
        le=180,
    )
    rate_hz: float = spec("frame rate [Hz]", gt=0, le=240)
    device: str = spec('real camera: VideoCapture index ("0"), device path or GStreamer pipeline')
    latency_s: float = spec("capture-to-application latency of a frame [s]", ge=0, le=1)

    @property
    def mount_rpy_rad(self) -> Vec3:
        """Camera rotation from the nominal nadir mount [rad]."""
        r, p, y = (math.radians(a) for a in self.mount_rpy_deg)
        return (r, p, y)


@dataclass(frozen=True)
class TargetConfig:
    """The ground target and the box it carries."""

    height_m: float = spec(
        "height h of the box top above the ground: the release plane [m]", ge=0, le=5
    )
    box_size_m: tuple[float, float] = spec("box length (along heading) and width [m]", gt=0, le=5)


@dataclass(frozen=True)
class PerceptionConfig:
    """Load and target detection in the camera images (Sections IV-A and V-A).

    The colour thresholds match the simulated renderer's colours; a real camera, load and box
    need them tuned on recorded frames.
    """

    detector: Literal["classical", "cnn"] = spec(
        "detector models: colour/contrast rules, or the shipped CNN (perception/cnn.py)"
    )
    cnn_model_dir: str = spec(
        "directory holding detectors.onnx (the CNN); empty: the shipped model"
    )
    redetect_every_frames: int = spec(
        "the target detector re-checks the whole frame every K tracked frames [-]", ge=1, le=1000
    )
    drift_px: float = spec(
        "a detection this far from the KCF track counts as drift and re-seeds KCF [px]", gt=0
    )
    roi_check: bool = spec("run the target detector inside the tracked ROI on every frame")
    kcf_max_patch_px: int = spec(
        "a seeded box larger than this area, in the pixels KCF tracks (the frame's; with the "
        "CNN its half-resolution input's), makes KCF halve that image [px^2]",
        ge=256,
        le=100000,
    )
    max_load_angle_deg: float = spec(
        "a detected cable further than this from the vertical is rejected [deg]", gt=0, lt=90
    )
    cable_contrast_dn: int = spec(
        "cable pixels are at least this much darker than their 7x7 surroundings [DN]",
        ge=1,
        le=255,
    )
    cable_max_value_dn: int = spec(
        "cable pixels are at most this bright, HSV value [DN]", ge=0, le=255
    )
    load_hsv_min: tuple[int, int, int] = spec(
        "load colour lower bound, OpenCV HSV (H 0-179, S, V 0-255)", ge=0, le=255
    )
    load_hsv_max: tuple[int, int, int] = spec("load colour upper bound, OpenCV HSV", ge=0, le=255)
    target_hsv_min: tuple[int, int, int] = spec(
        "box colour (top and sides) lower bound, OpenCV HSV", ge=0, le=255
    )
    target_hsv_max: tuple[int, int, int] = spec("box colour upper bound, OpenCV HSV", ge=0, le=255)
    target_top_value_ratio: float = spec(
        "box-top pixels are at least this fraction as bright as the box's brightest [-]",
        gt=0,
        le=1,
    )
