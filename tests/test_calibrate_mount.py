"""The camera mount from images of the load hanging at rest below a tilted vehicle: the Kabsch fit
on exactly projected pixels, the load detector's whole-frame search on rendered views with a
mount error, and ``uavdrop calibrate mount`` end to end on rendered PNG files."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from uavdrop.cli import main
from uavdrop.config import load_config
from uavdrop.lab.mount_demo import DEMO_ATTITUDES_DEG, HEIGHT_M, render_rest_views, write_demo
from uavdrop.perception.geometry import CameraModel
from uavdrop.perception.load_detector import LoadDetection, LoadDetector
from uavdrop.sim.renderer import Renderer, SceneSnapshot
from uavdrop.tools.calibrate import CalibrationError, attitude_matrix, calibrate_mount

CFG = load_config()  # the shipped camera: nominal mount [0, 0, 0], barrel distortion
LENGTH = CFG.load.cable_length_m
TRUE_MOUNT_DEG = (2.0, -3.0, 4.0)
P_I = np.array([0.0, 0.0, HEIGHT_M])
P_L_I = P_I + np.array([0.0, 0.0, -LENGTH])  # at rest: straight down


def _true_camera(mount_deg: tuple[float, float, float]) -> CameraModel:
    return CameraModel.from_config(
        load_config(overrides={"camera": {"mount_rpy_deg": list(mount_deg)}}).camera
    )


def _angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of the rotation between two rotation matrices [deg]."""
    return math.degrees(math.acos(min(1.0, (float(np.trace(R_a.T @ R_b)) - 1.0) / 2.0)))


def _load_pixel(camera: CameraModel, rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """The load centre's pixel, projected exactly by ``camera``."""
    pixel: np.ndarray = camera.project(P_L_I[None, :], P_I, attitude_matrix(*rpy_deg)).pixels[0]
    return pixel


def test_kabsch_recovers_the_mount_from_exact_pixels() -> None:
    truth = _true_camera(TRUE_MOUNT_DEG)
    pixels = [tuple(_load_pixel(truth, rpy)) for rpy in DEMO_ATTITUDES_DEG]
    attitudes = [attitude_matrix(*rpy) for rpy in DEMO_ATTITUDES_DEG]
    nominal = CameraModel.from_config(CFG.camera)  # intrinsics and p_C_B known; mount not
    cal = calibrate_mount(nominal, pixels, attitudes, LENGTH)  # type: ignore[arg-type]
    # exact up to the iterative undistortion of the pixels (and acos near 1)
    assert _angle_deg(cal.R_B_C, truth.R_B_C) < 1e-4
    assert cal.mount_rpy_deg == pytest.approx(TRUE_MOUNT_DEG, abs=1e-4)
    assert cal.residual_deg < 1e-4


def test_mount_needs_tilted_views() -> None:
    camera = CameraModel.from_config(CFG.camera)
    level = [attitude_matrix(0.0, 0.0, y) for y in (0.0, 90.0, 180.0)]
    with pytest.raises(CalibrationError, match="tilt the vehicle"):
        calibrate_mount(camera, [(320.0, 300.0)] * 3, level, LENGTH)


@pytest.mark.parametrize(
    "mount_deg", [TRUE_MOUNT_DEG, (-6.0, 4.0, 15.0)], ids=["2-3-4deg", "6-4-15deg"]
)
def test_whole_frame_search_finds_the_load_under_a_mount_error(
    mount_deg: tuple[float, float, float],
) -> None:
    """The nominal mount's anchor line misses the cable; ``mount_known=False`` does not need it."""
    images = render_rest_views(CFG, mount_deg)
    detector = LoadDetector(
        CameraModel.from_config(CFG.camera), LENGTH, CFG.perception, mount_known=False
    )
    truth = _true_camera(mount_deg)
    for rpy, image in zip(DEMO_ATTITUDES_DEG, images, strict=True):
        found = detector.detect(image, attitude_matrix(*rpy))
        assert isinstance(found, LoadDetection), (rpy, found)
        # the disc's centroid sits a fraction of a pixel off the centre's projection
        assert np.hypot(*(np.array(found.load_px) - _load_pixel(truth, rpy))) < 0.5, rpy


def _write_no_load_view(path: Path) -> None:
    """A view of the ground only: the load was not hung."""
    renderer = Renderer(CameraModel.from_config(CFG.camera), CFG.sim.camera, seed=2)
    scene = SceneSnapshot(
        t=0.0,
        p_I=P_I,
        R_I_B=attitude_matrix(0.0, 0.0, 30.0),
        target_xy_I=np.array([200.0, 200.0]),
        target_heading=0.0,
        box_size_m=CFG.target.box_size_m,
        box_height_m=CFG.target.height_m,
        target_colour_bgr=CFG.sim.camera.target_colour_bgr,
    )
    assert cv2.imwrite(str(path), renderer.render(scene).image)


def test_cli_recovers_the_mount_from_rendered_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    images, csv_path = write_demo(tmp_path / "views", CFG, TRUE_MOUNT_DEG)
    empty = tmp_path / "views" / "empty.png"
    _write_no_load_view(empty)
    with csv_path.open("a", encoding="utf-8") as f:
        f.write("empty.png,0,0,30\n")
    out = tmp_path / "mount.toml"
    args = [str(p) for p in [*images, empty]]
    assert main(["calibrate", "mount", *args, "--attitude", str(csv_path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"{empty}: load not found (no cable in view" in printed
    assert "found in 9 of 10 images" in printed
    mount = tomllib.loads(out.read_text())["camera"]["mount_rpy_deg"]
    assert mount == pytest.approx(TRUE_MOUNT_DEG, abs=0.5)
    fitted = _true_camera(tuple(mount))  # type: ignore[arg-type]
    assert _angle_deg(fitted.R_B_C, _true_camera(TRUE_MOUNT_DEG).R_B_C) < 0.5


def test_cli_too_few_views_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    images, csv_path = write_demo(tmp_path, CFG, TRUE_MOUNT_DEG, DEMO_ATTITUDES_DEG[:2])
    empty = tmp_path / "empty.png"
    _write_no_load_view(empty)
    with csv_path.open("a", encoding="utf-8") as f:
        f.write("empty.png,0,0,30\n")
    args = [str(p) for p in [*images, empty]]
    out = tmp_path / "mount.toml"
    assert main(["calibrate", "mount", *args, "--attitude", str(csv_path), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert "empty.png: load not found" in captured.out
    assert "the load was found in 2 of 3 images; need 3 or more" in captured.err
    assert not out.exists()


@pytest.mark.parametrize(
    ("csv_text", "match"),
    [
        ("rest_00.png,1,2\n", r"line 1: 'rest_00.png,1,2' is not 'image,roll_deg"),
        ("image,roll_deg,pitch_deg,yaw_deg\nother.png,0,0,0\n", "no attitude for rest_00.png"),
    ],
    ids=["short-line", "image-missing"],
)
def test_cli_bad_attitude_csv_names_the_problem(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], csv_text: str, match: str
) -> None:
    images, _ = write_demo(tmp_path, CFG, TRUE_MOUNT_DEG, DEMO_ATTITUDES_DEG[:1])
    bad = tmp_path / "bad.csv"
    bad.write_text(csv_text)
    assert main(["calibrate", "mount", str(images[0]), "--attitude", str(bad)]) == 2
    assert match in capsys.readouterr().err


def test_cli_missing_attitude_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    images, _ = write_demo(tmp_path, CFG, TRUE_MOUNT_DEG, DEMO_ATTITUDES_DEG[:1])
    missing = tmp_path / "none.csv"
    assert main(["calibrate", "mount", str(images[0]), "--attitude", str(missing)]) == 2
    assert f"--attitude {missing}: cannot read it" in capsys.readouterr().err


def test_cli_demo_views(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "mount-demo", str(tmp_path), "--mount-deg", "1", "2", "3"]) == 0
    assert "try: uavdrop calibrate mount" in capsys.readouterr().out
    assert len(list(tmp_path.glob("rest_*.png"))) == len(DEMO_ATTITUDES_DEG)
    rows = (tmp_path / "attitude.csv").read_text().splitlines()
    assert rows[0] == "image,roll_deg,pitch_deg,yaw_deg" and len(rows) == 10


def test_cli_demo_into_an_unwritable_place_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    assert main(["calibrate", "mount-demo", str(blocked / "views")]) == 2
    assert f"mount-demo: cannot create the folder {blocked / 'views'}" in capsys.readouterr().err
