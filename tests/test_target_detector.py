"""The target detector and KCF tracker (perception/target_detector.py) on rendered frames, scored
against the renderer's labels (projections of the box-top centre through the camera model) and
against the box position the scene was built from."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from uavdrop.config import PerceptionConfig, load_config
from uavdrop.model.frames import euler_to_matrix
from uavdrop.perception.cnn import net_input
from uavdrop.perception.detection import NotFound
from uavdrop.perception.geometry import CameraModel
from uavdrop.perception.target_detector import (
    ClassicalTargetDetector,
    TargetObservation,
    TargetTracker,
    _from_blocks,
    _row_ends,
    _to_blocks,
    percentile_of_counts,
)
from uavdrop.sim.renderer import RenderedFrame, Renderer, SceneSnapshot, Segment

CONFIG = load_config()
LENGTH = CONFIG.load.cable_length_m
H = CONFIG.target.height_m
ALTITUDE = H + 5.0  # vehicle 5 m above the box top


@pytest.fixture(scope="module")
def camera() -> CameraModel:
    return CameraModel.from_config(CONFIG.camera)


@pytest.fixture(scope="module")
def renderer(camera: CameraModel) -> Renderer:
    return Renderer(camera, CONFIG.sim.camera, seed=4)  # noise, exposure drift, blur


def tracker(camera: CameraModel, half: bool = False, **changes: object) -> TargetTracker:
    """``half``: KCF tracks on the frame at half resolution, the CNN's input."""
    cfg: PerceptionConfig = dataclasses.replace(CONFIG.perception, **changes)  # type: ignore[arg-type]
    return TargetTracker(camera, CONFIG.target, cfg, half_frame=net_input if half else None)


KCF_ON = pytest.mark.parametrize("half", [False, True], ids=["kcf-on-frame", "kcf-on-half-frame"])


def scene(
    target: tuple[float, float] | None,
    heading: float = 0.3,
    vehicle: tuple[float, float] = (0.0, 0.0),
    load_en: tuple[float, float] | None = (0.0, 0.0),
    v_I: tuple[float, float, float] = (0.0, 0.0, 0.0),
    t: float = 0.0,
) -> SceneSnapshot:
    p_I = np.array([*vehicle, ALTITUDE])
    p_L = None
    if load_en is not None:
        e, n = load_en
        p_L = p_I + LENGTH * np.array([e, n, -math.sqrt(1.0 - e * e - n * n)])
    return SceneSnapshot(
        t=t,
        p_I=p_I,
        R_I_B=np.eye(3),
        # "no target": the box parked far outside the camera's view
        target_xy_I=np.array(target if target is not None else (200.0, 200.0)),
        target_heading=heading,
        box_size_m=CONFIG.target.box_size_m,
        box_height_m=H,
        target_colour_bgr=CONFIG.sim.camera.target_colour_bgr,
        p_L_I=p_L,
        cable_end_I=p_L,
        v_I=np.array(v_I),
    )


def render(renderer: Renderer, sc: SceneSnapshot) -> RenderedFrame:
    frame = renderer.render(sc, labels=True)
    assert frame.labels is not None
    return frame


def error_px(obs: TargetObservation, frame: RenderedFrame) -> float:
    assert frame.labels is not None and frame.labels.target_centre_px is not None
    return math.dist(obs.centre_px, frame.labels.target_centre_px)


@pytest.mark.parametrize(
    ("target", "heading"),
    [((0.6, 0.9), 0.0), ((-1.0, 0.4), 1.1), ((0.3, -0.8), -0.6), ((1.2, -0.2), 2.5)],
    ids=["ne-east", "w-rotated", "s-rotated", "e-reversed"],
)
def test_detection_centre_and_ground_point(
    camera: CameraModel, renderer: Renderer, target: tuple[float, float], heading: float
) -> None:
    sc = scene(target, heading, load_en=(-0.3, -0.3))  # load well away from the box
    frame = render(renderer, sc)
    obs = tracker(camera).update(frame.image, sc.p_I, sc.R_I_B)
    assert isinstance(obs, TargetObservation), obs
    assert obs.source == "detector"
    assert error_px(obs, frame) <= 1.5
    # 1 px is about 1.2 cm at 5 m
    np.testing.assert_allclose(obs.p_T_I, [*target, H], atol=0.03)
    assert obs.confidence >= 0.8


@pytest.mark.parametrize(
    "load_en",
    [(0.0, 0.0), (0.03, 0.0), (0.05, -0.03), (0.0, -0.03)],
    ids=["below", "east", "south-east", "south"],
)
def test_box_partly_hidden_by_the_load(
    camera: CameraModel, renderer: Renderer, load_en: tuple[float, float]
) -> None:
    # the vehicle right over the box: the load hides a large part of it in the image
    sc = scene((0.0, 0.15), 0.2, load_en=load_en)
    frame = render(renderer, sc)
    whole = render(renderer, dataclasses.replace(sc, p_L_I=None, cable_end_I=None))
    assert frame.labels is not None and whole.labels is not None
    box = (Segment.TARGET, Segment.TARGET_TOP)
    seen = np.count_nonzero(np.isin(frame.labels.segmentation, box))
    hidden = 1.0 - seen / np.count_nonzero(np.isin(whole.labels.segmentation, box))
    assert 0.15 <= hidden <= 0.6  # box and chassis
    obs = tracker(camera).update(frame.image, sc.p_I, sc.R_I_B)
    assert isinstance(obs, TargetObservation), obs
    assert error_px(obs, frame) <= 3.0


@KCF_ON
def test_moving_target_is_tracked_through_occlusion(
    camera: CameraModel, renderer: Renderer, half: bool
) -> None:
    """A target driving at 1.5 m/s, the vehicle following with a lag and its load swinging
    across the box: the centre stays within 3 px of the truth on every frame."""
    track = tracker(camera, half)
    occluded = 0
    for k in range(45):
        t = k / 30.0
        target = (1.5 * t, 0.3 * math.sin(t))
        vehicle = (1.5 * t - 0.15 + 0.1 * math.sin(3.0 * t), 0.1 * math.cos(2.0 * t))
        load_en = (0.12 * math.sin(2.5 * t), 0.08 * math.cos(2.5 * t))
        sc = scene(target, 0.3 * math.sin(0.7 * t), vehicle, load_en, (1.5, 0.0, 0.0), t)
        frame = render(renderer, sc)
        assert frame.labels is not None and frame.labels.load_px is not None
        assert frame.labels.target_centre_px is not None
        gap = math.dist(frame.labels.load_px, frame.labels.target_centre_px)
        occluded += gap < frame.labels.load_radius_px + 20
        obs = track.update(frame.image, sc.p_I, sc.R_I_B)
        assert isinstance(obs, TargetObservation), (k, obs)
        assert error_px(obs, frame) <= 3.0, k
    assert occluded >= 10  # the scenario does occlude the box
    assert track.stats.lost == 0


@KCF_ON
def test_hidden_box_is_carried_by_the_tracker_and_redetected(
    camera: CameraModel, renderer: Renderer, half: bool
) -> None:
    """The target drives north right behind the load's image (x = -0.36 m: on the ray from the
    camera, 0.15 m ahead of the anchor, through the load hanging 1.5 m below it). While the load
    covers the whole box, KCF carries the ROI but those frames have no measurement (n: without
    ``roi_check`` KCF's box would be one, see test_redetection_every_k_frames); once the box
    reappears, the detector takes over."""
    track = tracker(camera, half)
    sources = []
    for k in range(30):
        sc = scene((-0.36, -0.75 + 0.05 * k), math.pi / 2, t=k / 30.0)
        frame = render(renderer, sc)
        obs = track.update(frame.image, sc.p_I, sc.R_I_B)
        if isinstance(obs, NotFound):
            assert "the tracker keeps the ROI" in obs.reason, (k, obs)
            sources.append("n")
            continue
        sources.append(obs.source[0])
        if obs.source == "detector":
            assert error_px(obs, frame) <= 3.0, k
    carried = "".join(sources).strip("d")
    assert carried and set(carried) == {"n"}, "".join(sources)  # one stretch carried by KCF
    assert sources[-1] == "d"
    # at half resolution KCF loses the half-hidden box once (frame 8), and the whole-frame
    # search that follows finds it in that frame: the measurements are those of full resolution
    assert track.stats.failures == (1 if half else 0), track.stats


@KCF_ON
def test_redetection_every_k_frames(camera: CameraModel, renderer: Renderer, half: bool) -> None:
    track = tracker(camera, half, redetect_every_frames=4, roi_check=False)
    sc = scene((0.5, 0.8), load_en=(-0.3, -0.3))
    sources = []
    for k in range(13):
        frame = render(renderer, dataclasses.replace(sc, t=k / 30.0))
        obs = track.update(frame.image, sc.p_I, sc.R_I_B)
        assert isinstance(obs, TargetObservation)
        sources.append(obs.source[0])
    # frame 0 seeds KCF; the whole frame is checked again on every 4th tracked frame
    assert "".join(sources) == "dtttdtttdtttd"
    assert track.stats.redetections == 3
    assert track.stats.reseeds == 4


def test_tracker_failure_triggers_redetection(camera: CameraModel, renderer: Renderer) -> None:
    track = tracker(camera, redetect_every_frames=100, roi_check=False)
    sc = scene((0.5, 0.8), load_en=(-0.3, -0.3))
    for k in range(4):  # KCF judges its first update after a seed lenient: track a while
        frame = render(renderer, dataclasses.replace(sc, t=k / 30.0))
        assert isinstance(track.update(frame.image, sc.p_I, sc.R_I_B), TargetObservation)
    # a black frame (a camera glitch): KCF loses the target and the detector is asked at once
    dark = np.zeros_like(frame.image)
    obs = track.update(dark, sc.p_I, sc.R_I_B)
    assert isinstance(obs, NotFound)
    assert "the tracker lost the target" in obs.reason
    assert (track.stats.failures, track.stats.redetections) == (1, 1)
    # the next good frame is searched whole and found
    frame = render(renderer, dataclasses.replace(sc, t=0.1))
    obs = track.update(frame.image, sc.p_I, sc.R_I_B)
    assert isinstance(obs, TargetObservation) and obs.source == "detector"
    assert error_px(obs, frame) <= 1.5


@pytest.mark.parametrize(
    "rect",
    [(10, 20, 30, 40), (11, 21, 31, 41), (0, 0, 1, 1), (639, 479, 1, 1)],
    ids=["even", "odd", "corner-pixel", "last-pixel"],
)
def test_a_halved_box_covers_the_box_by_at_most_a_pixel_more(
    rect: tuple[int, int, int, int],
) -> None:
    x, y, w, h = rect
    hx, hy, hw, hh = _from_blocks(_to_blocks(rect, 2), 2)
    assert hx <= x and hy <= y and hx + hw >= x + w and hy + hh >= y + h
    assert x - hx <= 1 and y - hy <= 1 and hx + hw - (x + w) <= 1 and hy + hh - (y + h) <= 1
    assert hx % 2 == hy % 2 == hw % 2 == hh % 2 == 0
    assert _to_blocks(rect, 1) == rect == _from_blocks(rect, 1)  # KCF on the frame itself


def test_drifting_tracker_is_reseeded(camera: CameraModel, renderer: Renderer) -> None:
    track = tracker(camera, redetect_every_frames=100, roi_check=True, drift_px=2.0)
    first = scene((0.5, 0.8), load_en=(-0.3, -0.3))
    track.update(render(renderer, first).image, first.p_I, first.R_I_B)
    # a small jump that KCF follows only in part: the ROI detection disagrees with it
    moved = scene((0.56, 0.84), load_en=(-0.3, -0.3), t=0.1)
    frame = render(renderer, moved)
    obs = track.update(frame.image, moved.p_I, moved.R_I_B)
    assert isinstance(obs, TargetObservation)
    assert error_px(obs, frame) <= 1.5
    assert track.stats.drifts + track.stats.failures >= 1
    assert track.stats.reseeds == 2


@pytest.mark.parametrize(
    "vehicle", [(0.0, 0.0), (37.0, -12.0), (-80.0, 55.0)], ids=["home", "field", "road-edge"]
)
def test_no_false_detection_on_ground_only(
    camera: CameraModel, renderer: Renderer, vehicle: tuple[float, float]
) -> None:
    track = tracker(camera)
    for k in range(3):
        sc = scene(None, vehicle=(vehicle[0] + 0.5 * k, vehicle[1]), load_en=None, t=0.3 * k)
        obs = track.update(render(renderer, sc).image, sc.p_I, sc.R_I_B)
        assert isinstance(obs, NotFound)
        assert "finds no target" in obs.reason
    assert track.stats.lost == 3


def test_camera_not_looking_down_finds_nothing(camera: CameraModel, renderer: Renderer) -> None:
    track = tracker(camera)
    sc = scene((0.0, 0.0))
    image = render(renderer, sc).image
    obs = track.update(image, sc.p_I, euler_to_matrix(0.0, math.radians(100.0), 0.0))
    assert isinstance(obs, NotFound)
    assert "does not look down" in obs.reason


def test_detector_alone_ignores_blobs_of_the_wrong_size(
    camera: CameraModel, renderer: Renderer
) -> None:
    sc = scene((0.5, 0.8), load_en=(-0.3, -0.3))
    image = render(renderer, sc).image
    detector = ClassicalTargetDetector(CONFIG.perception)
    assert detector.detect(image, (50.0, 38.0)) is not None
    assert detector.detect(image, (200.0, 150.0)) is None  # expected 4x larger: not the box


def test_wrong_image_size_is_refused(camera: CameraModel) -> None:
    with pytest.raises(ValueError, match="width_px/height_px"):
        tracker(camera).update(np.zeros((10, 10, 3), dtype=np.uint8), np.zeros(3), np.eye(3))


@pytest.mark.parametrize(
    ("shape", "seed"),
    [("rotated-rectangle", 1), ("bitten-rectangle", 2), ("scattered", 3), ("one-row", 4)],
    ids=["rotated-rectangle", "bitten-rectangle", "scattered", "one-row"],
)
def test_row_ends_give_the_minimum_area_rectangle_of_all_pixels(shape: str, seed: int) -> None:
    # the rectangle fit's heading comes from the minimum-area rectangle of the box-top pixels;
    # the rows' first and last pixels must give the same one as all of them
    rng = np.random.default_rng(seed)
    mask = np.zeros((120, 150), dtype=np.uint8)
    if shape == "scattered":
        mask[rng.random(mask.shape) < 0.02] = 1
    elif shape == "one-row":
        mask[40, 30:90] = 1
    else:
        corners = cv2.boxPoints(((75.3, 58.1), (84.0, 56.0), 23.0 + 40.0 * seed))
        cv2.fillConvexPoly(mask, np.round(corners).astype(np.int32), 1)
        if shape == "bitten-rectangle":
            cv2.circle(mask, (60, 45), 22, 0, -1)  # the load hides a corner
    top = mask > 0
    ys, xs = np.nonzero(top)
    every = cv2.minAreaRect(np.column_stack([xs, ys]).astype(np.float32))
    ends = _row_ends(top)
    assert len(ends) < len(xs) or shape == "scattered"
    (cu, cv), (w, h), angle = cv2.minAreaRect(ends)
    assert (cu, cv, w, h, angle) == pytest.approx((*every[0], *every[1], every[2]))


def test_percentile_of_counts_is_numpys_percentile_of_the_values() -> None:
    rng = np.random.default_rng(3)
    for k in range(300):
        lo = int(rng.integers(0, 256))
        values = rng.integers(lo, int(rng.integers(lo, 256)) + 1, int(rng.integers(1, 2000)))
        if k % 4 == 0:
            values[:] = values[0]  # one value only
        counts = np.bincount(values, minlength=256).astype(np.float32)  # as cv2.calcHist gives
        for q in (90.0, 50.0, 10.0, 100.0, 0.0):
            assert percentile_of_counts(counts, q) == float(np.percentile(values, q))
