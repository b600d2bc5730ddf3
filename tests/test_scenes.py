"""The labelled training / held-out frames (perception/scenes.py): the held-out settings are
ones the training set never draws, the sequences have the asked shape, heights and frame rate,
and the lighting is the closed form it claims."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from uavdrop.config import load_config
from uavdrop.lab import scenes
from uavdrop.sim.renderer import RenderLabels, Segment

CONFIG = load_config()


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> float:
    return min(a[1], b[1]) - max(a[0], b[0])


def test_held_out_settings_are_never_drawn_for_training() -> None:
    train, held = scenes.TRAINING, scenes.HELD_OUT
    assert set(train.texture_seeds).isdisjoint(held.texture_seeds)
    assert all(_overlap(g, t) < 0.0 for g in held.gains for t in train.gains)
    assert all(_overlap(h, t) <= 0.0 for h in held.height_m for t in train.height_m)
    assert set(held.target_colours).isdisjoint(train.target_colours)


@pytest.mark.parametrize("step", [1, 4], ids=["every-frame", "every-4th"])
def test_sequences_shape_heights_and_rate(step: int) -> None:
    frames = list(scenes.sequences(CONFIG, scenes.HELD_OUT, 2, 3, seed=5, frame_step=step))
    assert [f.sequence for f in frames] == [0, 0, 0, 1, 1, 1]
    ((lo, hi),) = scenes.HELD_OUT.height_m
    for f in frames:
        assert f.image.shape == (CONFIG.camera.height_px, CONFIG.camera.width_px, 3)
        assert lo <= f.scene.p_I[2] <= hi
    dt = [b.scene.t - a.scene.t for a, b in itertools.pairwise(frames[:3])]
    assert dt == pytest.approx([step / scenes.FRAME_RATE_HZ] * 2)


def test_relight_is_gain_then_gamma() -> None:
    h, w = 4, 6
    image = np.full((h, w, 3), 200, dtype=np.uint8)
    labels = RenderLabels(
        load_px=None,
        load_radius_px=0.0,
        target_centre_px=None,
        box_rect=None,
        segmentation=np.full((h, w), Segment.GROUND, dtype=np.uint8),
    )
    light = scenes._Lighting(
        gains_bgr=np.array([0.5, 1.0, 1.5], dtype=np.float32),
        gamma=2.0,
        ground_gains_bgr=np.ones(3, dtype=np.float32),
        shadow=None,
        defocus_sigma_px=0.0,
    )
    out = scenes._relight(image, labels, light)
    # 255 (200/255 g)^2 per channel, the 1.5 gain (300 DN) clipped at 255 first
    expected = [round(255 * (200 / 255 * 0.5) ** 2), round(255 * (200 / 255) ** 2), 255]
    assert out[0, 0].tolist() == expected
