"""The load detector (perception/load_detector.py) on rendered frames, scored against the
renderer's labels and against the cable vector the scene was built from (Eq. 1)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from uavdrop.config import load_config
from uavdrop.model.frames import euler_to_matrix
from uavdrop.perception.detection import CableSegmentation, Image, NotFound
from uavdrop.perception.geometry import CameraModel
from uavdrop.perception.load_detector import (
    TRACK_WINDOW_PX,
    ClassicalCableSegmenter,
    LoadDetection,
    LoadDetector,
    _image_window,
)
from uavdrop.sim.renderer import RenderedFrame, Renderer, SceneSnapshot, Segment

CONFIG = load_config()
LENGTH = CONFIG.load.cable_length_m
HEIGHT = CONFIG.target.height_m + 5.0  # vehicle 5 m above the box top


@pytest.fixture(scope="module")
def camera() -> CameraModel:
    return CameraModel.from_config(CONFIG.camera)  # offset mount, barrel distortion


@pytest.fixture(scope="module")
def renderer(camera: CameraModel) -> Renderer:
    # the shipped image formation: noise, exposure drift, motion blur
    return Renderer(camera, CONFIG.sim.camera, seed=11)


@pytest.fixture(scope="module")
def detector(camera: CameraModel) -> LoadDetector:
    return LoadDetector(camera, LENGTH, CONFIG.perception)


def swing(east: float, north: float) -> np.ndarray:
    """Cable unit vector with horizontal components (east, north), hanging downwards."""
    return np.array([east, north, -math.sqrt(1.0 - east * east - north * north)])


def scene(
    n_I: np.ndarray | None,
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0),
    v_I: tuple[float, float, float] = (0.0, 0.0, 0.0),
    target: tuple[float, float] = (0.8, 0.6),
    t: float = 0.0,
) -> SceneSnapshot:
    p_I = np.array([0.0, 0.0, HEIGHT])
    p_L = None if n_I is None else p_I + LENGTH * n_I
    return SceneSnapshot(
        t=t,
        p_I=p_I,
        R_I_B=euler_to_matrix(*rpy),
        target_xy_I=np.array(target),
        target_heading=0.4,
        box_size_m=CONFIG.target.box_size_m,
        box_height_m=CONFIG.target.height_m,
        target_colour_bgr=CONFIG.sim.camera.target_colour_bgr,
        p_L_I=p_L,
        cable_end_I=p_L,
        v_I=np.array(v_I),
    )


POSES = [
    ((0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((0.25, 0.15), (0.0, 0.0, 0.0), (1.5, 0.5, 0.0)),
    ((-0.2, 0.3), (0.05, -0.08, 0.3), (0.0, 2.0, 0.0)),
    ((0.35, -0.2), (-0.1, 0.1, -0.5), (2.0, -1.0, 0.2)),
    ((0.1, -0.3), (0.0, 0.0, 1.2), (0.0, 0.0, 0.0)),
    ((0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
]
POSE_IDS = ["hanging", "swing-ne", "swing-nw-tilted", "swing-se-fast", "swing-s-yawed", "over-box"]


def render(renderer: Renderer, sc: SceneSnapshot) -> RenderedFrame:
    frame = renderer.render(sc, labels=True)
    assert frame.labels is not None
    return frame


@pytest.mark.parametrize(("swing_en", "rpy", "v_I"), POSES, ids=POSE_IDS)
def test_load_pixel_and_cable_vector_match_the_truth(
    renderer: Renderer,
    detector: LoadDetector,
    swing_en: tuple[float, float],
    rpy: tuple[float, float, float],
    v_I: tuple[float, float, float],
) -> None:
    n_true = swing(*swing_en)
    target = (0.0, 0.15) if swing_en == (0.0, 0.0) and v_I == (0.0, 0.0, 0.0) else (0.8, 0.6)
    sc = scene(n_true, rpy, v_I, target=target, t=1.3)
    frame = render(renderer, sc)
    assert frame.labels is not None and frame.labels.load_px is not None
    u, v = frame.labels.load_px
    assert 0 < u < CONFIG.camera.width_px and 0 < v < CONFIG.camera.height_px, "pose: load in view"
    found = detector.detect(frame.image, sc.R_I_B)
    assert isinstance(found, LoadDetection), found
    assert math.dist(found.load_px, frame.labels.load_px) <= 3.0
    angle = math.degrees(math.acos(min(1.0, float(found.n_I @ n_true))))
    assert angle <= 1.0
    truth = frame.labels.cable_mask
    iou = np.count_nonzero(truth & found.cable_mask) / np.count_nonzero(truth | found.cable_mask)
    assert iou >= 0.7
    assert 0.0 < found.confidence <= 1.0


def test_a_windows_segmentation_is_the_frames_inside_it(
    renderer: Renderer, detector: LoadDetector
) -> None:
    segmenter = detector.segmenter
    assert isinstance(segmenter, ClassicalCableSegmenter)
    for swing_en, rpy, v_I in POSES:
        image = render(renderer, scene(swing(*swing_en), rpy, v_I, t=0.7)).image
        whole = segmenter.segment(image)
        for x0, y0, x1, y1 in [(0, 0, 640, 480), (250, 180, 451, 381), (0, 300, 120, 480)]:
            part = segmenter.segment_window(image, (x0, y0, x1, y1))
            for mine, frames in ((part.cable, whole.cable), (part.load, whole.load)):
                assert np.array_equal(mine[y0:y1, x0:x1], frames[y0:y1, x0:x1])
                mine[y0:y1, x0:x1] = 0
                assert not mine.any()  # nothing outside the window


def test_a_detector_following_the_load_finds_what_the_whole_frame_search_finds(
    camera: CameraModel, renderer: Renderer, detector: LoadDetector
) -> None:
    following = LoadDetector(camera, LENGTH, CONFIG.perception, track=True)
    windows: list[tuple[int, int, int, int]] = []
    segmenter = following.segmenter
    assert isinstance(segmenter, ClassicalCableSegmenter)
    segment_window = segmenter.segment_window

    def spy(image: Image, window: tuple[int, int, int, int]) -> CableSegmentation:
        windows.append(window)
        return segment_window(image, window)

    segmenter.segment_window = spy  # type: ignore[method-assign]
    # a load swinging through the view, then out of it (cable only), then back
    swings = [(0.02 * k, 0.015 * k) for k in range(12)] + [(-0.45, 0.1)] + [(0.1, 0.05)] * 2
    for k, swing_en in enumerate(swings):
        sc = scene(swing(*swing_en), t=0.1 * k)
        image = render(renderer, sc).image
        mine, whole = following.detect(image, sc.R_I_B), detector.detect(image, sc.R_I_B)
        assert isinstance(mine, LoadDetection) == isinstance(whole, LoadDetection), (mine, whole)
        if isinstance(mine, LoadDetection) and isinstance(whole, LoadDetection):
            assert mine.load_px == whole.load_px
            assert np.array_equal(mine.n_I, whole.n_I)
    # searched in a window first on every frame after one with the load: all but the first
    # frame and the one after the load left the view
    assert len(windows) == len(swings) - 2, windows
    assert all((w[2] - w[0], w[3] - w[1]) == (2 * TRACK_WINDOW_PX + 1,) * 2 for w in windows)


def test_a_followed_load_cut_by_the_window_is_searched_in_the_whole_frame(
    camera: CameraModel, renderer: Renderer, detector: LoadDetector
) -> None:
    sc = scene(swing(0.1, 0.05))
    frame = render(renderer, sc)
    assert frame.labels is not None and frame.labels.load_px is not None
    whole = detector.detect(frame.image, sc.R_I_B)
    assert isinstance(whole, LoadDetection)
    following = LoadDetector(camera, LENGTH, CONFIG.perception, track=True)
    u, v = frame.labels.load_px
    # the window's left edge through the load, its right edge through it, far from it, or
    # centred beyond the image's edge (a load found cut by the edge: its centre lies outside)
    outside = [(u, -TRACK_WINDOW_PX - 3.0), (camera.width_px + TRACK_WINDOW_PX + 3.0, v)]
    for last in [
        (u + TRACK_WINDOW_PX - 2, v),
        (u - TRACK_WINDOW_PX + 2, v),
        (30.0, 30.0),
        *outside,
    ]:
        following._last_load_px = last
        found = following.detect(frame.image, sc.R_I_B)
        assert isinstance(found, LoadDetection), found
        assert found.load_px == whole.load_px
        assert found.cable_pixels == whole.cable_pixels  # the whole frame's cable


def test_load_cut_by_the_image_border_is_centred_by_its_free_rim(
    camera: CameraModel, renderer: Renderer, detector: LoadDetector
) -> None:
    # swing forward until the load disc crosses the image's top edge (image top = nose)
    for east in np.arange(0.5, 0.8, 0.01):
        sc = scene(swing(float(east), 0.0))
        frame = render(renderer, sc)
        assert frame.labels is not None and frame.labels.load_px is not None
        v_centre, radius = frame.labels.load_px[1], frame.labels.load_radius_px
        if 0.3 * radius < v_centre < 0.7 * radius:
            break
    else:
        pytest.fail("no swing puts the load across the image border")
    found = detector.detect(frame.image, sc.R_I_B)
    assert isinstance(found, LoadDetection), found
    assert math.dist(found.load_px, frame.labels.load_px) <= 3.0


def test_no_cable_in_the_frame_is_a_clear_not_found(
    renderer: Renderer, detector: LoadDetector
) -> None:
    frame = render(renderer, scene(None))
    found = detector.detect(frame.image, np.eye(3))
    assert isinstance(found, NotFound)
    assert "no cable in view" in found.reason


def test_load_out_of_view_is_a_clear_not_found(renderer: Renderer, detector: LoadDetector) -> None:
    # swinging backwards: the load passes below the image's bottom edge, the cable with it
    sc = scene(swing(-0.45, 0.1))
    frame = render(renderer, sc)
    assert frame.labels is not None and frame.labels.load_px is not None
    assert frame.labels.load_px[1] > CONFIG.camera.height_px  # the truth: out of the image
    found = detector.detect(frame.image, sc.R_I_B)
    assert isinstance(found, NotFound)


def test_cable_vector_beyond_the_angle_limit_is_rejected(
    camera: CameraModel, renderer: Renderer
) -> None:
    strict = dataclasses.replace(CONFIG.perception, max_load_angle_deg=10.0)
    sc = scene(swing(0.3, 0.2))  # 21 deg from the vertical
    found = LoadDetector(camera, LENGTH, strict).detect(render(renderer, sc).image, sc.R_I_B)
    assert isinstance(found, NotFound)
    assert "max_load_angle_deg" in found.reason


class TruthSegmenter:
    """A perfect segmentation model (the renderer's labels): stands in for a learned one."""

    def __init__(self, frame: RenderedFrame) -> None:
        assert frame.labels is not None
        self.seg = frame.labels.segmentation

    def segment(self, image: Image) -> CableSegmentation:
        cable = np.where(self.seg == Segment.CABLE, 255, 0).astype(np.uint8)
        load = np.where(self.seg == Segment.LOAD, 255, 0).astype(np.uint8)
        return CableSegmentation(cable=cable, load=load)


def test_any_segmentation_model_plugs_in(camera: CameraModel, renderer: Renderer) -> None:
    sc = scene(swing(0.2, -0.3), v_I=(1.0, 0.0, 0.0))
    frame = render(renderer, sc)
    assert frame.labels is not None and frame.labels.load_px is not None
    detector = LoadDetector(camera, LENGTH, CONFIG.perception, segmenter=TruthSegmenter(frame))
    found = detector.detect(frame.image, sc.R_I_B)
    assert isinstance(found, LoadDetection), found
    assert math.dist(found.load_px, frame.labels.load_px) <= 1.0


class BlockTruthSegmenter(TruthSegmenter):
    """The labels' cable and load in 2x2 blocks (a block is of the class when any of its
    pixels is), as the CNN gives them; ``wrong`` names a map given at the image's size."""

    def __init__(self, frame: RenderedFrame, wrong: str = "") -> None:
        super().__init__(frame)
        self.wrong = wrong

    def segment(self, image: Image) -> CableSegmentation:
        full = super().segment(image)
        h, w = full.cable.shape
        maps = {
            name: score if name == self.wrong else score.reshape(h // 2, 2, w // 2, 2).max((1, 3))
            for name, score in (("cable", full.cable), ("load", full.load))
        }
        return CableSegmentation(cable=maps["cable"], load=maps["load"], block_px=2)


def test_maps_in_blocks_are_read_as_their_image_pixels(
    camera: CameraModel, renderer: Renderer
) -> None:
    sc = scene(swing(0.2, -0.3), v_I=(1.0, 0.0, 0.0))
    frame = render(renderer, sc)
    assert frame.labels is not None and frame.labels.load_px is not None
    segmenter = BlockTruthSegmenter(frame)
    detector = LoadDetector(camera, LENGTH, CONFIG.perception, segmenter=segmenter)
    found = detector.detect(frame.image, sc.R_I_B)
    assert isinstance(found, LoadDetection), found
    assert math.dist(found.load_px, frame.labels.load_px) <= 1.0
    # the cable's pixels (those near its fitted line) lie in the map's cable blocks, and
    # most of the blocks' image pixels are the cable's
    blocks = segmenter.segment(frame.image).cable
    enlarged = np.repeat(np.repeat(blocks, 2, axis=0), 2, axis=1) == 255
    assert found.cable_mask.shape == enlarged.shape
    assert np.all(enlarged[found.cable_mask])
    assert found.cable_pixels >= 0.8 * np.count_nonzero(enlarged)


@pytest.mark.parametrize(
    "corners",
    [(10, 20, 130, 90), (11, 21, 131, 91), (0, 0, 640, 480), (529, 369, 640, 480)],
    ids=["even", "odd", "whole", "bottom-right"],
)
def test_a_window_of_a_map_in_blocks_is_that_of_its_image(
    corners: tuple[int, int, int, int],
) -> None:
    blocks = np.random.default_rng(5).integers(0, 256, (240, 320), dtype=np.uint8)
    image = np.repeat(np.repeat(blocks, 2, axis=0), 2, axis=1)
    x0, y0, x1, y1 = corners
    assert np.array_equal(_image_window(blocks, 2, corners), image[y0:y1, x0:x1])
    assert np.array_equal(_image_window(image, 1, corners), image[y0:y1, x0:x1])


@pytest.mark.parametrize("wrong", ["cable", "load"], ids=["cable-map", "load-map"])
def test_a_map_of_the_wrong_size_is_refused(
    camera: CameraModel, renderer: Renderer, wrong: str
) -> None:
    frame = render(renderer, scene(swing(0.2, -0.3)))
    segmenter = BlockTruthSegmenter(frame, wrong=wrong)
    detector = LoadDetector(camera, LENGTH, CONFIG.perception, segmenter=segmenter)
    message = rf"{wrong} map is 640x480 in blocks of 2 px.*must be 320x240"
    with pytest.raises(ValueError, match=message):
        detector.detect(frame.image, np.eye(3))


def test_a_block_under_one_pixel_is_refused() -> None:
    mask = np.zeros((480, 640), dtype=np.uint8)
    with pytest.raises(ValueError, match="block_px must be at least 1"):
        CableSegmentation(cable=mask, load=mask, block_px=0)


def test_wrong_image_size_is_refused(detector: LoadDetector) -> None:
    with pytest.raises(ValueError, match="width_px/height_px"):
        detector.detect(np.zeros((240, 320, 3), dtype=np.uint8), np.eye(3))


def test_camera_on_the_cable_anchor_is_refused(camera: CameraModel) -> None:
    on_anchor = CameraModel(
        camera.K,
        camera.distortion,
        camera.R_B_C,
        np.zeros(3),
        width_px=camera.width_px,
        height_px=camera.height_px,
    )
    with pytest.raises(ValueError, match="p_C_B_m"):
        LoadDetector(on_anchor, LENGTH, CONFIG.perception)


def test_non_positive_cable_length_is_refused(camera: CameraModel) -> None:
    with pytest.raises(ValueError, match="cable_length_m"):
        LoadDetector(camera, 0.0, CONFIG.perception)
