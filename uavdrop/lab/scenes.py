"""Varied, labelled camera frames for training the CNN detectors and for the held-out bench.

The simulator's renderer (``sim/renderer.py``, used through its public API only) draws the
scene; this module chooses the scenes and post-processes the frames for what the renderer has no
knob for. Each *sequence* is one renderer (one ground-texture seed, one noise level and load
colour) flying one short follow of a target at 30 Hz, with, per sequence:

- the vehicle's height above the ground, attitude (roll/pitch swaying, any yaw), velocity (blur);
- the load swinging on the cable (sometimes no load or cable at all);
- the target's position relative to the vehicle (sometimes partly or wholly out of view, so
  that false detections can be counted), heading and box-top colour shade;
- lighting applied to the rendered image: an overall gain, a colour tint (per-channel gains),
  a gamma, a soft cast shadow of random shape; the ground alone may be re-tinted (another soil
  or grass colour) using the label image; extra defocus blur.

The labels (:class:`~uavdrop.sim.renderer.RenderLabels`) are the renderer's; the lighting and
blur do not move anything, so they stay exact. :data:`TRAINING` and :data:`HELD_OUT` draw from
disjoint settings: other ground-texture seeds, gains outside the training range, another
box-top shade and a height band the training set does not reach.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config
from uavdrop.model.frames import euler_to_matrix
from uavdrop.perception.geometry import CameraModel
from uavdrop.sim.renderer import Renderer, RenderLabels, SceneSnapshot, Segment

Image = NDArray[np.uint8]
Range = tuple[float, float]
BGR = tuple[int, int, int]

FRAME_RATE_HZ = 30.0


@dataclass(frozen=True)
class Variation:
    """Where the settings of a set of sequences are drawn from (uniformly within each range)."""

    texture_seeds: tuple[int, ...]
    """ground-texture (renderer) seeds, shared out in order among the sequences"""
    gains: tuple[Range, ...]
    """overall exposure gain: one of these ranges, chosen at random [-]"""
    tint: float
    """per-channel gains within 1 +- this [-]"""
    gamma: Range
    """gamma applied after the gain [-]"""
    shadow_probability: float
    """chance that a sequence has a cast shadow [-]"""
    shadow_darkness: Range
    """brightness factor inside the shadow [-]"""
    ground_tint: float
    """ground pixels alone get per-channel gains within 1 +- this [-]"""
    noise_std_dn: Range
    """sensor noise [DN]"""
    defocus_sigma_px: Range
    """extra Gaussian blur [px]; below 0.3 none"""
    height_m: tuple[Range, ...]
    """camera height above the ground: one of these ranges [m]"""
    target_colours: tuple[BGR, ...]
    """box-top base colours; each sequence varies one by +- ``colour_jitter``"""
    colour_jitter: int
    """box-top colour jitter per channel [DN]"""
    no_target_probability: float
    """chance that a sequence has the target well out of view [-]"""
    no_load_probability: float
    """chance that a sequence has no load or cable drawn [-]"""


TRAINING = Variation(
    texture_seeds=tuple(range(12)),
    gains=((0.72, 1.3),),
    tint=0.08,
    gamma=(0.85, 1.15),
    shadow_probability=0.4,
    shadow_darkness=(0.45, 0.8),
    ground_tint=0.15,
    noise_std_dn=(1.0, 6.0),
    defocus_sigma_px=(0.0, 1.2),
    height_m=((3.0, 7.0),),
    target_colours=((200, 90, 30), (180, 70, 20), (225, 110, 45)),
    colour_jitter=15,
    no_target_probability=0.1,
    no_load_probability=0.05,
)
"""the training set's settings"""

HELD_OUT = Variation(
    texture_seeds=(1001, 1002, 1003, 1004),
    gains=((0.55, 0.68), (1.34, 1.5)),
    tint=0.1,
    gamma=(0.8, 1.2),
    shadow_probability=0.5,
    shadow_darkness=(0.45, 0.8),
    ground_tint=0.2,
    noise_std_dn=(2.0, 7.0),
    defocus_sigma_px=(0.0, 1.4),
    height_m=((7.0, 8.0),),
    target_colours=((210, 125, 70),),
    colour_jitter=8,
    no_target_probability=0.1,
    no_load_probability=0.05,
)
"""settings the training set never saw: textures, lighting, box-top shade, heights"""


@dataclass(frozen=True)
class LabelledFrame:
    """A post-processed 640x480 frame, the scene it shows and its exact labels."""

    scene: SceneSnapshot
    image: Image
    labels: RenderLabels
    sequence: int
    """index of the sequence it belongs to (the tracker is reset between sequences)"""


@dataclass(frozen=True)
class _Lighting:
    gains_bgr: NDArray[np.float32]
    gamma: float
    ground_gains_bgr: NDArray[np.float32]
    shadow: NDArray[np.float32] | None
    defocus_sigma_px: float


def sequences(
    config: Config,
    variation: Variation,
    n_sequences: int,
    frames_per_sequence: int,
    seed: int,
    *,
    frame_step: int = 1,
) -> Iterator[LabelledFrame]:
    """``n_sequences`` sequences of ``frames_per_sequence`` labelled frames each, at 30 Hz
    divided by ``frame_step`` (a larger step: more varied frames for training)."""
    rng = np.random.default_rng(seed)
    camera = CameraModel.from_config(config.camera)
    for s in range(n_sequences):
        # consecutive sequences share a texture: the renderer caches only the last two
        tex_seed = variation.texture_seeds[s * len(variation.texture_seeds) // n_sequences]
        sim_cam = dataclasses.replace(
            config.sim.camera,
            noise_std_dn=float(rng.uniform(*variation.noise_std_dn)),
            exposure_s=float(rng.uniform(0.0, 0.012)),
            gain_amplitude=0.0,
            load_colour_bgr=_jitter(config.sim.camera.load_colour_bgr, rng, 12),
        )
        renderer = Renderer(camera, sim_cam, seed=tex_seed)
        lighting = _draw_lighting(variation, rng, camera)
        scenes = _follow(config, variation, rng, frames_per_sequence * frame_step)
        for k, scene in enumerate(scenes):
            if k % frame_step:
                continue
            frame = renderer.render(scene, labels=True)
            assert frame.labels is not None
            image = _relight(frame.image, frame.labels, lighting)
            yield LabelledFrame(scene=scene, image=image, labels=frame.labels, sequence=s)


def _jitter(colour: tuple[int, int, int], rng: np.random.Generator, dn: int) -> BGR:
    b, g, r = (int(np.clip(c + rng.integers(-dn, dn + 1), 0, 255)) for c in colour)
    return (b, g, r)


def _uniform_in(ranges: tuple[Range, ...], rng: np.random.Generator) -> float:
    lo, hi = ranges[int(rng.integers(len(ranges)))]
    return float(rng.uniform(lo, hi))


def _draw_lighting(
    variation: Variation, rng: np.random.Generator, camera: CameraModel
) -> _Lighting:
    gain = _uniform_in(variation.gains, rng)
    tint = rng.uniform(1.0 - variation.tint, 1.0 + variation.tint, size=3)
    ground = rng.uniform(1.0 - variation.ground_tint, 1.0 + variation.ground_tint, size=3)
    shadow = None
    if rng.random() < variation.shadow_probability:
        shadow = _shadow(rng, camera.width_px, camera.height_px, variation.shadow_darkness)
    return _Lighting(
        gains_bgr=(gain * tint).astype(np.float32),
        gamma=float(rng.uniform(*variation.gamma)),
        ground_gains_bgr=ground.astype(np.float32),
        shadow=shadow,
        defocus_sigma_px=float(rng.uniform(*variation.defocus_sigma_px)),
    )


def _shadow(rng: np.random.Generator, w: int, h: int, darkness: Range) -> NDArray[np.float32]:
    """(H, W) brightness factor: 1 in the light, ``darkness`` in a soft random polygon."""
    centre = rng.uniform([0.0, 0.0], [w, h])
    k = int(rng.integers(5, 9))
    angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, size=k))
    radii = rng.uniform(0.15, 0.6, size=k) * min(w, h)
    pts = centre + np.column_stack([np.cos(angles), np.sin(angles)]) * radii[:, None]
    mask = np.zeros((h, w), dtype=np.float32)
    cv2.fillPoly(mask, [np.rint(pts).astype(np.int32)], 1.0)
    mask = cast(NDArray[np.float32], cv2.GaussianBlur(mask, (0, 0), float(rng.uniform(3, 15))))
    factor: NDArray[np.float32] = 1.0 - (1.0 - float(rng.uniform(*darkness))) * mask
    return factor


def _relight(image: Image, labels: RenderLabels, light: _Lighting) -> Image:
    """``image`` under ``light``: ground tint, gains, shadow, gamma, defocus."""
    x = image.astype(np.float32) * (1.0 / 255.0)
    ground = labels.segmentation == Segment.GROUND
    x[ground] *= light.ground_gains_bgr
    x *= light.gains_bgr
    if light.shadow is not None:
        x *= light.shadow[:, :, None]
    np.clip(x, 0.0, 1.0, out=x)
    x = np.power(x, light.gamma, out=x)
    if light.defocus_sigma_px >= 0.3:
        x = cast(NDArray[np.float32], cv2.GaussianBlur(x, (0, 0), light.defocus_sigma_px))
    out: Image = np.rint(x * 255.0).astype(np.uint8)
    return out


def _follow(
    config: Config, variation: Variation, rng: np.random.Generator, n_frames: int
) -> list[SceneSnapshot]:
    """A vehicle at a random height following a wandering target, its load swinging."""
    dt = 1.0 / FRAME_RATE_HZ
    length = config.load.cable_length_m
    box_h = config.target.height_m
    height = _uniform_in(variation.height_m, rng)
    yaw = float(rng.uniform(-math.pi, math.pi))
    yaw_rate = float(rng.uniform(-0.3, 0.3))
    # where the target sits relative to the point under the camera, as a fraction of the
    # ground footprint's half-size (beyond 1: partly or wholly out of view)
    half_fov = np.array([config.camera.width_px, config.camera.height_px]) / (
        2.0 * config.camera.fx_px
    )
    footprint = (height - box_h) * half_fov
    far = rng.random() < variation.no_target_probability
    frac = rng.uniform(1.6, 3.0, size=2) * rng.choice([-1.0, 1.0], size=2) if far else None
    if frac is None:
        frac = rng.uniform(-1.05, 1.05, size=2)
    offset_C = frac * footprint  # along the image's x (right) and y (down)
    heading = float(rng.uniform(-math.pi, math.pi))
    turn = float(rng.uniform(-0.8, 0.8))
    speed = float(rng.uniform(0.0, 2.0))
    swing = rng.uniform(0.0, 0.45, size=2)
    omega = rng.uniform(2.2, 2.8, size=2)
    phase = rng.uniform(0.0, 2.0 * math.pi, size=2)
    sway = rng.uniform(0.0, 0.2, size=2)
    no_load = rng.random() < variation.no_load_probability
    drift = rng.uniform(-0.4, 0.4, size=2)
    veh_xy = rng.uniform(-50.0, 50.0, size=2)
    base = variation.target_colours[int(rng.integers(len(variation.target_colours)))]
    colour = _jitter(base, rng, variation.colour_jitter)
    scenes = []
    for k in range(n_frames):
        t = k * dt
        heading += turn * dt
        yaw += yaw_rate * dt
        ox, oy = swing * np.sin(omega * t + phase)
        n_I = np.array([ox, oy, -math.sqrt(max(0.0, 1.0 - ox * ox - oy * oy))])
        roll, pitch = sway * np.sin(1.3 * omega * t + phase[::-1])
        R_I_B = euler_to_matrix(float(roll), float(pitch), yaw)
        v_xy = speed * np.array([math.cos(heading), math.sin(heading)])
        veh_xy = veh_xy + v_xy * dt
        p_I = np.array([*veh_xy, height])
        # image right is body -y, image down is body -x (nadir camera, image top = forward)
        c, s = math.cos(yaw), math.sin(yaw)
        fwd, left = np.array([c, s]), np.array([-s, c])
        target_xy = (
            veh_xy - left * (offset_C[0] + drift[0] * t) - fwd * (offset_C[1] + drift[1] * t)
        )
        p_L = None if no_load else p_I + length * n_I
        scenes.append(
            SceneSnapshot(
                t=t,
                p_I=p_I,
                R_I_B=R_I_B,
                target_xy_I=target_xy,
                target_heading=heading,
                box_size_m=config.target.box_size_m,
                box_height_m=box_h,
                target_colour_bgr=colour,
                p_L_I=p_L,
                cable_end_I=p_L,
                v_I=np.array([*v_xy, 0.0]),
            )
        )
    return scenes
