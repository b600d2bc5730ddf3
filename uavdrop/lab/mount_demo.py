"""Rendered views of the load hanging at rest, to try ``uavdrop calibrate mount`` without a vehicle.

:func:`render_rest_views` photographs, with the simulator's renderer and a camera mounted at a
chosen ``mount_rpy_deg``, the load hanging straight down (n_I = [0, 0, -1]) below a vehicle held
at each of a set of attitudes 6 m above flat ground; :func:`write_demo` saves them as PNG files
with the attitude CSV that ``uavdrop calibrate mount`` reads, so the mount it recovers can be
compared with the one the images were made with.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from uavdrop.config import Config
from uavdrop.perception.geometry import CameraModel
from uavdrop.sim.renderer import Renderer, SceneSnapshot
from uavdrop.tools.calibrate import CalibrationError, Image, attitude_matrix

DEMO_ATTITUDES_DEG: tuple[tuple[float, float, float], ...] = tuple(
    (r, p, y) for r in (-8.0, 0.0, 8.0) for p in (-8.0, 0.0, 8.0) for y in (30.0,)
)
"""roll, pitch, yaw [deg] of the demo views: a 3 x 3 grid of tilts, as on a tilting bench"""
HEIGHT_M = 6.0
"""the vehicle's height above the ground in the views [m]"""
FAR_AWAY_M = 200.0
"""the target is put this far east and north, out of every view [m]"""


def render_rest_views(
    cfg: Config,
    mount_rpy_deg: tuple[float, float, float],
    attitudes_deg: Sequence[tuple[float, float, float]] = DEMO_ATTITUDES_DEG,
    *,
    seed: int = 1,
) -> list[Image]:
    """The camera's image of the load at rest under each attitude (roll, pitch, yaw [deg]), the
    camera of ``cfg`` mounted at ``mount_rpy_deg`` instead of its configured mount."""
    camera_cfg = dataclasses.replace(cfg.camera, mount_rpy_deg=mount_rpy_deg)
    renderer = Renderer(CameraModel.from_config(camera_cfg), cfg.sim.camera, seed=seed)
    p_I = np.array([0.0, 0.0, HEIGHT_M])
    p_L = p_I + np.array([0.0, 0.0, -cfg.load.cable_length_m])
    images = []
    for rpy in attitudes_deg:
        scene = SceneSnapshot(
            t=0.0,
            p_I=p_I,
            R_I_B=attitude_matrix(*rpy),
            target_xy_I=np.array([FAR_AWAY_M, FAR_AWAY_M]),
            target_heading=0.0,
            box_size_m=cfg.target.box_size_m,
            box_height_m=cfg.target.height_m,
            target_colour_bgr=cfg.sim.camera.target_colour_bgr,
            p_L_I=p_L,
            cable_end_I=p_L,
        )
        images.append(renderer.render(scene).image)
    return images


def write_demo(
    directory: Path,
    cfg: Config,
    mount_rpy_deg: tuple[float, float, float],
    attitudes_deg: Sequence[tuple[float, float, float]] = DEMO_ATTITUDES_DEG,
) -> tuple[list[Path], Path]:
    """Write ``rest_NN.png`` views and ``attitude.csv`` into ``directory`` (created); returns the
    image paths and the CSV's path; CalibrationError when the folder cannot be written."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CalibrationError(
            f"mount-demo: cannot create the folder {directory} ({exc.strerror}); name a new or "
            "writable folder"
        ) from exc
    paths = []
    lines = ["image,roll_deg,pitch_deg,yaw_deg"]
    for i, (image, rpy) in enumerate(
        zip(render_rest_views(cfg, mount_rpy_deg, attitudes_deg), attitudes_deg, strict=True)
    ):
        path = directory / f"rest_{i:02d}.png"
        if not cv2.imwrite(str(path), image):
            raise CalibrationError(f"mount-demo: could not write the image {path}")
        paths.append(path)
        lines.append(f"{path.name},{rpy[0]:.3f},{rpy[1]:.3f},{rpy[2]:.3f}")
    csv_path = directory / "attitude.csv"
    csv_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return paths, csv_path
