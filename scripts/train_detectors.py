#!/usr/bin/env python3
"""Train the CNN detectors on rendered frames and export them to ONNX (issue 8).

Needs the ``train`` extra (``pip install -e '.[train]'``: PyTorch CPU and onnx). Writes
``uavdrop/perception/models/{cable_seg,target_det}.onnx`` and ``training.json`` (data sizes,
seeds, epochs, losses, held-out scores, date, versions). Seeded. On the shared 2-core machine:
rendering the 2880 + 288 frames ~6 min, the segmentation net ~4 min (8 epochs), the target net
~8 min (24 epochs); PyTorch runs on one thread (a second one spins on a busy machine).
``--cache FILE.npz`` keeps the rendered sets; ``--nets det`` retrains one net and keeps the
other's file and record entry.

Two nets, both MobileNet-style (depthwise-separable convolutions, batch norm folded at export):

- ``cable_seg``: 320x240 BGR in, per-pixel logits of (background, cable, load) at 320x240 out
  (a U-Net-like encoder-decoder to 1/8 and back, the last factor 2 by depth-to-space);
- ``target_det``: 160x120 BGR in, a CenterNet-style head at 80x60 out: box-top centre heat-map
  (logit), the centre's sub-cell offset (0-1 in x, y) and the box's bounding size / 64 [px of
  the 640x480 frame].

Usage: ``scripts/train_detectors.py [--epochs-seg N] [--epochs-det N] [--train-sequences N]``.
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

from uavdrop.config import load_config
from uavdrop.perception import cnn, scenes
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


class CableNet(nn.Module):
    """(N, 3, 240, 320) in [0, 1] -> (N, 3, 240, 320) class logits."""

    def __init__(self, c1: int = 8) -> None:
        super().__init__()
        self.e1 = stem(c1)  # 1/2
        self.e2 = dws(c1, 24, 2)  # 1/4
        self.e3 = dws(24, 32, 2)  # 1/8
        self.e4 = dws(32, 32)
        self.d3 = dws(32 + 24, c1)  # 1/4
        self.d2 = dws(c1, c1)  # 1/2
        self.head = nn.Conv2d(c1, 3 * 4, 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x1 = self.e1(x)
        x2 = self.e2(x1)
        x4 = self.e4(self.e3(x2))
        y = self.d3(torch.cat([self.up(x4), x2], 1))
        y = self.d2(self.up(y) + x1)
        return functional.pixel_shuffle(self.head(y), 2)


class TargetNet(nn.Module):
    """(N, 3, 120, 160) in [0, 1] -> (N, 5, 60, 80): heat logit, offset logits (2), size (2)."""

    def __init__(self) -> None:
        super().__init__()
        self.e1 = stem(12)
        self.e2 = dws(12, 24, 2)
        self.e3 = dws(24, 48, 2)
        self.e4 = dws(48, 48)
        self.d3 = dws(48 + 24, 24)
        self.d2 = dws(24 + 12, 16)
        self.head = nn.Conv2d(16, 5, 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x1 = self.e1(x)
        x2 = self.e2(x1)
        x4 = self.e4(self.e3(x2))
        y = self.d3(torch.cat([self.up(x4), x2], 1))
        y = self.d2(torch.cat([self.up(y), x1], 1))
        return self.head(y)


# --- data --------------------------------------------------------------------------------------


def build_set(
    variation: scenes.Variation, n_seq: int, per_seq: int, seed: int, step: int
) -> dict[str, np.ndarray]:
    """Frames at the two nets' input sizes and their targets."""
    config = load_config()
    seg_in, seg_lab, det_in, heat, reg, reg_mask = [], [], [], [], [], []
    t0 = time.perf_counter()
    for i, f in enumerate(
        scenes.sequences(config, variation, n_seq, per_seq, seed, frame_step=step)
    ):
        seg_in.append(cnn.seg_input(f.image))
        det_in.append(cnn.det_input(f.image))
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
        "det_in": np.stack(det_in),
        "heat": np.stack(heat),
        "reg": np.stack(reg),
        "reg_mask": np.array(reg_mask),
    }


def _seg_label(segmentation: np.ndarray) -> np.ndarray:
    """(240, 320) class ids 0 background, 1 cable, 2 load: a 2x2 block is cable if any pixel
    is, else load if any is."""
    h, w = segmentation.shape
    blocks = segmentation.reshape(h // 2, 2, w // 2, 2)
    cable = (blocks == Segment.CABLE).any(axis=(1, 3))
    load = (blocks == Segment.LOAD).sum(axis=(1, 3)) >= 2
    out = np.zeros((h // 2, w // 2), dtype=np.int64)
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


def _flip(arrs: list[torch.Tensor], dims: list[int]) -> list[torch.Tensor]:
    return [a.flip(dims) for a in arrs]


# --- training ----------------------------------------------------------------------------------


def train_seg(data: dict[str, np.ndarray], epochs: int, seed: int) -> tuple[CableNet, list[float]]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = CableNet().to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    n = len(data["seg_in"])
    batch = 16
    steps = epochs * math.ceil(n / batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=steps)
    weight = torch.tensor([1.0, 8.0, 3.0])
    losses = []
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(n)
        total, t0 = 0.0, time.perf_counter()
        for b in range(0, n, batch):
            idx = order[b : b + batch]
            images, labels = _crops(data, idx, rng)
            x = _nchw(images)
            y = torch.from_numpy(labels)
            if rng.random() < 0.5:
                x, y = x.flip(3), y.flip(2)
            if rng.random() < 0.5:
                x, y = x.flip(2), y.flip(1)
            logits = net(x)
            loss = functional.cross_entropy(logits, y, weight=weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
            if (b // batch) % 40 == 39:
                print(f"  {b + len(idx)}/{n} loss {loss.item():.4f}", flush=True)
        losses.append(total / n)
        print(
            f"seg epoch {epoch + 1}/{epochs}: loss {losses[-1]:.4f} "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    return net, losses


def _nchw(images: np.ndarray) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float in [0, 1], channels-last in memory (faster
    depthwise convolutions on the CPU)."""
    return torch.from_numpy(images).float().div_(255.0).permute(0, 3, 1, 2)


SEG_CROP = (160, 128)
"""(width, height) of the crops the segmentation net is trained on (it is fully convolutional)"""


def _crops(
    data: dict[str, np.ndarray], idx: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``SEG_CROP`` crops of frames ``idx``, most of them around the load."""
    cw, ch = SEG_CROP
    h, w = data["seg_lab"].shape[1:]
    images, labels = [], []
    for i in idx:
        lab = data["seg_lab"][i]
        ys, xs = np.nonzero(lab == 2)
        if len(xs) and rng.random() < 0.7:
            cx = float(xs.mean()) + rng.uniform(-0.4, 0.4) * cw
            cy = float(ys.mean()) + rng.uniform(-0.4, 0.4) * ch
        else:
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        x0 = int(np.clip(cx - cw / 2, 0, w - cw))
        y0 = int(np.clip(cy - ch / 2, 0, h - ch))
        images.append(data["seg_in"][i, y0 : y0 + ch, x0 : x0 + cw])
        labels.append(lab[y0 : y0 + ch, x0 : x0 + cw])
    return np.stack(images), np.stack(labels)


def focal_heat_loss(logit: torch.Tensor, heat: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, per positive."""
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = heat.eq(1.0).float()
    pos_loss = -torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = -torch.log(1 - p) * p**2 * (1 - heat) ** 4 * (1 - pos)
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def det_losses(
    out: torch.Tensor, heat: torch.Tensor, reg: torch.Tensor, mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    heat_loss = focal_heat_loss(out[:, 0], heat)
    pos = heat.eq(1.0)  # (N, gh, gw), one cell per image with a target
    if pos.any():
        pred = out.permute(0, 2, 3, 1)[pos]  # (k, 5)
        target = reg[mask]
        off = torch.sigmoid(pred[:, 1:3])
        reg_loss = functional.l1_loss(off, target[:, :2]) + 0.5 * functional.l1_loss(
            pred[:, 3:5], target[:, 2:4]
        )
    else:
        reg_loss = out.sum() * 0.0
    return heat_loss, reg_loss


def train_det(data: dict[str, np.ndarray], epochs: int, seed: int) -> tuple[TargetNet, list[float]]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = TargetNet().to(memory_format=torch.channels_last)
    with torch.no_grad():
        net.head.bias[0] = -2.19  # CenterNet's prior: sigmoid(-2.19) = 0.1
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    n = len(data["det_in"])
    batch = 32
    steps = epochs * math.ceil(n / batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=steps)
    losses = []
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(n)
        total, t0 = 0.0, time.perf_counter()
        for b in range(0, n, batch):
            idx = order[b : b + batch]
            x = _nchw(data["det_in"][idx])
            heat = torch.from_numpy(data["heat"][idx])
            reg = torch.from_numpy(data["reg"][idx])
            mask = torch.from_numpy(data["reg_mask"][idx])
            out = net(x)
            hl, rl = det_losses(out, heat, reg, mask)
            loss = hl + rl
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
            if (b // batch) % 40 == 39:
                print(f"  {b + len(idx)}/{n} loss {loss.item():.4f}", flush=True)
        losses.append(total / n)
        print(
            f"det epoch {epoch + 1}/{epochs}: loss {losses[-1]:.4f} "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    return net, losses


# --- held-out scores and export ------------------------------------------------------------------


def seg_scores(net: CableNet, data: dict[str, np.ndarray]) -> dict[str, float]:
    """Cable and load IoU at 320x240 on a held-out set."""
    net.eval()
    inter = np.zeros(3)
    union = np.zeros(3)
    with torch.no_grad():
        for b in range(0, len(data["seg_in"]), 32):
            x = torch.from_numpy(data["seg_in"][b : b + 32]).float().div_(255.0).permute(0, 3, 1, 2)
            pred = net(x).argmax(1).numpy()
            lab = data["seg_lab"][b : b + 32]
            for c in (1, 2):
                inter[c] += np.count_nonzero((pred == c) & (lab == c))
                union[c] += np.count_nonzero((pred == c) | (lab == c))
    return {
        "cable_iou_320x240": float(inter[1] / union[1]),
        "load_iou_320x240": float(inter[2] / union[2]),
    }


def det_scores(net: TargetNet, data: dict[str, np.ndarray]) -> dict[str, float]:
    """Detection rate, false detections and median centre error [px of 640x480] (held out)."""
    net.eval()
    errs, found, false, total = [], 0, 0, 0
    with torch.no_grad():
        for b in range(0, len(data["det_in"]), 64):
            x = torch.from_numpy(data["det_in"][b : b + 64]).float().div_(255.0).permute(0, 3, 1, 2)
            out = net(x).numpy()
            for k in range(len(out)):
                det = cnn.decode_centre(out[k])
                i = b + k
                if data["reg_mask"][i]:
                    total += 1
                    cy, cx = np.unravel_index(int(np.argmax(data["heat"][i])), cnn.DET_GRID)
                    truth = (
                        (cx + data["reg"][i][0]) * cnn.DET_STRIDE_PX - 0.5,
                        (cy + data["reg"][i][1]) * cnn.DET_STRIDE_PX - 0.5,
                    )
                    if det is not None and math.dist(det[0], truth) < 25.0:
                        found += 1
                        errs.append(math.dist(det[0], truth))
                    elif det is not None:
                        false += 1
                elif det is not None:
                    false += 1
    return {
        "detection_rate": found / max(1, total),
        "false_detections": false,
        "centre_px_err_median": float(np.median(errs)) if errs else math.nan,
    }


def export(net: nn.Module, shape: tuple[int, int], path: Path, images: np.ndarray) -> float:
    """Write ``net`` as ONNX; the largest difference between OpenCV dnn's outputs of the file
    and PyTorch's on ``images`` (N, H, W, 3) uint8."""
    net.eval()
    x = torch.zeros(1, 3, shape[1], shape[0])
    torch.onnx.export(
        net,
        (x,),
        str(path),
        input_names=["image"],
        output_names=["out"],
        opset_version=13,
        dynamo=False,
    )
    out_shape = (5, *cnn.DET_GRID) if isinstance(net, TargetNet) else (3, shape[1], shape[0])
    loaded = cnn.load_net(path, shape, out_shape)
    worst = 0.0
    with torch.no_grad():
        for image in images:
            ref = net(torch.from_numpy(image).float().div(255.0).permute(2, 0, 1)[None])[0]
            loaded.setInput(cv2.dnn.blobFromImage(image, scalefactor=1.0 / 255.0))
            got = np.asarray(loaded.forward())[0]
            worst = max(worst, float(np.abs(got - ref.numpy()).max()))
    return worst


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-sequences", type=int, default=240)
    parser.add_argument("--frames-per-sequence", type=int, default=12)
    parser.add_argument("--held-out-sequences", type=int, default=24)
    parser.add_argument("--epochs-seg", type=int, default=8)
    parser.add_argument("--epochs-det", type=int, default=24)
    parser.add_argument("--seed", type=int, default=8)
    parser.add_argument("--cache", type=Path, help="npz file to keep the rendered sets in")
    parser.add_argument("--nets", choices=("both", "seg", "det"), default="both")
    args = parser.parse_args()
    # one thread: on a shared 2-core machine a second OpenMP thread spins and runs ~5x slower
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    t_start = time.perf_counter()
    step = 8
    if args.cache and args.cache.exists():
        with np.load(args.cache) as z:
            train = {k[6:]: z[k] for k in z.files if k.startswith("train_")}
            held = {k[5:]: z[k] for k in z.files if k.startswith("held_")}
        print(f"loaded {len(train['seg_in'])} training and {len(held['seg_in'])} held-out frames")
    else:
        print("rendering the training set", flush=True)
        train = build_set(
            scenes.TRAINING, args.train_sequences, args.frames_per_sequence, args.seed, step
        )
        print("rendering the held-out set", flush=True)
        held = build_set(
            scenes.HELD_OUT, args.held_out_sequences, args.frames_per_sequence, args.seed + 1, step
        )
        if args.cache:
            np.savez(
                args.cache,
                **{f"train_{k}": v for k, v in train.items()},
                **{f"held_{k}": v for k, v in held.items()},
            )
    for data in (train, held):  # the cache holds the plain 160x120 frames
        data["det_in"] = np.stack([cnn.normalise_brightness(im) for im in data["det_in"]])
    t_data = time.perf_counter() - t_start
    MODELS.mkdir(parents=True, exist_ok=True)
    record_path = MODELS / cnn.RECORD
    # training one net keeps the other's file and its entry in the record
    record = (
        json.loads(record_path.read_text()) if args.nets != "both" and record_path.exists() else {}
    )
    record.update(
        {
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "torch": torch.__version__,
            "python": platform.python_version(),
            "command": " ".join(sys.argv),
            "seed": args.seed,
            "training_set": {
                "variation": "uavdrop.perception.scenes.TRAINING",
                "sequences": args.train_sequences,
                "frames": len(train["seg_in"]),
                "frame_step": step,
                "seed": args.seed,
            },
            "held_out_set": {
                "variation": "uavdrop.perception.scenes.HELD_OUT",
                "sequences": args.held_out_sequences,
                "frames": len(held["seg_in"]),
                "seed": args.seed + 1,
            },
            "render_s": round(t_data, 1),
        }
    )
    if args.nets in ("both", "seg"):
        t0 = time.perf_counter()
        seg, seg_losses = train_seg(train, args.epochs_seg, args.seed)
        t_seg = time.perf_counter() - t0
        seg_held = seg_scores(seg, held)
        print("held-out segmentation:", seg_held, flush=True)
        seg_diff = export(seg, cnn.SEG_INPUT, MODELS / cnn.SEG_MODEL, held["seg_in"][:8])
        print(f"OpenCV dnn vs PyTorch, largest output difference: {seg_diff:.2e}")
        record["cable_seg"] = {
            "file": cnn.SEG_MODEL,
            "input_wh": cnn.SEG_INPUT,
            "parameters": sum(p.numel() for p in seg.parameters()),
            "epochs": args.epochs_seg,
            "batch": 16,
            "optimizer": "AdamW, one-cycle lr 3e-3, weight decay 1e-4; flips",
            "crops_wh": SEG_CROP,
            "loss": "cross-entropy, class weights (1, 8, 3)",
            "losses": [round(v, 5) for v in seg_losses],
            "held_out": seg_held,
            "opencv_dnn_max_abs_diff": seg_diff,
            "train_s": round(t_seg, 1),
            "date": record["date"],
        }
    if args.nets in ("both", "det"):
        t0 = time.perf_counter()
        det, det_losses_ = train_det(train, args.epochs_det, args.seed)
        t_det = time.perf_counter() - t0
        det_held = det_scores(det, held)
        print("held-out detection:", det_held, flush=True)
        det_diff = export(det, cnn.DET_INPUT, MODELS / cnn.DET_MODEL, held["det_in"][:8])
        print(f"OpenCV dnn vs PyTorch, largest output difference: {det_diff:.2e}")
        record["target_det"] = {
            "file": cnn.DET_MODEL,
            "input_wh": cnn.DET_INPUT,
            "input_normalisation": "frame brightness scaled to a mean of cnn.DET_MEAN_DN",
            "parameters": sum(p.numel() for p in det.parameters()),
            "epochs": args.epochs_det,
            "batch": 32,
            "optimizer": "AdamW, one-cycle lr 3e-3, weight decay 1e-4",
            "loss": "CenterNet focal heat-map loss + L1 offset + 0.5 L1 size",
            "losses": [round(v, 5) for v in det_losses_],
            "held_out": det_held,
            "opencv_dnn_max_abs_diff": det_diff,
            "train_s": round(t_det, 1),
            "date": record["date"],
        }
    record["total_s"] = round(time.perf_counter() - t_start, 1)
    (MODELS / cnn.RECORD).write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
