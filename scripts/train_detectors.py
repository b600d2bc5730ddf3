#!/usr/bin/env python3
"""Train the CNN detector on rendered frames and export it to ONNX (issue 8).

Needs the ``train`` extra (``pip install -e '.[train]'``: PyTorch CPU and onnx). Writes
``uavdrop/perception/models/detectors.onnx`` and ``training.json`` (data sizes, seeds, epochs,
augmentation, losses, held-out scores, date, versions). Seeded. On the shared 2-core machine:
rendering the 3840 + 192 frames ~5 min, 12 epochs ~10 min; PyTorch runs on one thread (a second
one spins on a busy machine). ``--cache FILE.npz`` keeps the rendered sets.

One MobileNet-style net (depthwise-separable convolutions, batch norm folded at export), 320x240
brightness-normalised BGR in (``cnn.blob``), one encoder and two heads:

- ``seg``: background, cable, load and box-top logits at 320x240 (a decoder from 1/8 to 1/4,
  the last factor 4 by depth-to-space, which the exported file leaves to ``cnn.SegLogits``:
  it gives the (64, 60, 80) blocks);
- ``det``: a CenterNet-style head at 80x60: box-top centre heat-map (logit), the centre's
  sub-cell offset (logits of 0-1 in x, y) and the box's bounding size / 64 [px of the 640x480
  frame].

It trains on crops (most of them around the box top or the load) with photometric augmentation
and flips. Usage: ``scripts/train_detectors.py [--epochs N] [--train-sequences N] [--cache F]``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional

from uavdrop.config import Config, load_config
from uavdrop.lab import scenes
from uavdrop.perception import cnn
from uavdrop.sim.renderer import Segment

MODELS = Path(__file__).resolve().parents[1] / "uavdrop" / "perception" / "models"


def dws(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    """Depthwise 3x3 + pointwise 1x1, each with batch norm and ReLU."""
    return nn.Sequential(
        nn.Conv2d(cin, cin, 3, stride, 1, groups=cin, bias=False),
        nn.BatchNorm2d(cin),
        nn.ReLU(inplace=True),
        nn.Conv2d(cin, cout, 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def stem(cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(3, cout, 3, 2, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class DetectorNet(nn.Module):
    """(N, 3, 240, 320) brightness-normalised frames -> background/cable/load/box-top logits
    (N, 4, 240, 320) and
    the target head (N, 5, 60, 80): heat logit, offset logits (2), size (2).

    One encoder for both: 1/2 (8 channels), 1/4 (24), 1/8 (32), 1/16 (48, the target's
    context). The cable decoder goes back to 1/4 (24 channels) and gives each cell's 4x4
    pixels by depth-to-space (``cnn.SEG_BLOCK``). The net before it (until 2026-12-14) had an
    8-channel decoder stage at 1/4 and another at 1/2 (2x2 blocks); its forward pass took
    3.1 ms, this one's 2.2 ms (onnxruntime, one thread, the 2-core machine, paired), and this
    net scores a higher held-out cable IoU (0.59 -> 0.75 at 320x240). The target decoder
    stops at 1/4 (one cell is ``cnn.DET_STRIDE_PX`` frame pixels).
    """

    def __init__(self) -> None:
        super().__init__()
        self.e1 = stem(8)  # 1/2
        self.e2 = dws(8, 24, 2)  # 1/4
        self.e3 = dws(24, 32, 2)  # 1/8
        self.e4 = dws(32, 32)
        self.e5 = dws(32, 48, 2)  # 1/16
        self.e6 = dws(48, 48)
        self.d3 = dws(32 + 24, 24)  # 1/4
        self.seg_head = nn.Conv2d(24, cnn.SEG_CLASSES * cnn.SEG_BLOCK**2, 1)
        self.t4 = dws(48 + 32, 24)  # 1/8
        self.t3 = dws(24 + 24, 16)  # 1/4
        self.det_head = nn.Conv2d(16, 5, 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        blocks, det = self.heads(x)
        return functional.pixel_shuffle(blocks, cnn.SEG_BLOCK), det

    def heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The outputs before the depth-to-space: (N, 64, 60, 80) ``cnn.SegLogits``
        blocks and the target head. The exported file gives these."""
        x1 = self.e1(x)
        x2 = self.e2(x1)
        x3 = self.e4(self.e3(x2))
        x5 = self.e6(self.e5(x3))
        y = self.d3(torch.cat([self.up(x3), x2], 1))
        t = self.t4(torch.cat([self.up(x5), x3], 1))
        t = self.t3(torch.cat([self.up(t), x2], 1))
        return self.seg_head(y), self.det_head(t)


class Heads(nn.Module):
    """What is exported: :meth:`DetectorNet.heads`."""

    def __init__(self, net: DetectorNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net.heads(x)


# --- data --------------------------------------------------------------------------------------


def build_set(
    config: Config,
    variation: scenes.Variation,
    n_seq: int,
    per_seq: int,
    seed: int,
    *,
    step: int,
) -> dict[str, np.ndarray]:
    """Frames at the net's input size and their targets."""
    seg_in, seg_lab, heat, reg, reg_mask = [], [], [], [], []
    t0 = time.perf_counter()
    for i, f in enumerate(
        scenes.sequences(config, variation, n_seq, per_seq, seed, frame_step=step)
    ):
        seg_in.append(cnn.net_input(f.image))
        seg_lab.append(_seg_label(f.labels.segmentation))
        h, r, m = _det_target(f.labels.target_centre_px, f.labels.box_rect)
        heat.append(h)
        reg.append(r)
        reg_mask.append(m)
        if (i + 1) % 200 == 0:
            print(f"  {i + 1} frames, {time.perf_counter() - t0:.0f} s", flush=True)
    return {
        "seg_in": np.stack(seg_in),
        "seg_lab": np.stack(seg_lab),
        "heat": np.stack(heat),
        "reg": np.stack(reg),
        "reg_mask": np.array(reg_mask),
    }


def _seg_label(segmentation: np.ndarray) -> np.ndarray:
    """(240, 320) class ids 0 background, 1 cable, 2 load, 3 box top: a 2x2 block is cable if
    any pixel is, else load if two are, else box top if two are."""
    h, w = segmentation.shape
    blocks = segmentation.reshape(h // 2, 2, w // 2, 2)
    cable = (blocks == Segment.CABLE).any(axis=(1, 3))
    load = (blocks == Segment.LOAD).sum(axis=(1, 3)) >= 2
    top = (blocks == Segment.TARGET_TOP).sum(axis=(1, 3)) >= 2
    out = np.zeros((h // 2, w // 2), dtype=np.uint8)
    out[top] = 3
    out[load] = 2
    out[cable] = 1
    return out


def _det_target(
    centre: tuple[float, float] | None, rect: tuple[int, int, int, int] | None
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Heat-map (60, 80) with a Gaussian at the centre's cell, regression targets (4,) at the
    peak cell (offset x, y in [0, 1), size w, h / 64) and whether there is a target."""
    gh, gw = cnn.DET_GRID
    heat = np.zeros((gh, gw), dtype=np.float32)
    reg = np.zeros(4, dtype=np.float32)
    s = cnn.DET_STRIDE_PX
    if centre is None or rect is None:
        return heat, reg, False
    gx, gy = (centre[0] + 0.5) / s, (centre[1] + 0.5) / s
    cx, cy = math.floor(gx), math.floor(gy)
    if not (0 <= cx < gw and 0 <= cy < gh):
        return heat, reg, False
    sigma = max(0.8, 0.15 * min(rect[2], rect[3]) / s)
    ys, xs = np.mgrid[0:gh, 0:gw]
    heat[:] = np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * sigma * sigma))
    heat[cy, cx] = 1.0
    reg[:] = (gx - cx, gy - cy, rect[2] / cnn.DET_SIZE_SCALE_PX, rect[3] / cnn.DET_SIZE_SCALE_PX)
    return heat, reg, True


# --- training ----------------------------------------------------------------------------------

CROP = (160, 128)
"""(width, height) of the net-input crops it is trained on [px] (it is fully convolutional);
the corners sit on multiples of ``ALIGN``, the encoder's coarsest stride, so that the crop's
cells at every scale are the frame's"""
ALIGN = 16
BATCH = 16
LR = 3e-3
SEG_CLASS_WEIGHT = (1.0, 8.0, 3.0, 2.0)
"""cross-entropy weights of background, cable, load and box-top pixels (the last three rare)"""
SEG_LOSS_WEIGHT = 5.0
"""weight of the cable/load loss (a mean over pixels) beside the target's (per box)"""
CHANNEL_GAIN = (0.8, 1.2)
GAMMA = (0.7, 1.4)
NOISE_STD_DN = (0.0, 5.0)
AUGMENT = {
    "channel_gain": CHANNEL_GAIN,
    "gamma": GAMMA,
    "noise_std_dn": NOISE_STD_DN,
    "flips": "horizontal, vertical",
}
"""photometric augmentation of each training frame (before the brightness normalisation), as
recorded"""
CROP_AROUND = {"target": 0.4, "load": 0.4}
"""share of the crops placed around the box top / the load (the rest anywhere)"""


def normalise(images: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) frames in DN -> the net's input: scaled to a mean of ``cnn.NET_MEAN_DN``,
    over 255 (what ``cnn.blob`` does)."""
    mean = images.mean(dim=(1, 2, 3), keepdim=True).clamp(min=1.0)
    return images * (cnn.NET_MEAN_DN / 255.0) / mean


def augment(
    crop: np.ndarray, frame: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, float]:
    """``AUGMENT`` (H, W, 3 uint8 -> 3, H, W float DN, clipped to 0-255 as a camera would)
    on a crop of ``frame``, and the whole augmented frame's mean [DN] for the normalisation.

    Gains and gamma act through a per-channel look-up table, so the frame's mean comes from
    its histograms without augmenting the whole frame (the noise, zero-mean, is left out)."""
    gain = rng.uniform(*CHANNEL_GAIN, size=3)
    gamma = rng.uniform(*GAMMA)
    lut = np.minimum(255.0, 255.0 * (np.arange(256) / 255.0)[None, :] ** gamma * gain[:, None])
    total = sum(
        float(np.bincount(frame[:, :, c].ravel(), minlength=256) @ lut[c]) for c in range(3)
    )
    mean = total / (3 * frame.shape[0] * frame.shape[1])
    x = np.stack([lut[c][crop[:, :, c]] for c in range(3)]).astype(np.float32)
    x += rng.normal(0.0, rng.uniform(*NOISE_STD_DN), size=x.shape).astype(np.float32)
    return np.clip(x, 0.0, 255.0, out=x), mean


def _crop_corner(data: dict[str, np.ndarray], i: int, rng: np.random.Generator) -> tuple[int, int]:
    """Top-left corner [net-input px] of a ``CROP`` of frame ``i`` (see ``CROP_AROUND``)."""
    cw, ch = CROP
    h, w = data["seg_lab"].shape[1:]
    r = rng.random()
    centre: tuple[float, float] | None = None
    if r < CROP_AROUND["target"] and data["reg_mask"][i]:
        cy, cx = np.unravel_index(int(np.argmax(data["heat"][i])), cnn.DET_GRID)
        per_cell = w / cnn.DET_GRID[1]
        centre = ((cx + 0.5) * per_cell, (cy + 0.5) * per_cell)
    elif r < CROP_AROUND["target"] + CROP_AROUND["load"]:
        ys, xs = np.nonzero(data["seg_lab"][i] == 2)
        if len(xs):
            centre = (float(xs.mean()), float(ys.mean()))
    if centre is None:
        centre = (rng.uniform(0, w), rng.uniform(0, h))
    cx_, cy_ = centre[0] + rng.uniform(-0.4, 0.4) * cw, centre[1] + rng.uniform(-0.4, 0.4) * ch
    x0 = int(np.clip(round((cx_ - cw / 2) / ALIGN) * ALIGN, 0, w - cw))
    y0 = int(np.clip(round((cy_ - ch / 2) / ALIGN) * ALIGN, 0, h - ch))
    return x0, y0


def batch(
    data: dict[str, np.ndarray], idx: np.ndarray, rng: np.random.Generator
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Augmented, normalised, flipped crops of frames ``idx`` and their targets: input
    (N, 3, h, w), class ids (N, h, w), heat (N, h/4, w/4), and per heat-map peak
    (heat == 1, in row-major order) its regression target (offset x, y, size w, h)."""
    cw, ch = CROP
    per_cell = data["seg_lab"].shape[2] // cnn.DET_GRID[1]
    xs, labs, heats, regs = [], [], [], []
    for i in idx:
        x0, y0 = _crop_corner(data, int(i), rng)
        frame = data["seg_in"][i]
        crop, mean = augment(frame[y0 : y0 + ch, x0 : x0 + cw], frame, rng)
        xs.append(torch.from_numpy(crop * (cnn.NET_MEAN_DN / 255.0 / max(mean, 1.0))))
        labs.append(torch.from_numpy(data["seg_lab"][i, y0 : y0 + ch, x0 : x0 + cw]))
        g0, g1 = y0 // per_cell, x0 // per_cell
        heat = torch.from_numpy(data["heat"][i, g0 : g0 + ch // per_cell, g1 : g1 + cw // per_cell])
        heats.append(heat)
        if bool((heat == 1.0).any()):
            regs.append(torch.from_numpy(data["reg"][i]))
    x, lab, heat = torch.stack(xs), torch.stack(labs), torch.stack(heats)
    reg = torch.stack(regs) if regs else torch.zeros(0, 4)
    if rng.random() < 0.5:
        x, lab, heat = x.flip(3), lab.flip(2), heat.flip(2)
        reg[:, 0] = 1.0 - reg[:, 0]
    if rng.random() < 0.5:
        x, lab, heat = x.flip(2), lab.flip(1), heat.flip(1)
        reg[:, 1] = 1.0 - reg[:, 1]
    return x.contiguous(memory_format=torch.channels_last), lab.long(), heat.contiguous(), reg


def focal_heat_loss(logit: torch.Tensor, heat: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, per positive."""
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = heat.eq(1.0).float()
    pos_loss = -torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = -torch.log(1 - p) * p**2 * (1 - heat) ** 4 * (1 - pos)
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def losses(
    seg: torch.Tensor,
    det: torch.Tensor,
    seg_target: torch.Tensor,
    heat: torch.Tensor,
    reg: torch.Tensor,
) -> torch.Tensor:
    """``SEG_LOSS_WEIGHT`` x weighted cross-entropy of the class logits + focal heat loss + L1
    offset + 0.5 L1 size."""
    weight = torch.tensor(SEG_CLASS_WEIGHT)
    seg_loss = functional.cross_entropy(seg, seg_target, weight=weight)
    heat_loss = focal_heat_loss(det[:, 0], heat)
    pos = heat.eq(1.0)
    if pos.any():
        pred = det.permute(0, 2, 3, 1)[pos]  # (k, 5), row-major as the targets
        off = torch.sigmoid(pred[:, 1:3])
        reg_loss = functional.l1_loss(off, reg[:, :2]) + 0.5 * functional.l1_loss(
            pred[:, 3:5], reg[:, 2:4]
        )
    else:
        reg_loss = det.sum() * 0.0
    return SEG_LOSS_WEIGHT * seg_loss + heat_loss + reg_loss


def train(data: dict[str, np.ndarray], epochs: int, seed: int) -> tuple[DetectorNet, list[float]]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = DetectorNet().to(memory_format=torch.channels_last)  # faster depthwise convolutions
    with torch.no_grad():
        net.det_head.bias[0] = -2.19  # CenterNet's prior: sigmoid(-2.19) = 0.1
    opt = torch.optim.AdamW(net.parameters(), lr=LR, weight_decay=1e-4)
    n = len(data["seg_in"])
    steps = epochs * math.ceil(n / BATCH)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=LR, total_steps=steps)
    history = []
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(n)
        total, t0 = 0.0, time.perf_counter()
        for b in range(0, n, BATCH):
            idx = order[b : b + BATCH]
            x, seg_target, heat, reg = batch(data, idx, rng)
            seg, det = net(x)
            loss = losses(seg, det, seg_target, heat, reg)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
            if (b // BATCH) % 50 == 49:
                print(f"  {b + len(idx)}/{n} loss {loss.item():.4f}", flush=True)
        history.append(total / n)
        print(
            f"epoch {epoch + 1}/{epochs}: loss {history[-1]:.4f} "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    return net, history


# --- held-out scores and export ------------------------------------------------------------------


def held_out_scores(net: DetectorNet, data: dict[str, np.ndarray]) -> dict[str, float]:
    """On whole held-out frames: cable, load and box-top IoU at 320x240 (the likeliest class), the
    target's detection rate, false detections and median centre error [px of 640x480]."""
    net.eval()
    inter, union = np.zeros(3), np.zeros(3)
    errs: list[float] = []
    found = false = total = 0
    with torch.no_grad():
        for b in range(0, len(data["seg_in"]), 32):
            x = torch.from_numpy(data["seg_in"][b : b + 32]).float().permute(0, 3, 1, 2)
            seg, det = net(normalise(x))
            pred = seg.argmax(1).numpy()
            lab = data["seg_lab"][b : b + 32]
            for c in (0, 1, 2):
                inter[c] += np.count_nonzero((pred == c + 1) & (lab == c + 1))
                union[c] += np.count_nonzero((pred == c + 1) | (lab == c + 1))
            for k, out in enumerate(det.numpy()):
                i = b + k
                got = cnn.decode_centre(out)
                if not data["reg_mask"][i]:
                    false += got is not None
                    continue
                total += 1
                cy, cx = np.unravel_index(int(np.argmax(data["heat"][i])), cnn.DET_GRID)
                truth_px = (
                    (cx + data["reg"][i][0]) * cnn.DET_STRIDE_PX - 0.5,
                    (cy + data["reg"][i][1]) * cnn.DET_STRIDE_PX - 0.5,
                )
                if got is not None and math.dist(got[0], truth_px) < 25.0:
                    found += 1
                    errs.append(math.dist(got[0], truth_px))
                elif got is not None:
                    false += 1
    return {
        "cable_iou_320x240": float(inter[0] / union[0]),
        "load_iou_320x240": float(inter[1] / union[1]),
        "box_top_iou_320x240": float(inter[2] / union[2]),
        "detection_rate": found / max(1, total),
        "false_detections": false,
        "centre_px_err_median": float(np.median(errs)) if errs else math.nan,
    }


def export(net: DetectorNet, path: Path, images: np.ndarray) -> float:
    """Write ``net``'s :class:`Heads` as ONNX; the largest difference between PyTorch's
    outputs on ``images`` (N, 240, 320, 3) uint8 and those of the file as :class:`cnn.CnnNet`
    runs and :class:`cnn.SegLogits` reads it."""
    net.eval()
    w, h = cnn.NET_INPUT
    torch.onnx.export(
        Heads(net).eval(),
        (torch.zeros(1, 3, h, w),),
        str(path),
        input_names=[cnn.INPUT],
        output_names=list(cnn.OUTPUTS),
        opset_version=13,
        dynamo=False,
    )
    session = cnn.load_net(path)
    worst = 0.0
    with torch.no_grad():
        for image in images:
            x = torch.from_numpy(image).float().permute(2, 0, 1)[None]
            refs = net(normalise(x))
            blocks, det = session.run(list(cnn.OUTPUTS), {cnn.INPUT: cnn.blob(image)})
            gots = (cnn.SegLogits(blocks[0]).window(0, 0, w, h)[None], det)
            for got, ref in zip(gots, refs, strict=True):
                worst = max(worst, float(np.abs(np.asarray(got) - ref.numpy()).max()))
    return worst


def load_sets(args: argparse.Namespace) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The training and held-out sets, from ``args.cache`` when it exists (else rendered, and
    kept there when asked)."""
    keys = ("seg_in", "seg_lab", "heat", "reg", "reg_mask")
    if args.cache and args.cache.exists():
        with np.load(args.cache) as z:
            train_set = {k: z[f"train_{k}"] for k in keys}
            held = {k: z[f"held_{k}"] for k in keys}
        for data in (train_set, held):
            data["seg_lab"] = data["seg_lab"].astype(np.uint8)
        n_train, n_held = len(train_set["seg_in"]), len(held["seg_in"])
        print(f"loaded {n_train} training and {n_held} held-out frames")
        return train_set, held
    config = load_config()
    print("rendering the training set", flush=True)
    train_set = build_set(
        config,
        scenes.TRAINING,
        args.train_sequences,
        args.frames_per_sequence,
        args.seed,
        step=FRAME_STEP,
    )
    print("rendering the held-out set", flush=True)
    held = build_set(
        config,
        scenes.HELD_OUT,
        args.held_out_sequences,
        args.frames_per_sequence,
        args.seed + 1,
        step=FRAME_STEP,
    )
    if args.cache:
        np.savez(
            args.cache,
            **{f"train_{k}": v for k, v in train_set.items()},
            **{f"held_{k}": v for k, v in held.items()},
        )
    return train_set, held


FRAME_STEP = 8
"""training frames are every 8th of a 30 Hz sequence"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-sequences", type=int, default=480)
    parser.add_argument("--frames-per-sequence", type=int, default=8)
    parser.add_argument("--held-out-sequences", type=int, default=24)
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--seed", type=int, default=8)
    parser.add_argument("--cache", type=Path, help="npz file to keep the rendered sets in")
    args = parser.parse_args()
    # one thread: on a shared 2-core machine a second OpenMP thread spins and runs ~5x slower
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    t_start = time.perf_counter()
    train_set, held = load_sets(args)
    t_data = time.perf_counter() - t_start
    t0 = time.perf_counter()
    net, history = train(train_set, args.epochs, args.seed)
    t_train = time.perf_counter() - t0
    scores = held_out_scores(net, held)
    print("held-out:", scores, flush=True)
    MODELS.mkdir(parents=True, exist_ok=True)
    diff = export(net, MODELS / cnn.MODEL, held["seg_in"][:8])
    print(f"onnxruntime vs PyTorch, largest output difference: {diff:.2e}")
    record = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "command": " ".join(sys.argv),
        "seed": args.seed,
        "training_set": {
            "variation": "uavdrop.lab.scenes.TRAINING",
            "sequences": args.train_sequences,
            "frames": len(train_set["seg_in"]),
            "frame_step": FRAME_STEP,
            "seed": args.seed,
        },
        "held_out_set": {
            "variation": "uavdrop.lab.scenes.HELD_OUT",
            "sequences": args.held_out_sequences,
            "frames": len(held["seg_in"]),
            "seed": args.seed + 1,
        },
        "model": {
            "file": cnn.MODEL,
            "input_wh": cnn.NET_INPUT,
            "input_normalisation": "frame brightness scaled to a mean of cnn.NET_MEAN_DN",
            "outputs": {
                "seg": f"background, cable, load, box-top logits in {cnn.SEG_BLOCK}x"
                f"{cnn.SEG_BLOCK} blocks (cnn.SegLogits)",
                "det": "target heat logit, offset logits, size / cnn.DET_SIZE_SCALE_PX",
            },
            "parameters": sum(p.numel() for p in net.parameters()),
            "epochs": args.epochs,
            "batch": BATCH,
            "crops_wh": CROP,
            "crop_around": CROP_AROUND,
            "augmentation": AUGMENT,
            "optimizer": f"AdamW, one-cycle lr {LR}, weight decay 1e-4",
            "loss": f"{SEG_LOSS_WEIGHT} x cross-entropy (class weights {SEG_CLASS_WEIGHT}) + "
            "CenterNet focal heat-map loss + L1 offset + 0.5 L1 size",
            "losses": [round(v, 5) for v in history],
            "held_out": scores,
            "onnxruntime_max_abs_diff": diff,
            "train_s": round(t_train, 1),
        },
        "render_s": round(t_data, 1),
        "total_s": round(time.perf_counter() - t_start, 1),
    }
    (MODELS / cnn.RECORD).write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
