"""The shipped CNN detectors (perception/cnn.py): the model loads, finds the load and the target
on rendered frames near the renderer's labels, runs once per frame for both detectors, decodes
the heat-map as specified, and a missing or corrupt model gives a clear error and the classical
detectors with a warning. Needs only the inference dependencies (OpenCV), not PyTorch."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from uavdrop.config import Config, ConfigError, default_config_path, load_config
from uavdrop.lab.perception_bench import bench_frames
from uavdrop.perception import cnn
from uavdrop.perception.detection import HalfFrame, HsvFrame, NotFound
from uavdrop.perception.geometry import CameraModel
from uavdrop.perception.load_detector import ClassicalCableSegmenter, LoadDetector
from uavdrop.perception.target_detector import ClassicalTargetDetector
from uavdrop.sim.renderer import RenderedFrame, SceneSnapshot

CONFIG = load_config()
CAMERA = CameraModel.from_config(CONFIG.camera)
# the box top's length and width in pixels from the bench's 5 m above it: f l / 5 m
BOX_PX = (
    CONFIG.camera.fx_px * CONFIG.target.box_size_m[0] / 5.0,
    CONFIG.camera.fx_px * CONFIG.target.box_size_m[1] / 5.0,
)
SHIPPED = (cnn.MODEL_DIR / cnn.MODEL).read_bytes()
"""the shipped model file's bytes"""


def cnn_config(model_dir: Path | str = "") -> Config:
    return dataclasses.replace(
        CONFIG,
        perception=dataclasses.replace(
            CONFIG.perception, detector="cnn", cnn_model_dir=str(model_dir)
        ),
    )


@pytest.fixture(scope="module")
def frames() -> list[tuple[SceneSnapshot, RenderedFrame]]:
    # the shipped image formation; texture seed 21 is not one of the training set
    return bench_frames(CONFIG, 24, seed=21)


def test_shipped_models_are_small_and_recorded() -> None:
    assert 0 < (cnn.MODEL_DIR / cnn.MODEL).stat().st_size <= 5 * 1024 * 1024
    record = (cnn.MODEL_DIR / cnn.RECORD).read_text()
    assert '"torch"' in record and '"held_out"' in record


def test_cnn_load_pixel_near_the_label(
    frames: list[tuple[SceneSnapshot, RenderedFrame]],
) -> None:
    loads = LoadDetector(
        CAMERA, CONFIG.load.cable_length_m, CONFIG.perception, cnn.CnnCableSegmenter()
    )
    errors = []
    for scene, frame in frames:
        assert frame.labels is not None and frame.labels.load_px is not None
        found = loads.detect(frame.image, scene.R_I_B)
        assert not isinstance(found, NotFound), found.reason
        errors.append(math.dist(found.load_px, frame.labels.load_px))
    assert float(np.median(errors)) <= 3.0
    assert max(errors) <= 8.0


def test_cnn_target_centre_near_the_label(
    frames: list[tuple[SceneSnapshot, RenderedFrame]],
) -> None:
    detector = cnn.CnnTargetDetector()
    errors = []
    for _, frame in frames:
        labels = frame.labels
        assert labels is not None and labels.target_centre_px is not None
        found = detector.detect(frame.image, BOX_PX)
        assert found is not None
        errors.append(math.dist(found.centre_px, labels.target_centre_px))
        x, y, w, h = found.box
        assert labels.box_rect is not None
        assert box_iou(found.box, labels.box_rect) >= 0.4
        assert x <= found.centre_px[0] <= x + w and y <= found.centre_px[1] <= y + h
    assert float(np.median(errors)) <= 4.0
    assert max(errors) <= 12.0


def test_roi_reports_the_peak_in_and_around_it(
    frames: list[tuple[SceneSnapshot, RenderedFrame]],
) -> None:
    detector = cnn.CnnTargetDetector()
    for _, frame in frames[::4]:
        found = detector.detect(frame.image, BOX_PX)
        assert found is not None
        again = detector.detect(frame.image, BOX_PX, found.box)
        assert again is not None and again.centre_px == found.centre_px
        x, y, w, h = found.box
        # a KCF box lagging a whole box width behind is still re-checked (the margin)
        lagging = detector.detect(frame.image, BOX_PX, (x + w, y, w, h))
        assert lagging is not None and lagging.centre_px == found.centre_px
        # the same size of window on the far side of the image holds no box top
        far = (640 - w if x < 320 - w // 2 else 0, 480 - h if y < 240 - h // 2 else 0, w, h)
        assert detector.detect(frame.image, BOX_PX, far) is None


def test_one_forward_pass_per_frame(
    frames: list[tuple[SceneSnapshot, RenderedFrame]],
) -> None:
    net = cnn.CnnNet()
    image = frames[0][1].image.copy()
    first = net.run(image)
    assert net.run(image) is first  # the tracker asking after the load detector
    assert net.run(image.copy()) is not first  # another frame
    image[:] = frames[1][1].image  # a camera buffer refilled in place
    refilled = net.run(image)
    assert refilled is not first
    assert not np.array_equal(refilled.det[0], first.det[0])


def box_iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    iw = max(0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    ih = max(0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def test_no_target_in_a_plain_frame() -> None:
    grey = np.full((480, 640, 3), 110, dtype=np.uint8)
    assert cnn.CnnTargetDetector().detect(grey, BOX_PX) is None


def test_wrong_frame_size_is_refused() -> None:
    with pytest.raises(ValueError, match="CNN was trained on 640x480 frames, got 320x240"):
        cnn.CnnTargetDetector().detect(np.zeros((240, 320, 3), np.uint8), (20.0, 15.0))


def heat_output(peaks: list[tuple[int, int, float]]) -> np.ndarray:
    """A target-net output with heat logits ``logit`` at cells (row, col), zero offsets
    (sigmoid 0.5) and size outputs 1.0 (64 px)."""
    rows, cols = cnn.DET_GRID
    out = np.zeros((5, rows, cols), dtype=np.float32)
    out[0] = -10.0
    out[3:5] = 1.0
    for r, c, logit in peaks:
        out[0, r, c] = logit
    return out


def test_decode_centre_closed_form() -> None:
    found = cnn.decode_centre(heat_output([(10, 20, 3.0), (40, 60, 1.0)]))
    assert found is not None
    (u, v), size, confidence = found
    # cell (row 10, col 20) of 8 px with offset 0.5: centre (20.5 * 8 - 0.5, 10.5 * 8 - 0.5)
    assert (u, v) == pytest.approx((163.5, 83.5))
    assert size == pytest.approx((64.0, 64.0))
    assert confidence == pytest.approx(1.0 / (1.0 + math.exp(-3.0)))


@pytest.mark.parametrize(
    ("roi", "expected"),
    [
        ((400, 300, 160, 120), (483.5, 323.5)),  # holds only the weaker peak
        ((0, 0, 100, 100), None),  # holds neither
        ((600, 440, 100, 100), None),  # reaches beyond the image
    ],
    ids=["weaker-peak", "empty", "past-the-edge"],
)
def test_decode_centre_in_roi(
    roi: tuple[int, int, int, int], expected: tuple[float, float] | None
) -> None:
    found = cnn.decode_centre(heat_output([(10, 20, 3.0), (40, 60, 1.0)]), roi)
    if expected is None:
        assert found is None
    else:
        assert found is not None and found[0] == pytest.approx(expected)


def test_decode_centre_below_threshold() -> None:
    assert cnn.decode_centre(heat_output([(10, 20, -1.0)])) is None  # p = 0.27 < 0.35


def test_missing_model_falls_back_to_classical(tmp_path: Path) -> None:
    with pytest.warns(RuntimeWarning, match=r"detectors\.onnx does not exist.*classical"):
        loads, tracker = cnn.make_detectors(cnn_config(tmp_path), CAMERA)
    assert isinstance(loads.segmenter, ClassicalCableSegmenter)
    assert isinstance(tracker.detector, ClassicalTargetDetector)


def _field(number: int, payload: int | str | bytes) -> bytes:
    """One protobuf field: a varint, or length-delimited bytes / text."""
    if isinstance(payload, int):
        return _varint(number << 3) + _varint(payload)
    data = payload.encode() if isinstance(payload, str) else payload
    return _varint(number << 3 | 2) + _varint(len(data)) + data


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        low, n = n & 0x7F, n >> 7
        out.append(low | (0x80 if n else 0))
        if not n:
            return bytes(out)


def identity_onnx(input_name: str = cnn.INPUT) -> bytes:
    """A valid ONNX model (no onnx package needed) whose outputs ``seg`` and ``det`` are both
    its (1, 3, 240, 320) input ``input_name``: readable, but not the network the code expects."""

    def value_info(name: str) -> bytes:
        dims = b"".join(_field(1, _field(1, d)) for d in (1, 3, 240, 320))
        return _field(1, name) + _field(2, _field(1, _field(1, 1) + _field(2, dims)))

    nodes = b"".join(
        _field(1, _field(1, input_name) + _field(2, name) + _field(4, "Identity"))
        for name in cnn.OUTPUTS
    )
    graph = nodes + _field(2, "identity") + _field(11, value_info(input_name))
    graph += b"".join(_field(12, value_info(name)) for name in cnn.OUTPUTS)
    return _field(1, 7) + _field(7, graph) + _field(8, _field(1, "") + _field(2, 13))


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"not an onnx file\x00\x01", "cannot be read by onnxruntime"),
        (b"", "cannot be read by onnxruntime"),
        (SHIPPED[: len(SHIPPED) // 2], "cannot be read by onnxruntime"),
        (identity_onnx(), r"gives outputs \('seg', 'det'\) of shapes \[\(1, 3, 240, 320\)"),
        (identity_onnx("pixels"), r"takes inputs \['pixels'\], expected \['image'\]"),
    ],
    ids=["garbage", "empty", "truncated", "wrong-network", "wrong-input"],
)
def test_corrupt_model_is_a_clear_error_and_falls_back(
    tmp_path: Path, content: bytes, match: str
) -> None:
    (tmp_path / cnn.MODEL).write_bytes(content)
    with pytest.raises(cnn.ModelLoadError, match=match):
        cnn.CnnNet(tmp_path)
    with pytest.warns(RuntimeWarning, match=match):
        loads, tracker = cnn.make_detectors(cnn_config(tmp_path), CAMERA)
    assert isinstance(loads.segmenter, ClassicalCableSegmenter)
    assert isinstance(tracker.detector, ClassicalTargetDetector)
    # KCF on the frame at half resolution, shared with the classical search, as classical has it
    assert isinstance(tracker.half_frame, HalfFrame)
    assert tracker.detector.half_frame is tracker.half_frame


def test_cnn_detectors_are_built_from_config() -> None:
    loads, tracker = cnn.make_detectors(cnn_config(), CAMERA)
    assert isinstance(loads.segmenter, cnn.CnnCableSegmenter)
    assert isinstance(tracker.detector, cnn.CnnTargetDetector)
    assert loads.segmenter.net is tracker.detector.net  # one forward pass per frame
    assert tracker.half_frame == loads.segmenter.net.half_frame  # KCF on the net's input


def test_the_half_frame_is_the_nets_input_of_that_frame(
    frames: list[tuple[SceneSnapshot, RenderedFrame]],
) -> None:
    net = cnn.CnnNet()
    (_, first), (_, second) = frames[:2]
    net.run(first.image)
    half = net.half_frame(first.image)
    assert half is net.half_frame(first.image)  # made once, with the forward pass
    assert half.shape == (240, 320, 3)
    assert np.array_equal(half, cnn.net_input(first.image))
    assert np.array_equal(net.half_frame(second.image), cnn.net_input(second.image))


def test_classical_kcf_tracks_on_a_shared_half_frame(
    frames: list[tuple[SceneSnapshot, RenderedFrame]],
) -> None:
    loads, tracker = cnn.make_detectors(CONFIG, CAMERA)
    assert isinstance(loads.segmenter, ClassicalCableSegmenter)
    assert isinstance(tracker.detector, ClassicalTargetDetector)
    half_frame = tracker.half_frame
    assert isinstance(half_frame, HalfFrame)
    assert tracker.detector.half_frame is half_frame  # the search and KCF share it
    assert isinstance(loads.segmenter.hsv_frame, HsvFrame)
    assert tracker.detector.hsv_frame is loads.segmenter.hsv_frame  # one HSV per frame
    (_, first), (_, second) = frames[:2]
    half = half_frame(first.image)
    assert half is half_frame(first.image)  # made once per frame
    assert np.array_equal(half, cnn.net_input(first.image))  # the CNN's input, 2x2 means
    assert np.array_equal(half_frame(second.image), cnn.net_input(second.image))
    reused = first.image.copy()
    assert np.array_equal(half_frame(reused), half)
    reused[:] = second.image  # new content in the same array is a new frame
    assert np.array_equal(half_frame(reused), cnn.net_input(second.image))


def test_unknown_detector_kind_is_refused(tmp_path: Path) -> None:
    text = default_config_path().read_text().replace('detector = "classical"', 'detector = "yolo"')
    path = tmp_path / "config.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="detector"):
        load_config(path)


def segmented_logits(
    centre: tuple[float, float], size: tuple[float, float], theta_deg: float, load_at: float
) -> np.ndarray:
    """(4, 240, 320) class logits of a box top (``size`` frame px, turned by ``theta_deg``)
    at ``centre`` (frame px), the load's disc of 22 px radius ``load_at`` x the half length
    along the top's long axis from its centre, and the cable from the disc up the image."""
    w_net, h_net = cnn.NET_INPUT
    ys, xs = np.mgrid[0:h_net, 0:w_net]
    u, v = 2.0 * xs + 0.5, 2.0 * ys + 0.5  # a net pixel's centre in frame px
    c, s = math.cos(math.radians(theta_deg)), math.sin(math.radians(theta_deg))
    along = (u - centre[0]) * c + (v - centre[1]) * s
    across = -(u - centre[0]) * s + (v - centre[1]) * c
    top = (np.abs(along) <= size[0] / 2) & (np.abs(across) <= size[1] / 2)
    lu, lv = centre[0] + load_at * size[0] / 2 * c, centre[1] + load_at * size[0] / 2 * s
    load = np.hypot(u - lu, v - lv) <= 22.0
    cable = (np.abs(u - lu) <= 2.0) & (v < lv) & ~load
    logits = np.zeros((4, h_net, w_net), dtype=np.float32)
    label = np.select([cable, load, top], [1, 2, 3], default=0)
    np.put_along_axis(logits, label[None], 6.0, axis=0)
    return logits


@pytest.mark.parametrize(
    ("centre", "theta_deg", "load_at"),
    [
        ((331.3, 207.8), 25.0, 5.0),  # the load well off the top
        ((331.3, 207.8), 25.0, 0.6),  # the load hides one end
        ((300.6, 250.2), -70.0, -0.4),  # ... the other end, the top turned the other way
        ((18.2, 300.7), 10.0, 5.0),  # the top runs out of the image on the left
    ],
    ids=["clear", "load-on-one-end", "load-on-other-end", "beyond-the-image"],
)
def test_segmented_top_fit_finds_the_hidden_centre(
    centre: tuple[float, float], theta_deg: float, load_at: float
) -> None:
    size = (84.0, 56.0)
    seg = segmented_logits(centre, size, theta_deg, load_at)
    guess = (centre[0] + 5.0, centre[1] - 4.0)  # the heat-map's centre is a few px off
    found = cnn.fit_segmented_top(cnn.SegLogits.from_logits(seg), guess, *size)
    assert found is not None
    # the net's pixels are 2 frame px: the rectangle's edges are known to about a pixel
    assert math.dist(found.centre_px, centre) <= 1.5
    x, y, w, h = found.box
    assert x <= found.centre_px[0] <= x + w and y <= found.centre_px[1] <= y + h


def test_segmented_top_fit_needs_a_top() -> None:
    seg = segmented_logits((331.3, 207.8), (84.0, 56.0), 25.0, 5.0)
    found = cnn.fit_segmented_top(cnn.SegLogits.from_logits(seg), (100.0, 400.0), 84.0, 56.0)
    assert found is None


def test_seg_blocks_hold_each_pixel_where_the_layout_says() -> None:
    # each logit encodes its own class, row and column: read back from where the net puts it
    rows, cols = cnn.SEG_GRID
    b = cnn.SEG_BLOCK
    blocks = np.empty((cnn.SEG_CLASSES * b * b, rows, cols), dtype=np.float32)
    r, q = np.mgrid[0:rows, 0:cols]
    for c in range(cnn.SEG_CLASSES):
        for i in range(b):
            for j in range(b):
                blocks[b * b * c + b * i + j] = 1e6 * c + 1e3 * (b * r + i) + (b * q + j)
    seg = cnn.SegLogits(blocks)
    window = seg.window(37, 51, 140, 133)
    assert window.shape == (cnn.SEG_CLASSES, 133 - 51, 140 - 37)
    c, y, x = np.mgrid[0 : cnn.SEG_CLASSES, 51:133, 37:140]
    assert np.array_equal(window, 1e6 * c + 1e3 * y + x)
    assert np.array_equal(cnn.SegLogits.from_logits(seg.window(0, 0, 320, 240)).blocks, blocks)


def test_class_masks_mark_the_most_likely_class() -> None:
    logits = np.random.default_rng(3).normal(size=(cnn.SEG_CLASSES, 240, 320)).astype(np.float32)
    cable, load = cnn.SegLogits.from_logits(logits).class_masks()
    best = np.argmax(logits, axis=0)
    assert np.array_equal(cable == 255, best == 1) and np.array_equal(load == 255, best == 2)
    assert set(np.unique(cable)) == {0, 255}


class _FixedNet:
    """Stands in for CnnNet: the same outputs for any frame (a heat-map peak, no segmented
    top, so the detector reports the heat-map's centre)."""

    def __init__(self, det: np.ndarray, seg: np.ndarray | None = None) -> None:
        h, w = cnn.NET_INPUT[1], cnn.NET_INPUT[0]
        if seg is None:
            seg = np.zeros((cnn.SEG_CLASSES, h, w), dtype=np.float32)
            seg[0] = 5.0  # background everywhere
        self.outputs = cnn.NetOutputs(
            net_input=np.zeros((h, w, 3), dtype=np.uint8),
            seg=cnn.SegLogits.from_logits(seg),
            det=det,
        )

    def run(self, image: np.ndarray) -> cnn.NetOutputs:
        return self.outputs


def test_a_weaker_peak_counts_inside_a_tracked_roi() -> None:
    # p = sigmoid(-1) = 0.27: under the whole-frame threshold, over the ROI's
    net = _FixedNet(heat_output([(10, 20, -1.0)]))
    detector = cnn.CnnTargetDetector(net)  # type: ignore[arg-type]
    frame = np.zeros((480, 640, 3), dtype=np.uint8)
    assert cnn.DET_THRESHOLD_ROI < 1.0 / (1.0 + math.e) < cnn.DET_THRESHOLD
    assert detector.detect(frame, BOX_PX) is None
    found = detector.detect(frame, BOX_PX, (150, 70, 30, 30))
    assert found is not None and found.centre_px == pytest.approx((163.5, 83.5))
    assert detector.detect(frame, BOX_PX, (500, 350, 30, 30)) is None  # the peak is not near


def test_the_detector_reports_the_fitted_top_with_the_heat_maps_confidence() -> None:
    # the heat-map peaks at (163.5, 83.5), 10 px off a top the load half hides at (170.2, 90.6)
    centre = (170.2, 90.6)
    seg = segmented_logits(centre, (84.0, 56.0), 25.0, 0.6)
    detector = cnn.CnnTargetDetector(_FixedNet(heat_output([(10, 20, 3.0)]), seg))  # type: ignore[arg-type]
    found = detector.detect(np.zeros((480, 640, 3), dtype=np.uint8), (84.0, 56.0))
    assert found is not None
    assert math.dist(found.centre_px, centre) <= 1.5
    assert found.confidence == pytest.approx(1.0 / (1.0 + math.exp(-3.0)))
