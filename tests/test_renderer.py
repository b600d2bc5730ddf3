"""The simulated camera: rendered frames against the camera model and hand-computed pixels, and
the frame sources (sim/renderer.py, sim/camera_source.py, perception/camera.py).

Objects are found in the images by colour, the way a detector would, never from the renderer's
internals. ``python tests/test_renderer.py`` prints the renderer's cost per frame.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from uavdrop.clock import VirtualTimeLoop
from uavdrop.config import CameraConfig, SimCameraConfig, load_config
from uavdrop.model.frames import cable_unit_vector, euler_to_matrix, rot_y, rot_z
from uavdrop.perception.camera import CameraError, VideoCaptureSource
from uavdrop.perception.geometry import CameraModel
from uavdrop.sim.camera_source import SimCameraSource
from uavdrop.sim.renderer import SKY_BGR, Renderer, SceneSnapshot, Segment

CONFIG = load_config()
LOAD_BGR = CONFIG.sim.camera.load_colour_bgr
BOX_BGR = CONFIG.sim.camera.target_colour_bgr
LENGTH = 1.5


def clean(**changes: float) -> SimCameraConfig:
    """Image formation without noise, exposure drift, blur or drops, unless asked for."""
    base = dataclasses.replace(
        CONFIG.sim.camera,
        exposure_s=0.0,
        noise_std_dn=0.0,
        gain_amplitude=0.0,
        drop_probability=0.0,
    )
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="module")
def camera() -> CameraModel:
    return CameraModel.from_config(CONFIG.camera)  # shipped: offset mount, barrel distortion


@pytest.fixture(scope="module")
def renderer(camera: CameraModel) -> Renderer:
    return Renderer(camera, clean(), seed=3)


def make_scene(
    p_I: tuple[float, float, float],
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0),
    load: tuple[float, float, float] | None = None,
    target: tuple[float, float] = (0.0, 0.0),
    heading: float = 0.0,
    v_I: tuple[float, float, float] = (0.0, 0.0, 0.0),
    t: float = 0.0,
) -> SceneSnapshot:
    p_L = None if load is None else np.array(load)
    return SceneSnapshot(
        t=t,
        p_I=np.array(p_I),
        R_I_B=euler_to_matrix(*rpy),
        target_xy_I=np.array(target),
        target_heading=heading,
        box_size_m=CONFIG.target.box_size_m,
        box_height_m=CONFIG.target.height_m,
        target_colour_bgr=BOX_BGR,
        p_L_I=p_L,
        cable_end_I=p_L,
        v_I=np.array(v_I),
    )


def colour_mask(image: np.ndarray, bgr: tuple[int, int, int], v_min: int) -> np.ndarray:
    """Pixels of the hue of ``bgr``, strongly saturated and at least ``v_min`` bright."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV).astype(int)
    hue = int(cv2.cvtColor(np.uint8([[bgr]]), cv2.COLOR_BGR2HSV)[0, 0, 0])
    dh = np.abs(hsv[..., 0] - hue)
    dh = np.minimum(dh, 180 - dh)
    return (dh <= 4) & (hsv[..., 1] >= 180) & (hsv[..., 2] >= v_min)


def load_mask(image: np.ndarray) -> np.ndarray:
    return colour_mask(image, LOAD_BGR, 150)


def box_top_mask(image: np.ndarray) -> np.ndarray:
    # the sides are drawn at <= 0.7 of the top's brightness: a brightness floor keeps the top
    return colour_mask(image, BOX_BGR, int(0.85 * max(BOX_BGR)))


def centroid(mask: np.ndarray) -> np.ndarray:
    vs, us = np.nonzero(mask)
    assert len(us) > 20, "object not found in the image"
    return np.array([us.mean(), vs.mean()])


# --- objects where the camera model puts them -----------------------------------------------


def test_hand_computed_pixels_without_distortion() -> None:
    cam_cfg: CameraConfig = dataclasses.replace(
        CONFIG.camera, distortion=(0.0,) * 5, p_C_B_m=(0.0, 0.0, 0.0)
    )
    f, cx, cy = CONFIG.camera.fx_px, CONFIG.camera.cx_px, CONFIG.camera.cy_px
    assert CONFIG.camera.fy_px == f
    r = Renderer(CameraModel.from_config(cam_cfg), clean(), seed=1)
    # vehicle 6 m up, level, nose east: image up = east, image left = north.
    scene = make_scene((0.0, 0.0, 6.0), load=(0.5, 0.0, 4.0), target=(-1.0, 0.5))
    image = r.render(scene).image
    # load: 0.5 m east, 2 m below the camera
    np.testing.assert_allclose(centroid(load_mask(image)), (cx, cy - f * 0.5 / 2.0), atol=0.5)
    # box top: 1 m west, 0.5 m north, 6 - h below the camera
    z = 6.0 - CONFIG.target.height_m
    np.testing.assert_allclose(
        centroid(box_top_mask(image)), (cx - f * 0.5 / z, cy + f * 1.0 / z), atol=0.5
    )


POSES = {
    "level-north": dict(p_I=(0.0, 0.0, 5.4), rpy=(0.0, 0.0, math.pi / 2), target=(1.0, -0.6)),
    "tilted-yawed": dict(p_I=(10.0, -5.0, 6.0), rpy=(0.1, -0.08, 2.0), target=(9.2, -4.4)),
    "far-corner": dict(p_I=(-3.0, 4.0, 4.5), rpy=(-0.05, 0.12, -0.7), target=(-2.0, 4.9)),
}
SWINGS = {"level-north": (0.0, 0.0), "tilted-yawed": (0.15, -0.1), "far-corner": (-0.2, 0.25)}


@pytest.mark.parametrize("name", list(POSES), ids=list(POSES))
def test_load_and_box_appear_where_the_camera_model_puts_them(
    name: str, renderer: Renderer, camera: CameraModel
) -> None:
    pose = POSES[name]
    p_I = np.array(pose["p_I"])
    p_L = p_I + LENGTH * cable_unit_vector(*SWINGS[name])
    scene = make_scene(pose["p_I"], pose["rpy"], tuple(p_L), pose["target"], heading=0.4)
    top = np.array([*pose["target"], CONFIG.target.height_m])
    proj = camera.project(np.vstack([p_L, top]), scene.p_I, scene.R_I_B)
    assert proj.in_image.all()
    assert np.linalg.norm(proj.pixels[0] - proj.pixels[1]) > 80  # apart: nothing hidden
    image = renderer.render(scene).image
    np.testing.assert_allclose(centroid(load_mask(image)), proj.pixels[0], atol=0.5)
    np.testing.assert_allclose(centroid(box_top_mask(image)), proj.pixels[1], atol=0.75)


def test_labels_agree_with_the_camera_model(renderer: Renderer, camera: CameraModel) -> None:
    pose = POSES["tilted-yawed"]
    p_L = np.array(pose["p_I"]) + LENGTH * cable_unit_vector(0.15, -0.1)
    scene = make_scene(pose["p_I"], pose["rpy"], tuple(p_L), pose["target"], heading=0.4)
    assert renderer.render(scene).labels is None
    labels = renderer.render(scene, labels=True).labels
    assert labels is not None
    top = np.array([*pose["target"], CONFIG.target.height_m])
    proj = camera.project(np.vstack([p_L, top]), scene.p_I, scene.R_I_B)
    np.testing.assert_allclose(labels.load_px, proj.pixels[0], atol=1e-9)
    np.testing.assert_allclose(labels.target_centre_px, proj.pixels[1], atol=1e-9)
    assert labels.box_rect is not None
    x, y, w, h = labels.box_rect
    assert x <= proj.pixels[1][0] <= x + w and y <= proj.pixels[1][1] <= y + h
    u, v = np.rint(proj.pixels[0]).astype(int)
    assert labels.segmentation[v, u] == Segment.LOAD
    u, v = np.rint(proj.pixels[1]).astype(int)
    assert labels.segmentation[v, u] == Segment.TARGET_TOP
    # the load's disc covers the cable's lower end; the cable runs from it out of the image
    cable_v, _ = np.nonzero(labels.cable_mask)
    assert len(cable_v) > 50
    assert cable_v.max() == camera.height_px - 1
    expected_area = math.pi * labels.load_radius_px**2
    assert np.count_nonzero(labels.segmentation == Segment.LOAD) == pytest.approx(
        expected_area, rel=0.08
    )


@pytest.mark.parametrize("name", list(POSES), ids=list(POSES))
def test_box_top_label_is_the_projected_top_face(
    renderer: Renderer, camera: CameraModel, name: str
) -> None:
    pose = POSES[name]
    heading = 0.4
    scene = make_scene(pose["p_I"], pose["rpy"], None, pose["target"], heading=heading)
    labels = renderer.render(scene, labels=True).labels
    assert labels is not None
    length, width = CONFIG.target.box_size_m
    along = np.array([math.cos(heading), math.sin(heading)])
    across = np.array([-along[1], along[0]])
    corners_xy = [
        np.array(pose["target"]) + 0.5 * (a * length * along + b * width * across)
        for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))
    ]
    corners_I = np.array([[*xy, CONFIG.target.height_m] for xy in corners_xy])
    quad = camera.project(corners_I, scene.p_I, scene.R_I_B).pixels.astype(np.float32)
    top = labels.segmentation == Segment.TARGET_TOP
    # the face's rim pixels are drawn whole: up to about half a pixel beyond its edges
    area, rim = abs(cv2.contourArea(quad)), cv2.arcLength(quad, closed=True)
    assert area <= np.count_nonzero(top) <= area + 0.75 * rim
    np.testing.assert_allclose(centroid(top), quad.mean(axis=0), atol=0.75)
    # the sides and the chassis keep their own class
    assert np.count_nonzero(labels.segmentation == Segment.TARGET) > 0


# --- occlusion ------------------------------------------------------------------------------


def test_load_hanging_over_the_target_hides_it(renderer: Renderer, camera: CameraModel) -> None:
    # the camera sits 0.15 m ahead of the anchor: the box top 0.36 m behind is right under the load
    over = make_scene((0.0, 0.0, 5.4), load=(0.0, 0.0, 3.9), target=(-0.36, 0.0))
    without = dataclasses.replace(over, p_L_I=None, cable_end_I=None)
    image, bare = renderer.render(over).image, renderer.render(without).image
    load_px = camera.project(np.array([0.0, 0.0, 3.9]), over.p_I, over.R_I_B)
    u, v = np.rint(load_px.pixels[0]).astype(int)
    assert box_top_mask(bare)[v, u]
    assert load_mask(image)[v, u]
    assert np.count_nonzero(box_top_mask(image)) < 0.5 * np.count_nonzero(box_top_mask(bare))


def test_target_hides_a_load_hanging_beyond_and_below_its_top(renderer: Renderer) -> None:
    # a low, rolled vehicle; the load hangs near the ground just north of the box, seen past
    # the box's edge
    behind = make_scene((0.0, 0.0, 2.0), (0.2, 0.0, 0.0), load=(0.0, 1.5, 0.1), target=(0.0, 1.05))
    no_target = dataclasses.replace(behind, target_xy_I=np.array([30.0, 30.0]))
    seen = np.count_nonzero(load_mask(renderer.render(behind).image))
    unhidden = np.count_nonzero(load_mask(renderer.render(no_target).image))
    assert unhidden > 500
    assert 0 < seen < 0.6 * unhidden


# --- determinism and the sensor ---------------------------------------------------------------

SENSOR_SCENE = make_scene(
    (2.0, 1.0, 5.4), (0.03, 0.05, 0.2), load=(2.1, 1.05, 3.9), target=(3.0, 0.2), t=1.3
)


def test_the_same_seed_renders_the_same_frames(camera: CameraModel) -> None:
    noisy = clean(noise_std_dn=4.0, gain_amplitude=0.1)
    a, b = Renderer(camera, noisy, seed=11), Renderer(camera, noisy, seed=11)
    c = Renderer(camera, noisy, seed=12)
    for _ in range(2):
        frame_a, frame_b = a.render(SENSOR_SCENE).image, b.render(SENSOR_SCENE).image
        np.testing.assert_array_equal(frame_a, frame_b)
    assert not np.array_equal(c.render(SENSOR_SCENE).image, frame_a)


def test_noise_has_the_configured_spread(camera: CameraModel, renderer: Renderer) -> None:
    sigma = 4.0
    noisy = Renderer(camera, clean(noise_std_dn=sigma), seed=3).render(SENSOR_SCENE).image
    diff = noisy.astype(float) - renderer.render(SENSOR_SCENE).image.astype(float)
    assert abs(diff.mean()) < 0.1
    assert diff.std() == pytest.approx(sigma, rel=0.1)


def test_exposure_gain_scales_the_frame(camera: CameraModel, renderer: Renderer) -> None:
    r = Renderer(camera, clean(gain_amplitude=0.12), seed=3)
    gains = [r.gain(t) for t in np.linspace(0.0, CONFIG.sim.camera.gain_period_s, 200)]
    assert max(gains) > 1.05 and min(gains) < 0.95 and max(abs(g - 1) for g in gains) <= 0.12
    t = float(np.linspace(0.0, CONFIG.sim.camera.gain_period_s, 200)[int(np.argmax(gains))])
    scene = dataclasses.replace(SENSOR_SCENE, t=t)
    bright = r.render(scene).image.astype(float)
    expected = np.clip(renderer.render(scene).image * r.gain(t), 0, 255)
    assert np.abs(bright - expected).max() <= 1.0


def test_motion_blur_smears_along_the_image_motion(camera: CameraModel, renderer: Renderer) -> None:
    # 6 m/s forward at 5.4 m: the ground moves ~ 420 * 6 / 5.4 * 0.008 = 3.7 px down the image
    moving = dataclasses.replace(SENSOR_SCENE, R_I_B=rot_z(0.0), v_I=np.array([6.0, 0.0, 0.0]))
    blurry = Renderer(camera, clean(exposure_s=0.008), seed=3).render(moving).image.astype(float)
    sharp = renderer.render(moving).image.astype(float)
    along = np.abs(np.diff(blurry, axis=0)).mean() / np.abs(np.diff(sharp, axis=0)).mean()
    across = np.abs(np.diff(blurry, axis=1)).mean() / np.abs(np.diff(sharp, axis=1)).mean()
    assert along < 0.75
    assert along < across - 0.1
    # hovering: no blur
    still = Renderer(camera, clean(exposure_s=0.008), seed=3).render(SENSOR_SCENE).image
    np.testing.assert_array_equal(still, renderer.render(SENSOR_SCENE).image)


@pytest.mark.parametrize(
    ("changes", "velocity"),
    [
        (dict(noise_std_dn=4.0), (0.0, 0.0, 0.0)),
        (dict(gain_amplitude=0.12), (0.0, 0.0, 0.0)),
        (dict(exposure_s=0.008), (4.0, 3.0, 0.0)),
        (dict(noise_std_dn=3.0, gain_amplitude=0.12, exposure_s=0.008), (4.0, 3.0, 0.0)),
    ],
    ids=["noise", "exposure", "blur", "all"],
)
def test_sensor_effects_keep_objects_in_place(
    changes: dict[str, float],
    velocity: tuple[float, float, float],
    camera: CameraModel,
    renderer: Renderer,
) -> None:
    scene = dataclasses.replace(SENSOR_SCENE, v_I=np.array(velocity))
    reference = renderer.render(scene).image
    image = Renderer(camera, clean(**changes), seed=3).render(scene).image
    assert np.abs(image.astype(float) - reference).mean() > 1.0
    np.testing.assert_allclose(centroid(load_mask(image)), centroid(load_mask(reference)), atol=0.5)
    np.testing.assert_allclose(
        centroid(box_top_mask(image)), centroid(box_top_mask(reference)), atol=0.5
    )


def test_the_sky_fills_the_view_above_the_horizon(renderer: Renderer) -> None:
    # pitched 90 deg (FLU): the optical axis is horizontal, and image up looks at the ground
    scene = dataclasses.replace(make_scene((0.0, 0.0, 5.0)), R_I_B=rot_y(math.pi / 2))
    sky = np.all(renderer.render(scene).image == SKY_BGR, axis=2)
    cy = round(CONFIG.camera.cy_px)
    assert sky[cy + 3 :].all()
    assert not sky[: cy - 3].any()


def test_the_ground_tiles_everywhere(renderer: Renderer) -> None:
    far = renderer.render(make_scene((1234.5, -2345.6, 5.0), target=(1300.0, 0.0))).image
    near = renderer.render(make_scene((0.0, 0.0, 5.0), target=(100.0, 0.0))).image
    assert far.std() > 5.0
    assert not np.array_equal(far, near)


# --- the simulated camera source ----------------------------------------------------------------


def run_virtual(coro):  # type: ignore[no-untyped-def]
    loop = VirtualTimeLoop()
    try:
        return loop.run_until_complete(coro)
    finally:
        loop.close()


def camera_source(
    renderer: Renderer, latency_s: float, drop: float = 0.0
) -> tuple[SimCameraSource, list[float]]:
    """A source over a fixed scene whose snapshots carry the loop time they were taken at."""
    cam_cfg = dataclasses.replace(CONFIG.camera, rate_hz=30.0, latency_s=latency_s)
    asked: list[float] = []

    def scene() -> SceneSnapshot:
        t = asyncio.get_running_loop().time()
        asked.append(t)
        return dataclasses.replace(SENSOR_SCENE, t=t)

    return SimCameraSource(cam_cfg, renderer, scene, drop_probability=drop, seed=9), asked


@pytest.mark.parametrize("latency_s", [0.03, 0.1], ids=["shorter-than-period", "longer"])
def test_sim_source_delivers_every_frame_late_by_the_latency(
    latency_s: float, renderer: Renderer
) -> None:
    source, _ = camera_source(renderer, latency_s)

    async def collect() -> list[tuple[float, int, float]]:
        loop = asyncio.get_running_loop()
        out = []
        for _ in range(8):
            frame = await source.next_frame()
            out.append((frame.t_capture, frame.seq, loop.time()))
        source.close()
        return out

    got = run_virtual(collect())
    period = 1.0 / 30.0
    for k, (t_capture, seq, t_arrival) in enumerate(got):
        assert seq == k
        assert t_capture == pytest.approx(k * period, abs=1e-9)
        assert t_arrival == pytest.approx(t_capture + latency_s, abs=1e-9)
    assert source.dropped == 0


def test_sim_source_drops_frames_at_random_and_repeatably(renderer: Renderer) -> None:
    def seqs() -> list[int]:
        source, _ = camera_source(renderer, 0.03, drop=0.4)

        async def collect() -> list[int]:
            out = [(await source.next_frame()).seq for _ in range(15)]
            source.close()
            return out

        got = run_virtual(collect())
        assert source.dropped == got[-1] + 1 - len(got)
        return got

    first = seqs()
    assert first == sorted(first) and len(set(first)) == len(first)
    assert first[-1] + 1 > len(first)  # some were lost
    assert seqs() == first


def test_sim_source_reports_a_broken_world(renderer: Renderer) -> None:
    cam_cfg = dataclasses.replace(CONFIG.camera, rate_hz=30.0)

    def scene() -> SceneSnapshot:
        raise RuntimeError("world fell over")

    source = SimCameraSource(cam_cfg, renderer, scene, drop_probability=0.0, seed=1)
    with pytest.raises(CameraError, match="simulated camera stopped"):
        run_virtual(source.next_frame())


def test_sim_source_from_config_renders_the_configured_image() -> None:
    source = SimCameraSource.from_config(CONFIG, lambda: SENSOR_SCENE, labels=True)

    async def one():  # type: ignore[no-untyped-def]
        frame = await source.next_frame()
        source.close()
        return frame

    frame = run_virtual(one())
    assert frame.image.shape == (CONFIG.camera.height_px, CONFIG.camera.width_px, 3)
    assert frame.image.dtype == np.uint8
    assert frame.labels is not None


# --- a real camera, fed from a video file -----------------------------------------------------


async def test_video_capture_source_reads_frames_in_order(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for k in range(5):
        writer.write(np.full((48, 64, 3), 40 * k, dtype=np.uint8))
    writer.release()
    source = VideoCaptureSource(str(path), latency_s=0.02)
    frames = [await source.next_frame() for _ in range(5)]
    assert [f.seq for f in frames] == list(range(5))
    assert all(f.image.shape == (48, 64, 3) for f in frames)
    assert [round(float(f.image.mean()) / 40) for f in frames] == list(range(5))
    now = asyncio.get_running_loop().time()
    assert all(f.t_capture <= now - 0.02 for f in frames)
    assert all(a.t_capture <= b.t_capture for a, b in itertools.pairwise(frames))
    with pytest.raises(CameraError, match="end of the stream"):
        await source.next_frame()
    source.close()


def test_video_capture_source_refuses_a_missing_camera(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="cannot open"):
        VideoCaptureSource(str(tmp_path / "no-such-camera.avi"), latency_s=0.0)


# --- benchmark (not a test) ---------------------------------------------------------------------


def bench_render(frames: int = 300) -> None:
    """Print the renderer's cost per 640x480 frame with the shipped camera and [sim.camera]."""
    camera = CameraModel.from_config(CONFIG.camera)
    r = Renderer(camera, CONFIG.sim.camera, seed=1)
    cases = {
        "hover": dataclasses.replace(SENSOR_SCENE, v_I=np.zeros(3)),
        "fast (blur)": dataclasses.replace(SENSOR_SCENE, v_I=np.array([5.0, 2.0, 0.0])),
    }
    for name, scene in cases.items():
        for labels in (False, True):
            r.render(scene, labels=labels)
            start = time.perf_counter()
            for k in range(frames):
                r.render(dataclasses.replace(scene, t=k / 30.0), labels=labels)
            ms = (time.perf_counter() - start) / frames * 1e3
            print(f"render {name:12s} labels={labels!s:5s}: {ms:.2f} ms/frame")


if __name__ == "__main__":
    bench_render()
