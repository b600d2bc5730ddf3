"""Camera calibration on checkerboards rendered through a known lens, and the mount from the
project's renderer with a known mount rotation."""

from __future__ import annotations

import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from uavdrop.cli import main
from uavdrop.config import load_config
from uavdrop.tools.calibrate import (
    CalibrationError,
    board_points,
    calibrate_camera,
    find_corners,
)

K_TRUE = np.array([[430.0, 0.0, 322.0], [0.0, 428.0, 236.0], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.08, 0.02, 0.0005, -0.0003, 0.0])
SIZE = (640, 480)
COLS, ROWS, SQUARE_M = 8, 6, 0.03
SUPERSAMPLE = 4
EDGE_POINTS = 8  # per square side, so that the distorted edges come out curved


def render_board(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """A (COLS+1) x (ROWS+1)-square board seen through K_TRUE, DIST_TRUE; grey, anti-aliased."""
    s = SUPERSAMPLE
    canvas = np.full((SIZE[1] * s, SIZE[0] * s), 200, np.uint8)
    K = K_TRUE.copy()
    K[:2] *= s
    K[:2, 2] += (s - 1) / 2.0  # pixel centres of the big canvas onto the small one
    margin = np.linspace(0.0, 1.0, EDGE_POINTS, endpoint=False)
    # white border square around the board (OpenCV needs it), then the black squares
    quads = [((-2.0, -2.0), COLS + 3.0, ROWS + 3.0, 245)]  # (corner, width, height, grey)
    for i in range(-1, COLS):
        for j in range(-1, ROWS):
            if (i + j) % 2 == 0:
                quads.append(((float(i), float(j)), 1.0, 1.0, 20))
    for (x0, y0), w, h, shade in quads:
        corners = [(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]
        edge = []
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
            edge += [(a[0] + (b[0] - a[0]) * m, a[1] + (b[1] - a[1]) * m) for m in margin]
        pts = np.array([[x * SQUARE_M, y * SQUARE_M, 0.0] for x, y in edge])
        px, _ = cv2.projectPoints(pts, rvec, tvec, K, DIST_TRUE)
        poly = np.round(px.reshape(-1, 2) * 16).astype(np.int32)
        cv2.fillPoly(canvas, [poly], shade, lineType=cv2.LINE_AA, shift=4)
    small = cv2.resize(canvas, SIZE, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)


def views(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Board poses around the image, tilted up to ~35 deg, 0.3-0.45 m away."""
    rng = np.random.default_rng(seed)
    centre = np.array([COLS - 1, ROWS - 1, 0.0]) * SQUARE_M / 2
    out = []
    for _ in range(n):
        rvec = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3)])
        R, _ = cv2.Rodrigues(rvec)
        at = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.3, 0.45)])
        out.append((rvec, at - R @ centre))
    return out


@pytest.fixture(scope="module")
def images() -> list[tuple[str, np.ndarray]]:
    return [(f"view{i}.png", render_board(r, t)) for i, (r, t) in enumerate(views(12))]


def test_corners_found_where_the_lens_puts_them(images: list[tuple[str, np.ndarray]]) -> None:
    rvec, tvec = views(12)[0]
    truth, _ = cv2.projectPoints(board_points(COLS, ROWS, SQUARE_M), rvec, tvec, K_TRUE, DIST_TRUE)
    found = find_corners(images[0][1], COLS, ROWS)
    assert found is not None
    # OpenCV may number the corners from either end of a symmetric board
    err = min(
        np.abs(found - truth.reshape(-1, 2)).max(), np.abs(found[::-1] - truth.reshape(-1, 2)).max()
    )
    assert err < 0.15


def test_calibration_recovers_the_lens(images: list[tuple[str, np.ndarray]]) -> None:
    cal = calibrate_camera(images, COLS, ROWS, SQUARE_M)
    assert cal.rejected == []
    assert cal.rms_px < 0.15
    assert cal.K[0, 0] == pytest.approx(K_TRUE[0, 0], rel=0.005)
    assert cal.K[1, 1] == pytest.approx(K_TRUE[1, 1], rel=0.005)
    assert cal.K[0, 2] == pytest.approx(K_TRUE[0, 2], abs=1.5)
    assert cal.K[1, 2] == pytest.approx(K_TRUE[1, 2], abs=1.5)
    # the distortion as a whole: where it puts a point near the image corner
    corner = np.array([[[0.6, 0.45, 1.0]]])
    z = np.zeros(3)
    truth, _ = cv2.projectPoints(corner, z, z, K_TRUE, DIST_TRUE)
    fitted, _ = cv2.projectPoints(corner, z, z, cal.K, cal.distortion)
    assert np.linalg.norm(truth - fitted) < 1.0


def test_cli_writes_a_loadable_fragment(
    images: list[tuple[str, np.ndarray]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    paths = []
    for name, image in images[:8]:
        cv2.imwrite(str(tmp_path / name), image)
        paths.append(str(tmp_path / name))
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((480, 640, 3), 128, np.uint8))
    paths.append(str(tmp_path / "blank.png"))
    out = tmp_path / "camera.toml"
    code = main(
        [
            "calibrate",
            "camera",
            *paths,
            "--board",
            f"{COLS}x{ROWS}",
            "--square",
            str(SQUARE_M),
            "--out",
            str(out),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "reprojection" in printed and "blank.png" in printed  # the rejected view is named
    fragment = tomllib.loads(out.read_text())["camera"]
    cfg = load_config(overrides={"camera": fragment})
    assert cfg.camera.fx_px == pytest.approx(K_TRUE[0, 0], rel=0.01)


def test_too_few_boards_is_a_clear_error() -> None:
    blank = np.full((480, 640, 3), 128, np.uint8)
    with pytest.raises(CalibrationError, match="found in 0 of 2 images"):
        calibrate_camera([("a", blank), ("b", blank)], COLS, ROWS, SQUARE_M)


@pytest.mark.parametrize("board", ["8", "2x6", "axb"], ids=["no-x", "too-small", "not-numbers"])
def test_cli_rejects_a_bad_board(board: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "camera", "x.png", "--board", board, "--square", "0.03"]) == 2
    assert "--board" in capsys.readouterr().err
