"""The camera mount from rendered images of the load hanging at rest below a tilted vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavdrop.config import Config, load_config
from uavdrop.perception.geometry import CameraModel
from uavdrop.sim.renderer import Renderer, SceneSnapshot
from uavdrop.tools.calibrate import CalibrationError, attitude_matrix, calibrate_mount

TRUE_MOUNT_DEG = (2.0, -3.0, 4.0)
ATTITUDES_DEG = [(r, p, y) for r in (-8.0, 0.0, 8.0) for p in (-8.0, 0.0, 8.0) for y in (30.0,)]


def _shots(cfg_true: Config, attitudes: list[tuple[float, float, float]]) -> list[np.ndarray]:
    renderer = Renderer(CameraModel.from_config(cfg_true.camera), cfg_true.sim.camera, seed=1)
    l = cfg_true.load.cable_length_m  # noqa: E741 - the paper's symbol
    images = []
    for rpy in attitudes:
        p_I = np.array([0.0, 0.0, 6.0])
        p_L = p_I + np.array([0.0, 0.0, -l])  # at rest: straight down
        scene = SceneSnapshot(
            t=0.0,
            p_I=p_I,
            R_I_B=attitude_matrix(*rpy),
            target_xy_I=np.array([200.0, 200.0]),
            target_heading=0.0,
            box_size_m=cfg_true.target.box_size_m,
            box_height_m=cfg_true.target.height_m,
            target_colour_bgr=cfg_true.sim.camera.target_colour_bgr,
            p_L_I=p_L,
            cable_end_I=p_L,
        )
        images.append(renderer.render(scene).image)
    return images


def _orange_centroid(image: np.ndarray) -> tuple[float, float]:
    """Centre of the orange load disc [px] (its rim is whole in these views)."""
    b, g, r = (image[..., i].astype(int) for i in range(3))
    mask = (r > 180) & (g > 60) & (g < 190) & (b < 90)
    assert mask.sum() > 100
    v, u = np.nonzero(mask)
    return float(u.mean()), float(v.mean())


def test_mount_recovered_from_rendered_images() -> None:
    nominal = load_config()
    truth = load_config(overrides={"camera": {"mount_rpy_deg": list(TRUE_MOUNT_DEG)}})
    camera = CameraModel.from_config(nominal.camera)  # intrinsics and p_C_B known; mount not
    pixels = [_orange_centroid(image) for image in _shots(truth, ATTITUDES_DEG)]
    attitudes = [attitude_matrix(*rpy) for rpy in ATTITUDES_DEG]
    cal = calibrate_mount(camera, pixels, attitudes, nominal.load.cable_length_m)
    R_true = CameraModel.from_config(truth.camera).R_B_C
    angle = math.degrees(math.acos(min(1.0, (np.trace(cal.R_B_C.T @ R_true) - 1) / 2)))
    assert angle < 0.5
    assert cal.mount_rpy_deg == pytest.approx(TRUE_MOUNT_DEG, abs=0.5)
    assert cal.residual_deg < 0.3


def test_mount_needs_tilted_views() -> None:
    cfg = load_config()
    camera = CameraModel.from_config(cfg.camera)
    level = [attitude_matrix(0.0, 0.0, y) for y in (0.0, 90.0, 180.0)]
    with pytest.raises(CalibrationError, match="tilt the vehicle"):
        calibrate_mount(camera, [(320.0, 300.0)] * 3, level, cfg.load.cable_length_m)
